"""Fine-debris particle simulation (Sect. 3.2, 4.2) and the dust it hands on (Sect. 3.3).

Spawning (``DebrisSim.spawn_from_fractures``), per broken element of mass M:
  * N = number of faces of the element's Voronoi cell (CellGeometry or callback).
  * sizes R(n), n = 1..N, by eq. (5) between R_dust and R_max with modulus m
    (``laws.gaudin_schuhmann_sizes``: the largest piece is R_max).
  * dust fraction P = (R_dust / R_max)^m (eq. 6, = eq. 7 for the same W); the
    dust mass P M goes to the returned ``DustSources``.
  * debris masses: debris n carries the Gaudin-Schuhmann mass of its slice of
    the distribution, M [(R(n)/R_max)^m - (R(n-1)/R_max)^m] with R(0) = R_dust
    (``laws.debris_mass_fractions``); they sum to (1 - P) M, so
    M = debris mass + dust mass exactly.  Masses proportional to R^3 were
    rejected: with N ~ 15 and R_dust/R_max ~ 1e-4 eq. (5) puts all pieces but
    the last near R_dust and R^3 masses would not follow the distribution.
    A debris particle therefore stands for a clump of pieces of size R; its air
    drag is that of one sphere of radius R and the material density.
  * if R_max <= R_dust everything is dust (P = 1) and no debris is made.
  * start at the element centre; velocity v_e + n_world |v_e| speed_factor with
    n_world the face normal rotated by the element's orientation.
  * orientation = the element's (debris are drawn as its cell mesh scaled by
    R / 2r); angular velocity about a random axis (seeded) with magnitude
    spin_factor * |v_rel| / R_max, capped at max_spin.

Motion (``step``): gravity, air drag (Stokes + quadratic, on by default), static
floor planes n.x >= d with restitution and Coulomb friction, sleep at rest.
Point particles (the paper): contact is tested at the particle position.

Live cap: when more than ``max_live`` debris are alive the oldest sleeping ones
(largest age, then smallest id) are retired first; only when no sleeping one is
left are the oldest moving ones retired (counted in ``retired_awake_total`` as
well).  Every retirement is counted in ``retired_total`` and ``mass_retired``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from .. import laws
from ..validate import array
from . import kernels
from .state import DebrisState


@dataclass
class DebrisParams:
    """Debris parameters (SI units)."""

    gravity: Sequence[float] = (0.0, 0.0, -9.81)      # m/s^2
    speed_factor: float = 0.5                          # 1, relative speed / |element velocity|
    air_drag: bool = True
    air_density: float = 1.2                           # kg/m^3
    air_viscosity: float = 1.8e-5                      # Pa s
    drag_coefficient: float = 0.47                     # 1, sphere
    density: float = 2600.0                            # kg/m^3, default material density
    floors: Sequence = (((0.0, 0.0, 1.0), 0.0),)       # planes (normal, d): n.x >= d is free space
    restitution: float = 0.3                           # 1
    friction: float = 0.6                              # 1, Coulomb
    sleep_speed: float = 0.02                          # m/s
    sleep_time: float = 0.25                           # s below sleep_speed in floor contact
    contact_eps: float = 1e-3                          # m, "in floor contact" distance
    spin_factor: float = 0.2                           # 1
    max_spin: float = 60.0                             # rad/s
    spin_damping: float = 0.8                          # 1, factor on omega per floor impact
    max_live: int = 500_000                            # live debris cap
    seed: int = 0

    def __post_init__(self):
        if self.max_live < 0:
            raise ValueError("max_live must be >= 0")
        if not (0.0 <= self.restitution <= 1.0):
            raise ValueError("restitution must be in [0, 1]")
        if self.friction < 0:
            raise ValueError("friction must be >= 0")


@dataclass
class DustSources:
    """Dust injected by the fractures of one spawn call (DustSources.msg layout)."""

    source_elements: np.ndarray   # (K,) int64
    positions: np.ndarray         # (K, 3) m
    velocities: np.ndarray        # (K, 3) m/s
    masses: np.ndarray            # (K,) kg, P * element mass
    fractions: np.ndarray         # (K,) 1, P
    debris_masses: np.ndarray = field(default=None)   # (K,) kg, sum of the element's debris
    debris_counts: np.ndarray = field(default=None)   # (K,) debris made per fracture

    @property
    def count(self) -> int:
        return len(self.masses)


def _planes(floors):
    if len(floors) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    n = np.array([np.asarray(f[0], dtype=np.float64) for f in floors]).reshape(-1, 3)
    d = np.array([float(f[1]) for f in floors])
    ln = np.linalg.norm(n, axis=1)
    if np.any(ln == 0):
        raise ValueError("floor normal of zero length")
    return np.ascontiguousarray(n / ln[:, None]), d / ln


class DebrisSim:
    """Debris particles; see the module docstring for the model."""

    def __init__(self, params: Optional[DebrisParams] = None):
        self.params = params or DebrisParams()
        self.state = DebrisState()
        self._rng = np.random.default_rng(self.params.seed)
        self._floor_n, self._floor_d = _planes(self.params.floors)
        self.time = 0.0
        self.next_id = 0
        self.spawned_total = 0
        self.retired_total = 0
        self.retired_awake_total = 0
        self.mass_spawned = 0.0
        self.mass_retired = 0.0
        self.dust_mass_total = 0.0

    # ------------------------------------------------------------------ spawning
    def spawn_from_fractures(self, elements, positions, velocities, masses, r_max, r_dust,
                             gs_modulus, cells=None, face_normals: Optional[Callable] = None,
                             orientations=None, density=None) -> DustSources:
        """Break K elements into debris and return their dust.

        elements (K,) ids; positions (K,3) m; velocities (K,3) m/s; masses (K,) kg;
        r_max, r_dust (K,) or scalar m; gs_modulus (K,) or scalar (m of eq. 5);
        cells: CellGeometry (face normals in the element frame), or
        face_normals: callable(element id) -> (F, 3) element-frame normals;
        orientations (K,4) quaternions x y z w (default identity);
        density (K,) or scalar kg/m^3 (drag of a piece; default params.density).
        """
        p = self.params
        el = array("fracture elements", np.asarray(elements).reshape(-1), (-1,), lo=0, dtype=np.int64)
        k = len(el)
        pos = array("fracture positions", positions, (k, 3))
        vel = array("fracture velocities", velocities, (k, 3))
        mass = array("fracture masses", masses, (k,), lo=0.0, lo_open=True)
        rmax = array("fracture r_max", r_max, (k,), lo=0.0, lo_open=True, broadcast=True)
        rdust = array("fracture r_dust", r_dust, (k,), lo=0.0, lo_open=True, broadcast=True)
        gsm = array("fracture gs_modulus", gs_modulus, (k,), lo=0.0, lo_open=True, broadcast=True)
        dens = array("debris density", p.density if density is None else density, (k,), lo=0.0, lo_open=True,
                     broadcast=True)
        quat = (np.tile([0.0, 0.0, 0.0, 1.0], (k, 1)) if orientations is None
                else array("fracture orientations", orientations, (k, 4)))
        if k and np.any(np.abs(np.linalg.norm(quat, axis=1) - 1.0) > 1e-3):
            raise ValueError("fracture orientations: quaternions must be unit length (x y z w)")
        if cells is None and face_normals is None:
            raise ValueError("need cells (CellGeometry) or a face_normals callback")
        if cells is not None and k and el.max() >= cells.n_elements:
            raise ValueError(f"fracture elements: element {int(el.max())} is not in the cell geometry "
                             f"({cells.n_elements} elements)")

        frac = laws.dust_fraction(rdust, rmax, gsm)
        dust_m = frac * mass
        debris_m = np.zeros(k)
        counts = np.zeros(k, dtype=np.int64)
        chunks = {name: [] for name in ("normals", "owner", "sizes", "masses")}
        for e in range(k):
            if rmax[e] <= rdust[e]:
                frac[e] = 1.0
                dust_m[e] = mass[e]
                continue
            nrm = (cells.cell_face_normals(int(el[e])) if cells is not None
                   else np.asarray(face_normals(int(el[e])), dtype=np.float64).reshape(-1, 3))
            nf = len(nrm)
            if nf == 0:
                raise ValueError(f"element {el[e]} has no cell faces")
            sizes = laws.gaudin_schuhmann_sizes(nf, rdust[e], rmax[e], gsm[e])
            mf = laws.debris_mass_fractions(nf, rdust[e], rmax[e], gsm[e])
            dm = mass[e] * mf
            # exact split: the last (largest) piece takes the rounding remainder
            dm[-1] = (mass[e] - dust_m[e]) - dm[:-1].sum()
            debris_m[e] = dm.sum()
            counts[e] = nf
            chunks["normals"].append(nrm)
            chunks["owner"].append(np.full(nf, e))
            chunks["sizes"].append(sizes)
            chunks["masses"].append(dm)

        total = int(counts.sum())
        if total:
            nrm = np.ascontiguousarray(np.concatenate(chunks["normals"]))
            owner = np.concatenate(chunks["owner"])
            sizes = np.concatenate(chunks["sizes"])
            dmass = np.concatenate(chunks["masses"])
            nw = np.empty_like(nrm)
            kernels.rotate_by_quaternions(np.ascontiguousarray(quat), nrm, owner, nw)
            speed = np.linalg.norm(vel, axis=1)[owner]
            vrel = nw * (speed * p.speed_factor)[:, None]
            axis = self._rng.normal(size=(total, 3))
            axis /= np.maximum(np.linalg.norm(axis, axis=1), 1e-12)[:, None]
            spin = np.minimum(p.spin_factor * np.linalg.norm(vrel, axis=1) / rmax[owner], p.max_spin)
            rho = dens[owner]
            self.state.append(
                positions=pos[owner],
                velocities=vel[owner] + vrel,
                orientations=quat[owner],
                angular_velocities=axis * spin[:, None],
                sizes=sizes,
                masses=dmass,
                drag_linear=9.0 * p.air_viscosity / (2.0 * rho * sizes ** 2),
                drag_quadratic=3.0 * p.air_density * p.drag_coefficient / (8.0 * rho * sizes),
                source_elements=el[owner],
                ids=np.arange(self.next_id, self.next_id + total),
                sleeping=np.zeros(total, dtype=np.uint8),
                rest_time=np.zeros(total),
                age=np.zeros(total),
            )
            self.next_id += total
            self.spawned_total += total
            self.mass_spawned += float(dmass.sum())
        self.dust_mass_total += float(dust_m.sum())
        self._enforce_cap()
        return DustSources(source_elements=el.copy(), positions=pos.copy(), velocities=vel.copy(),
                           masses=dust_m, fractions=frac, debris_masses=debris_m, debris_counts=counts)

    def spawn_from_fracture_arrays(self, fr, cells=None, face_normals=None, density=None) -> DustSources:
        """Same as spawn_from_fractures from a mapping with ElementFractures.msg names
        (elements, positions (3K), velocities (3K), masses, r_max, r_dust, gs_modulus, orientations (4K))."""
        return self.spawn_from_fractures(
            fr["elements"], np.asarray(fr["positions"]).reshape(-1, 3), np.asarray(fr["velocities"]).reshape(-1, 3),
            fr["masses"], fr["r_max"], fr["r_dust"], fr["gs_modulus"], cells=cells, face_normals=face_normals,
            orientations=None if fr.get("orientations") is None else np.asarray(fr["orientations"]).reshape(-1, 4),
            density=density)

    # ------------------------------------------------------------------ cap
    def _enforce_cap(self):
        s = self.state
        excess = s.n - self.params.max_live
        if excess <= 0:
            return
        asleep = s.sleeping != 0
        # oldest sleeping first, then oldest awake; ties broken by id (spawn order)
        order = np.lexsort((s.ids, -s.age, ~asleep))
        gone = order[:excess]
        self.retired_total += excess
        self.retired_awake_total += int(np.count_nonzero(~asleep[gone]))
        self.mass_retired += float(s.masses[gone].sum())
        keep = np.ones(s.n, dtype=bool)
        keep[gone] = False
        s.keep(keep)

    # ------------------------------------------------------------------ stepping
    def step(self, dt: float):
        """Advance all live debris by dt seconds."""
        p = self.params
        s = self.state
        b = s.buffers()
        g = np.asarray(p.gravity, dtype=np.float64)
        if s.n:
            kernels.step_particles(
                s.n, (b["positions"], b["velocities"], b["orientations"], b["angular_velocities"],
                      b["drag_linear"], b["drag_quadratic"], b["sleeping"], b["rest_time"], b["age"]),
                float(dt), (g[0], g[1], g[2], bool(p.air_drag), self._floor_n, self._floor_d),
                (float(p.restitution), float(p.friction), float(p.sleep_speed), float(p.sleep_time),
                 float(p.contact_eps), float(p.spin_damping)))
        self.time += dt
        self._enforce_cap()

    # ------------------------------------------------------------------ queries
    @property
    def count(self) -> int:
        return self.state.n

    @property
    def sleeping_count(self) -> int:
        return int(np.count_nonzero(self.state.sleeping))

    def live_mass(self) -> float:
        return float(self.state.masses.sum())
