"""voltswarm: a runtime and testbed for distributed secondary voltage control of inverter-based microgrids.

The modules directly in this package are its leaves (errors, lawplugins, provenance, schema, timebase): they
import nothing of the project, so every layer may use them. The layers, from the bottom up: the pure cores (agents, plant,
topology), scenario, results, runtime, components, engines, soak and analysis, viz, commands, bench; each
subpackage's docstring says what it holds and, on its `Imports:` line, what it may import
(tests/unit/test_layering.py checks it).
"""

from __future__ import annotations

from pathlib import Path

__version__ = "0.1.0"

# In a clone, the folders an install maps under `voltswarm.` (agents/, plant/, topology/, viz/, bench/) sit beside
# this one. A Python started in the clone's root imports this folder before any installed copy, so let it find
# them there as well: one consistent voltswarm whatever kind of install is active.
if not (Path(__file__).parent / "plant").is_dir():
    __path__.append(str(Path(__file__).absolute().parent.parent))
