"""What every process of the swarm shares: the one Zenoh bridge (`bus`), the versioned wire schema and key
expressions (`wire`), the clocks (`clock`), real-time scheduling (`rtsched`), heap trimming (`heap`), processes
that die with their parent (`lifetime`), certificates and access control (`security`) and latency histograms
(`latency`).

Imports: nothing beyond the leaves: every process may load it without the scenario or the engines.
"""
