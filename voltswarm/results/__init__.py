"""What a run reports: metrics accumulated sample by sample (`metrics`), summary.json as typed objects, each field
declared once (`summary`), and the sinks that write a run's samples (`sinks`: trace.csv and summary.json).

Imports: nothing beyond the leaves: a run's results are plain data, whatever produced them.
"""
