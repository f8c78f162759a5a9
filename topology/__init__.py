"""Communication graphs, link schedules and the channel model (pure), and the topology controller process.

Imports: nothing beyond the leaves (pure: no zenoh, rerun or asyncio, no file I/O), except the process shell
controller.py, which says what it imports.
"""
