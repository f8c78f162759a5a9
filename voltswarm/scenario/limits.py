"""What one run on one machine can hold: bounds checked before a run starts.

A scenario beyond one of these exits with status 2 and a message naming the key and the limit
(docs/reference/scenario.md lists them). They keep every run's memory bounded before anything is
allocated; a run's memory does not grow with its duration (the trace is streamed to disk).
A leaf module: it imports nothing of the project.
"""

from __future__ import annotations

MAX_AGENTS = 10_000  # agents in one run
MAX_LINKS = 500_000  # undirected links of the communication graph (a complete graph of 1000 agents)
MAX_STEPS = 2**31 - 1  # control steps of a run: step indices are 32-bit
MIN_CONTROL_PERIOD_S = 1e-6  # s
MAX_DELAY_S = 60.0  # s, any one link
MAX_DELAY_BUFFER_BYTES = 512 * 2**20  # the in-process channel's buffer of states in flight
MAX_TRANSITIONS = 20_000_000  # link state changes the schedule may compile (about 180 MB)
