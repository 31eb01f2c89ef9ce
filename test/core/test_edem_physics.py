"""EDEM dynamics as physics: conservation laws, stiffness, neighbour search, breakage,
fracture energy, stability check, determinism, input validation."""

import numba
import numpy as np
import pytest

from destruction_sim.core import packing, params
from destruction_sim.core.edem import bundles as B
from destruction_sim.core.edem import kernels as K
from destruction_sim.core.edem.sim import EdemSim
from destruction_sim.core.edem.state import EdemState
from destruction_sim.core.packing import PackResult
from destruction_sim.core.shapes import Box, Sphere

R = 0.017


@pytest.fixture(scope="module")
def block():
    shape = Box([0, 0, 0.3], [0.12, 0.06, 0.12])
    return shape, packing.fill(shape, 200, R, seed=11)


def _mat(**ov):
    return params.make_material("concrete", ov)


def _free_block(block, mat, dt=1 / 30000, seed=0, spin=True):
    shape, pr = block
    sim = EdemSim(dt=dt, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, mat)
    rng = np.random.default_rng(seed)
    s = sim.state
    s.vel[:] = rng.normal(0, 0.05, s.vel.shape) + [0.3, -0.1, 0.2]
    if spin:
        s.omega[:] = rng.normal(0, 2.0, s.omega.shape)
    return sim


def test_momentum_conserved_without_external_forces(block):
    sim = _free_block(block, _mat())
    ball = sim.spawn_rigid_sphere([-0.5, 0, 0.3], 0.08, velocity=[8.0, 0, 0], name="ball")
    box = sim.spawn_rigid_box([0.5, 0.0, 0.32], [0.05, 0.05, 0.05], velocity=[-6.0, 0, 0.3],
                              angular_velocity=[1, 2, 3], name="box")
    p0, L0 = sim.momentum()
    for _ in range(4):
        sim.advance_frame()
    p1, L1 = sim.momentum()
    assert sim.springs_broken > 0  # the impacts really happened
    scale_p = np.sum(sim.state.mass * np.linalg.norm(sim.state.vel, axis=1))
    assert np.allclose(p1, p0, atol=1e-9 * scale_p)
    assert np.allclose(L1, L0, atol=1e-7 * max(1.0, np.abs(L0).max()))
    assert sim.object_kinds == ["edem", "rigid_sphere", "rigid_box"] and ball == 1 and box == 2


def test_energy_non_increasing_with_damping(block):
    sim = _free_block(block, _mat())
    sim.state.vel[:] += np.random.default_rng(3).normal(0, 0.3, sim.state.vel.shape)
    e = [sim.energy()["total"]]
    for _ in range(20):
        sim.advance_frame()
        e.append(sim.energy()["total"])
    e = np.array(e)
    assert np.all(np.diff(e) <= 1e-6 * e[0])
    assert e[-1] < 0.9 * e[0]  # dashpots dissipate


def test_energy_bounded_without_damping(block):
    m = _mat(eta_cn=0.0, eta_ct=0.0, eta_p=0.0)
    sim = _free_block(block, m)
    sim.state.vel[:] += np.random.default_rng(4).normal(0, 0.3, sim.state.vel.shape)
    e0 = sim.energy()["total"]
    e = []
    for _ in range(20):
        sim.advance_frame()
        e.append(sim.energy()["total"])
    e = np.array(e)
    assert sim.springs_broken == 0
    # symplectic Euler: the energy evaluated at (x_n, v_n) oscillates about a shadow value
    # (about 1 % here) but does not drift
    assert np.all(np.abs(e - e0) < 0.03 * e0), (e0, e.min(), e.max())
    assert abs(e[-5:].mean() - e[:5].mean()) < 0.005 * e0


def test_grid_search_equals_brute_force():
    rng = np.random.default_rng(7)
    for trial in range(6):
        n = int(rng.integers(50, 600))
        pos = rng.uniform(-0.3, 0.3, (n, 3)) * rng.uniform(0.2, 1.0, 3)
        rad = rng.uniform(0.005, 0.02, n)
        use = (rng.random(n) > 0.1).astype(np.uint8)
        ok, lo, h, dims = K.grid_params(pos, use, 2 * rad.max(), 8 * n + 64)
        cs = np.zeros(int(np.prod(dims)) + 1, np.int64)
        ce = np.empty(n, np.int64)
        ec = np.empty(n, np.int64)
        assert K.grid_build(pos, use, lo, h, dims, cs, ce, ec) == use.sum()
        cnt = np.zeros(n, np.int64)
        K.grid_pairs_count(pos, rad, use, lo, h, dims, cs, ce, cnt)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        touch = (d < rad[:, None] + rad[None]) & use[:, None].astype(bool) & use[None].astype(bool)
        np.fill_diagonal(touch, False)
        assert np.array_equal(cnt, touch.sum(axis=1))
        # candidate lists with a skin, as the simulation uses them
        skin = 0.02
        ok, lo, h, dims = K.grid_params(pos, use, 2 * rad.max() + skin, 8 * n + 64)
        cs = np.zeros(int(np.prod(dims)) + 1, np.int64)
        K.grid_build(pos, use, lo, h, dims, cs, ce, ec)
        counts = np.zeros(n, np.int64)
        marks = np.zeros((2, n), np.uint8)
        near = (d < rad[:, None] + rad[None] + skin) & use[:, None].astype(bool) & use[None].astype(bool)
        np.fill_diagonal(near, False)
        # pore springs on some near pairs, some of them broken: a pair joined by an intact
        # spring is no candidate (its contact is the spring's); a broken one is
        iu, ju = np.nonzero(np.triu(near))
        pick = rng.random(len(iu)) < 0.5
        pairs = np.c_[iu[pick], ju[pick]].astype(np.int64)
        intact = (rng.random(len(pairs)) < 0.7).astype(np.uint8)
        st = EdemState.empty()
        st.pos = pos
        st.pairs = pairs
        st.rebuild_csr()
        bonded = np.zeros((n, n), bool)
        bonded[pairs[intact == 1, 0], pairs[intact == 1, 1]] = True
        bonded |= bonded.T
        want = near & ~bonded
        args = (pos, rad, use, skin, B.Grid(lo, h, dims, cs, ce), B.Bonds(st.sp_ptr, st.sp_other, st.sp_idx, intact),
                counts)
        # rows of fixed width (last slot scratch): too narrow a row reports the overflow
        wmax = int(want.sum(axis=1).max())
        assert wmax >= 2
        stride = wmax                                               # one slot short
        idx = np.full(stride * n, -7, np.int64)
        cmax = K.nbr_build(*args, stride, idx, marks)
        assert cmax == wmax >= stride
        assert np.array_equal(counts, want.sum(axis=1))
        stride = int(cmax) + 1                                      # the widest row exactly full
        idx = np.full(stride * n, -7, np.int64)
        assert K.nbr_build(*args, stride, idx, marks) == stride - 1
        for i in range(n):
            got = idx[i * stride:i * stride + counts[i]].tolist()
            assert len(got) == len(set(got)) and set(got) == set(np.nonzero(want[i])[0].tolist())
        assert np.all(marks == 0)                                   # scratch left clean


def _refresh_setup(pos, ref, r, skin, stride=8):
    """Candidate rows as run_substeps keeps them: a full build at the reference positions
    ``ref``, then the elements are at ``pos``; returns what local_refresh needs."""
    n = len(pos)
    rad = np.full(n, r)
    use = np.ones(n, np.uint8)
    st = EdemState.empty()
    st.pos = pos
    st.pairs = np.zeros((0, 2), np.int64)
    st.rebuild_csr()
    intact = np.zeros(0, np.uint8)
    marks = np.zeros((2, n), np.uint8)
    counts = np.zeros(n, np.int64)
    idx = np.full(stride * n, -7, np.int64)

    def grid(p, hmin):
        ok, lo, h, dims = K.grid_params(p, use, hmin, 8 * n + 64)
        cs = np.zeros(int(np.prod(dims)) + 1, np.int64)
        K.grid_build(p, use, lo, h, dims, cs, np.empty(n, np.int64), np.empty(n, np.int64))
        return lo, h, dims, cs

    lo, h, dims, cs = grid(ref, 2 * r + skin)
    ce = np.empty(n, np.int64)
    K.grid_build(ref, use, lo, h, dims, cs, ce, np.empty(n, np.int64))
    K.nbr_build(ref, rad, use, skin, B.Grid(lo, h, dims, cs, ce), B.Bonds(st.sp_ptr, st.sp_other, st.sp_idx, intact),
                counts, stride, idx, marks)
    disp2 = ((pos - ref) ** 2).sum(axis=1)
    lo, h, dims, cs = grid(pos, 2 * r + 1.5 * skin)
    ce = np.empty(n, np.int64)
    K.grid_build(pos, use, lo, h, dims, cs, ce, np.empty(n, np.int64))
    return dict(rad=rad, use=use, st=st, intact=intact, marks=marks, counts=counts, idx=idx, stride=stride,
                disp2=disp2, pos_ref=ref.copy(), grid=(lo, h, dims, cs, ce))


def _refresh(pos, skin, frac, c):
    lo, h, dims, cs, ce = c["grid"]
    st = c["st"]
    return K.local_refresh(pos, c["rad"], c["use"], skin, (frac * 0.5 * skin) ** 2, B.Grid(lo, h, dims, cs, ce),
                           B.Bonds(st.sp_ptr, st.sp_other, st.sp_idx, c["intact"]), c["marks"],
                           B.Candidates(c["counts"], c["stride"], c["idx"]), c["disp2"], c["pos_ref"])


def _missed(pos, c):
    st = c["st"]
    return K.verify_candidates(pos, c["rad"], c["use"], st.sp_ptr, st.sp_other, st.sp_idx, c["intact"], c["counts"],
                               c["stride"], c["idx"])


def test_local_refresh_widens_the_range_by_the_others_displacement():
    """The case the widened range is for: j has moved skin/2 - eps away from m (no refresh
    for j), m has moved more than skin/2 (refresh). Refreshed with the plain range the pair
    is left out, then j comes back by skin - eps and m closes in by skin/2, neither crossing
    its threshold, and they overlap unseen. local_refresh must list them."""
    r, skin = R, R
    ej = 0.45 * skin
    ref = np.array([[0.0, 0, 0], [10 * r, 0, 0]])
    gap = 2 * r + skin + 0.3 * skin                  # beyond the plain range, within the widened one
    pos = np.array([[-ej, 0, 0], [-ej + gap, 0, 0]])
    c = _refresh_setup(pos, ref, r, skin)
    assert c["counts"].sum() == 0                    # apart at the full build
    assert _refresh(pos, skin, 1.0, c)
    assert c["pos_ref"][1].tolist() == pos[1].tolist() and c["pos_ref"][0].tolist() == ref[0].tolist()
    assert c["idx"][0] == 1 and c["idx"][c["stride"]] == 0 and c["counts"].tolist() == [1, 1]
    # both now move as far as they may without a refresh and overlap: still listed
    later = np.array([[0.5 * skin - 1e-9, 0, 0], [pos[1, 0] - 0.5 * skin + 1e-9, 0, 0]])
    d = later[1, 0] - later[0, 0]
    assert d < 2 * r
    assert _missed(later, c) == 0
    # and the check sees the miss the plain range would have made
    c["counts"][:] = 0
    assert _missed(later, c) == 2


def test_local_refresh_random_walks_never_miss_a_contact():
    """Random moves of a random cloud, rows kept by local_refresh only (as run_substeps
    does between full builds): every pair in contact is in both rows at every step."""
    rng = np.random.default_rng(3)
    r, skin = R, R
    n = 300
    ref = rng.uniform(0, 0.25, (n, 3))
    pos = ref.copy()
    c = _refresh_setup(pos, ref, r, skin, stride=64)
    refreshes = 0
    for step in range(200):
        pos = pos + rng.normal(0, 0.12 * skin, (n, 3)) * (rng.random((n, 1)) < 0.3)
        c["disp2"][:] = ((pos - c["pos_ref"]) ** 2).sum(axis=1)
        if np.any(c["disp2"] > (0.5 * skin) ** 2):
            use = c["use"]
            ok, lo, h, dims = K.grid_params(pos, use, 2 * r + 1.5 * skin, 8 * n + 64)
            cs = np.zeros(int(np.prod(dims)) + 1, np.int64)
            ce = np.empty(n, np.int64)
            K.grid_build(pos, use, lo, h, dims, cs, ce, np.empty(n, np.int64))
            c["grid"] = (lo, h, dims, cs, ce)
            assert _refresh(pos, skin, 0.6, c)
            refreshes += 1
        assert _missed(pos, c) == 0, step
    assert refreshes > 20


def test_candidate_lists_hold_every_contact_through_an_impact():
    """wall_ball through the impact (springs breaking, debris flying, local refreshes and
    full builds) with the brute-force check of every substep: no contact ever missing."""
    from destruction_sim.core import scene
    sim = scene.load("wall_ball")
    sim.verify_candidate_lists = True
    sim._run(700)
    assert sim.springs_broken > 500
    assert sim.list_refreshes > 10
    assert sim.candidates_missed == 0


def test_one_substep_per_call_is_bit_identical_to_one_long_call():
    """The candidate lists persist between calls: stepping wall_ball through the impact one
    substep per call (EdemSim.step) gives the very state, events and list builds of one call
    of all the substeps (a full build per call would reorder rows, and cost ~2 substeps)."""
    from destruction_sim.core import scene
    a, b = scene.load("wall_ball"), scene.load("wall_ball")
    n = 1200
    ea = a._run(n)
    eb = [b.step() for _ in range(n)]
    assert a.elements_fractured > 0 and a.springs_broken > 500
    for f in ("pos", "vel", "quat", "omega", "intact", "active"):
        assert np.array_equal(getattr(a.state, f), getattr(b.state, f)), f
    assert (a.list_rebuilds, a.list_refreshes) == (b.list_rebuilds, b.list_refreshes)
    assert a.list_rebuilds < 10
    assert np.array_equal(ea[1].spring, np.concatenate([e.spring_breaks.spring for e in eb]))
    assert np.array_equal(ea[2].w_i, np.concatenate([e.element_fractures.w_i for e in eb]))


def test_candidate_lists_follow_what_a_caller_changes_between_calls(block):
    """Between calls a caller may move elements, break springs, switch elements off and on:
    the next call's lists still hold every contact (brute-force check each substep), and
    without the start-of-call checks (the lists told nothing changed) they would not."""
    shape, pr = block
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor(0.0)
    sim.add_edem_object("block", shape, pr, _mat())
    sim.verify_candidate_lists = True
    sim._run(20)
    s, sc = sim.state, sim._scratch
    assert sim.list_rebuilds == 1

    def missed_if_unchecked(pretend):
        """Misses on the current state if the lists were taken as they are (pretend() makes
        the kept references say nothing changed)."""
        saved = {k: getattr(sc, k).copy() for k in ("counts", "nbr_idx", "pos_ref", "intact_ref", "use")}
        pretend()
        used = (s.active.astype(bool) & s.small.astype(bool)).astype(np.uint8)
        m = K.verify_candidates(s.pos, s.radius, used, s.sp_ptr, s.sp_other, s.sp_idx, s.intact, sc.counts,
                                int(sc.lists_i[1]), sc.nbr_idx)
        for k, v in saved.items():
            getattr(sc, k)[...] = v
        return m

    # 1. an element put onto another (no spring between them), far from where it was
    bonded = set(map(tuple, s.pairs.tolist()))
    j = next(j for j in range(1, s.n_elements) if (0, j) not in bonded and np.linalg.norm(s.pos[j] - s.pos[0]) > 0.1)
    s.pos[0] = s.pos[j] + [1.5 * R, 0, 0]
    s.vel[0] = 0.0

    def same_place():
        sc.pos_ref[0] = s.pos[0]
    assert missed_if_unchecked(same_place) > 0
    before = sim.list_refreshes + sim.list_rebuilds
    sim._run(5)
    assert sim.list_refreshes + sim.list_rebuilds > before
    assert sim.candidates_missed == 0
    # 2. springs broken by the caller between elements in contact
    d = np.linalg.norm(s.pos[s.pairs[:, 1]] - s.pos[s.pairs[:, 0]], axis=1)
    cut = np.flatnonzero(s.intact.astype(bool) & (d < 2 * R))[:10]
    assert len(cut) == 10
    s.intact[cut] = 0

    def still_intact():
        sc.intact_ref[...] = s.intact
    assert missed_if_unchecked(still_intact) > 0
    sim._run(5)
    assert sim.candidates_missed == 0
    # 3. an element switched off for a call, then on again
    s.active[7] = 0
    sim._run(3)
    s.active[7] = 1
    rebuilds = sim.list_rebuilds
    sim._run(3)
    assert sim.list_rebuilds == rebuilds + 1
    assert sim.candidates_missed == 0


def test_chain_stiffness_is_springs_in_series():
    n, k, F = 8, 3.0e5, 20.0
    pos = np.c_[np.arange(n) * 2 * R, np.zeros(n), np.zeros(n)]
    pr = PackResult(pos, np.c_[np.arange(n - 1), np.arange(1, n)], R)
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0), linear_damping=40.0)
    sim.add_edem_object("bar", Box([0.12, 0, 0], [0.2, R, R]), pr, _mat(k_p=k, eta_p=20.0, k_cn=0.0))
    sim.external_force[0] = [-F, 0, 0]
    sim.external_force[n - 1] = [F, 0, 0]
    for _ in range(60):
        sim.advance_frame()
    elong = (sim.state.pos[n - 1, 0] - sim.state.pos[0, 0]) - (n - 1) * 2 * R
    assert elong == pytest.approx(F * (n - 1) / k, rel=1e-3)


def _linear_stiffness(pos, pairs, rest, k):
    """Stiffness matrix of the co-rotated pore springs linearised about the rest state:
    dx = u_b - u_a + d0 x (th_a + th_b)/2 (6 DOF per element)."""
    n = len(pos)
    Kg = np.zeros((6 * n, 6 * n))
    for (a, b), d0 in zip(pairs, rest):
        X = np.array([[0, -d0[2], d0[1]], [d0[2], 0, -d0[0]], [-d0[1], d0[0], 0]])  # X @ th = d0 x th
        B = np.zeros((3, 6 * n))
        B[:, 6 * a:6 * a + 3] = -np.eye(3)
        B[:, 6 * b:6 * b + 3] = np.eye(3)
        B[:, 6 * a + 3:6 * a + 6] = 0.5 * X
        B[:, 6 * b + 3:6 * b + 6] = 0.5 * X
        Kg += k * B.T @ B
    return Kg


def test_bonded_bar_stiffness_matches_the_spring_network(block):
    shape = Box([0, 0, 0], [0.15, 0.04, 0.04])
    pr = packing.fill(shape, 90, R, seed=2)
    k = 3.0e5
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0), linear_damping=30.0)
    sim.add_edem_object("bar", shape, pr, _mat(k_p=k, eta_p=15.0, k_cn=0.0))
    x = pr.positions[:, 0]
    left, right = x < x.min() + 0.02, x > x.max() - 0.02
    f = np.zeros((len(x), 3))
    F = 30.0  # N in total on each end, along the bar axis (y = z = 0): no net moment

    def axial_weights(sel):
        yz = pr.positions[sel][:, 1:]
        A = np.c_[np.ones(len(yz)), yz]          # w = a + b y + c z
        coef = np.linalg.solve(A.T @ A, np.array([1.0, 0.0, 0.0]))
        return A @ coef                          # sum w = 1, sum w y = sum w z = 0

    f[left, 0] = -F * axial_weights(left)
    f[right, 0] = F * axial_weights(right)
    assert np.allclose(np.cross(pr.positions, f).sum(axis=0), 0, atol=1e-9)
    sim.external_force[:] = f
    for _ in range(90):
        sim.advance_frame()
    u_sim = sim.state.pos - pr.positions
    Kg = _linear_stiffness(pr.positions, sim.springs, sim.state.rest, k)
    rhs = np.zeros(6 * len(x))
    rhs[0::6], rhs[1::6], rhs[2::6] = f[:, 0], f[:, 1], f[:, 2]
    u_lin = (np.linalg.pinv(Kg, rcond=1e-10) @ rhs).reshape(-1, 6)[:, :3]
    e_sim = u_sim[right, 0].mean() - u_sim[left, 0].mean()
    e_lin = u_lin[right, 0].mean() - u_lin[left, 0].mean()
    assert e_sim > 0
    assert e_sim == pytest.approx(e_lin, rel=0.02)
    # the network is much softer than the chain of its own springs: it is a real 3D check
    assert e_lin > F * 0.3 / (k * 10)


def test_co_rotated_springs_let_a_body_rotate_rigidly(block):
    """Decision: pore springs act in the pair's rotating frame. A block spun as a rigid body
    (v = w x (x - c), every element's angular velocity w) stores no spring energy and keeps
    its shape even after a quarter turn; world-frame springs would tear it apart."""
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat(eta_p=0.0, eta_ct=0.0, eta_cn=0.0))
    w = np.array([0.0, 0.0, 2 * np.pi])  # 1 turn per second
    c = pr.positions.mean(axis=0)
    sim.state.vel[:] = np.cross(w, pr.positions - c)
    sim.state.omega[:] = w
    ek = sim.energy()["kinetic"]
    for _ in range(15):  # 0.25 s: a quarter turn
        sim.advance_frame()
    assert sim.springs_broken == 0
    assert sim.energy()["spring"] < 1e-3 * ek
    d0 = np.linalg.norm(pr.positions[sim.springs[:, 1]] - pr.positions[sim.springs[:, 0]], axis=1)
    p = sim.state.pos
    d1 = np.linalg.norm(p[sim.springs[:, 1]] - p[sim.springs[:, 0]], axis=1)
    assert np.abs(d1 - d0).max() < 1e-3 * R
    ang = np.arctan2(*(p[0, :2] - c[:2])[::-1]) - np.arctan2(*(pr.positions[0, :2] - c[:2])[::-1])
    assert np.cos(ang) == pytest.approx(0.0, abs=0.02)  # really turned by 90 degrees


def _pair(mat, dt=1 / 30000, **kw):
    pr = PackResult(np.array([[0.0, 0, 0], [2 * R, 0, 0]]), np.array([[0, 1]]), R)
    sim = EdemSim(dt=dt, gravity=(0, 0, 0), **kw)
    sim.add_edem_object("pair", Sphere([R, 0, 0], 3 * R), pr, mat)
    return sim


def test_stretch_break_event():
    m = _mat(eta_p=0.0, break_strain=0.03)
    sim = _pair(m)
    sim.state.vel[0] = [-1.5, 0, 0]
    sim.state.vel[1] = [1.5, 0, 0]
    ev = [sim.advance_frame() for _ in range(10)]
    b = [e.spring_breaks for e in ev if len(e.spring_breaks)]
    assert sim.springs_broken == 1 and len(b) == 1
    b = b[0]
    assert b.cause[0] == 1 and b.a[0] == 0 and b.b[0] == 1 and b.spring[0] == 0
    # breaks in the first substep past the threshold: overshoot <= relative speed * dt
    assert 0.03 * 2 * R < b.stretch[0] <= 0.03 * 2 * R + 3.0 * sim.dt
    assert b.energy[0] == pytest.approx(0.5 * m.k_p * b.stretch[0] ** 2, rel=1e-9)
    assert b.position[0] == pytest.approx(0.5 * (sim.state.pos[0] + sim.state.pos[1]), abs=0.02)
    assert 0 < b.time[0] < sim.sim_time
    assert not sim.spring_intact[0]


def test_rotation_break_event():
    m = _mat(eta_p=0.0, break_angle=0.2)
    sim = _pair(m)
    sim.state.omega[0] = [20.0, 0, 0]  # twist about the bond axis: no stretch, only rotation
    sim.state.omega[1] = [-20.0, 0, 0]
    for _ in range(3):
        sim.advance_frame()
    assert sim.springs_broken == 1


def _pair_history(mat, frames, v=1.5, dt=1 / 30000, **kw):
    """The pair pulled apart at +-v, one substep per frame: (sim, events, spring 0's W_I
    share sp_row[0, 3] and energy sp_row[0, 7] after each substep)."""
    sim = _pair(mat, dt, frame_rate=1.0 / dt, **kw)
    sim.state.vel[0] = [-v, 0, 0]
    sim.state.vel[1] = [v, 0, 0]
    evs, share, energy = [], [], []
    for _ in range(frames):
        evs.append(sim.advance_frame())
        rows = sim._ensure_scratch().sp_row
        share.append(rows[0, 3])
        energy.append(rows[0, 7])
    return sim, evs, np.array(share), np.array(energy)


def test_w_i_includes_the_spring_breaking_in_that_step():
    """Decision: W_I is sampled every substep over the springs intact at its start, so a
    spring that breaks in the substep loads its elements with its share then
    (laws.spring_energy_sample of its energies before and at the break)."""
    m = _mat(eta_p=0.0, break_strain=0.03)
    mass = m.density * Sphere([R, 0, 0], 3 * R).volume / 2
    _, evs, share, energy = _pair_history(m, 200)
    k = next(n for n, e in enumerate(evs) if len(e.spring_breaks))      # the substep of the break
    assert np.all(np.diff(share[1:k + 1]) > 0) and share[k + 1] == 0.0   # pulled apart (from rest), then cut
    assert share[k] == np.sqrt(energy[k - 1] * energy[k]) and evs[k].spring_breaks.energy[0] == energy[k]
    # C_B such that R_max < r needs W_I above the geometric mean of the last intact share and
    # the share at the break: only reached in the substep where the spring breaks, so the
    # element can fracture only if breaking springs count
    w_need = np.sqrt(share[k - 1] * share[k])
    c_b = np.sqrt(R) * w_need / mass
    sim, evs, _, _ = _pair_history(params.make_material("concrete", dict(eta_p=0.0, break_strain=0.03, c_b=c_b)),
                                   k + 3)
    fr = [e.element_fractures for e in evs if len(e.element_fractures)]
    br = [e.spring_breaks for e in evs if len(e.spring_breaks)]
    assert len(fr) == 1 and len(br) == 1
    fr, br = fr[0], br[0]
    assert sorted(fr.element.tolist()) == [0, 1]
    assert br.cause.tolist() == [1]  # broken by stretch in the same substep, counted once
    assert np.all(fr.time == br.time[0])
    assert fr.w_i == pytest.approx([share[k]] * 2, rel=1e-12)
    assert fr.w_i_per_mass == pytest.approx(fr.w_i / mass)
    assert fr.r_max == pytest.approx((c_b / fr.w_i_per_mass) ** 2)
    assert np.all(fr.r_max < R)
    assert np.all(fr.r_dust == m.r_dust) and np.all(fr.gs_modulus == m.gs_modulus)
    assert not sim.active[0] and not sim.active[1]


def test_w_i_is_the_spring_energy_the_integrator_conserves():
    """Why W_I takes the two-sample energy (laws.spring_energy_sample): the pair oscillating
    along its bond (undamped) at a step of w dt = 0.9, w = sqrt(2 k_p / m) its frequency.
    Semi-implicit Euler conserves 1/2 v^T M v + 1/2 x_(n-1)^T K x_n, so the energy the spring
    holds at the turning points is the kinetic energy given at the start, E0, while the
    sampled k_p/2 |dx_n|^2 overshoots to E0 / (1 - (w dt / 2)^2) = 1.25 E0, the more the larger
    the step: a fracture test on it fired on energy the wall never held."""
    m = _mat(eta_p=0.0, break_strain=0.5, k_cn=1.0e5)     # a softer contact: its bound is not the step's
    mass = m.density * Sphere([R, 0, 0], 3 * R).volume / 2
    w = np.sqrt(2.0 * m.k_p / mass)
    v = 0.2
    e0 = mass * v * v                      # 2 x 1/2 m v^2
    for wdt in (0.9, 0.3):      # (not 1: its 6-step period samples no crest)
        sim, evs, share, energy = _pair_history(m, 400, v=v, dt=wdt / w, stability_safety=1.0,
                                                stability_check="bound")
        assert sim.springs_broken == 0
        assert share.max() == pytest.approx(e0, rel=1e-3)                      # measured: 3e-6
        assert energy.max() == pytest.approx(e0 / (1.0 - (wdt / 2) ** 2), rel=1e-3)   # 1e-6


def test_fracture_breaks_remaining_springs_with_cause_3(block):
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat(c_b=1e-3))  # tiny C_B: any stretch shatters
    i = 50
    sim.state.vel[i] = [0, 0, 3.0]
    ev = sim.advance_frame()
    fr = ev.element_fractures
    assert i in fr.element.tolist()
    c3 = ev.spring_breaks.cause == 3
    assert c3.any()
    s3 = ev.spring_breaks.spring[c3]
    assert np.all(~sim.spring_intact[s3].astype(bool))
    ends = sim.springs[s3]
    assert np.all(np.isin(ends, fr.element).any(axis=1))
    assert sim.elements_fractured == len(fr) and np.all(sim.active[fr.element] == 0)
    p = sim.state.pos[i].copy()
    sim.advance_frame()
    assert np.array_equal(sim.state.pos[i], p)  # left EDEM


def test_dt_above_stability_limit_is_refused_or_substepped(block):
    shape, pr = block

    def make(**kw):
        sim = EdemSim(**kw)
        sim.add_edem_object("block", shape, pr, _mat())
        return sim

    with pytest.raises(ValueError, match=r"unstable.*allows dt <= [0-9.e-]+ s"):
        make(dt=5e-4).advance_frame()
    with pytest.warns(RuntimeWarning, match="substepping"):
        sim = make(dt=5e-4, dt_policy="substep")
        sim.advance_frame()
    assert sim.dt <= sim.dt_limit and len(sim.notes) == 1
    sim.advance_frame()
    assert len(sim.notes) == 1  # said once
    lim, what = sim.stability_limit()
    assert "pore spring" in what
    # the limit is a sufficient condition: at the limit the block is stable; far above it
    # (10x) it diverges (measured: this block's real critical step is 3-4x the estimate)

    def diverges(factor, steps):
        s2 = make(dt=1e-5, gravity=(0, 0, -9.81))
        s2.state.vel[:] = np.random.default_rng(0).normal(0, 0.01, s2.state.vel.shape)
        s2.dt = factor * lim
        s2._dirty = False
        try:
            for _ in range(steps // 50):
                s2._run(50)
                if np.abs(s2.state.vel).max() > 100:
                    return True
        except FloatingPointError:
            return True
        return False

    assert not diverges(1.0, 3000)
    assert diverges(10.0, 3000)


def test_kinematic_body_follows_its_pose_and_pushes(block):
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat())
    kb = sim.spawn_rigid_sphere([0, -0.3, 0.3], 0.06, mass=1.0, kinematic=True, name="pusher")
    sim.set_kinematic_pose(kb, [0, -0.25, 0.3], [0, 0, 0, 1], [0, 2.0, 0], [0, 0, 0])
    for _ in range(12):
        sim.advance_frame()
    j = sim.object_elements(kb).start
    assert sim.state.pos[j] == pytest.approx([0, -0.25 + 2.0 * sim.sim_time, 0.3], abs=1e-9)
    assert sim.state.vel[j] == pytest.approx([0, 2.0, 0])
    assert sim.state.vel[:len(pr.positions), 1].mean() > 0.05  # it pushed the block
    with pytest.raises(ValueError, match="is not kinematic"):
        sim.set_kinematic_pose(0, [0, 0, 0], [0, 0, 0, 1])


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _rotate(q, v):
    qv = np.asarray(q[:3])
    return v + 2.0 * np.cross(qv, np.cross(qv, v) + q[3] * v)


def test_kinematic_edem_object_moves_rigidly_with_its_pose(block):
    # a tool made of elements: translated and spun by its set velocities, every element
    # where the rigid motion puts it (gravity and the block's contacts do not move it)
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, -9.81))
    tool = sim.add_edem_object("tool", shape, pr, _mat(), kinematic=True)
    n = len(pr.positions)
    assert sim.state.n_springs == 0 and sim.objects[tool].kinematic
    c0, q0, _, _ = sim.kinematic_pose(tool)
    assert c0 == pytest.approx(pr.positions.mean(axis=0)) and q0 == pytest.approx([0, 0, 0, 1])
    local = pr.positions - c0
    v = np.array([0.4, -0.2, 0.1])
    w = np.array([0.0, 3.0, 1.0])
    sim.set_kinematic_pose(tool, c0, [0, 0, 0, 1], v, w)
    for _ in range(6):
        sim.advance_frame()
    t = sim.sim_time
    c, q, v1, w1 = sim.kinematic_pose(tool)
    ang = np.linalg.norm(w) * t
    q_exact = np.concatenate([np.sin(ang / 2) * w / np.linalg.norm(w), [np.cos(ang / 2)]])
    assert c == pytest.approx(c0 + v * t, abs=1e-12)
    assert np.abs(q - q_exact).max() < 1e-9 and v1 == pytest.approx(v) and w1 == pytest.approx(w)
    s = sim.state
    want = c + np.array([_rotate(q, b) for b in local])
    assert np.abs(s.pos[:n] - want).max() < 1e-12
    assert np.abs(s.vel[:n] - (v + np.cross(w, want - c))).max() < 1e-12
    assert np.abs(s.quat[:n] - q).max() < 1e-15 and np.abs(s.omega[:n] - w).max() == 0.0
    # distances between elements kept exactly (rigid)
    d0 = np.linalg.norm(local[:, None] - local[None], axis=2)
    d1 = np.linalg.norm(s.pos[:n, None] - s.pos[None, :n], axis=2)
    assert np.abs(d1 - d0).max() < 1e-12
    # a new pose jumps there; position and orientation are checked
    qn = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    sim.set_kinematic_pose(tool, [1, 2, 3], qn)
    assert np.abs(s.pos[:n] - ([1, 2, 3] + np.array([_rotate(qn, b) for b in local]))).max() < 1e-12
    with pytest.raises(ValueError, match="non-zero"):
        sim.set_kinematic_pose(tool, [0, 0, 0], [0, 0, 0, 0])
    with pytest.raises(ValueError, match="position"):
        sim.set_kinematic_pose(tool, [np.nan, 0, 0], [0, 0, 0, 1])


def test_kinematic_edem_tool_breaks_a_block_and_carries_a_load(block):
    shape, pr = block
    # 1. a kinematic slab of elements swept through a bonded block breaks springs there
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat())
    slab = Box([0, -0.2, 0.3], [0.2, 0.05, 0.2])
    tool = sim.add_edem_object("tool", slab, packing.fill(slab, 120, R, seed=5), _mat(), kinematic=True)
    c0 = sim.kinematic_pose(tool)[0]
    sim.set_kinematic_pose(tool, c0, [0, 0, 0, 1], [0, 6.0, 0])
    nb = len(pr.positions)
    for _ in range(8):
        sim.advance_frame()
    assert sim.springs_broken > 10
    assert sim.state.vel[:nb, 1].mean() > 0.3                      # pushed along +y
    assert sim.kinematic_pose(tool)[2] == pytest.approx([0, 6.0, 0])  # not slowed by the block
    # 2. at rest, under gravity, a rigid ball dropped on it bounces off it; it does not move
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, -9.81))
    plate = Box([0, 0, 0.1], [0.2, 0.2, 0.05])
    sim.add_edem_object("plate", plate, packing.fill(plate, 150, R, seed=6), _mat(), kinematic=True)
    ball = sim.spawn_rigid_sphere([0, 0, 0.25], 0.05, density=500.0, name="ball")
    j = sim.object_elements(ball).start
    before = sim.state.pos[:150].copy()
    top = before[:, 2].max() + R
    z, vz = [], []
    for _ in range(10):
        sim.advance_frame()
        z.append(sim.state.pos[j, 2])
        vz.append(sim.state.vel[j, 2])
    assert min(z) > top + 0.05 - 0.01        # overlap with the plate's elements stays small
    assert vz[5] < -0.9 and max(vz[5:]) > 0.3  # fell (0.1 s at g), then bounced up
    assert np.abs(sim.state.pos[:150] - before).max() < 1e-15  # c + R (x - c): round-off only


def test_kinematic_edem_object_from_a_scene_file(tmp_path):
    from destruction_sim.core import scene

    f = tmp_path / "tool.yaml"
    f.write_text("""edem_node:
  ros__parameters:
    objects: [tool, block]
    tool: {shape: sphere, radius: 0.08, center: [0, 0, 0.5], elements: 40, element_radius: 0.02,
           kinematic: true, velocity: [1.0, 0, 0]}
    block: {shape: box, size: [0.2, 0.2, 0.2], center: [0.4, 0, 0.5], elements: 60, element_radius: 0.02}
""")
    sim = scene.build(scene.load_scene_file(str(f)))
    assert [ob.kinematic for ob in sim.objects] == [True, False]
    assert sim.state.kinematic[:40].all() and not sim.state.kinematic[40:].any()
    c0 = sim.kinematic_pose(0)[0].copy()
    sim.advance_frame()
    assert sim.kinematic_pose(0)[0] == pytest.approx(c0 + [sim.sim_time, 0, 0], abs=1e-12)
    bad = tmp_path / "bad.yaml"
    bad.write_text(f.read_text().replace("kinematic: true", "kinematic: 3"))
    with pytest.raises(params.ConfigError, match="kinematic"):
        scene.load_scene_file(str(bad))


def test_rigid_box_rests_on_the_floor():
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor()
    sim.spawn_rigid_box([0, 0, 0.2], [0.1, 0.05, 0.04], orientation=[0.1, 0.05, 0, 1], mass=2.0)
    for _ in range(90):
        sim.advance_frame()
    s = sim.state
    assert abs(s.vel[0]).max() < 0.05
    assert s.pos[0, 2] == pytest.approx(0.04, abs=0.005)  # lies on its largest face


def test_box_lands_on_box_and_stacks():
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor()
    sim.spawn_rigid_box([0, 0, 0.05], [0.2, 0.2, 0.05], mass=5.0, name="base")
    sim.spawn_rigid_box([0.02, -0.01, 0.3], [0.06, 0.05, 0.04], orientation=[0.05, 0.02, 0.3, 1], mass=1.0,
                        name="top")
    for _ in range(180):   # it bounces, tumbles and slides on the tangential dashpot; still by ~150
        sim.advance_frame()
    s = sim.state
    assert np.abs(s.vel).max() < 0.05
    assert s.pos[0, 2] == pytest.approx(0.05, abs=0.005)
    assert s.pos[1, 2] == pytest.approx(0.1 + 0.04, abs=0.006)  # rests on the base, face down
    assert abs(s.pos[1, 0]) < 0.2 and abs(s.pos[1, 1]) < 0.2


def test_box_box_impact_conserves_momentum():
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.spawn_rigid_box([0, 0, 0], [0.1, 0.08, 0.06], mass=3.0, velocity=[2.0, 0, 0], angular_velocity=[0, 0, 4])
    sim.spawn_rigid_box([0.3, 0.03, 0.02], [0.07, 0.07, 0.07], orientation=[0.2, 0.3, 0.1, 1], mass=1.5,
                        velocity=[-1.0, 0, 0])
    p0, L0 = sim.momentum()
    v0 = sim.state.vel[:2].copy()
    for _ in range(12):
        sim.advance_frame()
    p1, L1 = sim.momentum()
    assert not np.allclose(sim.state.vel[:2], v0, atol=0.1)  # they did collide
    assert sim.state.vel[1, 0] > sim.state.vel[0, 0]          # and separate, not pass through
    assert np.allclose(p1, p0, atol=1e-9)
    # the contact forces are exactly opposite; what is left is the explicit rotation update
    # of an asymmetric box (a free spinning box alone drifts by ~2e-7 over these frames)
    assert np.allclose(L1, L0, atol=1e-6)


def test_invalid_inputs_raise_clear_errors(block):
    sim = EdemSim(dt=1 / 30000)
    with pytest.raises(ValueError, match="radius"):
        sim.spawn_rigid_sphere([0, 0, 0], -1.0)
    with pytest.raises(ValueError, match="finite"):
        sim.spawn_rigid_sphere([0, np.nan, 0], 0.1)
    with pytest.raises(ValueError, match="velocity"):
        sim.spawn_rigid_sphere([0, 0, 0], 0.1, velocity=[np.inf, 0, 0])
    with pytest.raises(ValueError, match="mass"):
        sim.spawn_rigid_sphere([0, 0, 0], 0.1, mass=0.0)
    with pytest.raises(ValueError, match="half_extents"):
        sim.spawn_rigid_box([0, 0, 0], [0.1, 0, 0.1])
    with pytest.raises(ValueError, match="orientation"):
        sim.spawn_rigid_box([0, 0, 0], [0.1, 0.1, 0.1], orientation=[0, 0, 0, 0])
    with pytest.raises(ValueError, match="dt"):
        EdemSim(dt=-1)
    with pytest.raises(ValueError, match="no object"):
        sim.set_kinematic_pose(7, [0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="convex"):
        sim.add_polygon([[0, 0, 0], [1, 0, 0], [0.2, 0.2, 0], [0, 1, 0]])
    shape, pr = block
    sim.add_edem_object("block", shape, pr, _mat())
    sim.fuse_passes = "yes"
    pos = sim.state.pos.copy()
    with pytest.raises(ValueError, match="fuse_passes"):
        sim.advance_frame()
    assert sim.substeps == 0 and np.array_equal(sim.state.pos, pos)


def _run_block(block, threads):
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, threads=threads)
    sim.add_floor(0.15)
    sim.add_edem_object("block", shape, pr, _mat(c_b_scale=0.001))
    sim.spawn_rigid_sphere([0, -0.3, 0.3], 0.07, velocity=[0, 12.0, 0])
    evs = [sim.advance_frame() for _ in range(6)]
    return sim, evs


def test_seeded_runs_bit_reproducible_for_any_thread_count(block):
    a, ea = _run_block(block, 1)
    b, eb = _run_block(block, numba.config.NUMBA_NUM_THREADS)
    c, ec = _run_block(block, 1)
    assert a.springs_broken > 0
    for x, y in [(a, b), (a, c)]:
        for f in ("pos", "vel", "quat", "omega", "intact", "active"):
            assert np.array_equal(getattr(x.state, f), getattr(y.state, f)), f
    for e1, e2 in zip(ea, eb):
        assert np.array_equal(e1.spring_breaks.spring, e2.spring_breaks.spring)
        assert np.array_equal(e1.spring_breaks.energy, e2.spring_breaks.energy)
        assert np.array_equal(e1.element_fractures.w_i, e2.element_fractures.w_i)


def test_quaternion_kernels_match_the_exact_rotation():
    # _qintegrate against the exponential map exp(w dt / 2) (x) q, over both of its
    # branches (the Taylor series below |w| dt / 2 = 0.02, sin/cos above), from unit
    # quaternions and from ones off unit by up to 1e-3 (normalised by the exact 1/sqrt
    # beyond |e| = 1e-6, by the series below)
    rng = np.random.default_rng(11)
    for k in range(3000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        if k % 3 == 1:
            q *= 1.0 + rng.uniform(-1e-3, 1e-3)
        elif k % 3 == 2:
            q *= 1.0 + rng.uniform(-1e-7, 1e-7)
        w = rng.normal(size=3) * 10 ** rng.uniform(-3, 3)
        dt = 10 ** rng.uniform(-6, -3)
        got = np.array(K._qintegrate(*q, *w, dt))
        ang = np.linalg.norm(w) * dt
        a = np.concatenate([np.sin(ang / 2) * w / np.linalg.norm(w), [np.cos(ang / 2)]])
        want = _quat_mul(a, q / np.linalg.norm(q))
        assert np.abs(got - want).max() < 1e-14, (k, ang)
        assert abs(np.dot(got, got) - 1.0) < 1e-15
    # no rotation: returned as it is
    assert K._qintegrate(0.0, 0.0, 0.6, 0.8, 0.0, 0.0, 0.0, 1e-4) == (0.0, 0.0, 0.6, 0.8)


@numba.njit
def _steps_4_and_1(dt, lin_damp, hs2, fb, i0, pos, vel, quat, omega, mass, inertia, pos_ref, out4, out1):
    """Elements i0 .. i0 + len(fb) - 1 (force rows fb[k], k = i - i0) stepped by the
    element pass's 4-lane _integrate4 (blocks of 4 from k = 0; the lanes it leaves to the
    scalar _qintegrate are flagged in slow[k]) and by its scalar _integrate1 (each element
    with fb[k, 7] != 0). Returns (moved by the 4-lane step, moved by the scalar one, slow)."""
    po4, vo4, qo4, oo4, d4 = out4
    po1, vo1, qo1, oo1, d1 = out1
    m = fb.shape[0]
    slow = np.zeros(m, np.uint8)
    mv4 = 0
    for k in range(0, m - m % 4, 4):
        bits, mv = K._integrate4(dt, lin_damp, hs2, fb, k, i0 + k, pos, vel, quat, omega, mass, inertia, pos_ref,
                                 po4, vo4, qo4, oo4, d4)
        mv4 += mv
        for ll in range(4):
            if bits & (1 << ll):
                slow[k + ll] = 1
    mv1 = 0
    for k in range(m):
        if fb[k, 7] != 0.0:
            mv1 += K._integrate1(dt, lin_damp, hs2, fb, k, i0 + k, pos, vel, quat, omega, mass, inertia, pos_ref,
                                 po1, vo1, qo1, oo1, d1)
    return mv4, mv1, slow


def test_four_lane_integration_is_the_scalar_step_bit_for_bit():
    # element_pass integrates four elements per call of _integrate4 (vector lanes); it must
    # give the scalar step's outputs bit for bit, write nothing for lanes not integrated
    # (kinematic, inactive, large), and leave to the scalar _qintegrate exactly the lanes
    # off its series (|w| dt / 2 >= 0.02) or past its norm bound (|q'|^2 - 1 >= 1e-6).
    # Rows start at an element that is not a multiple of 4, and fb is indexed apart from them.
    rng = np.random.default_rng(5)
    n, i0, m = 203, 3, 196
    dt, lin_damp = 1e-4, 0.7
    pos = rng.normal(size=(n, 3))
    vel = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1)[:, None]
    quat[::7] *= 1.0 + 3e-6                 # norm drift past the bound on some
    omega = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-4, 3, size=(n, 1))
    omega[::11] = 0.0                       # no rotation
    mass = rng.uniform(0.01, 0.05, n)
    inertia = rng.uniform(1e-6, 5e-6, n)
    pos_ref = pos + rng.normal(size=(n, 3)) * 1e-3
    fb = np.zeros((m, 8))
    fb[:, :6] = rng.normal(size=(m, 6)) * [1, 1, 1, 1e-3, 1e-3, 1e-3]
    fb[:, 7] = rng.uniform(size=m) < 0.85
    fb[0:4, 7] = 1.0                        # one block all on, one all off
    fb[4:8, 7] = 0.0
    still_k = np.arange(0, n, 11) - i0
    fb[still_k[(still_k >= 0) & (still_k < m)], 3:6] = 0.0     # no torque on the ones not spinning
    hs2 = 1e-6
    sentinel = 7.25
    def outs():
        return (np.full((n, 3), sentinel), np.full((n, 3), sentinel), np.full((n, 4), sentinel),
                np.full((n, 3), sentinel), np.full(n, sentinel))
    out4, out1 = outs(), outs()
    mv4, mv1, slow = _steps_4_and_1(dt, lin_damp, hs2, fb, i0, pos, vel, quat, omega, mass, inertia, pos_ref,
                                    out4, out1)
    on = np.zeros(n, bool)
    on[i0:i0 + m] = fb[:, 7] != 0
    on4 = on.copy()
    on4[i0 + m - m % 4:] = False            # the tail is the scalar step's (element_pass does the same)
    sl = np.zeros(n, bool)
    sl[i0:i0 + m] = slow != 0
    assert mv4 == np.count_nonzero(~(out1[4][on4] <= hs2))
    assert mv1 == np.count_nonzero(~(out1[4][on] <= hs2)) and 0 < mv1 < np.count_nonzero(on)
    for k, (a, b) in enumerate(zip(out4, out1)):
        written = on4 & ~sl if k == 2 else on4
        np.testing.assert_array_equal(a[written], b[written])
        assert np.all(a[~written] == sentinel)
    # which lanes are slow: exactly those off the scalar step's fast path
    w2 = np.sum(out1[3] ** 2, axis=1)
    h2 = 0.25 * dt * dt * w2
    assert np.count_nonzero(sl & (h2 >= 0.0004)) > 0 and np.count_nonzero(sl & (h2 < 0.0004)) > 0
    still = h2 < 0.25e-24
    assert np.count_nonzero(on4 & still) > 0
    ang = np.sqrt(w2[on4]) * dt
    a = np.zeros((len(ang), 4))
    ok = ang > 0
    a[ok, :3] = (np.sin(ang[ok] / 2) / np.linalg.norm(out1[3][on4][ok], axis=1))[:, None] * out1[3][on4][ok]
    a[:, 3] = np.cos(ang / 2)
    q = quat[on4]
    r = np.stack([_quat_mul(x, y) for x, y in zip(a, q)])
    e = np.sum(r * r, axis=1) - 1.0
    want_slow = ~still[on4] & ((h2[on4] >= 0.0004) | (np.abs(e) >= 1e-6))
    np.testing.assert_array_equal(sl[on4], want_slow)
    assert not np.any(sl & ~on4)


def _spring_rows_reference(s, mat, obj):
    """spring_pass's documented formula, per spring in numpy (rotation matrices, arccos),
    with the material of the object obj[a] of end a."""
    a, b = s.pairs[:, 0], s.pairs[:, 1]
    qa, qb = s.quat[a], s.quat[b]
    dot = np.sum(qa * qb, axis=1)
    qm = qa + np.where(dot[:, None] < 0, -qb, qb)
    qm /= np.linalg.norm(qm, axis=1)[:, None]
    x, y, z, w = qm.T
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]).transpose(2, 0, 1)
    lvec = s.pos[b] - s.pos[a]
    dx = lvec - np.einsum("sij,sj->si", rot, s.rest)
    d2 = np.sum(dx * dx, axis=1)
    m = mat[obj[a]]
    energy = 0.5 * m[:, K.K_P] * d2
    rel = s.vel[b] - s.vel[a] - np.cross(0.5 * (s.omega[a] + s.omega[b]), lvec)
    force = m[:, K.K_P, None] * dx + m[:, K.ETA_P, None] * rel
    torque = np.cross(0.5 * lvec, force)
    angle = 2 * np.arccos(np.minimum(np.abs(dot), 1.0))
    cause = np.where(d2 > (m[:, K.BREAK_STRAIN] * s.rest_len) ** 2, 1, np.where(angle > m[:, K.BREAK_ANGLE], 2, 0))
    return force, torque, energy, cause, np.sqrt(d2), angle


def test_spring_pass_and_the_gather_match_a_direct_computation(block):
    """spring_pass's rows against the formula in numpy, on springs intact, cut, stretched
    past the break strain and twisted past the break angle; then the element pass's
    gather of the rows (force -F on end b, the same torque on both ends, W_I) against
    sums over each element's springs."""
    sim = _free_block(block, _mat(break_angle=0.3))
    s = sim.state
    rng = np.random.default_rng(5)
    s.intact[rng.random(s.n_springs) < 0.2] = 0
    s.pos[3] += [0.02, 0.0, 0.0]            # stretches its springs past the break strain
    s.pos += rng.normal(0, 2e-4, s.pos.shape)
    # a spring away from element 3, twisted about its own axis: its ends turned by +-0.25
    # rad (relative rotation 0.5 > break angle 0.3), its mean frame unturned: no stretch
    k0 = next(k for k in range(s.n_springs) if 3 not in s.pairs[k])
    s.intact[k0] = 1
    u = s.rest[k0] / np.linalg.norm(s.rest[k0])
    for i in range(s.n_elements):
        ang = rng.normal(0, 0.02, 3)
        if i in s.pairs[k0]:
            ang = (0.25 if i == s.pairs[k0, 0] else -0.25) * u
        h = np.linalg.norm(ang)
        q = np.concatenate([np.sin(h / 2) * ang / h, [np.cos(h / 2)]])
        s.quat[i] = q if rng.random() < 0.5 else -q     # either sign of the same rotation
    # two materials, by element parity: the pass takes a spring's constants from the
    # object of its end a (per-object table), its break length from its own row
    mat = np.vstack([sim._mat, sim._mat])
    mat[1, K.K_P] *= 1.7
    mat[1, K.ETA_P] *= 0.6
    mat[1, K.BREAK_ANGLE] = 0.35
    mat[1, K.COS_HALF_BREAK] = np.cos(0.35 / 2)
    obj = (np.arange(s.n_elements) % 2).astype(np.int32)
    geom, ends, obj_const = np.empty((s.n_springs, 4)), np.empty((s.n_springs, 2), np.int32), np.empty((2, 4))
    K.spring_constants(s.pairs, obj, mat, s.rest, s.rest_len, geom, ends, obj_const)
    row = K.spring_rows(s.n_springs)      # no earlier substep: W_I shares are the energies now
    assert row.ctypes.data % 64 == 0
    stretch, angle = np.zeros(s.n_springs), np.zeros(s.n_springs)
    broke = np.zeros(-(-s.n_springs // 8) * 8, np.uint8)
    awake, live = np.ones(s.n_elements, np.uint8), (np.zeros(0, np.int64),) * 2     # no sleeping
    nb = K.spring_pass(s.pos, s.vel, s.quat, s.omega, ends, geom, obj, obj_const, s.intact, row, stretch, angle,
                       broke, awake, live, 1)
    # shared among more threads (chunks of the springs claimed at run time; more shares
    # than numba threads run one after the other): the same output, bit for bit
    for nth in (2, 3, 7):
        out = (K.spring_rows(s.n_springs), np.zeros(s.n_springs), np.zeros(s.n_springs), np.zeros_like(broke))
        assert K.spring_pass(s.pos, s.vel, s.quat, s.omega, ends, geom, obj, obj_const, s.intact, *out, awake, live,
                             nth) == nb
        for x, y in zip(out, (row, stretch, angle, broke)):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="nth"):
        K.spring_pass(s.pos, s.vel, s.quat, s.omega, ends, geom, obj, obj_const, s.intact, row, stretch, angle,
                      broke, awake, live, 0)
    force, torque, energy, cause, st_ref, ang_ref = _spring_rows_reference(s, mat, obj)
    assert len(set(obj[s.pairs[:, 0]])) == 2
    on = s.intact.astype(bool)
    cause[~on] = 0
    assert cause[k0] == 2 and 1 in cause and nb == np.count_nonzero(cause)
    np.testing.assert_array_equal(broke[:s.n_springs], cause)
    acting = on & (cause == 0)
    scale = np.abs(force[acting]).max()
    assert np.abs(row[acting, 0:3] - force[acting]).max() < 1e-9 * scale
    assert np.abs(row[acting, 4:7] - torque[acting]).max() < 1e-9 * scale * R
    assert np.all(row[~acting][:, [0, 1, 2, 4, 5, 6]] == 0.0)
    np.testing.assert_allclose(row[on, 3], energy[on], rtol=1e-9, atol=1e-12 * energy[on].max())
    np.testing.assert_array_equal(row[on, 7], row[on, 3])     # the energy now, and (first step) its share
    assert np.all(row[~on, 3] == 0.0)
    br = cause > 0
    np.testing.assert_allclose(stretch[br], st_ref[br], rtol=1e-9)
    np.testing.assert_allclose(angle[br], ang_ref[br], rtol=1e-6)
    # four springs per vector lane: every tail length (S mod 4), a block with no intact
    # spring, and nothing written past the last spring
    assert s.n_springs >= 12
    for m in (s.n_springs - 1, s.n_springs - 2, s.n_springs - 3):
        it = s.intact[:m].copy()
        it[4:8] = 0
        rows = np.full((m + 1, 8), 7.0)
        rows[:m, 7] = -1.0
        st2, an2 = np.zeros(m), np.zeros(m)
        br2 = np.zeros(-(-m // 8) * 8, np.uint8)
        nb2 = K.spring_pass(s.pos, s.vel, s.quat, s.omega, ends[:m], geom[:m], obj, obj_const, it, rows[:m],
                            st2, an2, br2, awake, live, 1)
        on2 = it.astype(bool)
        act2 = on2 & (cause[:m] == 0)
        assert nb2 == np.count_nonzero(cause[:m][on2])
        np.testing.assert_array_equal(br2[:m], np.where(on2, cause[:m], 0))
        np.testing.assert_array_equal(rows[:m][act2], row[:m][act2])
        assert np.all(rows[:m][~on2] == 0.0) and np.array_equal(rows[:m][on2, 7], row[:m][on2, 7])
        assert np.all(rows[m] == 7.0)
    # the gather: one element pass on these rows, no gravity, contacts or damping
    n = s.n_elements
    code = np.empty(s.sp_idx.shape[0], np.int32)
    K.spring_codes(s.sp_idx, s.sp_sign, code)
    ref_f, ref_t, ref_w = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    f_rows, t_rows = row[:, 0:3].copy(), row[:, 4:7].copy()
    np.add.at(ref_f, s.pairs[:, 0], f_rows)
    np.add.at(ref_f, s.pairs[:, 1], -f_rows)
    for e in (0, 1):
        np.add.at(ref_t, s.pairs[:, e], t_rows)
        np.add.at(ref_w, s.pairs[:, e], row[:, 3])
    dt = 1e-6
    po, vo, qo, oo = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3))
    w_out, frac = np.zeros(n), np.zeros(n, np.uint8)
    z3 = np.zeros((0, 3))
    def element_pass(nth, po, vo, qo, oo, w_out, frac):
        return K.element_pass(B.Loads(dt, 0.0, 0.0, 0.0, 0.0, np.zeros((n, 3)), sim._mat),
                              B.Elements(s.pos, s.vel, s.quat, s.omega, s.radius, s.mass, s.inertia, s.object_id,
                                         s.active, s.small, s.edem, np.ones(n, np.uint8), np.zeros(-(-n // 8) * 8, np.uint8)),
                              B.Kinematics(s.kinematic, s.kin_body, s.kin_local, s.kin_pose),
                              B.SpringSide(s.sp_ptr, code, row, frac, s.sp_ptr),
                              B.Candidates(np.zeros(n, np.int64), 1, np.zeros(n + 1, np.int64)),
                              B.Bodies(np.zeros(0, np.int64), np.zeros(0, np.int8), z3, z3),
                              B.Polygons(z3, np.zeros(0), np.zeros(1, np.int64), z3, z3),
                              B.ElementOut(po, vo, qo, oo, s.pos.copy(), np.zeros(n), w_out, frac), 1.0, False,
                              (np.zeros(0, np.int64),) * 2, nth)

    element_pass(1, po, vo, qo, oo, w_out, frac)
    for nth in (2, 5):      # the elements shared among more threads: the same, bit for bit
        out = (np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3)), np.zeros(n),
               np.zeros(n, np.uint8))
        element_pass(nth, *out)
        for x, y in zip(out, (po, vo, qo, oo, w_out, frac)):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose((vo - s.vel) * s.mass[:, None] / dt, ref_f, rtol=1e-6, atol=1e-9 * scale)
    np.testing.assert_allclose((oo - s.omega) * s.inertia[:, None] / dt, ref_t, rtol=1e-6, atol=1e-9 * scale * R)
    np.testing.assert_allclose(w_out, ref_w, rtol=1e-12, atol=0)


@numba.njit(parallel=True)
def _claim_all(nchunks, nth, work, owner, claims):
    """Chunks handed out by the passes' scheduler (kernels._shares / _claim): owner[c] the
    prange iteration that claimed chunk c, claims[c] how often it was claimed."""
    ctr = K._shares(nchunks, nth)
    for t in numba.prange(nth):
        while True:
            c = K._claim(ctr, t, nth, nchunks)
            if c < 0:
                break
            owner[c] = t
            claims[c] += 1
            x = 1.0
            for _ in range(work[c]):      # work to hold the thread (time, no memory)
                x = x * 1.0000001 + 1e-9
            ctr[K.PART_STRIDE * t + 1] += 1 if x > 0 else 0
    return K._share_sum(ctr, nth, 1)


def test_chunk_scheduler_hands_every_chunk_out_once():
    """spring_pass and element_pass share their work through this scheduler: each chunk
    exactly once, for any number of shares (more than numba's threads included), and a
    thread done with its own share goes on to the chunks left in the others."""
    for nchunks in (0, 1, 5, 64, 201):
        for nth in (1, 2, 3, 5):
            work = np.full(nchunks, 200, np.int64)
            owner, claims = np.full(nchunks, -1), np.zeros(nchunks, np.int64)
            assert _claim_all(nchunks, nth, work, owner, claims) == nchunks
            assert np.all(claims == 1), (nchunks, nth)
    # two shares, the second 20x the work of the first: a thread goes on to the other share
    # (the one of share 0, done first; or, if the system held it back, the other; on one
    # numba thread, iteration 0 takes them all)
    nchunks = 64
    half = nchunks // 2
    work = np.where(np.arange(nchunks) < half, 2000, 40000)
    owner, claims = np.full(nchunks, -1), np.zeros(nchunks, np.int64)
    assert _claim_all(nchunks, 2, work, owner, claims) == nchunks
    assert np.all(claims == 1)
    assert np.any(owner[half:] == 0) or np.any(owner[:half] == 1)


def test_spring_tables_are_kept_and_follow_the_material_table(block):
    """run_substeps's spring tables (spring_constants) and codes are made once and kept
    between calls, and made again when the material table changes."""
    sim = _free_block(block, _mat())
    sim._run(2)
    sc = sim._scratch
    names = ("sp_geom", "sp_ends", "obj_const", "sp_code")
    kept = [getattr(sc, k) for k in names]
    sim._run(1)
    assert all(getattr(sc, k) is a for k, a in zip(names, kept))
    s = sim.state
    geom, ends, obj_const = np.empty((s.n_springs, 4)), np.empty((s.n_springs, 2), np.int32), np.empty((1, 4))
    K.spring_constants(s.pairs, s.object_id, sim._mat, s.rest, s.rest_len, geom, ends, obj_const)
    np.testing.assert_array_equal(sc.sp_geom, geom)
    np.testing.assert_array_equal(sc.sp_geom[:, :3], s.rest)
    np.testing.assert_array_equal(sc.sp_ends, s.pairs)
    np.testing.assert_array_equal(sc.obj_const, obj_const)
    assert obj_const[0, 0] == sim._mat[0, K.K_P] and obj_const[0, 2] == sim._mat[0, K.COS_HALF_BREAK]
    sim._mat[0, K.K_P] *= 2.0
    sim._mat[0, K.BREAK_STRAIN] *= 2.0
    sim._run(1)
    np.testing.assert_array_equal(sc.obj_const[0, 0], 2.0 * obj_const[0, 0])
    np.testing.assert_array_equal(sc.obj_const[0, 1:], obj_const[0, 1:])
    np.testing.assert_array_equal(sc.sp_geom[:, 3], 4.0 * geom[:, 3])


def test_fuse_plan_matches_a_direct_count():
    """fuse_plan against numpy on random sorted springs: the springs of each chunk (by end
    a) and, for each chunk, the first and last chunk whose springs reach it; unsorted
    springs, or ends out of range, give no plan."""
    rng = np.random.default_rng(3)
    C = K.FUSE_ELEMENTS
    for n in (1, 7, C, 3 * C + 5):
        a = np.sort(rng.integers(0, n, 4 * n))
        b = np.minimum(a + rng.integers(0, 2 * C, a.size), n - 1)
        ends = np.ascontiguousarray(np.stack([a, b], 1), np.int32)
        nch = -(-n // C)
        lo, rg = np.empty(nch + 1, np.int64), np.empty((nch, 2), np.int64)
        assert K.fuse_plan(ends, n, lo, rg)
        assert np.array_equal(lo, np.searchsorted(a, np.arange(nch + 1) * C))
        for c in range(nch):
            touch = np.concatenate([[c], a[(a // C == c) | (b // C == c)] // C])
            assert (rg[c, 0], rg[c, 1]) == (touch.min(), touch.max()), (n, c)
    ends = np.array([[0, 5], [3, 4], [1, 2]], np.int32)
    lo, rg = np.empty(2, np.int64), np.empty((1, 2), np.int64)
    assert not K.fuse_plan(ends, 6, lo, rg)
    assert not K.fuse_plan(np.array([[0, 9]], np.int32), 6, lo, rg)
    with pytest.raises(ValueError, match="fz_lo"):
        K.fuse_plan(ends, 6, np.empty(5, np.int64), rg)


def _pulled(block, fuse, force, c_b=None, fill_row=False, steps=300, threads=1):
    """The block pulled apart by opposite loads on its top and bottom elements, one
    substep per call; per call (fused?, springs broken, elements fractured)."""
    shape, pr = block
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0), threads=threads)
    sim.add_edem_object("block", shape, pr, _mat() if c_b is None else _mat(c_b=c_b))
    sim.fuse_passes = fuse
    z = sim.state.pos[:, 2]
    f = sim.external_force
    f[z > 0.38, 2] = force
    f[z < 0.22, 2] = -force
    log = []
    for k in range(steps):
        b0, f0, u0 = sim.springs_broken, sim.elements_fractured, sim.fused_substeps
        if fill_row and k == 1:
            # element i's candidate row filled up with elements far from it, and i pushed
            # hard: when a spring of i breaks, its pair does not fit the row, and
            # run_substeps rebuilds the lists before the element pass (after the
            # sweep: then it does that pass again)
            i = int(np.argmax(np.diff(sim.state.sp_ptr)))
            sc = sim._scratch
            stride = int(sc.lists_i[1])
            far = np.argsort(-np.linalg.norm(sim.state.pos - sim.state.pos[i], axis=1))[:stride - 1]
            sc.nbr_idx[i * stride:i * stride + stride - 1] = far
            sc.counts[i] = stride - 1
            f[i] = [0.0, 2e5, 0.0]
        sim._run(1)
        log.append((sim.fused_substeps > u0, sim.springs_broken - b0, sim.elements_fractured - f0))
    return sim, np.array(log)


@pytest.mark.parametrize("case", ["breaks", "fractures", "full_row"])
def test_fused_sweep_is_the_two_passes_bit_for_bit(block, case, monkeypatch):
    """fused_pass (spring and element part chunk by chunk, the breaking springs' pairs
    pending in the candidate rows) against spring_pass then element_pass: the same
    state and events bit for bit, on 1 thread, on numba's threads, and on 5 shares
    (more than the threads: a share waits for spring parts another claimed). The
    substeps fused include ones where springs break, elements fracture (the pass done
    again without them) and a row overflows (the lists rebuilt, the pass done again)."""
    kw = {"breaks": dict(force=500.0), "fractures": dict(force=300.0, c_b=1e-3),
          "full_row": dict(force=0.0, fill_row=True, steps=40)}[case]
    ref, lref = _pulled(block, False, **kw)
    assert ref.fused_substeps == 0
    runs = [_pulled(block, True, **kw), _pulled(block, True, threads=numba.config.NUMBA_NUM_THREADS, **kw)]
    with monkeypatch.context() as m:     # 5 shares (the kernels' nth) on numba's threads
        rs = K.run_substeps
        m.setattr(K, "run_substeps", lambda n, s0, loads, opts, *a: rs(n, s0, loads, opts._replace(nth=5), *a))
        runs.append(_pulled(block, True, threads=numba.config.NUMBA_NUM_THREADS, **kw))
    for sim, log in runs:
        for f in ("pos", "vel", "quat", "omega", "intact", "active"):
            assert np.array_equal(getattr(sim.state, f), getattr(ref.state, f)), (case, f)
        assert np.array_equal(log[:, 1:], lref[:, 1:])
        assert sim.list_rebuilds == ref.list_rebuilds and sim.list_refreshes == ref.list_refreshes
        fused = log[:, 0].astype(bool)
        if case == "breaks":
            assert fused.mean() > 0.8 and log[fused, 1].sum() > 100
        elif case == "fractures":
            assert fused.mean() > 0.8 and log[fused, 2].sum() > 20
        else:   # the first break, in a fused substep, overflows i's row: the second build
            first = np.flatnonzero(log[:, 1])[0]
            assert fused[first] and ref.list_rebuilds == 2


def test_contact_energy_of_the_floor_counts_only_elements_over_it():
    """energy()'s polygon term is the overlap the element pass sees: an element sinking into
    the floor stores k/2 d^2; one past the floor's edge, crossing the plane as it falls,
    stores nothing (it was counted before, which read as a gain of energy in ensembles)."""
    sim = EdemSim(dt=1 / 30000, gravity=(0, 0, 0))
    sim.add_floor(0.0, half_size=1.0)
    shape = Box([0, 0, 0.0], [0.5, 0.5, 0.05])
    pos = np.array([[0.0, 0.0, R - 0.002], [3.0, 0.0, R - 0.002]])       # over the floor, past its edge
    sim.add_edem_object("two", shape, PackResult(pos, np.zeros((0, 2), np.int64), R, {}), _mat())
    e = sim.energy()["contact"]
    k = sim.state.poly_mat[0, 0]
    assert e == pytest.approx(0.5 * k * 0.002 ** 2, rel=1e-9)
