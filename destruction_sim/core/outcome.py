"""Outcome of a destruction run as numbers, and the test that two ensembles agree.

Contract
--------
Pure functions of arrays (no simulation is run here):

- ``springs_by_cause(causes)``: counts of broken springs per cause (1 stretch,
  2 rotation, 3 element fracture; sim.SpringBreaks.cause);
- ``fragments(n, pairs, intact, active, mass, members)``: connected components of the
  intact springs over the active elements in ``members`` -> (labels (n,) with -1 outside,
  component masses (F,), sizes (F,));
- ``hole_area(initial, current, covering, radius, ...)``: the hole of a wall-like object:
  its elements projected onto the object's mid-plane (normal: the axis along which its
  initial positions spread least); raster cells of the outline (within ``radius`` of an
  initial element) no longer within ``radius`` of a covering element. run_metrics takes
  as covering the elements of the large pieces (``in_large_pieces``: at least 2 % of the
  object's elements), wherever they are now: a wall cracked in two standing halves has no
  hole, a slab knocked out of it leaves one, and debris does not fill one. Returns
  (area m^2, equivalent diameter sqrt(4 A / pi) m);
- ``mean_velocity(vel, mass, members)``: the mass-weighted velocity of a body's elements;
- ``exit_velocity(history, v0)``: the impactor's velocity along its flight once its first
  contact is over (from its per-frame velocities along the flight direction);
- ``run_metrics(sim, breaks, debris, dust, energy0, ...)``: all of the above for a
  finished run (an ``EdemSim``, its accumulated spring-break causes, the in-process
  debris and dust simulations of ``pipeline.InProcess``), as one flat dict of floats plus
  the list ``fragment_masses``.

Acceptance (``compare``): a scalar metric passes when the variant's mean is within
max(one reference standard deviation, ``rel`` x |reference mean|) of the reference mean;
a distribution (pooled over the runs of each ensemble) passes when a two-sample
Kolmogorov-Smirnov test (scipy.stats.ks_2samp) does not reject at ``alpha``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.stats import ks_2samp

SCALAR_METRICS = (
    "springs_broken", "springs_broken_stretch", "springs_broken_rotation", "springs_broken_fracture",
    "elements_fractured", "debris_count", "debris_mass", "dust_mass", "hole_area", "hole_diameter",
    "fragment_count", "largest_fragment_mass", "impactor_exit_velocity",
    "energy_kinetic", "energy_spring", "energy_total", "energy_lost")
DISTRIBUTION_METRICS = ("fragment_masses",)


def springs_by_cause(causes) -> dict:
    """{'springs_broken', 'springs_broken_stretch' (1), '..._rotation' (2), '..._fracture' (3)}."""
    c = np.asarray(causes, dtype=np.int64).reshape(-1)
    bad = ~np.isin(c, (1, 2, 3))
    if bad.any():
        raise ValueError(f"spring break causes must be 1, 2 or 3, got {int(c[bad][0])}")
    return dict(springs_broken=float(len(c)), springs_broken_stretch=float(np.sum(c == 1)),
                springs_broken_rotation=float(np.sum(c == 2)), springs_broken_fracture=float(np.sum(c == 3)))


def fragments(n, pairs, intact, active, mass, members=None):
    """Connected components of the intact springs whose both ends are active members.
    Returns (labels (n,) int64, -1 for elements that are not active members; masses (F,) kg,
    sizes (F,) elements), components numbered by their smallest element."""

    n = int(n)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    intact = np.asarray(intact).astype(bool).reshape(-1)
    active = np.asarray(active).astype(bool).reshape(-1)
    mass = np.asarray(mass, dtype=np.float64).reshape(-1)
    if len(intact) != len(pairs) or len(active) != n or len(mass) != n:
        raise ValueError(f"fragments: intact ({len(intact)}) needs one entry per spring ({len(pairs)}), "
                         f"active ({len(active)}) and mass ({len(mass)}) one per element ({n})")
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= n):
        raise ValueError(f"fragments: spring ends must be element ids in [0, {n})")
    use = active.copy()
    if members is not None:
        m = np.zeros(n, bool)
        m[np.asarray(members, dtype=np.int64)] = True
        use &= m
    on = intact & use[pairs[:, 0]] & use[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    g = coo_matrix((np.ones(int(on.sum())), (pairs[on, 0], pairs[on, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    idx = np.nonzero(use)[0]
    labels = np.full(n, -1, np.int64)
    if len(idx) == 0:
        return labels, np.zeros(0), np.zeros(0, np.int64)
    uniq, first, inv = np.unique(lab[idx], return_index=True, return_inverse=True)
    order = np.argsort(first)             # number the components by their smallest element
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels[idx] = rank[inv]
    masses = np.bincount(labels[idx], weights=mass[idx], minlength=len(uniq))
    sizes = np.bincount(labels[idx], minlength=len(uniq))
    return labels, masses, sizes


def _plane_axes(points):
    """(centre, u, v, normal) of the mid-plane of a flat cloud (normal: least spread)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[0], vt[1], vt[2]


def hole_area(initial, current, attached, radius, cell=None):
    """Hole of a wall-like object (module docstring). initial, current (N, 3) m: its
    elements' positions at the start and now; attached (N,) bool: the elements that cover
    (run_metrics: those of the large pieces); radius (m): coverage radius of one projected element (> half the element spacing
    times sqrt(2) so that the intact wall has no gaps); cell (m): raster cell (default
    radius / 8). Returns (area m^2, equivalent diameter m)."""
    p0 = np.asarray(initial, dtype=np.float64).reshape(-1, 3)
    p1 = np.asarray(current, dtype=np.float64).reshape(-1, 3)
    att = np.asarray(attached).astype(bool).reshape(-1)
    if p1.shape != p0.shape or len(att) != len(p0):
        raise ValueError(f"hole_area: initial {p0.shape}, current {p1.shape} and attached ({len(att)}) must "
                         "describe the same elements")
    radius = float(radius)
    if not radius > 0:
        raise ValueError(f"hole_area: radius must be > 0, got {radius!r}")
    cell = radius / 8.0 if cell is None else float(cell)
    if not cell > 0:
        raise ValueError(f"hole_area: cell must be > 0, got {cell!r}")
    if len(p0) < 3:
        return 0.0, 0.0

    c, u, v, _ = _plane_axes(p0)
    q0 = np.stack([(p0 - c) @ u, (p0 - c) @ v], 1)
    lo, hi = q0.min(0) - radius, q0.max(0) + radius
    nx, ny = (np.ceil((hi - lo) / cell)).astype(int)
    if nx * ny > 4e7:
        raise ValueError(f"hole_area: raster of {nx} x {ny} cells is too fine; raise cell ({cell:g} m)")
    gx = lo[0] + (np.arange(nx) + 0.5) * cell
    gy = lo[1] + (np.arange(ny) + 0.5) * cell
    pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
    d0, _ = cKDTree(q0).query(pts, distance_upper_bound=radius)
    inside = np.isfinite(d0)
    if att.any():
        q1 = np.stack([(p1[att] - c) @ u, (p1[att] - c) @ v], 1)
        d1, _ = cKDTree(q1).query(pts[inside], distance_upper_bound=radius)
        holes = int(np.count_nonzero(~np.isfinite(d1)))
    else:
        holes = int(np.count_nonzero(inside))
    area = holes * cell * cell
    return float(area), float(np.sqrt(4.0 * area / np.pi))


def mean_velocity(vel, mass, members):
    """Mass-weighted velocity (3,) m/s of the elements ``members`` (empty: zeros)."""
    members = np.asarray(members, dtype=np.int64)
    if len(members) == 0:
        return np.zeros(3)
    m = np.asarray(mass, dtype=np.float64)[members]
    return (np.asarray(vel, dtype=np.float64)[members] * m[:, None]).sum(0) / m.sum()


def exit_velocity(history, v0, tol=1e-3):
    """The impactor's exit velocity (m/s) from ``history``, its velocity along the flight
    direction at the end of each frame, and ``v0``, the same at the start: the first value
    after it has fallen by more than tol |v0| (a contact began) that differs from the one
    before by less than tol |v0| (the contact is over). No contact: the last value; the
    contact not over by the end: nan."""
    h = np.asarray(history, dtype=np.float64).reshape(-1)
    if len(h) == 0:
        raise ValueError("exit_velocity: empty history")
    eps = tol * abs(float(v0))
    began = np.nonzero(h < v0 - eps)[0]
    if len(began) == 0:
        return float(h[-1])
    for f in range(max(int(began[0]), 1), len(h)):
        if abs(h[f] - h[f - 1]) < eps:
            return float(h[f])
    return float("nan")


def in_large_pieces(labels, sizes, min_size):
    """(N,) bool: the element is in a component (``fragments``) of at least ``min_size``
    elements (labels -1: not)."""
    labels = np.asarray(labels, dtype=np.int64)
    big = np.asarray(sizes) >= min_size
    out = np.zeros(len(labels), bool)
    ok = labels >= 0
    out[ok] = big[labels[ok]]
    return out


def _covering(sim, target, min_fraction):
    """Elements of object ``target`` in pieces of at least min_fraction of its elements."""
    sl = sim.object_elements(target)
    s = sim.state
    lab, _, sizes = fragments(s.n_elements, s.pairs, s.intact, s.active, s.mass, np.arange(sl.start, sl.stop))
    return in_large_pieces(lab[sl], sizes, max(1.0, min_fraction * (sl.stop - sl.start)))


def default_target_impactor(sim):
    """(target, impactor): the EDEM object with the most elements, and the object moving
    fastest at the start (the scene's initial velocities)."""
    kinds = sim.object_kinds
    edem = [o for o, k in enumerate(kinds) if k == "edem"]
    if not edem:
        raise ValueError("outcome: the scene has no EDEM object")
    target = max(edem, key=lambda o: sim.objects[o].count)
    cfg = getattr(sim, "scene", None)
    if cfg is not None:
        speeds = [float(np.linalg.norm(o.velocity)) for o in cfg.objects]
    else:
        speeds = [float(np.linalg.norm(mean_velocity(sim.velocities, sim.element_mass,
                                                     np.arange(sim.object_elements(o).start,
                                                               sim.object_elements(o).stop))))
                  for o in range(len(kinds))]
    return target, int(np.argmax(speeds))


def run_metrics(sim, causes, debris=None, dust=None, energy0=None, target=None, impactor=None, direction=None,
                hole_radius=None, hole_cell=None, impactor_history=None, impactor_v0=None,
                hole_min_fraction=0.02) -> dict:
    """The outcome metrics of a finished run (module docstring). causes: the causes of every
    spring break of the run; debris, dust: the run's DebrisSim and DustSim (None: 0);
    energy0: sim.energy()['total'] at the start (energy_lost = energy0 - total now);
    target, impactor: object ids (default ``default_target_impactor``); direction: the
    impactor's initial direction of flight; impactor_history, impactor_v0: its per-frame
    velocity along it and the start value (``exit_velocity``; None: the value now);
    hole_radius: the coverage radius of hole_area (default 0.75 x the target's mean rest
    spring length); hole_min_fraction: the smallest covering piece, as a fraction of the
    target's elements."""
    s = sim.state
    dt_, di = default_target_impactor(sim) if target is None or impactor is None else (None, None)
    target = dt_ if target is None else target
    impactor = di if impactor is None else impactor
    out = springs_by_cause(causes)
    out["elements_fractured"] = float(sim.elements_fractured)
    out["debris_count"] = float(debris.spawned_total) if debris is not None else 0.0
    out["debris_mass"] = float(debris.mass_spawned) if debris is not None else 0.0
    out["dust_mass"] = float(debris.dust_mass_total) if debris is not None else 0.0
    out["dust_grid_mass"] = float(dust.total_mass()) if dust is not None else 0.0
    sl = sim.object_elements(target)
    if hole_radius is None:
        own = (s.pairs[:, 0] >= sl.start) & (s.pairs[:, 0] < sl.stop)
        hole_radius = 0.75 * float(s.rest_len[own].mean()) if own.any() else 2.0 * float(s.radius[sl].max())
    area, diam = hole_area(sim.initial_positions[sl], s.pos[sl], _covering(sim, target, hole_min_fraction),
                           hole_radius, hole_cell)
    out["hole_area"], out["hole_diameter"] = area, diam
    small = np.nonzero(s.small.astype(bool))[0]
    _, masses, _ = fragments(s.n_elements, s.pairs, s.intact, s.active, s.mass, small)
    out["fragment_count"] = float(len(masses))
    out["largest_fragment_mass"] = float(masses.max()) if len(masses) else 0.0
    isl = sim.object_elements(impactor)
    imp = np.arange(isl.start, isl.stop)
    imp = imp[s.active[imp].astype(bool)]
    v = mean_velocity(s.vel, s.mass, imp)
    if direction is None:
        cfg = getattr(sim, "scene", None)
        direction = np.asarray(cfg.objects[impactor].velocity, float) if cfg is not None else v
    nd = np.linalg.norm(direction)
    now = float(v @ direction / nd) if nd > 0 else 0.0
    out["impactor_exit_velocity"] = (now if impactor_history is None
                                     else exit_velocity(impactor_history, impactor_v0 if impactor_v0 is not None
                                                        else impactor_history[0]))
    e = sim.energy()
    out["energy_kinetic"], out["energy_spring"], out["energy_total"] = e["kinetic"], e["spring"], e["total"]
    out["energy_lost"] = float(energy0 - e["total"]) if energy0 is not None else 0.0
    out["fragment_masses"] = [float(x) for x in masses]
    return out


@dataclass
class Row:
    metric: str
    ref_mean: float
    ref_std: float
    var_mean: float
    var_std: float
    tolerance: float          # allowed |var_mean - ref_mean| (scalars); alpha (distributions)
    statistic: float          # |var_mean - ref_mean| (scalars); KS p-value (distributions)
    passed: bool
    kind: str                 # "scalar" | "distribution"


def _mean_std(x):
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return np.nan, np.nan
    return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0


def scalar_row(name, ref, var, rel=0.05) -> Row:
    """Mean of ``var`` within max(std(ref), rel |mean(ref)|) of mean(ref)."""
    if len(ref) < 2 or len(var) < 1:
        raise ValueError(f"{name}: need at least 2 reference runs and 1 variant run, got {len(ref)} and {len(var)}")
    mr, sr = _mean_std(ref)
    mv, sv = _mean_std(var)
    tol = max(sr, rel * abs(mr))
    diff = abs(mv - mr)
    return Row(name, mr, sr, mv, sv, tol, diff, bool(diff <= tol), "scalar")


def distribution_row(name, ref_samples, var_samples, alpha=0.05) -> Row:
    """Two-sample KS test of the pooled samples (both empty: passes; one empty: fails)."""

    r = np.concatenate([np.asarray(x, float).reshape(-1) for x in ref_samples]) if len(ref_samples) else np.zeros(0)
    v = np.concatenate([np.asarray(x, float).reshape(-1) for x in var_samples]) if len(var_samples) else np.zeros(0)
    mr, sr = _mean_std(r)
    mv, sv = _mean_std(v)
    if len(r) == 0 or len(v) == 0:
        ok = len(r) == len(v)
        return Row(name, mr, sr, mv, sv, alpha, 1.0 if ok else 0.0, ok, "distribution")
    p = float(ks_2samp(r, v).pvalue)
    return Row(name, mr, sr, mv, sv, alpha, p, bool(p >= alpha), "distribution")


def compare(ref_runs, var_runs, scalars=SCALAR_METRICS, distributions=DISTRIBUTION_METRICS, rel=0.05,
            alpha=0.05) -> list:
    """Rows of the acceptance table for two ensembles (lists of run_metrics dicts)."""
    rows = [scalar_row(k, [r[k] for r in ref_runs], [r[k] for r in var_runs], rel) for k in scalars]
    rows += [distribution_row(k, [r[k] for r in ref_runs], [r[k] for r in var_runs], alpha) for k in distributions]
    return rows


def format_table(rows, title="") -> str:
    """The acceptance table as text: metric, ref mean +- std, variant mean +- std, pass."""
    out = [title] if title else []
    out.append(f"{'metric':28s} {'reference':>24s} {'variant':>24s} {'test':>16s}  result")
    for r in rows:
        test = (f"|d|<={r.tolerance:.3g}" if r.kind == "scalar" else f"KS p={r.statistic:.3f}")
        out.append(f"{r.metric:28s} {r.ref_mean:>11.5g} +- {r.ref_std:<9.3g} {r.var_mean:>11.5g} +- {r.var_std:<9.3g} "
                   f"{test:>16s}  {'pass' if r.passed else 'FAIL'}")
    out.append(f"{sum(r.passed for r in rows)}/{len(rows)} pass")
    return "\n".join(out)
