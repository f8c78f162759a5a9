"""The swarm's components around their cores: the process shell every component runs in (`shell`), the typed
configuration each is told at start (`config`), and the Zenoh router for hosts that cannot all reach each other
(`router`). The shells themselves live beside their cores: agents/node.py, plant/server.py, topology/controller.py.

Imports: voltswarm.runtime, voltswarm.agents, voltswarm.plant, voltswarm.topology, voltswarm.scenario.faults.
"""
