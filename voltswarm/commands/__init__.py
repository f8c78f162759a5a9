"""The `voltswarm` command line (`cli`) and its jobs: `run` and `record`, `demo`, `soak`, `view`, and `docgen`
(the generated reference pages). The top layer: it may import any other.

Imports: voltswarm.agents, voltswarm.plant, voltswarm.topology, voltswarm.scenario, voltswarm.results,
voltswarm.runtime, voltswarm.components, voltswarm.engines, voltswarm.soak, voltswarm.analysis, voltswarm.viz,
voltswarm.bench, voltswarm.scenarios.
"""
