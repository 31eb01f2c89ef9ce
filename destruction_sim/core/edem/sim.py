"""EDEM simulation (Sect. 3.1.2, 3.2, 4.1): bonded spheres with rotation, pore-spring
breakage and the fracture energy of eqs. (3)-(4).

Decisions where the paper is open (each is tested in test/core/test_edem_*.py):

- Pore springs are *co-rotated*: dx_KI = (x_K - x_I) - R_m d0 with d0 the rest offset in
  the pair's mean frame and R_m the mean (normalised quaternion sum) orientation of the
  two elements. A rigid rotation of a bonded pair therefore stores no energy (a
  world-frame spring would resist rigid rotation of a whole object and break springs of
  a tumbling fragment). The force acts at the bond midpoint, so it also applies torque:
  this is what rotates elements and feeds the orientation break criterion. A pore
  dashpot eta_p acts on the co-rotated stretch rate (the paper has none; without it an
  impact rings forever; set eta_p = 0 for the paper's undamped spring).
- Springs break on stretch |dx| > break_strain * rest length (cause 1) or relative
  rotation 2 acos|q_I . q_K| > break_angle (cause 2); tested at the start of each
  substep on the state the forces use; broken springs give no force in that substep.
- W_I (eq. 3) is sampled every substep from the same state, over the springs intact at
  the start of the substep, *including* those breaking in that substep (with their
  energy at break), so a spring snapped by an impact still loads its elements. It is
  taken per unit mass for eq. (4): R_max = (C_B / (W_I / m))^2 with
  C_B = 39.7 W_i J kg^-1 m^0.5 (core/laws.py; docs/paper_notes.md). R_max < r: the element leaves EDEM
  (active = 0), its remaining springs break with cause 3, and an element fracture event
  is emitted (position/velocity/orientation at the start of that substep).
- Contact between two elements joined by an intact pore spring is skipped (the spring
  already resists compression); it acts once the spring has broken.
- Contacts between different objects (and rigid impactors) use the harmonic mean of the
  two materials' k_cn / eta_cn / eta_ct; polygons use the element's own values.
- Integration order of Sect. 4.1 as the order in which forces are summed for one
  semi-implicit Euler step: gravity, contacts inside the object, pore springs,
  other objects, polygons; then v' = v + dt F/m, x' = x + dt v' (and the same for
  rotation). Repeating the neighbour search after each partial move would cost 5x for no
  gain in order of accuracy.
- Time step: ``dt`` is checked against ``stability_safety`` x the stability limit.
  stability_check "measured" (default): the pore-spring network's critical step as
  measured on its linearised forces (``critical_dt``, the springs with the contacts
  present), and the pair formulas of ``stability_limit`` for the contacts that may form;
  "bound": the pair formulas alone, springs too (cheaper; "measured" falls back to them,
  with a note, above ``MEASURE_MAX_ELEMENTS`` bonded elements). dt_policy "refuse" raises
  ValueError with the limit; "substep" divides dt and says so once (warning and
  ``notes``). The frame period 1/frame_rate is split into an integer number of substeps.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path

import numba
import numpy as np

from . import bundles as B
from . import kernels as K
from .. import cache
from ..params import make_material
from ..threads import ThreadChooser, auto_threads
from .state import EdemScratch, EdemState

FPS_DEFAULT = 60.0
STABILITY_CHECKS = ("measured", "bound")
# most bonded elements whose network _check_dt measures (eigsh: ~0.3 s for 2048 elements,
# about linear); above it the pair formulas, with a note in the refusal
MEASURE_MAX_ELEMENTS = 50_000
CONTACT_COORD = 6.0  # 1, coordination factor for contacts inside an object (half of ~12 neighbours)


@dataclass
class SpringBreaks:
    """Spring breaks of one frame (K rows)."""

    spring: np.ndarray      # (K,) int64 spring id
    a: np.ndarray           # (K,) int64 element a
    b: np.ndarray           # (K,) int64 element b
    time: np.ndarray        # (K,) float64 s (start of the breaking substep)
    position: np.ndarray    # (K, 3) float64 bond midpoint, m
    stretch: np.ndarray     # (K,) float64 |dx|, m
    rotation: np.ndarray    # (K,) float64 relative rotation, rad
    energy: np.ndarray      # (K,) float64 k_p/2 |dx|^2 at break, J
    cause: np.ndarray       # (K,) uint8: 1 stretch, 2 rotation, 3 element fracture

    def __len__(self):
        return int(self.spring.shape[0])


@dataclass
class ElementFractures:
    """Element fractures of one frame (L rows)."""

    element: np.ndarray     # (L,) int64
    time: np.ndarray        # (L,) float64 s
    w_i: np.ndarray         # (L,) float64 fracture energy W_I, J
    w_i_per_mass: np.ndarray  # (L,) float64 W_I / mass, J/kg
    r_max: np.ndarray       # (L,) float64 R_max of eq. (4), m
    r_dust: np.ndarray      # (L,) float64 material R_dust, m
    gs_modulus: np.ndarray  # (L,) float64 Gaudin-Schuhmann m
    mass: np.ndarray        # (L,) float64 kg
    position: np.ndarray    # (L, 3) float64 m
    velocity: np.ndarray    # (L, 3) float64 m/s
    orientation: np.ndarray  # (L, 4) float64 quaternion x y z w

    def __len__(self):
        return int(self.element.shape[0])


@dataclass
class FrameEvents:
    frame: int
    time: float             # s, sim time at the end of the frame
    substeps: int
    spring_breaks: SpringBreaks
    element_fractures: ElementFractures
    # sleeping (EdemSim.sleep): awake EDEM elements at the end, wake-ups and sleeps in the call
    # (all 0 with sleeping off, when every element is integrated)
    awake: int = 0
    wakeups: int = 0
    sleeps: int = 0


@dataclass
class ObjectInfo:
    name: str
    kind: str               # "edem" | "rigid_sphere" | "rigid_box"
    material: object        # params.MaterialParams
    shape: object           # shapes.Shape or None (rigid impactors)
    first: int              # element ids first .. first + count - 1
    count: int
    pack_stats: dict = field(default_factory=dict)
    kinematic: bool = False  # pose and velocity set from outside (set_kinematic_pose)
    kin_row: int = -1        # kinematic EDEM object: its row of state.kin_pose


# Bounds of what spawn_rigid_sphere / spawn_rigid_box accept (larger magnitudes are
# refused with an error naming the field): generous for any scene, small enough that a
# frame of motion and the products of mass, size and speed stay finite.
MAX_RIGID_SIZE = 1.0e3   # m, largest rigid-body radius / half extent accepted (1 km; its mass must stay finite)
MIN_RIGID_SIZE = 1.0e-6  # m, smallest (1 um; its volume and inertia must not underflow)
MAX_RIGID_POSITION = 1.0e6       # m, largest |coordinate| of a spawned body's centre (1000 km)
MAX_RIGID_SPEED = 1.0e4          # m/s, largest |velocity component| (10 km/s)
MAX_RIGID_ANGULAR_SPEED = 1.0e3  # rad/s, largest |angular velocity component| (~10^4 rpm: the explicit
                                 # gyroscopic step of a box stays bounded at dt |w| < 0.1)
MAX_RIGID_MASS = 1.0e15          # kg, largest mass, given or from density x volume
MAX_RIGID_DENSITY = 1.0e5        # kg/m^3, largest density (4x osmium)


def _finite(x, name, n=None, positive=False, hi=None, lo=None, mag=None, unit=""):
    a = np.asarray(x, dtype=np.float64)
    if n is not None:
        a = a.reshape(-1)
        if a.shape != (n,):
            raise ValueError(f"{name}: expected {n} numbers, got {np.asarray(x).shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite (no NaN/inf), got {x!r}")
    if positive and np.any(a <= 0):
        raise ValueError(f"{name}: must be > 0, got {x!r}")
    if lo is not None and np.any(a < lo):
        raise ValueError(f"{name}: must be >= {lo:g}, got {x!r}")
    if hi is not None and np.any(a > hi):
        raise ValueError(f"{name}: must be <= {hi:g}{unit}, got {x!r}")
    if mag is not None and np.any(np.abs(a) > mag):
        raise ValueError(f"{name}: each component must be within +-{mag:g}{unit}, got {x!r}")
    return a


def _mat_row(m) -> np.ndarray:
    r = np.zeros(K.N_MAT)
    r[K.K_CN] = m.k_cn
    r[K.ETA_CN] = m.eta_cn
    r[K.ETA_CT] = m.eta_ct
    r[K.K_P] = m.k_p
    r[K.ETA_P] = m.eta_p
    r[K.BREAK_STRAIN] = m.break_strain
    r[K.BREAK_ANGLE] = m.break_angle
    r[K.C_B] = m.bond_c_b
    r[K.R_DUST] = m.r_dust
    r[K.GS_M] = m.gs_modulus
    r[K.COS_HALF_BREAK] = math.cos(0.5 * min(m.break_angle, math.pi))
    return r


def _concat(parts):
    """One SpringBreaks / ElementFractures of several calls' (rows in call order)."""
    if len(parts) == 1:
        return parts[0]
    return type(parts[0])(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                             for f in fields(parts[0])})


class EdemSim:
    """The EDEM simulation. Build with ``scene.build(SceneConfig)`` or by hand:
    ``EdemSim(dt=...)``, ``add_edem_object``, ``spawn_rigid_sphere`` / ``spawn_rigid_box``,
    ``add_polygon`` / ``add_floor``; then ``advance_frame()`` or ``step()``."""

    def __init__(self, dt: float = 1e-4, frame_rate: float = FPS_DEFAULT, gravity=(0.0, 0.0, -9.81),
                 linear_damping: float = 0.0, dt_policy: str = "refuse", stability_safety: float = 0.6,
                 threads: int = 0, stability_check: str = "measured"):
        dt = float(_finite(dt, "dt", positive=True))
        frame_rate = float(_finite(frame_rate, "frame_rate", positive=True))
        if dt_policy not in ("refuse", "substep"):
            raise ValueError(f"dt_policy must be 'refuse' or 'substep', got {dt_policy!r}")
        if not (0 < stability_safety <= 1):
            raise ValueError(f"stability_safety must be in (0, 1], got {stability_safety!r}")
        if stability_check not in STABILITY_CHECKS:
            raise ValueError(f"stability_check must be one of {STABILITY_CHECKS}, got {stability_check!r}")
        # numba threads used by step()/advance_frame(); results are identical for any value
        self.threads = threads
        self.requested_dt = dt
        self.frame_rate = frame_rate
        self.gravity = _finite(gravity, "gravity", 3)
        self.linear_damping = float(_finite(linear_damping, "linear_damping"))
        if self.linear_damping < 0:
            raise ValueError("linear_damping must be >= 0")
        self.dt_policy = dt_policy
        self.stability_safety = float(stability_safety)
        self.stability_check = stability_check
        self.dt_limit_source = ""       # what sets dt_limit: the measured network or a pair formula
        self._measured = None           # (springs key, limit s, description): the spring network's measurement
        self.state = EdemState.empty()
        self.objects: list[ObjectInfo] = []
        self._mat = np.zeros((0, K.N_MAT))
        self.notes: list[str] = []
        self.substeps = 0
        self.frames = 0
        self.springs_broken = 0
        self.elements_fractured = 0
        self.max_cells_factor = 8
        # 1 (x largest element radius): candidate-list skin. A wide skin is cheap since a
        # rebuild is one pass and a bonded candidate costs one test; 1.0 was the fastest
        # of 0.5 ... 1.5 on wall_ball, impact and standing.
        self.skin_factor = 1.0
        self.list_rebuilds = 0          # full candidate-list builds
        self.list_refreshes = 0         # local updates of the rows of elements that moved
        # debug: check every substep, by brute force (O(n^2)), that every pair in contact
        # is in the candidate lists; the misses are counted in candidates_missed
        self.verify_candidate_lists = False
        self.candidates_missed = 0
        # run the spring and element passes of a substep in one sweep (kernels.fused_pass)
        # when the candidate rows need no update first: None (default) from
        # kernels.FUSE_MIN_ELEMENTS elements on, True always, False never. The results are
        # the same bit for bit; the sweep keeps the spring rows and the state in cache.
        self.fuse_passes = None
        self.fused_substeps = 0         # substeps run by fused_pass
        # sleeping elements (core/edem/activity.py): quiet elements are not integrated until
        # something reaches them; False: every element every substep (the reference)
        self.sleep = False
        self._act = None
        self._start_asleep = True
        self.wakeups = 0
        self.sleeps = 0
        self._dirty = True
        self.dt = dt
        self.substeps_per_frame = 1
        self._set_frame_split(dt)

    # ------------------------------------------------------------ building
    def _set_frame_split(self, dt):
        period = 1.0 / self.frame_rate
        n = max(1, int(round(period / dt)))
        if period / n > dt * (1 + 1e-9):
            n += 1
        self.substeps_per_frame = n
        self.dt = period / n

    def _append_elements(self, motion, body, tags, kin=(-1, None)):
        """Append n elements: motion = (pos, vel, quat, omega) arrays, body = (radius, mass,
        inertia) arrays, tags = (object id, small, edem, kinematic) flags for all n,
        kin = (kinematic body row, local offsets (n, 3) or None)."""
        pos, vel, quat, omega = motion
        radius, mass, inertia = body
        oid, small, edem, kinematic = tags
        kin_row, kin_local = kin
        s = self.state
        n = len(pos)
        s.kin_body = np.concatenate([s.kin_body, np.full(n, kin_row, np.int64)])
        s.kin_local = np.ascontiguousarray(np.concatenate([s.kin_local, np.zeros((n, 3)) if kin_local is None
                                                           else kin_local]))
        s.pos = np.ascontiguousarray(np.concatenate([s.pos, pos]))
        s.vel = np.ascontiguousarray(np.concatenate([s.vel, vel]))
        s.quat = np.ascontiguousarray(np.concatenate([s.quat, quat]))
        s.omega = np.ascontiguousarray(np.concatenate([s.omega, omega]))
        s.radius = np.concatenate([s.radius, radius])
        s.mass = np.concatenate([s.mass, mass])
        s.inertia = np.concatenate([s.inertia, inertia])
        s.object_id = np.concatenate([s.object_id, np.full(n, oid, np.int32)])
        s.active = np.concatenate([s.active, np.ones(n, np.uint8)])
        s.small = np.concatenate([s.small, np.full(n, small, np.uint8)])
        s.edem = np.concatenate([s.edem, np.full(n, edem, np.uint8)])
        s.kinematic = np.concatenate([s.kinematic, np.full(n, kinematic, np.uint8)])
        self._dirty = True

    def _add_object(self, info, material):
        self.objects.append(info)
        self._mat = np.ascontiguousarray(np.vstack([self._mat, _mat_row(material)]))
        return len(self.objects) - 1

    def add_edem_object(self, name: str, shape, pack, material, velocity=(0.0, 0.0, 0.0),
                        kinematic: bool = False) -> int:
        """Add an object of bonded elements from a ``packing.PackResult``. Element mass =
        density * shape.volume / N (the object's mass is right whatever the packing
        fraction); inertia 2/5 m r^2. Returns the object id.

        ``kinematic=True``: the elements move rigidly with a body pose set from outside
        (``set_kinematic_pose``; at creation: centre = mean of the element centres,
        identity orientation, ``velocity``), e.g. a tool or gripper of any closed shape.
        Such an object gets no pore springs (nothing can stretch them), never fractures,
        and pushes other objects by contact only."""
        pos = np.ascontiguousarray(pack.positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
            raise ValueError(f"{name}: pack positions must be (N, 3), N > 0")
        _finite(pos, f"{name}: pack positions")
        r = float(_finite(pack.radius, f"{name}: radius", positive=True))
        vel = _finite(velocity, f"{name}: velocity", 3)
        n = len(pos)
        m = material.density * shape.volume / n
        first = self.state.n_elements
        oid = len(self.objects)
        kin_row = -1
        kin_local = None
        if kinematic:
            s = self.state
            kin_row = len(s.kin_pose)
            c = pos.mean(axis=0)
            kin_local = pos - c
            s.kin_pose = np.ascontiguousarray(np.vstack([s.kin_pose, np.concatenate([c, [0, 0, 0, 1.0], vel,
                                                                                      [0, 0, 0]])[None]]))
        self._append_elements((pos, np.tile(vel, (n, 1)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), np.zeros((n, 3))),
                              (np.full(n, r), np.full(n, m), np.full(n, 0.4 * m * r * r)),
                              (oid, 1, 1, 1 if kinematic else 0), (kin_row, kin_local))
        sp = np.asarray(pack.springs, dtype=np.int64).reshape(-1, 2)
        if kinematic:
            sp = sp[:0]
        if len(sp) and (sp.min() < 0 or sp.max() >= n or np.any(sp[:, 0] == sp[:, 1])):
            raise ValueError(f"{name}: spring indices out of range or self-springs")
        sp = np.sort(sp, axis=1) + first
        s = self.state
        rest = pos[sp[:, 1] - first] - pos[sp[:, 0] - first]  # identity orientation at creation
        s.pairs = np.ascontiguousarray(np.concatenate([s.pairs, sp]))
        s.rest = np.ascontiguousarray(np.concatenate([s.rest, rest]))
        s.rest_len = np.concatenate([s.rest_len, np.linalg.norm(rest, axis=1)])
        s.intact = np.concatenate([s.intact, np.ones(len(sp), np.uint8)])
        s.rebuild_csr()
        return self._add_object(ObjectInfo(name, "edem", material, shape, first, n, dict(pack.stats),
                                           bool(kinematic), kin_row), material)

    def _spawn_rigid(self, name, shape, motion, body):
        """One large element: shape = (kind, bounding radius, half extents, inertia per kg
        (3,), volume), motion = (center, velocity, angular_velocity, orientation), body =
        (mass, density, material, kinematic), checked here."""
        kind, radius, half, inertia_b, volume = shape
        center, velocity, angular_velocity, orientation = motion
        mass, density, material, kinematic = body
        c = _finite(center, f"{name}: center", 3, mag=MAX_RIGID_POSITION, unit=" m")
        v = _finite(velocity, f"{name}: velocity", 3, mag=MAX_RIGID_SPEED, unit=" m/s")
        w = _finite(angular_velocity, f"{name}: angular_velocity", 3, mag=MAX_RIGID_ANGULAR_SPEED, unit=" rad/s")
        q = _finite(orientation, f"{name}: orientation", 4)
        nq = np.linalg.norm(q)
        if nq < 1e-12:
            raise ValueError(f"{name}: orientation quaternion must be non-zero")
        q = q / nq
        if material is None:
            material = make_material("steel")
        if mass is None:
            dens = material.density if density is None else float(_finite(
                density, f"{name}: density", positive=True, hi=MAX_RIGID_DENSITY, unit=" kg/m^3"))
            mass = dens * volume
            if not mass <= MAX_RIGID_MASS:
                raise ValueError(f"{name}: mass {mass:g} kg (density {dens:g} kg/m^3 x volume {volume:g} m^3) "
                                 f"exceeds {MAX_RIGID_MASS:g} kg")
        else:
            if density is not None:
                raise ValueError(f"{name}: give mass or density, not both")
            mass = float(_finite(mass, f"{name}: mass", positive=True, hi=MAX_RIGID_MASS, unit=" kg"))
        inertia = 0.4 * mass * radius * radius
        ib = np.asarray(inertia_b) * mass
        if not (0.0 < mass < np.inf and 0.0 < inertia < np.inf and np.all((ib > 0) & np.isfinite(ib))):
            raise ValueError(f"{name}: mass {mass!r} kg with size {radius!r} m gives a mass or inertia that is "
                             "zero or not finite")
        oid = len(self.objects)
        idx = self.state.n_elements
        self._append_elements((c[None], v[None], q[None], w[None]),
                              (np.array([radius]), np.array([mass]), np.array([0.4 * mass * radius * radius])),
                              (oid, 0, 0, 1 if kinematic else 0))
        s = self.state
        s.sp_ptr = np.concatenate([s.sp_ptr, [s.sp_ptr[-1]]]).astype(np.int64)
        s.large_idx = np.concatenate([s.large_idx, [idx]]).astype(np.int64)
        s.large_kind = np.concatenate([s.large_kind, [kind]]).astype(np.int8)
        s.large_half = np.ascontiguousarray(np.concatenate([s.large_half, [half]]))
        s.large_inertia = np.ascontiguousarray(np.concatenate([s.large_inertia, [np.asarray(inertia_b) * mass]]))
        kname = "rigid_sphere" if kind == K.LARGE_SPHERE else "rigid_box"
        return self._add_object(ObjectInfo(name, kname, material, None, idx, 1, {}, bool(kinematic)), material)

    def spawn_rigid_sphere(self, center, radius, mass=None, density=None, velocity=(0.0, 0.0, 0.0),
                           angular_velocity=(0.0, 0.0, 0.0), material=None, name=None, kinematic=False) -> int:
        """A rigid ball = one large element (Sect. 3.1.2). mass (kg) or density (kg/m^3; default
        the material's). material: params.MaterialParams (default steel). Returns object id.
        Refused (ValueError naming the field): non-finite numbers, and magnitudes beyond
        MIN/MAX_RIGID_SIZE, MAX_RIGID_POSITION, MAX_RIGID_SPEED, MAX_RIGID_ANGULAR_SPEED,
        MAX_RIGID_MASS, MAX_RIGID_DENSITY (module constants)."""
        name = name or f"rigid_sphere_{len(self.objects)}"
        r = float(_finite(radius, f"{name}: radius", positive=True, lo=MIN_RIGID_SIZE, hi=MAX_RIGID_SIZE))
        return self._spawn_rigid(name, (K.LARGE_SPHERE, r, np.zeros(3), np.full(3, 0.4 * r * r),
                                        4.0 / 3.0 * math.pi * r ** 3),
                                 (center, velocity, angular_velocity, (0, 0, 0, 1)), (mass, density, material, kinematic))

    def spawn_rigid_box(self, center, half_extents, orientation=(0.0, 0.0, 0.0, 1.0), mass=None, density=None,
                        velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0), material=None, name=None,
                        kinematic=False) -> int:
        """A rigid box (half extents in m). Contacts: elements, rigid spheres, polygons (by its
        corners), other boxes (corner in box: edge-on-edge contact is not detected).
        Returns object id. Refused inputs as for spawn_rigid_sphere."""
        name = name or f"rigid_box_{len(self.objects)}"
        h = _finite(half_extents, f"{name}: half_extents", 3, positive=True, lo=MIN_RIGID_SIZE, hi=MAX_RIGID_SIZE)
        ib = np.array([h[1] ** 2 + h[2] ** 2, h[0] ** 2 + h[2] ** 2, h[0] ** 2 + h[1] ** 2]) / 3.0
        return self._spawn_rigid(name, (K.LARGE_BOX, float(np.linalg.norm(h)), h, ib, 8.0 * float(np.prod(h))),
                                 (center, velocity, angular_velocity, orientation), (mass, density, material, kinematic))

    def add_polygon(self, vertices, k_n: float = 1.0e6, eta_n: float = 100.0, eta_t: float = 20.0) -> int:
        """Static convex planar polygon, vertices (M, 3) counter-clockwise seen from the side
        elements are on (its normal points there). Contact with it: spring k_n (N/m), normal
        dashpot eta_n (N s/m), tangential dashpot eta_t (N s/m); the polygon is the stiff
        partner, so its own values are used (defaults: 10x the concrete element contact, so a
        standing object's base rocks little). Returns polygon index."""
        kk = _finite([k_n, eta_n, eta_t], "polygon contact constants", 3)
        if np.any(kk < 0):
            raise ValueError(f"polygon contact constants must be >= 0, got {kk.tolist()}")
        v = _finite(vertices, "polygon vertices")
        v = v.reshape(-1, 3)
        if len(v) < 3:
            raise ValueError("polygon needs at least 3 vertices")
        nrm = np.zeros(3)
        for i in range(len(v)):
            nrm += np.cross(v[i], v[(i + 1) % len(v)])
        ln = np.linalg.norm(nrm)
        if ln < 1e-12:
            raise ValueError("polygon has zero area")
        nrm /= ln
        d = float(nrm @ v[0])
        if np.max(np.abs(v @ nrm - d)) > 1e-9 * max(1.0, np.abs(v).max()):
            raise ValueError("polygon vertices are not coplanar")
        for i in range(len(v)):
            e = v[(i + 1) % len(v)] - v[i]
            m = np.cross(nrm, e)
            if np.any((v - v[i]) @ m < -1e-9 * max(1.0, np.abs(v).max())):
                raise ValueError("polygon is not convex (or not counter-clockwise)")
        s = self.state
        s.poly_n = np.ascontiguousarray(np.vstack([s.poly_n, nrm]))
        s.poly_d = np.concatenate([s.poly_d, [d]])
        s.poly_verts = np.ascontiguousarray(np.vstack([s.poly_verts, v]))
        s.poly_ptr = np.concatenate([s.poly_ptr, [s.poly_ptr[-1] + len(v)]]).astype(np.int64)
        s.poly_mat = np.ascontiguousarray(np.vstack([s.poly_mat, kk]))
        self._dirty = True
        return len(s.poly_d) - 1

    def add_floor(self, height: float = 0.0, half_size: float = 5.0, k_n: float = 1.0e6, eta_n: float = 100.0,
                  eta_t: float = 20.0) -> int:
        """Square floor polygon z = height (m), half side half_size (m), normal +z."""
        h = float(_finite(height, "floor height"))
        a = float(_finite(half_size, "floor half_size", positive=True))
        return self.add_polygon([[-a, -a, h], [a, -a, h], [a, a, h], [-a, a, h]], k_n, eta_n, eta_t)

    @property
    def threads(self) -> int:
        """numba threads of the next call. Set k > 0 for k threads (capped at numba's);
        0 (the default) = chosen per frame by ``advance_frame`` between 1 and all of
        numba's threads (``core.threads.ThreadChooser``: the one that ran the substeps
        faster, which follows the awake set and the load), starting from
        ``core.threads.auto_threads(0)``; ``step()`` uses the current choice."""
        return self._chooser.current if self._chooser is not None else self._threads

    @threads.setter
    def threads(self, value: int) -> None:
        self._threads = auto_threads(value)
        top = numba.config.NUMBA_NUM_THREADS
        self._chooser = ThreadChooser((1, top), start=self._threads) if int(value) == 0 and top > 1 else None

    @property
    def thread_switches(self) -> int:
        """Times ``advance_frame`` changed the thread count (threads = 0)."""
        return self._chooser.switches if self._chooser is not None else 0

    # ------------------------------------------------------------ stability
    def stability_limit(self, pore_springs: bool = True):
        """(dt_limit s, description) of the stiffest oscillator, before the safety factor.
        ``pore_springs=False``: contacts and dashpots only (``_check_dt`` measures the
        spring network instead).

        Checked: every object's pore spring (k_p, eta_p) and contact (k_cn, eta_cn, eta_ct)
        on its lightest element, floor contacts, and contacts between every pair of objects
        (harmonic-mean constants). Each is a spring-dashpot oscillator (see
        ``oscillator_dt_limit``) whose inverse effective mass is that of the pair's shear
        coordinate, 2 (1/m + r^2/I) with rotation, times a coordination factor: half the
        largest number of springs on one element (contacts: CONTACT_COORD). The factor
        comes from measurement: on a 256-element packed box (10.5 springs per element,
        at most 17) the critical dt of the spring network was 2.8x below the pair formula
        for k_p (7.7x in inverse mass) and 7.6x below it for a pure pore dashpot; n_max/2 =
        8.5 covers both there, but not everywhere: on the paper's 2048-element walls the
        formula is 5-11 % above the measured critical step (test_critical_dt), which is why
        ``_check_dt`` measures the spring network by default."""
        from .critical_dt import oscillator_dt_limit   # deferred: scipy.sparse.linalg, ~0.5 s to import
        s = self.state
        best = (math.inf, "no springs")
        info = []
        for oid, ob in enumerate(self.objects):
            sl = slice(ob.first, ob.first + ob.count)
            i = ob.first + int(np.argmin(s.mass[sl]))
            info.append((oid, s.mass[i], s.inertia[i], s.radius[i] if ob.kind != "rigid_box" else 0.0))
        mat = self._mat

        def consider(dt, what):
            nonlocal best
            if dt < best[0]:
                best = (dt, what)

        for oid, m, inert, r in info:
            ob = self.objects[oid]
            inv_n = 1.0 / m
            inv_t = 1.0 / m + (r * r / inert if inert > 0 else 0.0)
            if ob.kind == "edem":
                ptr = s.sp_ptr[ob.first:ob.first + ob.count + 1]
                nmax = int(np.max(np.diff(ptr))) if ob.count else 0
                coord = max(1.0, 0.5 * nmax)
                if pore_springs:
                    consider(oscillator_dt_limit(mat[oid, K.K_P], mat[oid, K.ETA_P], 2 * inv_t * coord),
                             f"pore spring of '{ob.name}' (k_p={mat[oid, K.K_P]:g} N/m, eta_p={mat[oid, K.ETA_P]:g} "
                             f"N s/m, element mass {m:.4g} kg, up to {nmax} springs per element)")
                consider(oscillator_dt_limit(mat[oid, K.K_CN], mat[oid, K.ETA_CN], 2 * inv_n * CONTACT_COORD),
                         f"contact spring inside '{ob.name}' (k_cn={mat[oid, K.K_CN]:g} N/m)")
                consider(oscillator_dt_limit(0.0, mat[oid, K.ETA_CT], 2 * inv_t * CONTACT_COORD),
                         f"tangential dashpot inside '{ob.name}' (eta_ct={mat[oid, K.ETA_CT]:g} N s/m)")
            for p in range(len(s.poly_d)):
                kp_, en_, et_ = s.poly_mat[p]
                consider(oscillator_dt_limit(kp_, en_, inv_n),
                         f"polygon {p} contact of '{ob.name}' (k_n={kp_:g} N/m, element mass {m:.4g} kg)")
                consider(oscillator_dt_limit(0.0, et_, inv_t), f"polygon {p} tangential dashpot of '{ob.name}'")
        for a in range(len(info)):
            for b in range(a + 1, len(info)):
                oa, ma, ia, ra = info[a]
                ob_, mb, ib, rb = info[b]
                k = K._mix(mat[oa, K.K_CN], mat[ob_, K.K_CN])
                en = K._mix(mat[oa, K.ETA_CN], mat[ob_, K.ETA_CN])
                et = K._mix(mat[oa, K.ETA_CT], mat[ob_, K.ETA_CT])
                inv_n = 1 / ma + 1 / mb
                inv_t = inv_n + (ra * ra / ia if ia > 0 else 0) + (rb * rb / ib if ib > 0 else 0)
                nm = f"'{self.objects[oa].name}'-'{self.objects[ob_].name}'"
                consider(oscillator_dt_limit(k, en, inv_n), f"contact {nm} (k={k:g} N/m)")
                consider(oscillator_dt_limit(0.0, et, inv_t), f"tangential dashpot {nm}")
        return best

    def _stability(self):
        """(limit s, description) for ``_check_dt``: see the module docstring's time step."""
        if self.stability_check == "bound":
            return self.stability_limit()
        s = self.state
        n_el = int(np.count_nonzero(s.edem))
        if n_el > MEASURE_MAX_ELEMENTS:
            lim, what = self.stability_limit()
            return lim, f"{what} (pair formula: {n_el} elements, more than the {MEASURE_MAX_ELEMENTS} measured)"
        # the springs only break after this: a spawned rigid body brings contacts, which the
        # pair formulas cover, so the measurement is redone only for a new bonded object
        key = (n_el, s.n_springs, len(s.poly_d))
        if self._measured is None or self._measured[0] != key:
            cs = self._measure_critical_step()
            self._measured = (key, cs.dt_bound, f"the measured critical step of the spring network ({cs.n_springs} "
                              f"springs, {cs.n_contacts} contacts, {cs.n_dof} degrees of freedom; core/edem/"
                              f"critical_dt.py)")
        lim, what = self.stability_limit(pore_springs=False)
        return (self._measured[1], self._measured[2]) if self._measured[1] <= lim else (lim, what)

    def _measure_critical_step(self):
        """critical_dt(self), kept in the scene cache (core/cache.py) under a key of the whole
        state, the material table and the EDEM sources: the same build gives the same
        network, so a repeated start (a node restart, the next run of a scene) skips eigsh
        and the scipy import (~0.5-1 s of every edem_node start)."""
        s = self.state
        ck = cache.key({f.name: getattr(s, f.name) for f in fields(s)}, self._mat, float(self.linear_damping),
                       cache.source_tree_hash(Path(__file__).parent))

        def measure():
            from .critical_dt import critical_dt    # deferred: scipy.sparse.linalg, ~0.5 s to import
            return critical_dt(self)
        return cache.get_or_compute("critical_dt", ck, measure)

    def _check_dt(self):
        if not self._dirty:
            return
        self._dirty = False
        lim, what = self._stability()
        allowed = self.stability_safety * lim
        self.dt_limit = allowed
        self.dt_limit_source = what
        self._set_frame_split(self.requested_dt)
        if self.dt <= allowed:
            return
        if self.dt_policy == "refuse":
            raise ValueError(
                f"dt={self.dt:.6g} s is unstable: {what} allows dt <= {lim:.6g} s "
                f"(x safety {self.stability_safety} = {allowed:.6g} s). Lower dt or the stiffness, "
                f"or set dt_policy: substep")
        n = int(math.ceil(self.dt / allowed))
        self._set_frame_split(self.dt / n)
        msg = (f"dt={self.requested_dt:.6g} s exceeds the stability limit {allowed:.6g} s of {what}; "
               f"substepping: dt={self.dt:.6g} s, {self.substeps_per_frame} substeps per frame")
        self.notes.append(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)

    # ------------------------------------------------------------ running
    def _ensure_scratch(self):
        s = self.state
        n, S = s.n_elements, s.n_springs
        sc = getattr(self, "_scratch", None)
        if sc is None or sc.n != n or sc.S != S or sc.state is not s:
            self._scratch = EdemScratch.for_state(s, numba.config.NUMBA_NUM_THREADS)
        return self._scratch

    def _spring_tables(self, sc):
        """(sp_geom, sp_ends, obj_const, sp_code, fz_lo, fz_rng) for run_substeps: the spring
        pass's inputs (spring_constants), the element pass's int32 codes (spring_codes) and
        the plan of fused_pass (fuse_plan; empty when the springs are not in order of end a
        or fuse_passes is off), kept in the
        scratch and made again only when the arrays they come from were replaced or the
        material table changed (a few ms per 100k springs, and fresh pages, in every call
        otherwise)."""
        s = self.state
        key = (s.pairs, s.object_id, s.rest, s.rest_len, s.sp_idx, s.sp_sign)
        old = sc.tables_key
        if (old is None or any(a is not b for a, b in zip(old, key))
                or not np.array_equal(sc.tables_mat, self._mat)):
            geom = np.empty((s.n_springs, 4))
            ends = np.empty((s.n_springs, 2), np.int32)
            obj_const = np.empty((self._mat.shape[0], 4))
            K.spring_constants(s.pairs, s.object_id, self._mat, s.rest, s.rest_len, geom, ends, obj_const)
            code = np.empty(s.sp_idx.shape[0], np.int32)
            K.spring_codes(s.sp_idx, s.sp_sign, code)
            nch = -(-s.n_elements // K.FUSE_ELEMENTS)
            fz_lo = np.empty(nch + 1, np.int64)
            fz_rng = np.empty((nch, 2), np.int64)
            if not K.fuse_plan(ends, s.n_elements, fz_lo, fz_rng):
                fz_lo, fz_rng = np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
            sc.sp_geom, sc.sp_ends, sc.obj_const, sc.sp_code, sc.fz_lo, sc.fz_rng = geom, ends, obj_const, code, \
                fz_lo, fz_rng
            sc.tables_key, sc.tables_mat = key, self._mat.copy()
        if self.fuse_passes not in (None, True, False):
            raise ValueError(f"fuse_passes must be None (from kernels.FUSE_MIN_ELEMENTS elements), True or False, "
                             f"got {self.fuse_passes!r}")
        fuse = self.fuse_passes if self.fuse_passes is not None else s.n_elements >= K.FUSE_MIN_ELEMENTS
        if not fuse:
            return sc.sp_geom, sc.sp_ends, sc.obj_const, sc.sp_code, np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
        return sc.sp_geom, sc.sp_ends, sc.obj_const, sc.sp_code, sc.fz_lo, sc.fz_rng

    @property
    def external_force(self) -> np.ndarray:
        """(N, 3) float64 applied force per EDEM element (N), added to gravity every substep
        (zeros by default; not applied to rigid bodies). Write into it to load elements."""
        n = self.state.n_elements
        if getattr(self, "_ext", None) is None or self._ext.shape[0] != n:
            old = getattr(self, "_ext", None)
            ext = np.zeros((n, 3))
            if old is not None:
                ext[:min(n, len(old))] = old[:min(n, len(old))]
            self._ext = ext
        return self._ext

    def _run(self, nsteps, threads: int | None = None):
        self._check_dt()
        s = self.state
        sc = self._ensure_scratch()
        small = s.small.astype(bool)
        rmax_small = float(s.radius[small].max()) if small.any() else 0.0
        skin = self.skin_factor * rmax_small
        h_min = 2.0 * rmax_small + skin if rmax_small > 0 else 1.0
        g = self.gravity
        evbi = np.empty((64, 4), np.int64)
        evbr = np.empty((64, 8))
        evfi = np.empty((16, 1), np.int64)
        evfr = np.empty((16, 16))
        old_threads = numba.get_num_threads()
        numba.set_num_threads(min(self.threads if threads is None else threads, numba.config.NUMBA_NUM_THREADS))
        st = self._activity(sc).stats
        w0, s0 = int(st[1]), int(st[2])          # activity.S_WAKEUPS, S_SLEEPS
        try:
            out = self._call_driver(nsteps, s, sc, g, h_min, rmax_small, skin, evbi, evbr, evfi, evfr)
        finally:
            numba.set_num_threads(old_threads)
        st = self._act[0].stats
        self.wakeups += int(st[1]) - w0
        self.sleeps += int(st[2]) - s0
        self._last_activity = (int(st[1]) - w0, int(st[2]) - s0)
        return self._collect(out, s, sc)

    def _frame_events(self, done, b, f) -> FrameEvents:
        w, z = self._last_activity
        return FrameEvents(self.frames, self.sim_time, done, b, f, self.n_awake, w, z)

    def _activity(self, sc):
        """The Activity bundle for run_substeps (rebuilt when the elements or springs changed).
        Sleeping off: every flag 1 and no live counts, so the passes do what they always did.
        On: an EDEM element of a non-kinematic object that is at rest when first seen
        starts asleep (an object built at rest is taken as settled); spawned elements start
        awake; rigid bodies and kinematic elements never sleep."""
        from . import activity as A  # deferred: kernels are imported through K; this is its Python side
        s = self.state
        n, S = s.n_elements, s.n_springs
        a = self._act
        key = (n, S, bool(self.sleep), s.pairs, s.sp_idx)
        if a is not None and a[1][:3] == key[:3] and a[1][3] is key[3] and a[1][4] is key[4]:
            return a[0]
        old = a[0] if a is not None else None
        awake = np.ones(n, np.uint8)
        if self.sleep:
            settle = max(1, int(math.ceil(A.SETTLE_TIME / self.dt)))
            geom = self._spring_tables(sc)[0]
            b = np.full(n, np.inf)
            if S:
                bs = np.sqrt(geom[:, 3])
                np.minimum.at(b, s.pairs[:, 0], bs)
                np.minimum.at(b, s.pairs[:, 1], bs)
            lone = ~np.isfinite(b)           # no springs: a break stretch of the contact scale
            b[lone] = self._mat[s.object_id[lone], K.BREAK_STRAIN] * 2.0 * s.radius[lone]
            may = (s.small == 1) & (s.edem == 1) & (s.kinematic == 0)
            v_sleep = np.where(may, A.sleep_speed(b), 0.0)
            if old is not None and old.settle > 0:
                m = min(n, len(old.awake))
                awake[:m] = old.awake[:m]
                quiet = np.zeros(n, np.int64)
                quiet[:m] = old.quiet[:m]
            else:
                at_rest = (np.all(s.vel == 0.0, axis=1) & np.all(s.omega == 0.0, axis=1)) if n else np.zeros(0, bool)
                start = self.substeps == 0 and self._start_asleep
                awake[may & at_rest & (s.active == 1)] = 0 if start else 1
                quiet = np.zeros(n, np.int64)
            nce = -(-n // K.BALANCE_ELEMENTS)
            ncs = -(-S // A.SPRING_CHUNK)    # 0 without springs: spring_pass then skips nothing
            act = B.Activity(settle, awake, np.zeros(A.wake_size(max(n, 1)), np.uint8), quiet, v_sleep, np.zeros(max(S, 1), np.int64),
                             np.zeros(max(S, 1), np.uint8), np.zeros(max(S, 1)), np.zeros(nce, np.int64),
                             np.zeros(ncs, np.int64), np.zeros(max(n, 1), np.int64), np.zeros(A.STATS, np.int64),
                             np.zeros((nce, 6)), np.zeros(nce, np.uint8))
            K.rebuild_counts(act, self._act_springs(sc))
        else:
            e = np.zeros(0, np.int64)
            act = B.Activity(0, awake, np.zeros(A.wake_size(max(n, 1)), np.uint8), np.zeros(n, np.int64), np.zeros(n), e,
                             np.zeros(0, np.uint8), np.zeros(0), e, e, e, np.zeros(A.STATS, np.int64),
                             np.zeros((0, 6)), np.zeros(0, np.uint8))
        self._act = (act, key)
        return act

    def wake_all(self) -> None:
        """Wake every sleeping element (the scene was changed from outside); an object built
        at rest then no longer starts asleep."""
        self._start_asleep = False
        if self._act is not None and self._act[0].settle > 0:
            act = self._act[0]
            act.awake[:] = 1
            act.quiet[:] = 0
            K.rebuild_counts(act, self._act_springs(self._ensure_scratch()))

    def _act_springs(self, sc):
        """What activity.py's Python-side calls read of the springs (bundles.ActSprings)."""
        s = self.state
        return B.ActSprings(self._spring_tables(sc)[1], s.intact, s.sp_ptr, s.sp_idx, s.sp_other, s.object_id,
                            self._mat, sc.sp_row)

    @property
    def n_awake(self) -> int:
        """EDEM elements integrated now (all active EDEM elements with sleeping off; the
        elements of kinematic objects, posed rather than integrated, are not counted)."""
        s = self.state
        m = (s.small == 1) & (s.edem == 1) & (s.active == 1) & (s.kinematic == 0)
        if self._act is None or self._act[0].settle == 0 or len(self._act[0].awake) != s.n_elements:
            return int(m.sum())
        return int((m & (self._act[0].awake == 1)).sum())

    def _call_driver(self, nsteps, s, sc, g, h_min, rmax_small, skin, evbi, evbr, evfi, evfr):
        sp_geom, sp_ends, obj_const, sp_code, fz_lo, fz_rng = self._spring_tables(sc)
        act = self._activity(sc)
        if act.settle > 0:              # fused_pass's chunks are not the live counts'
            fz_lo, fz_rng = np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
        return K.run_substeps(
            int(nsteps), int(self.substeps),
            B.Loads(self.dt, g[0], g[1], g[2], self.linear_damping, self.external_force, self._mat),
            B.DriverOptions(self.max_cells_factor, h_min, rmax_small, skin, bool(self.verify_candidate_lists),
                            numba.get_num_threads()),
            B.DriverState(s.pos, s.vel, s.quat, s.omega, sc.pos_o, sc.vel_o, sc.quat_o, sc.omega_o, s.radius, s.mass,
                          s.inertia, s.object_id, s.active, s.small, s.edem, s.kinematic, s.kin_body, s.kin_local,
                          s.kin_pose),
            B.DriverSprings(s.pairs, s.intact, s.sp_ptr, s.sp_idx, s.sp_sign, s.sp_other, sp_geom, sp_ends, obj_const,
                            sp_code, fz_lo, fz_rng, sc.sp_row, sc.sp_stretch, sc.sp_angle, sc.sp_broke),
            B.Bodies(s.large_idx, s.large_kind, s.large_half, s.large_inertia),
            B.Polygons(s.poly_n, s.poly_d, s.poly_ptr, s.poly_verts, s.poly_mat),
            B.DriverLists(sc.lists_i, sc.lists_f, sc.counts, sc.nbr_idx, sc.pos_ref, sc.disp2, sc.use, sc.intact_ref,
                          sc.cell_start, sc.cell_elems, sc.elem_cell, sc.marks),
            B.DriverEvents(evbi, evbr, evfi, evfr, sc.w_buf, sc.frac_buf), act)

    def _collect(self, out, s, sc):
        (status, done, nb, nf, s.pos, s.vel, s.quat, s.omega, sc.pos_o, sc.vel_o, sc.quat_o, sc.omega_o,
         evbi, evbr, evfi, evfr, nreb, nref, nmiss, nfused, sc.nbr_idx, sc.cell_start) = out
        self.list_rebuilds += nreb
        self.list_refreshes += nref
        self.candidates_missed += nmiss
        self.fused_substeps += nfused
        self.substeps += done
        self.springs_broken += nb
        self.elements_fractured += nf
        breaks = SpringBreaks(
            spring=evbi[:nb, 0].copy(), a=evbi[:nb, 1].copy(), b=evbi[:nb, 2].copy(), time=evbr[:nb, 0].copy(),
            position=evbr[:nb, 1:4].copy(), stretch=evbr[:nb, 4].copy(), rotation=evbr[:nb, 5].copy(),
            energy=evbr[:nb, 6].copy(), cause=evbi[:nb, 3].astype(np.uint8))
        el = evfi[:nf, 0].copy()
        oid = s.object_id[el]
        fr = ElementFractures(
            element=el, time=evfr[:nf, 0].copy(), w_i=evfr[:nf, 1].copy(), w_i_per_mass=evfr[:nf, 2].copy(),
            r_max=evfr[:nf, 3].copy(), r_dust=self._mat[oid, K.R_DUST].copy(), gs_modulus=self._mat[oid, K.GS_M].copy(),
            mass=evfr[:nf, 4].copy(), position=evfr[:nf, 5:8].copy(), velocity=evfr[:nf, 8:11].copy(),
            orientation=evfr[:nf, 11:15].copy())
        if status != 0:
            raise FloatingPointError(
                f"EDEM state became non-finite at substep {self.substeps} (t={self.sim_time:.6g} s): "
                f"dt={self.dt:.3g} s too large for the forces involved?")
        return done, breaks, fr

    def step(self) -> FrameEvents:
        """One substep of ``dt`` seconds. Returns its events."""
        done, b, f = self._run(1)
        return self._frame_events(done, b, f)

    def advance_frame(self) -> FrameEvents:
        """All substeps of one frame (1/frame_rate s). Returns the frame's events."""
        self._check_dt()
        ch, n = self._chooser, self.substeps_per_frame
        if ch is None:
            done, b, f = self._run(n)
        else:                        # a probe: the other count, the same count with this one, the rest
            timed, runs, acts = [], [], []
            for th, k in ch.plan(n):
                t0 = time.perf_counter()
                runs.append(self._run(k, th))
                timed.append((th, k, time.perf_counter() - t0))
                acts.append(self._last_activity)
            ch.report(timed)
            done = sum(r[0] for r in runs)
            b, f = (_concat([r[i] for r in runs]) for i in (1, 2))
            self._last_activity = tuple(int(sum(a[i] for a in acts)) for i in (0, 1))
        self.frames += 1
        return self._frame_events(done, b, f)

    def run(self, seconds: float) -> list:
        """Advance whole frames for ``seconds`` of simulated time; returns the FrameEvents."""
        nfr = int(round(float(seconds) * self.frame_rate))
        return [self.advance_frame() for _ in range(nfr)]

    # ------------------------------------------------------------ kinematic bodies
    def set_kinematic_pose(self, object_id: int, position, orientation, linear_velocity=(0.0, 0.0, 0.0),
                           angular_velocity=(0.0, 0.0, 0.0)) -> None:
        """Set pose and velocity of a kinematic body (a kinematic rigid body, or a
        kinematic EDEM object: position = its body centre, the mean of its element centres
        at creation); it moves with these velocities during the following substeps until
        set again. Angular velocity in world axes (rad/s)."""
        ob = self._object(object_id)
        if not ob.kinematic:
            raise ValueError(f"object {object_id} ('{ob.name}') is not kinematic")
        p = _finite(position, "position", 3)
        q = _finite(orientation, "orientation", 4)
        nq = np.linalg.norm(q)
        if nq < 1e-12:
            raise ValueError("orientation quaternion must be non-zero")
        q = q / nq
        v = _finite(linear_velocity, "linear_velocity", 3)
        w = _finite(angular_velocity, "angular_velocity", 3)
        s = self.state
        if ob.kind == "edem":
            s.kin_pose[ob.kin_row] = np.concatenate([p, q, v, w])
            sl = slice(ob.first, ob.first + ob.count)
            r = np.array([K._qrot(q[0], q[1], q[2], q[3], *b) for b in s.kin_local[sl]]).reshape(-1, 3)
            s.pos[sl] = p + r
            s.vel[sl] = v + np.cross(w, r)
            s.quat[sl] = q
            s.omega[sl] = w
            return
        i = ob.first
        s.pos[i] = p
        s.quat[i] = q
        s.vel[i] = v
        s.omega[i] = w

    def kinematic_pose(self, object_id: int):
        """(position (3,), orientation x y z w (4,), linear velocity (3,), angular velocity (3,))
        of a kinematic body now."""
        ob = self._object(object_id)
        if not ob.kinematic:
            raise ValueError(f"object {object_id} ('{ob.name}') is not kinematic")
        s = self.state
        if ob.kind == "edem":
            k = s.kin_pose[ob.kin_row]
            return k[0:3].copy(), k[3:7].copy(), k[7:10].copy(), k[10:13].copy()
        i = ob.first
        return s.pos[i].copy(), s.quat[i].copy(), s.vel[i].copy(), s.omega[i].copy()

    def _object(self, object_id):
        if not (0 <= int(object_id) < len(self.objects)):
            raise ValueError(f"no object with id {object_id!r} (have {len(self.objects)})")
        return self.objects[int(object_id)]

    # ------------------------------------------------------------ views
    @property
    def sim_time(self) -> float:
        return self.substeps * self.dt

    @property
    def initial_positions(self) -> np.ndarray:
        """(N, 3) positions at creation: elements added later (spawned bodies) are appended
        with their position at spawn; the others keep theirs."""
        n = self.state.n_elements
        if not hasattr(self, "_initial_positions"):
            self._initial_positions = self.state.pos.copy()
        elif len(self._initial_positions) < n:
            k = len(self._initial_positions)
            self._initial_positions = np.concatenate([self._initial_positions, self.state.pos[k:]])
        elif len(self._initial_positions) > n:
            self._initial_positions = self._initial_positions[:n].copy()
        return self._initial_positions

    def freeze_initial(self):
        """Record the current positions as ``initial_positions`` (called by scene.build)."""
        self._initial_positions = self.state.pos.copy()

    @property
    def springs(self) -> np.ndarray:
        return self.state.pairs

    @property
    def spring_intact(self) -> np.ndarray:
        return self.state.intact

    @property
    def element_mass(self) -> np.ndarray:
        return self.state.mass

    @property
    def element_radius(self) -> np.ndarray:
        return self.state.radius

    @property
    def object_id(self) -> np.ndarray:
        return self.state.object_id

    @property
    def object_names(self) -> list:
        return [o.name for o in self.objects]

    @property
    def object_materials(self) -> list:
        return [o.material for o in self.objects]

    @property
    def object_kinds(self) -> list:
        return [o.kind for o in self.objects]

    @property
    def shapes(self) -> dict:
        return {i: o.shape for i, o in enumerate(self.objects)}

    @property
    def element_r_dust(self) -> np.ndarray:
        return self._mat[self.state.object_id, K.R_DUST]

    @property
    def element_gs_modulus(self) -> np.ndarray:
        return self._mat[self.state.object_id, K.GS_M]

    @property
    def element_c_b(self) -> np.ndarray:
        return self._mat[self.state.object_id, K.C_B]

    @property
    def positions(self):
        return self.state.pos

    @property
    def velocities(self):
        return self.state.vel

    @property
    def orientations(self):
        return self.state.quat

    @property
    def angular_velocities(self):
        return self.state.omega

    @property
    def active(self):
        return self.state.active

    def object_elements(self, object_id) -> slice:
        ob = self._object(object_id)
        return slice(ob.first, ob.first + ob.count)

    # ------------------------------------------------------------ diagnostics
    def fracture_energy(self) -> np.ndarray:
        """W_I (J) of eq. (3) for every element on the current state (intact springs): the sum
        of k_p/2 |dx|^2 at this instant. (The fracture test sums each spring's two-sample
        energy, laws.spring_energy_sample.) Its own rows: the run's are not touched."""
        s = self.state
        sc = self._ensure_scratch()
        geom, ends, obj_const = self._spring_tables(sc)[:3]
        rows = K.spring_rows(s.n_springs)
        K.spring_pass(s.pos, s.vel, s.quat, s.omega, ends, geom, s.object_id, obj_const, s.intact.copy(),
                      rows, np.zeros(s.n_springs), np.zeros(s.n_springs), np.zeros_like(sc.sp_broke),
                      np.ones(s.n_elements, np.uint8), (np.zeros(0, np.int64), np.zeros(0, np.int64)),
                      numba.get_num_threads())
        energy = rows[:, 7]
        w = np.zeros(s.n_elements)
        on = s.intact.astype(bool)
        np.add.at(w, s.pairs[on, 0], energy[on])
        np.add.at(w, s.pairs[on, 1], energy[on])
        return w

    def energy(self) -> dict:
        """Energies in J: kinetic (translation + rotation), spring (intact pore springs),
        contact (element-element, element-large, polygons; k/2 overlap^2), gravity (-m g.x)."""
        from scipy.spatial import cKDTree  # deferred: ~0.6 s to import; only this diagnostic needs it

        s = self.state
        act = s.active.astype(bool)
        m = s.mass
        kin = 0.5 * float(np.sum(m[act] * np.sum(s.vel[act] ** 2, axis=1)))
        sm = act & s.small.astype(bool)
        kin += 0.5 * float(np.sum(s.inertia[sm] * np.sum(s.omega[sm] ** 2, axis=1)))
        for bb, j in enumerate(s.large_idx):
            if not act[j]:
                continue
            if s.large_kind[bb] == K.LARGE_SPHERE:
                kin += 0.5 * s.inertia[j] * float(s.omega[j] @ s.omega[j])
            else:
                q = s.quat[j]
                wb = np.array(K._qrot(-q[0], -q[1], -q[2], q[3], *s.omega[j]))
                kin += 0.5 * float(np.sum(s.large_inertia[bb] * wb ** 2))
        sp = float(self.fracture_energy().sum() / 2.0)
        grav = -float(np.sum(m[act & ~s.kinematic.astype(bool)] * (s.pos[act & ~s.kinematic.astype(bool)] @ self.gravity)))
        cont = 0.0
        idx = np.nonzero(sm)[0]
        if len(idx) > 1:
            rmax = s.radius[idx].max()
            pairs = cKDTree(s.pos[idx]).query_pairs(2 * rmax, output_type="ndarray")
            if len(pairs):
                a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
                d = np.linalg.norm(s.pos[a] - s.pos[b], axis=1)
                ov = s.radius[a] + s.radius[b] - d
                hit = ov > 0
                bonded = set(map(tuple, s.pairs[s.intact.astype(bool)].tolist()))
                for aa, bb_, o in zip(a[hit], b[hit], ov[hit]):
                    key = (min(aa, bb_), max(aa, bb_))
                    if s.object_id[aa] == s.object_id[bb_] and key in bonded:
                        continue
                    k = K._mix(self._mat[s.object_id[aa], K.K_CN], self._mat[s.object_id[bb_], K.K_CN])
                    cont += 0.5 * k * o * o
        for bb, j in enumerate(s.large_idx):
            if not act[j] or s.large_kind[bb] != K.LARGE_SPHERE:
                continue
            d = np.linalg.norm(s.pos[sm] - s.pos[j], axis=1)
            ov = s.radius[sm] + s.radius[j] - d
            ks = np.array([K._mix(self._mat[o, K.K_CN], self._mat[s.object_id[j], K.K_CN])
                           for o in s.object_id[sm][ov > 0]])
            cont += float(np.sum(0.5 * ks * ov[ov > 0] ** 2)) if len(ks) else 0.0
        for p in range(len(s.poly_d)):
            # the overlap the element pass sees: only within the polygon's outline (an element
            # past the floor's edge, falling through the plane, touches nothing)
            sd = s.pos @ s.poly_n[p] - s.poly_d[p]
            near = np.flatnonzero(act & s.small.astype(bool) & (np.abs(sd) < s.radius))
            for i in near:
                r = K._point_polygon(s.pos[i, 0], s.pos[i, 1], s.pos[i, 2], s.radius[i], p, s.poly_n, s.poly_d,
                                     s.poly_ptr, s.poly_verts)
                if r[0]:
                    cont += 0.5 * s.poly_mat[p, 0] * r[4] ** 2
        return dict(kinetic=kin, spring=sp, contact=cont, gravity=grav, total=kin + sp + cont + grav)

    def momentum(self):
        """(linear kg m/s (3,), angular about the origin kg m^2/s (3,)) of active bodies."""
        s = self.state
        act = s.active.astype(bool)
        p = np.sum(s.mass[act, None] * s.vel[act], axis=0)
        L = np.sum(np.cross(s.pos[act], s.mass[act, None] * s.vel[act]), axis=0)
        sm = act & s.small.astype(bool)
        L += np.sum(s.inertia[sm, None] * s.omega[sm], axis=0)
        for bb, j in enumerate(s.large_idx):
            if not act[j]:
                continue
            if s.large_kind[bb] == K.LARGE_SPHERE:
                L += s.inertia[j] * s.omega[j]
            else:
                q = s.quat[j]
                wb = np.array(K._qrot(-q[0], -q[1], -q[2], q[3], *s.omega[j]))
                L += np.array(K._qrot(q[0], q[1], q[2], q[3], *(s.large_inertia[bb] * wb)))
        return p, L

    def memory_bytes(self) -> int:
        sc = self._ensure_scratch()
        return self.state.nbytes() + sc.nbytes()
