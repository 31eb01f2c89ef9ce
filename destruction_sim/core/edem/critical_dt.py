"""The critical time step of the actual EDEM network, measured on its linearised forces.

Contract
--------
``critical_dt(sim)`` linearises every force the substep computes (pore springs, contacts
between elements, with rigid spheres and with polygons, their dashpots, the global linear
damping) about the current state of ``sim`` (an ``EdemSim``), over the translation and
rotation of every active, non-kinematic body, and returns a ``CriticalStep``:

- ``omega_max`` (rad/s): sqrt of the largest eigenvalue of M^-1 K, found with
  scipy.sparse.linalg.eigsh on the mass-symmetrised operator M^-1/2 K M^-1/2;
- ``dt_undamped = 2 / omega_max``: the semi-implicit Euler limit without dashpots;
- ``dt_crit``: the damped limit, the oscillator formula of ``oscillator_dt_limit``
  applied to each of the top ``modes`` eigenmodes with its modal damping
  phi^T M^-1/2 C M^-1/2 phi, the smallest of them. Exact when the damping is
  proportional to the stiffness (one material's pore springs: C = (eta_p / k_p) K,
  eta_cn / k_cn alike), an estimate otherwise (tangential dashpots, mixed materials);
- ``dt_bound``: the same formula with omega_max and the largest eigenvalue of M^-1 C,
  below ``dt_crit`` (the formula falls with both); for proportional damping a lower
  bound of the true limit, otherwise a conservative estimate (checked against the
  exact limit of small networks in test/core/test_critical_dt.py).

``discrete_dt_limit(op)`` finds the exact limit of a small linearised network: the step
at which the spectral radius of the dense semi-implicit Euler update matrix passes 1
(validation only: O(n^3) in the number of degrees of freedom).

The linearisation (sim.py's docstring and kernels.spring_pass define the forces):

- a pore spring (a, b), d = x_b - x_a: its co-rotated stretch dx = d - R_m d0 changes by
  B q = (u_b - u_a) + (d / 2) x (theta_a + theta_b) for translations u and small
  rotations theta; the dashpot's rate D = (v_b - v_a) - w_m x d is the same B applied to
  the velocities. So K += k_p B^T B and C += eta_p B^T B (torque (d / 2) x F on both ends);
- a contact (overlap delta along n, lever arms l_i, l_j to the contact point): the normal
  spring and dashpot act on n . (u_j - u_i), the tangential dashpot on the tangential
  relative velocity at the contact point (with the lever arms), as in
  kernels._contact_general; constants as the element pass takes them (harmonic mean
  of the two objects'; a polygon's own);
- linear damping adds its rate to the translational damping.

Left out, and why: the geometric stiffness (terms proportional to the current forces:
relative size |dx| / |d|, below break_strain, and zero at the rest state; a compressed
contact's is negative, so leaving it out can only raise omega_max); the contacts of rigid
boxes (listed in ``notes``). Elements that are inactive or kinematic have no degrees of
freedom (infinite mass); a spring or contact to a kinematic body still loads the other end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from . import kernels as K

__all__ = ["CriticalStep", "LinearOperator", "amplification_radius", "critical_dt", "discrete_dt_limit", "linearise",
           "oscillator_dt_limit"]


def oscillator_dt_limit(k: float, c: float, inv_mu: float) -> float:
    """Largest stable semi-implicit Euler step of a spring k (N/m) and dashpot c (N s/m) on
    a coordinate with inverse effective mass inv_mu (1/kg):
    dt < (2/w) (sqrt(1 + z^2) - z), w = sqrt(k inv_mu), z = c inv_mu / (2 w); a pure dashpot
    needs dt < 2 / (c inv_mu)."""
    if k <= 0 and c <= 0:
        return math.inf
    if k <= 0:
        return 2.0 / (c * inv_mu)
    w = math.sqrt(k * inv_mu)
    z = c * inv_mu / (2.0 * w)
    return (2.0 / w) * (math.sqrt(1.0 + z * z) - z)



@dataclass
class LinearOperator:
    """The linearised network in mass-normalised coordinates y = M^1/2 q (q: 6 per element,
    translation then rotation): y'' = -A y - Cm y' with A = M^-1/2 K M^-1/2 and
    Cm = M^-1/2 C M^-1/2 (both symmetric, sparse, 6N x 6N)."""

    A: sp.csr_matrix
    Cm: sp.csr_matrix
    n_springs: int
    n_contacts: int
    proportional: bool        # every interaction has the same c/k (and no pure dashpot, no linear damping)
    free: np.ndarray          # (6N,) bool: the DOFs of active, non-kinematic bodies
    notes: list = field(default_factory=list)


@dataclass
class CriticalStep:
    dt_crit: float            # s, damped limit on the top modes (see module docstring)
    dt_undamped: float        # s, 2 / omega_max
    dt_bound: float           # s, with omega_max and the largest damping rate together
    omega_max: float          # rad/s
    damping_top: float        # 1/s, modal damping rate phi^T Cm phi of the top mode
    damping_max: float        # 1/s, largest eigenvalue of M^-1 C
    n_dof: int                # free degrees of freedom
    n_springs: int            # intact springs linearised
    n_contacts: int           # contacts linearised (element-element, element-sphere, polygons)
    proportional: bool        # damping proportional to stiffness: dt_crit exact
    notes: list = field(default_factory=list)


def _skew(v):
    """(M, 3) vectors -> (M, 3, 3) matrices [v]x with [v]x w = v x w."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], 1)


class _Rows:
    """Rows of the strain operator G (each a 'strain' with its stiffness k and damping c):
    K = G^T diag(k) G, C = G^T diag(c) G. A row block touches body i's 6 DOFs and optionally
    body j's."""

    def __init__(self):
        self.r, self.c, self.v, self.k, self.eta = [], [], [], [], []
        self.n = 0

    def add(self, blk_i, i, blk_j, j, k, c):
        """blk_i, blk_j: (M, R, 6) coefficients on the DOFs of bodies i, j (M blocks of R rows;
        blk_j None: a static partner); k, c: (M,) per block, the same for its R rows."""
        m, nr = blk_i.shape[:2]
        if m == 0:
            return
        rows = self.n + np.arange(m * nr).reshape(m, nr)
        for blk, b in ((blk_i, i), (blk_j, j)):
            if blk is None:
                continue
            cols = 6 * np.asarray(b)[:, None] + np.arange(6)[None]
            self.r.append(np.broadcast_to(rows[:, :, None], (m, nr, 6)).ravel())
            self.c.append(np.broadcast_to(cols[:, None, :], (m, nr, 6)).ravel())
            self.v.append(blk.ravel())
        self.k.append(np.repeat(np.asarray(k, float), nr))
        self.eta.append(np.repeat(np.asarray(c, float), nr))
        self.n += m * nr

    def build(self, ndof):
        if self.n == 0:
            return sp.csr_matrix((0, ndof)), np.zeros(0), np.zeros(0)
        g = sp.csr_matrix((np.concatenate(self.v), (np.concatenate(self.r), np.concatenate(self.c))),
                          shape=(self.n, ndof))
        return g, np.concatenate(self.k), np.concatenate(self.eta)


def _inv_sqrt_mass(sim, free):
    """Block-diagonal M^-1/2 (6N x 6N): zero for bodies without DOFs; a box's 3x3 rotation
    block from its world inertia tensor."""
    s = sim.state
    n = s.n_elements
    blocks = np.zeros((n, 2, 3, 3))
    eye = np.eye(3)
    blocks[:, 0] = eye[None] / np.sqrt(s.mass)[:, None, None]
    blocks[:, 1] = eye[None] / np.sqrt(s.inertia)[:, None, None]
    for bb, j in enumerate(s.large_idx):
        if s.large_kind[bb] == K.LARGE_BOX:
            q = s.quat[j]
            r = np.array([K._qrot(q[0], q[1], q[2], q[3], *e) for e in eye]).T
            w, v = np.linalg.eigh(r @ np.diag(s.large_inertia[bb]) @ r.T)
            blocks[j, 1] = v @ np.diag(1.0 / np.sqrt(w)) @ v.T
    blocks[~free] = 0.0
    return sp.bsr_matrix((blocks.reshape(2 * n, 3, 3), np.arange(2 * n), np.arange(2 * n + 1)),
                         shape=(6 * n, 6 * n)).tocsr()


def _spring_rows(sim, rows, free):
    s = sim.state
    on = s.intact.astype(bool) & (s.active[s.pairs[:, 0]] > 0) & (s.active[s.pairs[:, 1]] > 0)
    a, b = s.pairs[on, 0], s.pairs[on, 1]
    d = s.pos[b] - s.pos[a]
    m = len(a)
    blk_a = np.zeros((m, 3, 6))
    blk_b = np.zeros((m, 3, 6))
    half = _skew(0.5 * d)
    blk_a[:, :, :3] = -np.eye(3)
    blk_a[:, :, 3:] = half
    blk_b[:, :, :3] = np.eye(3)
    blk_b[:, :, 3:] = half
    oid = s.object_id[a]
    rows.add(blk_a, a, blk_b, b, sim._mat[oid, K.K_P], sim._mat[oid, K.ETA_P])
    return m


def _contact_rows(rows, i, j, n, li, lj, k, en, et):
    """Normal row n . (u_j - u_i) (k, en) and tangential rows P (rel. velocity at the contact
    point) (et) for M contacts; j None: static partner (polygon)."""
    m = len(i)
    if m == 0:
        return 0
    bi = np.zeros((m, 1, 6))
    bi[:, 0, :3] = -n
    bj = None
    if j is not None:
        bj = np.zeros((m, 1, 6))
        bj[:, 0, :3] = n
    rows.add(bi, i, bj, j, k, en)
    proj = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    ti = np.zeros((m, 3, 6))
    ti[:, :, :3] = -proj
    ti[:, :, 3:] = proj @ _skew(li)
    tj = None
    if j is not None:
        tj = np.zeros((m, 3, 6))
        tj[:, :, :3] = proj
        tj[:, :, 3:] = -proj @ _skew(lj)
    rows.add(ti, i, tj, j, np.zeros(m), et)
    return m


def _mix(a, b):
    """kernels._mix on arrays: harmonic mean, 0 where a + b <= 0."""
    s = a + b
    return np.where(s > 0, 2.0 * a * b / np.where(s > 0, s, 1.0), 0.0)


def _sphere_pairs(sim, act_small):
    """Element-element and element-rigid-sphere contacts: (i, j, n, li, lj, k, en, et)."""

    s = sim.state
    idx = np.nonzero(act_small)[0]
    out_i, out_j = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    if len(idx) > 1:
        rmax = s.radius[idx].max()
        pr = cKDTree(s.pos[idx]).query_pairs(2 * rmax, output_type="ndarray")
        if len(pr):
            a, b = idx[pr[:, 0]], idx[pr[:, 1]]
            dd = np.linalg.norm(s.pos[b] - s.pos[a], axis=1)
            hit = dd < s.radius[a] + s.radius[b]
            a, b = a[hit], b[hit]
            if len(a):
                bonded = s.pairs[s.intact.astype(bool)]
                key = np.minimum(a, b) * (s.n_elements + 1) + np.maximum(a, b)
                bkey = bonded[:, 0] * (s.n_elements + 1) + bonded[:, 1]
                keep = ~np.isin(key, bkey)
                out_i.append(a[keep])
                out_j.append(b[keep])
    for bb, j in enumerate(s.large_idx):
        if not s.active[j] or s.large_kind[bb] != K.LARGE_SPHERE:
            continue
        dd = np.linalg.norm(s.pos[idx] - s.pos[j], axis=1)
        hit = idx[dd < s.radius[idx] + s.radius[j]]
        out_i.append(hit)
        out_j.append(np.full(len(hit), j, np.int64))
    i, j = np.concatenate(out_i), np.concatenate(out_j)
    x = s.pos[j] - s.pos[i]
    dist = np.linalg.norm(x, axis=1)
    n = x / np.maximum(dist, 1e-300)[:, None]
    delta = s.radius[i] + s.radius[j] - dist
    li = (s.radius[i] - 0.5 * delta)[:, None] * n
    lj = -(s.radius[j] - 0.5 * delta)[:, None] * n
    mat = sim._mat
    oi, oj = s.object_id[i], s.object_id[j]
    consts = [_mix(mat[oi, c], mat[oj, c]) for c in (K.K_CN, K.ETA_CN, K.ETA_CT)]
    return (i, j, n, li, lj, *consts)


def _polygon_contacts(sim, act):
    """Contacts of active spheres (elements, rigid spheres) with the polygons."""
    s = sim.state
    spheres = [int(e) for e in np.nonzero(act & (s.small > 0))[0]]
    spheres += [int(j) for bb, j in enumerate(s.large_idx) if act[j] and s.large_kind[bb] == K.LARGE_SPHERE]
    rec = []
    for p in range(len(s.poly_d)):
        sd = s.pos[spheres] @ s.poly_n[p] - s.poly_d[p] if spheres else np.zeros(0)
        for e in np.asarray(spheres)[np.abs(sd) < s.radius[spheres]] if spheres else []:
            r = s.radius[e]
            hit, nx, ny, nz, delta, _, _, _ = K._point_polygon(s.pos[e, 0], s.pos[e, 1], s.pos[e, 2], r, p, s.poly_n,
                                                               s.poly_d, s.poly_ptr, s.poly_verts)
            if hit:
                rec.append((e, nx, ny, nz, r - 0.5 * delta, *s.poly_mat[p]))
    if not rec:
        z = np.zeros(0)
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), z, z, z
    a = np.array(rec)
    n = a[:, 1:4]
    return a[:, 0].astype(np.int64), n, a[:, 4:5] * n, a[:, 5], a[:, 6], a[:, 7]


def linearise(sim) -> LinearOperator:
    """The linearised network of ``sim`` about its current state (module docstring)."""
    s = sim.state
    n = s.n_elements
    act = s.active.astype(bool)
    free = act & ~s.kinematic.astype(bool)
    rows = _Rows()
    n_sp = _spring_rows(sim, rows, free)
    i, j, nrm, li, lj, k, en, et = _sphere_pairs(sim, act & (s.small > 0))
    n_ct = _contact_rows(rows, i, j, nrm, li, lj, k, en, et)
    pi, pn, pl, pk, pen, pet = _polygon_contacts(sim, act)
    n_ct += _contact_rows(rows, pi, None, pn, pl, None, pk, pen, pet)
    notes = []
    boxes = [int(j) for bb, j in enumerate(s.large_idx) if s.large_kind[bb] == K.LARGE_BOX and act[j]]
    if boxes:
        notes.append(f"contacts of rigid boxes {boxes} are not linearised")
    g, kr, cr = rows.build(6 * n)
    minv = _inv_sqrt_mass(sim, free)
    gs = (g @ minv).tocsr()
    a_op = (gs.T @ sp.diags(kr) @ gs).tocsr()
    c_op = (gs.T @ sp.diags(cr) @ gs).tocsr()
    lin = float(sim.linear_damping)
    if lin > 0:
        trans = np.zeros(6 * n)
        trans[(6 * np.nonzero(free)[0][:, None] + np.arange(3)).ravel()] = lin
        c_op = (c_op + sp.diags(trans)).tocsr()
    ratios = cr[kr > 0] / kr[kr > 0]
    prop = (lin == 0 and not np.any((kr <= 0) & (cr > 0))
            and (len(ratios) == 0 or np.ptp(ratios) <= 1e-12 * max(ratios.max(), 1e-300)))
    return LinearOperator(a_op, c_op, n_sp, n_ct, bool(prop), np.repeat(free, 6), notes)


def _top_eigs(op, k):
    """The k largest eigenpairs of the symmetric op, largest first (dense below 600 DOFs)."""
    n = op.shape[0]
    if n == 0 or op.nnz == 0:
        return np.zeros(1), np.zeros((n, 1))
    if n <= 600:
        w, v = np.linalg.eigh(op.toarray())
        return w[::-1][:k], v[:, ::-1][:, :k]
    k = min(k, n - 2)
    w, v = eigsh(op, k=k, which="LA", tol=1e-10, maxiter=20 * n)
    order = np.argsort(w)[::-1]
    return w[order], v[:, order]


def critical_dt(sim, modes: int = 8) -> CriticalStep:
    """Measure the critical step of ``sim``'s network now (module docstring). ``modes``: how
    many of the highest eigenmodes the damped limit is evaluated on."""
    if modes < 1:
        raise ValueError(f"modes must be >= 1, got {modes!r}")
    op = linearise(sim)
    w, v = _top_eigs(op.A, int(modes))
    lam = max(float(w[0]), 0.0)
    omega = float(np.sqrt(lam))
    cmax = float(_top_eigs(op.Cm, 1)[0][0]) if op.Cm.nnz else 0.0
    ctop = 0.0
    dt = np.inf
    for t in range(len(w)):
        if w[t] <= 0:
            continue
        phi = v[:, t]
        c = float(phi @ (op.Cm @ phi)) / float(phi @ phi)
        lim = oscillator_dt_limit(float(w[t]), c, 1.0)
        if t == 0:
            ctop = c
        dt = min(dt, lim)
    if not np.isfinite(dt) and cmax > 0:
        dt = oscillator_dt_limit(0.0, cmax, 1.0)
    free = int(np.count_nonzero(sim.state.active.astype(bool) & ~sim.state.kinematic.astype(bool)))
    return CriticalStep(dt_crit=float(dt), dt_undamped=2.0 / omega if omega > 0 else np.inf,
                        dt_bound=oscillator_dt_limit(lam, cmax, 1.0), omega_max=omega, damping_top=ctop,
                        damping_max=cmax, n_dof=6 * free, n_springs=op.n_springs, n_contacts=op.n_contacts,
                        proportional=op.proportional, notes=list(op.notes))


def amplification_radius(op: LinearOperator, dt: float) -> float:
    """Spectral radius of one semi-implicit Euler step of the linearised network (dense):
    v' = v - dt (A y + Cm v), y' = y + dt v' (over the free DOFs: the others stay put)."""
    a = op.A[op.free][:, op.free].toarray()
    c = op.Cm[op.free][:, op.free].toarray()
    n = a.shape[0]
    eye = np.eye(n)
    vv = eye - dt * c
    m = np.block([[eye - dt * dt * a, dt * vv], [-dt * a, vv]])
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def discrete_dt_limit(op: LinearOperator, lo: float, hi: float, rtol: float = 1e-4, max_dof: int = 1500) -> float:
    """The step at which the semi-implicit Euler update of the linearised network turns
    unstable (spectral radius > 1 + 1e-6), by bisection between a stable ``lo`` and an
    unstable ``hi``. Dense: for networks of at most ``max_dof`` DOFs (validation)."""
    if int(op.free.sum()) > max_dof:
        raise ValueError(f"discrete_dt_limit: {int(op.free.sum())} DOFs > max_dof={max_dof} (dense eigenvalues)")
    unstable = lambda dt: amplification_radius(op, dt) > 1.0 + 1e-6  # noqa: E731
    if unstable(lo) or not unstable(hi):
        raise ValueError(f"discrete_dt_limit: need a stable lo ({lo:g} s) and an unstable hi ({hi:g} s)")
    while hi - lo > rtol * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return lo
