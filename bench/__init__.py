"""Benchmarks that print ratios against a baseline measured side by side in the same call.

Imports: voltswarm.plant, voltswarm.scenario.plan, voltswarm.results, voltswarm.runtime, voltswarm.engines,
voltswarm.commands.run, voltswarm.scenarios.
"""
