"""Fractures -> fine debris -> dust sources: the one step that couples EDEM to the debris and
dust simulations (Sect. 3.2, 3.3). ``pipeline.InProcess`` (and with it the benchmarks and
``dsim warm``) and ``debris_node`` call it, so the graph and the in-process loop make the same
debris and dust from the same fractures.

Contract
--------
``Fractures`` holds one batch of element fractures with the fields of
``edem.sim.ElementFractures`` that the coupling reads (the EDEM core's own events have them
too): element (K,) ids, position (K, 3) m, velocity (K, 3) m/s, mass (K,) kg, r_max and r_dust
(K,) m, gs_modulus (K,), orientation (K, 4) quaternions x y z w.

``element_densities(masses, radii)`` -> (N,) kg/m^3: each element's mass over its sphere's
volume, the density of its debris pieces (their air drag).

``couple_fractures(debris, fractures, cells, density, dust=None)`` breaks the batch's elements
into debris in ``debris`` (a ``DebrisSim``: N = faces of each element's cell in ``cells``,
sizes by eq. 5, velocities along the face normals) and returns their ``DustSources`` (the mass
fraction P of eqs. 6-7); with a ``DustSim`` the sources are injected into it as well.
``density`` is indexed by element id. A batch of no fractures spawns nothing and returns
empty sources.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .debris.sim import DebrisSim, DustSources

__all__ = ["Fractures", "element_densities", "couple_fractures"]


class Fractures(NamedTuple):
    element: np.ndarray       # (K,) int64
    position: np.ndarray      # (K, 3) m
    velocity: np.ndarray      # (K, 3) m/s
    mass: np.ndarray          # (K,) kg
    r_max: np.ndarray         # (K,) m, eq. (4)
    r_dust: np.ndarray        # (K,) m
    gs_modulus: np.ndarray    # (K,) Gaudin-Schuhmann m
    orientation: np.ndarray   # (K, 4) x y z w


def element_densities(masses, radii) -> np.ndarray:
    """Mass over sphere volume per element (a zero radius counts as 1e-12 m)."""
    r = np.maximum(np.asarray(radii, dtype=np.float64), 1e-12)
    return np.asarray(masses, dtype=np.float64) / (4.0 / 3.0 * math.pi * r ** 3)


def couple_fractures(debris: DebrisSim, fractures, cells, density, dust=None) -> DustSources:
    """Spawn the debris of one batch of fractures; return (and, with ``dust``, inject) its dust."""
    f = fractures
    if len(f.element) == 0:
        z = np.zeros(0)
        return DustSources(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), z, z.copy(), z.copy(),
                           np.zeros(0, np.int64))
    src = debris.spawn_from_fractures(f.element, f.position, f.velocity, f.mass, f.r_max, f.r_dust, f.gs_modulus,
                                      cells=cells, orientations=f.orientation,
                                      density=np.asarray(density)[np.asarray(f.element, dtype=np.int64)])
    if dust is not None and src.count:
        dust.add_sources(src.positions, src.velocities, src.masses)
    return src
