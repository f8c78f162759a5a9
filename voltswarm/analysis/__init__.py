"""Tools that run many independent in-process runs and judge the controller: the leader's loop linearized
(`loop`), the delay margin by search (`margin`), controllers compared across scenarios (`compare`), and the worker
processes they share (`workers`).

Imports: voltswarm.agents, voltswarm.scenario, voltswarm.results, voltswarm.runtime.lifetime, voltswarm.engines,
voltswarm.viz.
"""
