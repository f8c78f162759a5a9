"""Network data and device models (pure), the integrator, and the plant server process.

    from voltswarm.plant import load_case, Plant, to_pandapower, from_pandapower
"""

from voltswarm.plant.case import Case, load_case, save_case
from voltswarm.plant.events import IidgTrip, LineSwitch, LoadStep
from voltswarm.plant.pandapower_io import from_pandapower, to_pandapower
from voltswarm.plant.simulator import Measurements, Plant

__all__ = ["Case", "IidgTrip", "LineSwitch", "LoadStep", "Measurements", "Plant", "from_pandapower", "load_case",
           "save_case", "to_pandapower"]
