"""Fill a closed surface with EDEM elements and connect them (Sect. 3.1.1).

1. Elements of radius r are placed uniformly at random (seeded) with their centres at
   least r inside the surface (overlap allowed).
2. Relaxation with the contact force only: the overdamped limit of the linear contact
   spring (each element moves by half of every overlap along the contact normal,
   ``kernels.relax_displacements``), then every element is projected back so that its
   sphere lies inside the surface (signed distance <= -r; one projection per iteration, and
   after the last one until every sphere is inside, since near edges one projection can leave
   a centre too near another face). Repeated until still:
   the largest move of an iteration is below ``still_displacement * r`` and the largest
   overlap is below ``still_overlap * r``; or, when the overlap cannot drop further
   (dense fills), until the largest overlap has not improved by 1 % in 200 iterations;
   or ``max_iterations``. The criterion that ended the loop is reported.
3. Delaunay tetrahedralisation of the centres (scipy.spatial.Delaunay); a pore spring on
   every edge, except edges longer than ``max_spring_length`` element diameters (slivers
   on the hull of flat objects) and, for non-convex surfaces, edges whose segment leaves
   the surface (``segment_samples`` points tested).
4. Elements are sorted by grid cell (z, y, x) so that neighbours are near in memory.

Sizing and checks: ``element_size`` derives the element count from the radius or the
radius from the count at a packing fraction (sphere volume / object volume, default
``DEFAULT_FRACTION``) and refuses, before any packing, a fill of more elements than
``max_elements`` (the volume deeper than r/2 at ``MAX_DEEP_FRACTION``; the message states
the achievable count) or sparser than ``MIN_FRACTION`` (no bonded solid). ``check_solid`` refuses a packed result whose springs do not make a
solid (too few springs per element, or the largest bonded part under 90 % of the
elements) and warns about elements outside the largest part.
Only elements that may be within r of the surface are tested against it in each
relaxation step: an element's depth below the surface can shrink by at most the
distance it moved (signed distance is 1-Lipschitz), so the others are skipped.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from .edem import kernels as K


@dataclass
class PackResult:
    positions: np.ndarray         # (N, 3) float64, m
    springs: np.ndarray           # (S, 2) int64, a < b, sorted
    radius: float                 # m
    stats: dict = field(default_factory=dict)


def _grid_arrays(pos, radius):
    n = len(pos)
    use = np.ones(n, np.uint8)
    ok, lo, h, dims = K.grid_params(pos, use, 2.0 * radius, 8 * n + 64)
    if not ok:
        raise FloatingPointError("non-finite element position during packing")
    ncell = int(np.prod(dims))
    cs = np.zeros(ncell + 1, np.int64)
    ce = np.empty(n, np.int64)
    ec = np.empty(n, np.int64)
    K.grid_build(pos, use, lo, h, dims, cs, ce, ec)
    return lo, h, dims, cs, ce, ec


def _random_inside(shape, n, radius, rng):
    lo, hi = shape.bounds()
    lo = lo + radius
    hi = hi - radius
    if np.any(hi <= lo):
        raise ValueError(f"element radius {radius} m does not fit inside {shape!r}")
    out = []
    have = 0
    tries = 0
    while have < n:
        m = max(256, 2 * (n - have))
        p = lo + (hi - lo) * rng.random((m, 3))
        p = p[shape.signed_distance(p) <= -radius]
        out.append(p)
        have += len(p)
        tries += 1
        if tries > 200:
            raise ValueError(f"could not place {n} elements of radius {radius} m inside {shape!r}")
    return np.concatenate(out)[:n]


def _project_inside(shape, pos, radius, depth=None, max_rounds=20):
    """Move every centre with signed distance > -radius to radius inside its closest surface
    point; repeated because near edges and corners one projection can leave it too close to
    another face. ``depth`` (N,), if given, holds a lower bound of each centre's depth below
    the surface: centres deeper than radius are not tested, and it is updated."""
    moved = 0
    idx = np.arange(len(pos)) if depth is None else np.nonzero(depth <= radius * (1 + 1e-9))[0]
    for _ in range(max_rounds):
        if len(idx) == 0:
            break
        sd, cp, nrm = shape.surface_query(pos[idx])
        if depth is not None:
            depth[idx] = -sd
        bad = sd > -radius * (1 - 1e-12)
        if not np.any(bad):
            break
        idx = idx[bad]
        pos[idx] = cp[bad] - nrm[bad] * radius
        if depth is not None:
            depth[idx] = -np.inf      # unknown until tested again in the next round
        moved += len(idx)
    return moved


DEFAULT_FRACTION = 0.55   # sphere volume / object volume: the paper-figure scenes have 0.53
# Sphere volume / volume deeper than r/2 below the surface that still relaxes to overlaps of
# ~0.15 r (measured: a cube 7.6 diameters wide at total fraction 0.62, a wall 2.4 diameters
# thick at 0.58); the layer next to the surface holds fewer centres, so a thin object holds less.
MAX_DEEP_FRACTION = 0.76
MAX_TOTAL_FRACTION = 0.74  # sphere volume / object volume above the densest packing: never relaxes
IMPOSSIBLE_OVER_CAP = 1.5  # refused above this multiple of max_elements; between 1 and it: a warning
MIN_FRACTION = 0.15       # sparser: <= 4 springs per element and unbonded elements (measured)
MIN_SPRINGS_PER_ELEMENT = 4.0   # mean; a relaxed fill of a solid has 8-13


def _sphere_volume(r):
    return 4.0 / 3.0 * np.pi * r ** 3


def _depth_samples(shape, samples=40000, seed=0):
    """(bounding-box volume, signed distances of uniform samples in the box)."""
    lo, hi = shape.bounds()
    p = lo + (hi - lo) * np.random.default_rng(seed).random((samples, 3))
    return float(np.prod(hi - lo)), shape.signed_distance(p)


def _cap(box_volume, sd, radius):
    deep = box_volume * np.mean(sd <= -0.5 * radius)
    return int(MAX_DEEP_FRACTION * deep / _sphere_volume(radius))


def deep_volume(shape, depth, samples=40000, seed=0):
    """Monte Carlo volume (m^3) of the points more than ``depth`` below the surface."""
    bv, sd = _depth_samples(shape, samples, seed)
    return float(bv * np.mean(sd <= -depth))


def max_elements(shape, radius):
    """Elements of ``radius`` a relaxed packing of ``shape`` reaches: MAX_DEEP_FRACTION of
    the volume deeper than radius/2 (Monte Carlo, fixed seed)."""
    return _cap(*_depth_samples(shape), radius)


def element_size(shape, elements=0, radius=0.0, fraction=None, check_fill=True):
    """(count, radius): the missing one of ``elements`` / ``radius`` (0 = missing) derived at
    ``fraction`` of the shape's volume (default DEFAULT_FRACTION), lowered to what
    ``max_elements`` allows for a thin shape; both given: checked against MIN_FRACTION and
    ``max_elements`` (unless ``check_fill`` is False: a kinematic tool has no springs and its
    elements never push each other, so only its surface matters). Raises ValueError with the
    figures."""
    vol = float(shape.volume)
    phi = DEFAULT_FRACTION if fraction is None else float(fraction)
    n, r = int(elements or 0), float(radius or 0.0)
    if n <= 0 and r <= 0:
        raise ValueError("give 'elements' or 'element_radius' (or both)")
    bv, sd = _depth_samples(shape)
    if r <= 0:
        r = (phi * vol / (n * _sphere_volume(1.0))) ** (1.0 / 3.0)
        if _cap(bv, sd, r) < n:
            # a thin shape reaches less than phi: the largest r at which n fit (bisection)
            lo, hi = 0.0, r
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if _cap(bv, sd, mid) >= n else (lo, mid)
            r = lo if lo > 0 else r
    elif n <= 0:
        n = min(int(round(phi * vol / _sphere_volume(r))), _cap(bv, sd, r))
        if n < 2:
            raise ValueError(f"element_radius {r:g} m: only {n} element(s) fit in the volume {vol:.4g} m^3 "
                             f"at packing fraction {phi:g}")
    got = n * _sphere_volume(r) / vol
    cap = _cap(bv, sd, r)
    if check_fill and n > cap:
        r_ok = r * (cap / n) ** (1.0 / 3.0)          # the cap grows a little as r shrinks: conservative
        msg = (f"{n} elements of radius {r:g} m (fraction {got:.0%} of the volume {vol:.4g} m^3) cannot be "
               f"relaxed inside the shape: at most {cap} elements of this radius, or element_radius <= "
               f"{r_ok:.4g} m for {n}")
        # the cap is a measured estimate: just above it the relaxation ends with larger overlaps
        # (a thin wall at the paper's density, Table 1's rows), far above it it never settles
        if got > MAX_TOTAL_FRACTION or n > IMPOSSIBLE_OVER_CAP * cap:
            raise ValueError("impossible fill: " + msg)
        warnings.warn(f"dense fill, packed with overlaps: {msg}", stacklevel=2)
    if check_fill and got < MIN_FRACTION:
        raise ValueError(f"too sparse for a bonded solid: {n} elements of radius {r:g} m fill {got:.1%} of the "
                         f"volume {vol:.4g} m^3, less than {MIN_FRACTION:.0%}: use at least "
                         f"{int(np.ceil(MIN_FRACTION * vol / _sphere_volume(r)))} elements, or element_radius "
                         f"{(DEFAULT_FRACTION * vol / (n * _sphere_volume(1.0))) ** (1 / 3):.4g} m "
                         f"(fraction {DEFAULT_FRACTION})")
    return n, r


MIN_LARGEST_PART = 0.9    # of the elements: below, the object falls apart at once


def check_solid(pr, name="object"):
    """Raise ValueError unless the springs of PackResult ``pr`` bond a solid: mean springs per
    element >= MIN_SPRINGS_PER_ELEMENT and the largest bonded part >= MIN_LARGEST_PART of the
    elements; warn (UserWarning, with the figures) about the elements outside it (in a thin
    feature of the shape: an ear, a spike), which fall off loose."""
    st = pr.stats
    n = len(pr.positions)
    if n < 2:
        return
    if "bonded_parts" not in st:
        st.update(_bond_stats(pr.springs, n))
    spe = st["springs_per_element"]
    figures = (f"{st['springs']} springs for {n} elements ({spe:.2f} per element, a solid needs >= "
               f"{MIN_SPRINGS_PER_ELEMENT:g}), {st['isolated_elements']} element(s) without a spring, "
               f"{st['bonded_parts']} bonded part(s) (largest {st['largest_part']} elements)")
    if spe < MIN_SPRINGS_PER_ELEMENT or st["largest_part"] < MIN_LARGEST_PART * n:
        raise ValueError(f"not a bonded solid: {figures}; use more or larger elements")
    if st["largest_part"] < n:
        warnings.warn(f"{name}: {n - st['largest_part']} element(s) not bonded to the main part: {figures}",
                      stacklevel=2)


def _bond_stats(springs, n):
    from scipy.sparse import coo_matrix  # deferred: ~0.6 s to import; a cached scene never needs scipy
    from scipy.sparse.csgraph import connected_components  # deferred: as above

    deg = np.bincount(springs.ravel(), minlength=n) if len(springs) else np.zeros(n, int)
    g = coo_matrix((np.ones(len(springs)), (springs[:, 0], springs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    sizes = np.bincount(lab[deg > 0]) if np.any(deg > 0) else np.zeros(0, int)
    sizes = sizes[sizes > 0]
    return dict(isolated_elements=int((deg == 0).sum()), bonded_parts=int(len(sizes)),
                largest_part=int(sizes.max()) if len(sizes) else 0)


def delaunay_springs(pos, shape, radius, max_len_diam=1.6, samples=8):
    """Pore springs on Delaunay edges (see module docstring). Returns (S, 2) int64."""
    if len(pos) < 2:
        return np.zeros((0, 2), np.int64)
    if len(pos) < 5:
        e = np.array([(i, j) for i in range(len(pos)) for j in range(i + 1, len(pos))], np.int64)
    else:
        from scipy.spatial import Delaunay  # deferred: ~0.6 s to import; a cached scene never needs scipy

        tri = Delaunay(pos, qhull_options="QJ Qbb Qc")
        s = tri.simplices
        e = np.concatenate([s[:, [a, b]] for a in range(4) for b in range(a + 1, 4)])
        e = np.sort(e, axis=1)
        e = np.unique(e, axis=0)
    L = np.linalg.norm(pos[e[:, 1]] - pos[e[:, 0]], axis=1)
    e = e[L <= max_len_diam * 2.0 * radius]
    if not shape.is_convex and samples > 0 and len(e):
        t = (np.arange(samples) + 0.5) / samples
        a = pos[e[:, 0]]
        b = pos[e[:, 1]]
        pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
        inside = shape.contains(pts.reshape(-1, 3)).reshape(len(e), samples)
        e = e[inside.all(axis=1)]
    return np.ascontiguousarray(e, dtype=np.int64)


def fill(shape, n_elements: int, radius: float, seed: int, max_iterations: int = 3000,
         still_displacement: float = 1e-2, still_overlap: float = 0.05, max_spring_length: float = 1.6,
         segment_samples: int = 8, relax: float = 0.25) -> PackResult:
    """Fill ``shape`` with ``n_elements`` spheres of ``radius`` (m); deterministic for ``seed``.

    Returns PackResult(positions (N,3), springs (S,2), radius, stats) with stats:
    max_overlap, mean_overlap (m, over touching pairs), max_overlap_rel (x r),
    springs_per_element (mean), min/max springs per element, relax_iterations,
    stop_reason, criterion (text), packing_fraction (N sphere volumes / shape volume).
    """
    n = int(n_elements)
    if n < 1:
        raise ValueError(f"n_elements must be >= 1, got {n_elements!r}")
    radius = float(radius)
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be a positive finite number, got {radius!r}")
    rng = np.random.default_rng(seed)
    pos = np.ascontiguousarray(_random_inside(shape, n, radius, rng))
    depth = -shape.signed_distance(pos)
    rad = np.full(n, radius)
    disp = np.empty_like(pos)
    mo = np.empty(n)
    best = np.inf
    best_it = 0
    reason = "max_iterations"
    it = 0
    max_move = 0.0
    max_ov = 0.0
    for it in range(1, max_iterations + 1):
        lo, h, dims, cs, ce, _ = _grid_arrays(pos, radius)
        K.relax_displacements(pos, rad, lo, h, dims, cs, ce, disp, mo, relax)
        old = pos.copy()
        pos += disp
        depth -= np.sqrt((disp ** 2).sum(axis=1))
        _project_inside(shape, pos, radius, depth, max_rounds=shape.projection_rounds)
        max_move = float(np.sqrt(((pos - old) ** 2).sum(axis=1)).max())
        max_ov = float(mo.max())
        if max_move < still_displacement * radius and max_ov < still_overlap * radius:
            reason = "still"
            break
        if max_ov < 0.99 * best:
            best = max_ov
            best_it = it
        elif it - best_it >= 200 and max_ov < 0.5 * radius:
            reason = "no_progress"
            break
    _project_inside(shape, pos, radius, depth)
    # reorder by grid cell for memory locality (deterministic: stable sort of cell index)
    lo, h, dims, cs, ce, ec = _grid_arrays(pos, radius)
    order = np.argsort(ec, kind="stable")
    pos = np.ascontiguousarray(pos[order])
    springs = delaunay_springs(pos, shape, radius, max_spring_length, segment_samples)
    # statistics
    lo, h, dims, cs, ce, _ = _grid_arrays(pos, radius)
    K.relax_displacements(pos, rad, lo, h, dims, cs, ce, disp, mo, relax)
    from scipy.spatial import cKDTree  # deferred: ~0.6 s to import; a cached scene never needs scipy

    pairs = cKDTree(pos).query_pairs(2.0 * radius, output_type="ndarray")
    ov = 2.0 * radius - np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    deg = np.bincount(springs.ravel(), minlength=n) if len(springs) else np.zeros(n, int)
    stats = dict(
        max_overlap=float(ov.max()) if len(ov) else 0.0,
        mean_overlap=float(ov.mean()) if len(ov) else 0.0,
        max_overlap_rel=float(ov.max() / radius) if len(ov) else 0.0,
        springs=int(len(springs)),
        springs_per_element=float(2.0 * len(springs) / n),
        min_springs_per_element=int(deg.min()),
        max_springs_per_element=int(deg.max()),
        relax_iterations=int(it),
        stop_reason=reason,
        last_max_move=max_move,
        criterion=(f"still: max move per iteration < {still_displacement} r and max overlap < "
                   f"{still_overlap} r; or max overlap not improved 1% in 200 iterations; "
                   f"or {max_iterations} iterations"),
        packing_fraction=float(n * 4.0 / 3.0 * np.pi * radius ** 3 / shape.volume),
        **_bond_stats(springs, n),
    )
    return PackResult(positions=pos, springs=springs, radius=radius, stats=stats)
