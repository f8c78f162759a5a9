"""The Rerun bridge, the dashboard blueprint and static report figures. Only this package imports rerun."""
