"""Fine debris (Sect. 3.2, 4.2): point particles spawned from broken EDEM elements."""
from .sim import DebrisParams, DebrisSim, DustSources
from .state import DebrisState

__all__ = ["DebrisParams", "DebrisSim", "DebrisState", "DustSources"]
