"""Dust (Sect. 3.3, 4.3): stable-fluids grid after Stam / Crane et al. 2007."""
from .grid import Grid
from .sim import DustParams, DustSim

__all__ = ["Grid", "DustParams", "DustSim"]
