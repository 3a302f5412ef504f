"""chuteflow: DEM of cohesive granular chute flow (Brewster et al., PRE 72, 061301, 2005)."""

from .config import Config, ConfigError, load, preset
from .engine import BlowUpError, Simulation

__version__ = "0.1.0"

__all__ = ["BlowUpError", "Config", "ConfigError", "Simulation", "load", "preset", "__version__"]
