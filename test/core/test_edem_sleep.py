"""Sleeping elements (core/edem/activity.py) as physics: what sleeps is at rest, what wakes
it comes in time, the thresholds follow the break criterion, and a sleeping run is as
deterministic as a full one. (Whether whole scenes break the same way: test_outcome.py.)"""

import numpy as np
import pytest

from destruction_sim.core import packing, params
from destruction_sim.core.edem import activity as A
from destruction_sim.core.edem.sim import EdemSim
from destruction_sim.core.shapes import Box

R = 0.017


@pytest.fixture(scope="module")
def wall():
    shape = Box([0, 0, 0.2], [0.2, 0.04, 0.2])
    return shape, packing.fill(shape, 300, R, seed=4)


def _sim(wall, sleep=True, gravity=(0, 0, -9.81), ball=None, threads=1):
    shape, pr = wall
    sim = EdemSim(dt=1 / 30000, gravity=gravity, threads=threads)
    sim.add_floor(0.0, half_size=2.0)
    sim.add_edem_object("wall", shape, pr, params.make_material("concrete", {"c_b_scale": 0.004}))
    sim.freeze_initial()
    if ball is not None:
        sim.spawn_rigid_sphere(ball[0], 0.06, velocity=ball[1], material=params.make_material("steel"))
    sim.sleep = sleep
    return sim


def _max_stretch_change(sim, pos0):
    """Largest change of a spring's length (m) from the positions pos0, and the break stretch."""
    s = sim.state
    a, b = s.pairs[:, 0], s.pairs[:, 1]
    d0 = np.linalg.norm(pos0[b] - pos0[a], axis=1)
    d1 = np.linalg.norm(s.pos[b] - s.pos[a], axis=1)
    geom = sim._spring_tables(sim._ensure_scratch())[0]
    return np.abs(d1 - d0), np.sqrt(geom[:, 3])


def test_a_wall_built_at_rest_sleeps_and_its_sag_is_what_that_leaves_out(wall):
    """Asleep, the wall is not integrated (its state unchanged to the bit). What that
    leaves out: the full integration's sag under gravity, which over the same frames moves
    each spring by less than activity.START_TOLERANCE of its break stretch (at most 4 %
    here over 3 frames, half of them less than 0.3 %) -- the error a sleeping start accepts."""
    sim = _sim(wall)
    pos0, vel0 = sim.state.pos.copy(), sim.state.vel.copy()
    for _ in range(3):
        ev = sim.advance_frame()
    assert ev.awake == 0 and sim.n_awake == 0
    np.testing.assert_array_equal(sim.state.pos, pos0)
    np.testing.assert_array_equal(sim.state.vel, vel0)
    ref = _sim(wall, sleep=False)
    for _ in range(3):
        ref.advance_frame()
    assert ref.n_awake == ref.state.n_elements
    change, brk = _max_stretch_change(ref, pos0)
    assert change.max() > 0                                   # it does sag
    assert np.all(change < A.START_TOLERANCE * brk)           # by a few % of a break stretch
    assert np.median(change / brk) < 0.25 * A.WAKE_FRACTION


def test_the_ball_wakes_the_wall_before_it_touches_it(wall):
    sim = _sim(wall, ball=([0, -0.3, 0.2], [0, 20.0, 0]))
    s = sim.state
    j = int(s.large_idx[0])
    first_awake = first_touch = None
    for k in range(400):
        sim.step()
        small = s.small == 1
        gap = np.linalg.norm(s.pos[small] - s.pos[j], axis=1) - s.radius[small] - s.radius[j]
        if first_awake is None and sim.n_awake > 0:
            first_awake = k
        if first_touch is None and gap.min() < 0:
            first_touch = k
            break
    assert first_touch is not None and first_awake is not None and first_awake < first_touch
    # what is awake at the touch is near the ball, not the whole wall
    aw = sim._act[0].awake[:s.n_elements] == 1
    d = np.linalg.norm(s.pos[:s.n_elements][aw & (s.small == 1)] - s.pos[j], axis=1)
    assert 0 < aw.sum() < s.n_elements // 2 and d.max() < 0.06 + 0.2


def test_a_pushed_element_wakes_its_neighbours_through_its_springs(wall):
    sim = _sim(wall, gravity=(0, 0, 0))
    sim.advance_frame()
    assert sim.n_awake == 0
    s = sim.state
    i = int(np.argmin(np.linalg.norm(s.pos - [0, 0, 0.2], axis=1)))     # in the middle
    sim.external_force[i] = [0.0, 50.0, 0.0]
    for _ in range(200):
        sim.step()
    aw = np.flatnonzero(sim._act[0].awake == 1)
    nbrs = set(s.pairs[s.pairs[:, 0] == i, 1]) | set(s.pairs[s.pairs[:, 1] == i, 0])
    assert i in aw and nbrs & set(aw)                     # the strain reached them
    assert sim._act[0].stats[A.S_WAKE_STRAIN] > 0


def test_quiet_elements_fall_asleep_after_the_settle_time_and_not_before(wall):
    sim = _sim(wall, gravity=(0, 0, 0))
    sim.wake_all()
    sim.step()
    assert sim.n_awake == sim.state.n_elements             # woken: the flags start at 1
    settle = int(np.ceil(A.SETTLE_TIME / sim.dt))
    for _ in range(settle - 2 * A.SLEEP_CHECK_STEPS):
        sim.step()
    assert sim.n_awake == sim.state.n_elements             # quiet, but not for long enough
    for _ in range(3 * A.SLEEP_CHECK_STEPS):
        sim.step()
    assert sim.n_awake == 0


def test_the_sleep_speed_follows_the_break_stretch(wall):
    """An element drifting at just above its sleep speed stays awake; below it, it sleeps."""
    for drift, sleeps in ((lambda v: 2.0 * v.max(), False), (lambda v: 0.3 * v[v > 0].min(), True)):
        sim = _sim(wall, gravity=(0, 0, 0))
        sim.wake_all()
        sim.step()
        v = sim._act[0].v_sleep
        brk = np.sqrt(sim._spring_tables(sim._ensure_scratch())[0][:, 3]).min()
        assert v.max() <= A.sleep_speed(np.sqrt(sim._spring_tables(sim._ensure_scratch())[0][:, 3]).max()) + 1e-15
        assert v[v > 0].min() >= A.sleep_speed(brk) - 1e-15
        sim.state.vel[:] = [drift(v), 0.0, 0.0]               # a rigid drift: no strain rate
        for _ in range(int(np.ceil(A.SETTLE_TIME / sim.dt)) + 2 * A.SLEEP_CHECK_STEPS):
            sim.step()
        assert (sim.n_awake == 0) == sleeps


def test_sleeping_runs_are_the_same_for_any_thread_count(wall):
    runs = []
    for th in (1, 2):
        sim = _sim(wall, ball=([0, -0.3, 0.2], [0, 20.0, 0]), threads=th)
        for _ in range(6):
            sim.advance_frame()
        runs.append((sim.state.pos.copy(), sim.springs_broken, sim.wakeups, sim.sleeps))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:] and runs[0][1] > 0


def test_with_every_element_awake_sleeping_on_computes_what_sleeping_off_does(wall):
    """While no element sleeps, the passes run without their sleeping tests
    (activity.S_ALL_AWAKE counts those substeps): the same states, bit for bit, as the
    full integration; a substep that starts with an element asleep runs with the tests."""
    ball = ([0, -0.3, 0.2], [0, 20.0, 0])
    sim, ref = _sim(wall, ball=ball), _sim(wall, sleep=False, ball=ball)
    sim.wake_all()
    for _ in range(2):
        sim.advance_frame()
        ref.advance_frame()
    assert sim.springs_broken > 0 and sim.sleeps == 0
    np.testing.assert_array_equal(sim.state.pos, ref.state.pos)
    np.testing.assert_array_equal(sim.state.omega, ref.state.omega)
    assert sim._act[0].stats[A.S_ALL_AWAKE] == sim.substeps
    asleep = _sim(wall, ball=ball)          # built at rest: asleep until the ball comes near
    asleep.step()
    seen = {True: 0, False: 0}
    for _ in range(asleep.substeps_per_frame):    # a substep runs without the tests iff none sleeps
        act = asleep._act[0]
        none = bool((act.awake == 1).all())
        before = int(act.stats[A.S_ALL_AWAKE])
        asleep.step()
        assert act.stats[A.S_ALL_AWAKE] - before == int(none)
        seen[none] += 1
    assert seen[True] > 0 and seen[False] > 0     # the ball woke the wall within the frame


def test_a_kinematic_tool_wakes_the_sleeping_wall_it_pushes(wall):
    """A kinematic EDEM tool gets no forces computed, so its contacts must ask for the
    wake-ups themselves: pushed into the sleeping wall, it wakes what it touches and the
    wall moves (it does not pass through a frozen wall)."""
    shape, pr = wall
    sim = _sim(wall)
    tool_shape = Box([0, -0.12, 0.2], [0.06, 0.03, 0.06])
    tool = sim.add_edem_object("tool", tool_shape, packing.fill(tool_shape, 60, R, seed=5),
                               params.make_material("steel"), kinematic=True)
    sim.advance_frame()
    assert sim.n_awake == 0                               # the wall sleeps, the tool waits
    c = sim.kinematic_pose(tool)[0]
    sim.set_kinematic_pose(tool, c, (0, 0, 0, 1), linear_velocity=(0.0, 2.0, 0.0))
    pos0 = sim.state.pos[:len(pr.positions)].copy()
    for _ in range(6):
        sim.advance_frame()
    assert sim._act[0].stats[A.S_WAKE_CONTACT] > 0 and sim.n_awake > 0
    moved = np.linalg.norm(sim.state.pos[:len(pr.positions)] - pos0, axis=1)
    assert moved.max() > 0.01


def test_a_scene_without_springs_runs_with_sleeping_on():
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor(0.0, half_size=2.0)
    sim.spawn_rigid_sphere([0, 0, 0.5], 0.1, material=params.make_material("steel"))
    sim.sleep = True
    sim.advance_frame()
    assert sim.state.pos[0, 2] < 0.5                      # it falls


# ---- the grid near activity (driver._near_grid, activity.near_elements, neighbours.grid_build_list)

def test_grid_build_list_bins_as_grid_build_of_the_same_elements():
    from destruction_sim.core.edem import neighbours as N
    rng = np.random.default_rng(7)
    n = 500
    pos = rng.uniform(0, 1, (n, 3))
    mask = (rng.uniform(size=n) < 0.4).astype(np.uint8)
    sel = np.flatnonzero(mask).astype(np.int64)
    ok, lo, h, dims = N.grid_params(pos, mask, 0.1, 8 * n + 64)
    cs, ce = np.zeros(4096, np.int64), np.zeros(n, np.int64)
    N.grid_build(pos, mask, lo, h, dims, cs, ce, np.zeros(n, np.int64))
    cs2, ce2 = np.zeros(65, np.int64), np.zeros(n, np.int64)
    lo2, h2, dims2, cs2 = N.grid_build_list(pos, sel, len(sel), 0.1, 8 * n + 64, cs2, ce2, np.zeros(n, np.int64))
    nc = int(np.prod(dims))
    np.testing.assert_array_equal(lo2, lo)
    assert h2 == h and list(dims2) == list(dims)
    np.testing.assert_array_equal(cs2[:nc + 1], cs[:nc + 1])
    np.testing.assert_array_equal(ce2[:len(sel)], ce[:len(sel)])


def test_near_elements_is_the_box_test_of_every_element_whatever_sleeps(wall):
    """near_elements passes over fully asleep chunks by their kept boxes: its answer is the
    plain box test of every used element, before and after elements wake and move."""
    sim = _sim(wall, ball=([0, -1.0, 0.2], [0, 20.0, 0]))
    rng = np.random.default_rng(3)
    dead, live = 0, 0
    for frame in range(6):
        sim.advance_frame()
        act, s = sim._act[0], sim.state
        use = sim._ensure_scratch().use
        dead += int((act.el_live == 0).sum())
        live += int((act.el_live > 0).sum())
        sel = np.empty(s.n_elements, np.int64)
        for _ in range(20):
            c = rng.uniform([-0.2, -0.1, 0.0], [0.2, 0.1, 0.4])
            half = rng.uniform(0.01, 0.15, 3)
            lo, hi = c - half, c + half
            k = A.near_elements(act, s.pos, use, lo, hi, sel)
            inside = (use == 1) & np.all((s.pos >= lo) & (s.pos <= hi), axis=1)
            np.testing.assert_array_equal(sel[:k], np.flatnonzero(inside))
    assert dead > 0 and live > 0        # chunks passed over by their boxes, and chunks awake


def test_the_grid_near_activity_misses_no_contact_and_bins_only_that(wall):
    """Eight walls in a row, the ball hits the first: the candidate lists miss no contact
    (brute force every substep), every element the ball may touch is in the grid the large
    pass searches, and a grid near activity bins the first wall, not all eight."""
    shape, pr = wall
    n_wall, tiles = len(pr.positions), 8
    sim = EdemSim(dt=1 / 30000, threads=1)
    sim.add_floor(0.0, half_size=6.0)
    mat = params.make_material("concrete", {"c_b_scale": 0.004})
    for k in range(tiles):
        sim.add_edem_object(f"wall{k}", Box([0.6 * k, 0, 0.2], [0.2, 0.04, 0.2]),
                            packing.PackResult(pr.positions + [0.6 * k, 0, 0], pr.springs, pr.radius, {}), mat)
    sim.freeze_initial()
    sim.spawn_rigid_sphere([0, -0.3, 0.2], 0.06, velocity=[0, 20.0, 0], material=params.make_material("steel"))
    sim.sleep = True
    sim.verify_candidate_lists = True
    s = sim.state
    j = int(s.large_idx[0])
    rmax = s.radius[s.small == 1].max()
    near_binned = []
    for _ in range(30):
        sim._run(20)
        sc = sim._ensure_scratch()
        m = int(sc.cell_start[int(np.prod(sc.lists_i[2:5]))])
        if sc.lists_i[5] == 1:
            near_binned.append(m)
        binned = set(sc.cell_elems[:m].tolist())
        gap = np.linalg.norm(s.pos - s.pos[j], axis=1) - s.radius - s.radius[j]
        reach = np.flatnonzero((gap < rmax + sim.skin_factor * rmax) & (sc.use == 1))
        assert set(reach.tolist()) <= binned, sorted(set(reach.tolist()) - binned)
    assert sim.springs_broken > 0 and sim.candidates_missed == 0
    assert near_binned and 0 < max(near_binned) <= 2 * n_wall < tiles * n_wall


def test_apply_wakes_reads_the_asked_blocks_and_wakes_exactly_the_asked_elements():
    """Wake requests through ask_wake (element flag and its block's flag): apply_wakes wakes
    every element asked for and no other, in the last partial block too, and clears all
    flags; a second call finds nothing."""
    shape = Box([0, 0, 0.3], [0.3, 0.04, 0.3])
    sim = _sim((shape, packing.fill(shape, 1300, R, seed=5)))
    sim.advance_frame()
    act, n = sim._act[0], sim.state.n_elements
    assert sim.n_awake == 0 and n > 2 * A.WAKE_BLOCK and n % A.WAKE_BLOCK != 0
    assert act.wake.shape[0] == A.wake_size(n) and A.wake_size(n) % 8 == 0
    springs = sim._act_springs(sim._ensure_scratch())
    rng = np.random.default_rng(7)
    asked = np.unique(np.concatenate([rng.choice(n, 9, replace=False), [0, n - 1, A.WAKE_BLOCK, A.WAKE_BLOCK - 1]]))
    for j in asked:
        A.ask_wake(act.wake, n, j)
    assert A.apply_wakes(act, springs, A.S_WAKE_CONTACT) == len(asked)
    np.testing.assert_array_equal(np.flatnonzero(act.awake == 1), asked)
    assert not act.wake.any()
    assert A.apply_wakes(act, springs, A.S_WAKE_CONTACT) == 0
