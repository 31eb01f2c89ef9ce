"""Fine debris: sizes, mass bookkeeping, spawn velocities, motion, sleep, live cap."""
import numpy as np
import pytest

from destruction_sim.core import laws
from destruction_sim.core.cells import compute_cells
from destruction_sim.core.debris import DebrisParams, DebrisSim


def box_mesh(lo, hi):
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, t


@pytest.fixture(scope="module")
def cells():
    rng = np.random.default_rng(7)
    v, t = box_mesh((0, 0, 0), (1, 1, 0.2))
    c = rng.uniform((0.02, 0.02, 0.02), (0.98, 0.98, 0.18), (200, 3))
    return compute_cells(c, v, t)


def fracture_batch(rng, cells, k, r_dust=1e-6, m=0.6, z=1.0):
    el = rng.choice(cells.n_elements, size=k, replace=False)
    return dict(elements=el,
                positions=cells.centres[el] + [0, 0, z],
                velocities=rng.normal(size=(k, 3)) * 2.0,
                masses=rng.uniform(0.01, 0.1, k),
                r_max=np.exp(rng.uniform(np.log(1e-5), np.log(1e-2), k)),
                r_dust=np.full(k, r_dust), gs_modulus=np.full(k, m))


def test_sizes_follow_gaudin_schuhmann_over_many_fractures(cells):
    m = 0.6
    rng = np.random.default_rng(0)
    sim = DebrisSim(DebrisParams(max_live=10 ** 7))
    xs, fs = [], []
    for _ in range(20):
        fr = fracture_batch(rng, cells, 50, m=m)
        before = sim.count
        dust = sim.spawn_from_fractures(cells=cells, **fr)
        s = sim.state
        src = s.source_elements[before:]
        for e, el in enumerate(fr["elements"]):
            sel = np.nonzero(src == el)[0] + before
            r = s.sizes[sel]
            # no size outside [R_dust, R_max]
            assert np.all(r >= fr["r_dust"][e]) and np.all(r <= fr["r_max"][e] * (1 + 1e-12))
            order = np.argsort(r)
            cum = (dust.masses[e] + np.cumsum(s.masses[sel][order])) / fr["masses"][e]
            xs.append(r[order] / fr["r_max"][e])
            fs.append(cum)
    x = np.concatenate(xs)
    f = np.concatenate(fs)
    slope, intercept = np.polyfit(np.log(x), np.log(f), 1)
    assert abs(slope - m) < 0.05
    assert abs(intercept) < 0.05
    assert len(x) > 5000


def test_eq5_sizes_reach_gs_in_the_continuous_limit():
    """Appendix: N equal slices of n with sphere masses R(n)^3 follow (R/R_max)^m when R varies slowly."""
    m, r_dust, r_max, n = 0.8, 1.0e-3, 3.0e-3, 20000
    r = laws.gaudin_schuhmann_sizes(n, r_dust, r_max, m)
    w = r ** 3
    grid = np.geomspace(1.2 * r_dust, r_max, 30)
    cum = np.array([w[r <= g].sum() for g in grid]) / w.sum()
    expect = ((grid / r_max) ** m - (r_dust / r_max) ** m) / (1 - (r_dust / r_max) ** m)
    np.testing.assert_allclose(cum, expect, rtol=2e-3, atol=2e-4)
    # and the slice masses used by DebrisSim coincide with those sphere masses there
    f = laws.debris_mass_fractions(n, r_dust, r_max, m)
    np.testing.assert_allclose(f / f.sum(), w / w.sum(), rtol=2e-3)


def test_mass_bookkeeping_per_event_and_counts(cells):
    rng = np.random.default_rng(1)
    sim = DebrisSim()
    fr = fracture_batch(rng, cells, 30)
    fr["r_max"][3] = 5e-7  # below R_dust: all dust, no debris
    dust = sim.spawn_from_fractures(cells=cells, **fr)
    s = sim.state
    for e, el in enumerate(fr["elements"]):
        sel = s.source_elements == el
        n_exp = 0 if e == 3 else cells.face_count(el)
        assert sel.sum() == n_exp == dust.debris_counts[e]
        assert s.masses[sel].sum() + dust.masses[e] == pytest.approx(fr["masses"][e], rel=1e-13)
        assert dust.fractions[e] == pytest.approx(laws.dust_fraction(1e-6, fr["r_max"][e], 0.6) if e != 3 else 1.0)
        assert dust.masses[e] == pytest.approx(dust.fractions[e] * fr["masses"][e], rel=1e-13)
    assert dust.masses[3] == fr["masses"][3]
    assert sim.mass_spawned + dust.masses.sum() == pytest.approx(fr["masses"].sum(), rel=1e-12)
    assert sim.spawned_total == s.n == len(np.unique(s.ids))
    np.testing.assert_array_equal(dust.source_elements, fr["elements"])
    np.testing.assert_allclose(dust.positions, fr["positions"])


def test_spawn_velocity_uses_rotated_face_normals(cells):
    sim = DebrisSim(DebrisParams(speed_factor=0.5))
    el = 11
    v_e = np.array([3.0, 0.0, 4.0])  # |v| = 5
    q = np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    sim.spawn_from_fractures([el], [[0.5, 0.5, 1.0]], [v_e], [0.05], [1e-3], [1e-6], [0.7],
                             cells=cells, orientations=[q])
    n = cells.cell_face_normals(el)
    rot = np.stack([-n[:, 1], n[:, 0], n[:, 2]], axis=1)
    np.testing.assert_allclose(sim.state.velocities, v_e + rot * 2.5, atol=1e-12)
    np.testing.assert_allclose(sim.state.positions, [[0.5, 0.5, 1.0]] * len(n))
    np.testing.assert_allclose(sim.state.orientations, [q] * len(n))
    # a callback instead of the geometry gives the same directions
    sim2 = DebrisSim(DebrisParams(speed_factor=0.5))
    sim2.spawn_from_fractures([el], [[0.5, 0.5, 1.0]], [v_e], [0.05], [1e-3], [1e-6], [0.7],
                              face_normals=lambda i: cells.cell_face_normals(i), orientations=[q])
    np.testing.assert_allclose(sim2.state.velocities, sim.state.velocities)


def test_free_fall_without_drag_and_terminal_speed_with_drag(cells):
    dt = 1e-3
    sim = DebrisSim(DebrisParams(air_drag=False, floors=()))
    sim.spawn_from_fractures([0], [[0, 0, 10.0]], [[0, 0, 0]], [1.0], [1e-3], [1e-6], [0.7], cells=cells)
    for _ in range(500):
        sim.step(dt)
    z_exact = 10.0 - 0.5 * 9.81 * 0.5 ** 2
    np.testing.assert_allclose(sim.state.positions[:, 2], z_exact, atol=9.81 * 0.5 * dt)
    # with drag: speed approaches the terminal speed solving g = (k_lin + k_quad v) v
    sim = DebrisSim(DebrisParams(floors=()))
    sim.spawn_from_fractures([0], [[0, 0, 1e4]], [[0, 0, 0]], [1.0], [1e-3], [1e-6], [0.7], cells=cells)
    for _ in range(4000):
        sim.step(dt)
    s = sim.state
    kl, kq = s.drag_linear, s.drag_quadratic
    vt = (-kl + np.sqrt(kl ** 2 + 4 * kq * 9.81)) / (2 * kq)
    np.testing.assert_allclose(-s.velocities[:, 2], vt, rtol=2e-3)
    assert 5.0 < vt.max() < 15.0  # a 1 mm grain falls at ~10 m/s
    assert vt.min() < 1e-3  # micrometre pieces hardly fall


@pytest.mark.parametrize("drag", [False, True])
def test_debris_comes_to_rest_and_sleeps_on_the_floor(cells, drag):
    sim = DebrisSim(DebrisParams(restitution=0.4, friction=0.5, air_drag=drag))
    rng = np.random.default_rng(3)
    fr = fracture_batch(rng, cells, 10, z=0.5)
    fr["r_max"][:] = 5e-3
    sim.spawn_from_fractures(cells=cells, **fr)
    z0 = sim.state.positions[:, 2].copy()
    assert np.all(z0 > 0.4)
    dt = 1.0 / 240
    for _ in range(240 * 3):
        sim.step(dt)
    s = sim.state
    if drag:  # micrometre pieces float (terminal speed < 1 mm/s); the heavy ones land and sleep
        heavy = s.sizes > 1e-4
        assert heavy.sum() == 10 and np.all(s.sleeping[heavy] == 1)
        assert np.all(s.sleeping[s.sizes < 1e-5] == 0)
        assert np.all(s.positions[s.sizes < 1e-5, 2] > 0.4)
        return
    assert np.all(s.sleeping == 1)
    assert np.all(np.abs(s.positions[:, 2]) < 1e-9)
    assert np.all(s.velocities == 0)
    assert sim.sleeping_count == s.n
    # sleeping debris stays where it is
    p = s.positions.copy()
    sim.step(dt)
    np.testing.assert_array_equal(sim.state.positions, p)


def test_cap_retires_oldest_resting_first_and_counts(cells):
    el = np.array([5, 6, 7])
    nf = [cells.face_count(e) for e in el]
    cap = nf[0] + nf[1] + 3
    sim = DebrisSim(DebrisParams(max_live=cap))
    dt = 1.0 / 120
    # event A on the floor at rest -> sleeps
    sim.spawn_from_fractures([el[0]], [[0.2, 0.2, 0.0]], [[0, 0, 0]], [0.05], [2e-3], [1e-6], [0.7], cells=cells)
    for _ in range(120):
        sim.step(dt)
    assert sim.sleeping_count == nf[0]
    # event B high up, moving
    sim.spawn_from_fractures([el[1]], [[0.5, 0.5, 50.0]], [[0, 0, 1.0]], [0.05], [2e-3], [1e-6], [0.7], cells=cells)
    sim.step(dt)
    assert sim.retired_total == 0
    # event C pushes past the cap: the excess must come from A (resting), not from B
    sim.spawn_from_fractures([el[2]], [[0.8, 0.5, 50.0]], [[0, 0, 1.0]], [0.05], [2e-3], [1e-6], [0.7], cells=cells)
    excess = sum(nf) - cap
    assert sim.count == cap
    assert sim.retired_total == excess and sim.retired_awake_total == 0
    src = sim.state.source_elements
    assert np.count_nonzero(src == el[0]) == nf[0] - excess
    assert np.count_nonzero(src == el[1]) == nf[1] and np.count_nonzero(src == el[2]) == nf[2]
    assert sim.mass_retired > 0
    assert sim.live_mass() + sim.mass_retired == pytest.approx(sim.mass_spawned, rel=1e-12)
    # a further event with no resting debris left retires the oldest moving ones, counted
    sim.spawn_from_fractures([el[0]], [[0.8, 0.5, 50.0]], [[0, 0, 1.0]], [0.05], [2e-3], [1e-6], [0.7], cells=cells)
    assert sim.count == cap
    # A's remaining nf0 - excess resting ones go first, then the `excess` oldest moving ones (B's)
    assert sim.retired_total == excess + nf[0]
    assert sim.retired_awake_total == excess
    src = sim.state.source_elements
    assert np.count_nonzero(src == el[1]) == nf[1] - excess and np.count_nonzero(src == el[2]) == nf[2]
