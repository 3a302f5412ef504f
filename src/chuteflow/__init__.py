"""chuteflow: DEM of cohesive granular chute flow (Brewster et al., PRE 72, 061301, 2005)."""

from ._numba_cache import use_source_keyed_cache

use_source_keyed_cache()  # before any kernel is defined

from .config import (  # noqa: E402 (after the cache's place)
    Config,
    ConfigError,
    continuation,
    load,
    preset,
)
from .constants import VERSION  # noqa: E402
from .engine import BlowUpError, Simulation  # noqa: E402

__version__ = VERSION

__all__ = [
    "BlowUpError",
    "Config",
    "ConfigError",
    "Simulation",
    "continuation",
    "load",
    "preset",
    "__version__",
]
