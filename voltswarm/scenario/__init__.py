"""What to run: the scenario file as validated data, and the typed run plan built from it once.

`file` (loading, declarations, `--set`), `checks` (what the keys must agree on), `limits` (what one machine can
hold), `plan` (scenario -> RunPlan), `network` (the `[network]` section as topology objects), `faults` (scripted
process faults) and `timeline` (the planned events as words). Engines read the plan and never the file.

Imports: voltswarm.agents, voltswarm.plant, voltswarm.topology, voltswarm.results, voltswarm.scenarios.
"""
