"""Communication graphs, link schedules and the channel model (pure), and the topology controller process."""
