"""The Rerun bridge, the dashboard blueprint and static report figures. Only this package imports rerun.

Imports: voltswarm.scenario.plan, voltswarm.scenario.timeline, voltswarm.results, voltswarm.runtime.
"""
