"""The parts of a soak (`voltswarm soak`, in voltswarm.commands.soak): churn drawn from a seed (`churn`), windows
judged one by one (`windows`), and every process's memory and CPU over time (`procwatch`).

Imports: voltswarm.topology, voltswarm.scenario.plan, voltswarm.scenario.faults, voltswarm.results.
"""
