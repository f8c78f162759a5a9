"""voltswarm: a runtime and testbed for distributed secondary voltage control of inverter-based microgrids."""

__version__ = "0.1.0"
