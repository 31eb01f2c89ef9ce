"""Struct-of-arrays state of the EDEM simulation.

All bodies live in the element arrays: EDEM elements (small spheres, bonded by pore
springs within their object) and rigid impactors (one large element each: a sphere, or a
box whose ``radius`` is its bounding-sphere radius). Index = element id, stable for the
whole run (fractured elements stay with ``active = 0``).

Element arrays (N = number of elements), all C-contiguous:

=============  =========  =======  ==================================================
name           shape      dtype    meaning (unit)
=============  =========  =======  ==================================================
pos            (N, 3)     float64  centre position, world frame (m)
vel            (N, 3)     float64  linear velocity (m/s)
quat           (N, 4)     float64  orientation, quaternion x y z w (body -> world)
omega          (N, 3)     float64  angular velocity, world axes (rad/s)
radius         (N,)       float64  sphere radius; bounding radius for boxes (m)
mass           (N,)       float64  mass (kg)
inertia        (N,)       float64  sphere moment of inertia 2/5 m r^2 (kg m^2); boxes use large_inertia
object_id      (N,)       int32    owning object
active         (N,)       uint8    1 = simulated; 0 = left EDEM (fractured)
small          (N,)       uint8    1 = EDEM element in the uniform grid; 0 = large rigid body
edem           (N,)       uint8    1 = may fracture (eq. 4)
kinematic      (N,)       uint8    1 = pose/velocity set from outside (rigid bodies, kinematic EDEM objects)
kin_body       (N,)       int64    row of kin_pose moving this element (kinematic EDEM objects), else -1
kin_local      (N, 3)     float64  element centre in its kinematic body's frame (m)
=============  =========  =======  ==================================================

Kinematic EDEM objects (K): kin_pose (K, 13) float64, the body pose and velocity moving
all of an object's elements rigidly: centre x y z (m), orientation quaternion x y z w
(body -> world), linear velocity (m/s), angular velocity (rad/s, world axes). Such an
object has no pore springs and never fractures; its elements push the others by contact.

Pore springs (S springs; pairs sorted, a < b, both in the same object):

=============  =========  =======  ==================================================
pairs          (S, 2)     int64    element ids a < b
rest           (S, 3)     float64  rest offset x_b - x_a in the pair's mean frame at creation (m)
rest_len       (S,)       float64  |rest| (m)
intact         (S,)       uint8    1 = intact
sp_ptr         (N + 1,)   int64    CSR: springs of element i are sp_idx[sp_ptr[i]:sp_ptr[i+1]]
sp_idx         (2S,)      int64    spring ids, per element in increasing spring id
sp_sign        (2S,)      float64  +1 if the element is the spring's a, -1 if b
sp_other       (2S,)      int64    the other element
=============  =========  =======  ==================================================

Large bodies (B): large_idx (B,) int64 element ids, large_kind (B,) int8 (0 sphere,
1 box), large_half (B, 3) box half extents (m), large_inertia (B, 3) principal moments in
body axes (kg m^2).

Polygons (P, static, convex, one-sided): poly_n (P, 3) unit normals, poly_d (P,) offsets
(n . x = d on the plane, m), poly_ptr (P + 1,) int64 into poly_verts (V, 3) (m),
poly_mat (P, 3): contact k_n (N/m), eta_n (N s/m), eta_t (N s/m) of the polygon.

Memory: ~ 8 * (3+3+4+3+1+1+1) + 4 + 4 = 136 B of element state + 136 B double buffer +
~13 B grid + ~10 springs/element * (2*8 + 3*8 + 8 + 1 + 6*8 + 3*8 + 1 + 2*(8+8+8)) ~ 1.9 kB
of springs and scratch per element (see ``EdemState.nbytes``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .springs import spring_rows


def _z(shape, dtype=np.float64):
    return np.zeros(shape, dtype=dtype)


@dataclass
class EdemState:
    pos: np.ndarray
    vel: np.ndarray
    quat: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    object_id: np.ndarray
    active: np.ndarray
    small: np.ndarray
    edem: np.ndarray
    kinematic: np.ndarray
    kin_body: np.ndarray
    kin_local: np.ndarray
    kin_pose: np.ndarray
    pairs: np.ndarray
    rest: np.ndarray
    rest_len: np.ndarray
    intact: np.ndarray
    sp_ptr: np.ndarray
    sp_idx: np.ndarray
    sp_sign: np.ndarray
    sp_other: np.ndarray
    large_idx: np.ndarray
    large_kind: np.ndarray
    large_half: np.ndarray
    large_inertia: np.ndarray
    poly_n: np.ndarray
    poly_d: np.ndarray
    poly_ptr: np.ndarray
    poly_verts: np.ndarray
    poly_mat: np.ndarray

    @classmethod
    def empty(cls) -> "EdemState":
        return cls(
            pos=_z((0, 3)), vel=_z((0, 3)), quat=_z((0, 4)), omega=_z((0, 3)), radius=_z(0), mass=_z(0),
            inertia=_z(0), object_id=_z(0, np.int32), active=_z(0, np.uint8), small=_z(0, np.uint8),
            edem=_z(0, np.uint8), kinematic=_z(0, np.uint8), kin_body=_z(0, np.int64),
            kin_local=_z((0, 3)), kin_pose=_z((0, 13)), pairs=_z((0, 2), np.int64), rest=_z((0, 3)),
            rest_len=_z(0), intact=_z(0, np.uint8), sp_ptr=_z(1, np.int64), sp_idx=_z(0, np.int64),
            sp_sign=_z(0), sp_other=_z(0, np.int64), large_idx=_z(0, np.int64), large_kind=_z(0, np.int8),
            large_half=_z((0, 3)), large_inertia=_z((0, 3)), poly_n=_z((0, 3)), poly_d=_z(0),
            poly_ptr=_z(1, np.int64), poly_verts=_z((0, 3)), poly_mat=_z((0, 3)))

    @property
    def n_elements(self) -> int:
        return int(self.pos.shape[0])

    @property
    def n_springs(self) -> int:
        return int(self.pairs.shape[0])

    def nbytes(self) -> int:
        return int(sum(getattr(self, f.name).nbytes for f in fields(self)))

    def rebuild_csr(self) -> None:
        """Per-element spring lists from ``pairs`` (fixed order: increasing spring id)."""
        n = self.n_elements
        S = self.n_springs
        ends = np.concatenate([self.pairs[:, 0], self.pairs[:, 1]])
        sid = np.concatenate([np.arange(S), np.arange(S)])
        sign = np.concatenate([np.ones(S), -np.ones(S)])
        other = np.concatenate([self.pairs[:, 1], self.pairs[:, 0]])
        order = np.lexsort((sid, ends))
        self.sp_idx = np.ascontiguousarray(sid[order], dtype=np.int64)
        self.sp_sign = np.ascontiguousarray(sign[order], dtype=np.float64)
        self.sp_other = np.ascontiguousarray(other[order], dtype=np.int64)
        cnt = np.bincount(ends, minlength=n) if S else np.zeros(n, np.int64)
        self.sp_ptr = np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64)


@dataclass
class EdemScratch:
    """The work arrays of ``EdemSim`` for one state (n elements, S springs), kept from call
    to call of the driver: the double buffer of the element state, the spring pass's rows
    and figures, the fracture buffers, the candidate lists and grid between calls
    (driver.run_substeps documents each), and the spring tables made from the state
    (``EdemSim._spring_tables``; None until made)."""

    n: int
    S: int
    state: EdemState
    pos_o: np.ndarray           # (n, 3) the state after the substep (double buffer)
    vel_o: np.ndarray           # (n, 3)
    quat_o: np.ndarray          # (n, 4)
    omega_o: np.ndarray         # (n, 3)
    sp_row: np.ndarray          # (S, 8) 64-byte aligned: force, energy, torque per spring
    sp_stretch: np.ndarray      # (S,) |dx| of a spring that breaks (m)
    sp_angle: np.ndarray        # (S,) its relative rotation (rad)
    sp_broke: np.ndarray        # (S padded to 8k,) uint8 break causes of the substep
    w_buf: np.ndarray           # (n,) W_I (J)
    frac_buf: np.ndarray        # (n,) uint8 fracture flags
    marks: np.ndarray           # (threads, n) uint8, all 0: bonded-pair marks of the list builds
    lists_i: np.ndarray         # (6,) int64: lists valid, row width, grid dims, grid binning only near activity
    lists_f: np.ndarray         # (12,): grid lo (m), cell size (m), skin and h_min of the lists, near box
    counts: np.ndarray          # (n,) int64 candidates per row
    nbr_idx: np.ndarray         # (width n + 1,) int64 candidate rows (replaced when they widen)
    pos_ref: np.ndarray         # (n, 3) where each row was built (m)
    disp2: np.ndarray           # (n,) squared displacement since (m^2)
    use: np.ndarray             # (n,) uint8 elements listed
    intact_ref: np.ndarray      # (S,) uint8 springs intact when the lists were left
    cell_start: np.ndarray      # (cells + 1,) int64 grid (replaced when it grows)
    cell_elems: np.ndarray      # (n,) int64
    elem_cell: np.ndarray       # (n,) int64
    sp_geom: np.ndarray | None = None      # (S, 4) springs.spring_constants
    sp_ends: np.ndarray | None = None      # (S, 2) int32
    obj_const: np.ndarray | None = None    # (n_objects, 4)
    sp_code: np.ndarray | None = None      # (2 S,) int32 springs.spring_codes
    fz_lo: np.ndarray | None = None        # passes.fuse_plan, or empty
    fz_rng: np.ndarray | None = None
    tables_key: tuple | None = None        # the state arrays the tables were made from
    tables_mat: np.ndarray | None = None   # and the material table

    @classmethod
    def for_state(cls, s: EdemState, threads: int) -> "EdemScratch":
        """Fresh scratch for ``s`` (no candidate lists: the next driver call builds them);
        ``threads``: the most numba threads a call may use (rows of ``marks``)."""
        n, S = s.n_elements, s.n_springs
        return cls(
            n=n, S=S, state=s, pos_o=np.empty((n, 3)), vel_o=np.empty((n, 3)), quat_o=np.empty((n, 4)),
            omega_o=np.empty((n, 3)), sp_row=spring_rows(S), sp_stretch=_z(S), sp_angle=_z(S),
            sp_broke=_z(-(-S // 8) * 8, np.uint8), w_buf=_z(n), frac_buf=_z(n, np.uint8),
            marks=_z((threads, n), np.uint8), lists_i=_z(6, np.int64), lists_f=_z(12), counts=_z(n, np.int64),
            nbr_idx=_z(17 * n + 1, np.int64), pos_ref=_z((n, 3)), disp2=_z(n), use=_z(n, np.uint8),
            intact_ref=_z(S, np.uint8), cell_start=_z(65, np.int64), cell_elems=_z(n, np.int64),
            elem_cell=_z(n, np.int64))

    def nbytes(self) -> int:
        return int(sum(v.nbytes for f in fields(self) if isinstance(v := getattr(self, f.name), np.ndarray)))
