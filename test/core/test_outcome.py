"""Outcome metrics (core.outcome) on constructed cases with known answers, the ensemble
acceptance test on synthetic samples, and one small ensemble of the in-process pipeline
(destruction_sim/bench/bench_outcome.py) on test/e2e/small_wall_ball.yaml."""

import dataclasses
import os

import numpy as np
import pytest

from destruction_sim.bench import bench_outcome
from destruction_sim.core import outcome

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_springs_by_cause_counts_each_cause():
    c = outcome.springs_by_cause([1, 3, 3, 2, 3, 1])
    assert c == dict(springs_broken=6.0, springs_broken_stretch=2.0, springs_broken_rotation=1.0,
                     springs_broken_fracture=3.0)
    assert outcome.springs_by_cause([])["springs_broken"] == 0.0
    with pytest.raises(ValueError, match="causes must be 1, 2 or 3, got 4"):
        outcome.springs_by_cause([1, 4])


def test_fragments_are_the_components_of_intact_springs():
    pairs = [[0, 1], [1, 2], [3, 4], [5, 6], [4, 7]]
    intact = [1, 1, 1, 0, 1]
    active = [1, 1, 0, 1, 1, 1, 1, 1]     # element 2 fractured: 0-1 stays a pair
    mass = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0]
    lab, masses, sizes = outcome.fragments(8, pairs, intact, active, mass)
    assert lab.tolist() == [0, 0, -1, 1, 1, 2, 3, 1]
    assert masses.tolist() == [3.0, 152.0, 32.0, 64.0] and sizes.tolist() == [2, 3, 1, 1]
    lab, masses, _ = outcome.fragments(8, pairs, intact, active, mass, members=[3, 4, 5])
    assert lab.tolist() == [-1, -1, -1, 0, 0, 1, -1, -1] and masses.tolist() == [24.0, 32.0]
    lab, _, sizes = outcome.fragments(8, pairs, intact, active, mass)
    assert outcome.in_large_pieces(lab, sizes, 2).tolist() == [True, True, False, True, True, False, False, True]
    with pytest.raises(ValueError, match="one entry per spring"):
        outcome.fragments(8, pairs, intact[:3], active, mass)
    with pytest.raises(ValueError, match="spring ends must be element ids"):
        outcome.fragments(3, [[0, 5]], [1], [1, 1, 1], [1, 1, 1])


def _grid_wall(n=30, h=0.02, layers=2):
    """A wall in the x-z plane: n x n columns of `layers` elements (spacing h)."""
    i, k, j = np.meshgrid(np.arange(n), np.arange(n), np.arange(layers), indexing="ij")
    return np.stack([(i + 0.5) * h, j * h, (k + 0.5) * h], -1).reshape(-1, 3), i.ravel(), k.ravel()


def _rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def test_hole_area_of_a_removed_square():
    h, m = 0.02, 6
    pos, i, k = _grid_wall(h=h)
    radius = 0.75 * h    # > h / sqrt(2): the intact wall has no gaps
    assert outcome.hole_area(pos, pos, np.ones(len(pos), bool), radius)[0] == 0.0
    gone = (i >= 10) & (i < 10 + m) & (k >= 12) & (k < 12 + m)
    area, diam = outcome.hole_area(pos, pos, ~gone, radius)
    # the remaining elements' discs reach 0.06 h .. 0.25 h into the square from each side
    assert (m - 0.5) ** 2 * h * h <= area <= m * m * h * h
    assert diam == pytest.approx(np.sqrt(4 * area / np.pi))
    # a square one element smaller is told apart
    small = (i >= 10) & (i < 10 + m - 1) & (k >= 12) & (k < 12 + m - 1)
    assert outcome.hole_area(pos, pos, ~small, radius)[0] < (m - 0.5) ** 2 * h * h
    # the same wall turned and moved (plane from the positions): the same hole; the wall
    # pushed back along its normal after the impact: the same hole
    rot = _rotation([1, 2, 0.5], 0.7)
    moved = pos @ rot.T + [0.3, -1.0, 2.0]
    assert outcome.hole_area(moved, moved, ~gone, radius)[0] == pytest.approx(area, rel=0.02)
    pushed = pos + [0.0, 0.05, 0.0]
    assert outcome.hole_area(pos, pushed, ~gone, radius)[0] == pytest.approx(area, rel=1e-9)
    with pytest.raises(ValueError, match="radius must be > 0"):
        outcome.hole_area(pos, pos, ~gone, 0.0)
    with pytest.raises(ValueError, match="must describe the same elements"):
        outcome.hole_area(pos, pos[:-1], ~gone, radius)


def test_mean_velocity_is_mass_weighted():
    vel = np.array([[1.0, 0, 0], [0, 3.0, 0], [5.0, 5.0, 5.0]])
    assert outcome.mean_velocity(vel, [1.0, 3.0, 100.0], [0, 1]).tolist() == [0.25, 2.25, 0.0]
    assert outcome.mean_velocity(vel, [1.0, 1.0, 1.0], []).tolist() == [0.0, 0.0, 0.0]


def test_exit_velocity_is_taken_once_the_contact_is_over():
    assert outcome.exit_velocity([20.0, 20.0, 15.0, 12.0, 11.995, 11.0, 5.0], 20.0) == 11.995
    assert outcome.exit_velocity([20.0, 20.0, 20.0], 20.0) == 20.0          # no contact
    assert np.isnan(outcome.exit_velocity([20.0, 15.0, 10.0], 20.0))        # not over yet
    assert outcome.exit_velocity([20.0, -3.0, -3.001], 20.0) == -3.001      # bounced back
    with pytest.raises(ValueError, match="empty history"):
        outcome.exit_velocity([], 1.0)


def test_acceptance_passes_the_same_distribution_and_fails_a_shift():
    rng = np.random.default_rng(4)
    ref = rng.normal(100.0, 10.0, 10)
    assert outcome.scalar_row("x", ref, rng.normal(100.0, 10.0, 10)).passed
    assert not outcome.scalar_row("x", ref, rng.normal(130.0, 10.0, 10)).passed
    # no spread: 5 % of the mean is the tolerance; zero stays zero
    assert outcome.scalar_row("x", [100.0, 100.0], [104.0, 104.0]).passed
    assert not outcome.scalar_row("x", [100.0, 100.0], [106.0, 106.0]).passed
    assert outcome.scalar_row("x", [0.0, 0.0], [0.0]).passed and not outcome.scalar_row("x", [0.0, 0.0], [1.0]).passed
    with pytest.raises(ValueError, match="at least 2 reference runs"):
        outcome.scalar_row("x", [1.0], [1.0])
    # distributions pooled over runs: lognormal fragment masses, KS at 5 %
    same = [rng.lognormal(0.0, 1.0, 30) for _ in range(10)]
    again = [rng.lognormal(0.0, 1.0, 30) for _ in range(10)]
    bigger = [rng.lognormal(0.6, 1.0, 30) for _ in range(10)]
    assert outcome.distribution_row("m", same, again).passed
    assert not outcome.distribution_row("m", same, bigger).passed
    assert outcome.distribution_row("m", [[]], [[]]).passed and not outcome.distribution_row("m", [[1.0]], [[]]).passed
    runs = [dict({k: float(v) for k, v in zip(outcome.SCALAR_METRICS, rng.normal(50, 1, len(outcome.SCALAR_METRICS)))},
                 fragment_masses=list(rng.lognormal(0, 1, 20))) for _ in range(5)]
    rows = outcome.compare(runs, runs)
    assert len(rows) == len(outcome.SCALAR_METRICS) + 1 and all(r.passed for r in rows)
    assert f"{len(rows)}/{len(rows)} pass" in outcome.format_table(rows)


def _bench():
    return bench_outcome


def test_small_ensemble_judges_variants():
    """5 perturbed runs of the 128-element wall (0.1 s each): the fused sweep (bit-identical
    by design) passes every metric, an impactor 10 % faster fails, and the reference at
    half dt agrees in every metric except the dust mass (the same fractures, measured, but
    the dust of one follows the W_I of the substep that detects it, which overshoots the
    threshold by up to one substep's rise: the larger step, the smaller R_max and the more
    dust; on wall_ball's 10-run ensembles the dust mass agrees too: docs/sleeping.md)."""
    from destruction_sim.core import scene

    b = _bench()
    cfg = scene.load_scene_file(os.path.join(ROOT, "test", "e2e", "small_wall_ball.yaml"))
    kw = dict(runs=5, duration=0.1, dust_resolution=16)
    faster = b.Variant("faster", setup=lambda sim: sim.state.vel.__setitem__(
        sim.object_elements(b.impactor_of(cfg)), sim.state.vel[sim.object_elements(b.impactor_of(cfg))] * 1.1))
    res = b.judge(cfg, [b.VARIANTS["fused"], faster, b.VARIANTS["half_dt"]], **kw)
    ref = res["reference"]
    assert np.ptp([r["impactor_exit_velocity"] for r in ref]) > 0   # the runs are perturbed
    assert min(r["springs_broken"] for r in ref) > 20 and min(r["hole_area"] for r in ref) > 0
    v = res["variants"]
    assert v["fused"]["passed"]
    assert [r["springs_broken"] for r in v["fused"]["runs"]] == [r["springs_broken"] for r in ref]
    failed = {r.metric for r in v["faster"]["rows"] if not r.passed}
    assert "impactor_exit_velocity" in failed and not v["faster"]["passed"]
    half = {r.metric: r for r in v["half_dt"]["rows"]}
    assert all(r.passed for k, r in half.items() if k != "dust_mass"), \
        [dataclasses.asdict(r) for r in half.values() if not r.passed]


def test_small_ensemble_sleeping_keeps_the_outcome():
    """The suite's small version of issue 24's acceptance: 5 perturbed runs of the 128-element
    wall (0.2 s) with sleeping elements on pass every metric against the full integration
    (the 10-run ensembles of the paper's scenes: dsim bench --only outcome, and the note), and
    sleeping did engage (the wall started asleep and the ball woke it)."""
    from destruction_sim.core import scene

    b = _bench()
    cfg = scene.load_scene_file(os.path.join(ROOT, "test", "e2e", "small_wall_ball.yaml"))
    sims = []

    def on(sim):
        sim.sleep = True
        sims.append(sim)

    res = b.judge(cfg, [b.Variant("sleep", setup=on)], runs=5, duration=0.2, dust_resolution=16)
    v = res["variants"]["sleep"]
    assert v["passed"], [dataclasses.asdict(r) for r in v["rows"] if not r.passed]
    assert len(sims) == 5 and all(s.wakeups > 0 for s in sims)
