"""Network data and device models (pure), the integrator, and the plant server process.

    from voltswarm.plant import load_case, Plant, to_pandapower, from_pandapower

The names are loaded on first use, so that reading a case file does not load the compiled model.

Imports: nothing beyond the leaves (pure: no zenoh, rerun or asyncio), except the process shell server.py, which
says what it imports.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from voltswarm.plant.case import Case, load_case, save_case
    from voltswarm.plant.events import IidgTrip, LineSwitch, LoadStep
    from voltswarm.plant.pandapower_io import from_pandapower, to_pandapower
    from voltswarm.plant.simulator import Measurements, Plant

_WHERE = {"Case": "case", "load_case": "case", "save_case": "case", "IidgTrip": "events", "LineSwitch": "events",
          "LoadStep": "events", "from_pandapower": "pandapower_io", "to_pandapower": "pandapower_io",
          "Measurements": "simulator", "Plant": "simulator"}
__all__ = ["Case", "IidgTrip", "LineSwitch", "LoadStep", "Measurements", "Plant", "from_pandapower", "load_case",
           "save_case", "to_pandapower"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'voltswarm.plant' has no attribute {name!r}")
    return getattr(importlib.import_module(f"voltswarm.plant.{_WHERE[name]}"), name)
