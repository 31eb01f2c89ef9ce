"""The measured critical step (core.edem.critical_dt) against closed forms (a bonded pair,
a chain), against the exact limit of the linearised update (small networks), and against
the simulation itself: a packed block just below the measured step stays bounded, just
above it blows up."""

import math
from pathlib import Path

import numpy as np
import pytest

from destruction_sim.core import packing, params
from destruction_sim.core.edem.critical_dt import (amplification_radius, critical_dt, discrete_dt_limit,
                                                    linearise, oscillator_dt_limit)
from destruction_sim.core.edem.sim import EdemSim
from destruction_sim.core.packing import PackResult
from destruction_sim.core.shapes import Box

R = 0.017


def _mat(**ov):
    return params.make_material("concrete", ov)


def _hand_built(pos, springs, mat=None, gravity=(0, 0, 0)):
    sim = EdemSim(dt=1e-5, gravity=gravity)
    sim.add_edem_object("o", Box([0, 0, 0], [0.1, 0.1, 0.1]),
                        PackResult(np.asarray(pos, float), np.asarray(springs).reshape(-1, 2), R, {}),
                        mat or _mat())
    return sim


def test_bonded_pair_is_the_oscillator_formula():
    mat = _mat()
    d = np.array([1.0, 2.0, 3.0])
    d *= 2 * R / np.linalg.norm(d)             # touching, along an arbitrary direction
    sim = _hand_built([[0, 0, 0], d], [[0, 1]], mat)
    m, inertia = sim.state.mass[0], sim.state.inertia[0]
    inv_mu = 2 * (1 / m + R * R / inertia)     # the pair's shear coordinate (sim.stability_limit, one spring)
    cs = critical_dt(sim)
    assert cs.proportional and cs.n_springs == 1 and cs.n_contacts == 0 and cs.n_dof == 12
    assert cs.omega_max == pytest.approx(math.sqrt(mat.k_p * inv_mu), rel=1e-10)
    assert cs.dt_undamped == pytest.approx(2 / math.sqrt(mat.k_p * inv_mu), rel=1e-10)
    assert cs.dt_crit == pytest.approx(oscillator_dt_limit(mat.k_p, mat.eta_p, inv_mu), rel=1e-10)
    exact = discrete_dt_limit(linearise(sim), 0.5 * cs.dt_crit, 2 * cs.dt_crit, rtol=1e-5)
    assert exact == pytest.approx(cs.dt_crit, rel=2e-5)
    # undamped: the damped figure falls back to 2 / omega
    cs0 = critical_dt(_hand_built([[0, 0, 0], d], [[0, 1]], _mat(eta_p=0.0)))
    assert cs0.dt_crit == pytest.approx(cs0.dt_undamped, rel=1e-12)


@pytest.mark.parametrize("n", [2, 7, 12])
def test_chain_matches_its_closed_form(n):
    # free chain along x, springs of rest length d: transverse translation and rotation
    # couple; the modes sin(j pi l / n) give lambda_j = k (4 sin^2(j pi / 2n) / m +
    # (d^2 / I) cos^2(j pi / 2n)), largest at j = 1 since d^2 / I = 10 / m > 4 / m
    mat = _mat()
    sim = _hand_built([[2 * R * i, 0, 0] for i in range(n)], [[i, i + 1] for i in range(n - 1)], mat)
    m, inertia = sim.state.mass[0], sim.state.inertia[0]
    x = math.pi / (2 * n)
    lam = mat.k_p * (4 * math.sin(x) ** 2 / m + (4 * R * R / inertia) * math.cos(x) ** 2)
    cs = critical_dt(sim)
    assert cs.omega_max ** 2 == pytest.approx(lam, rel=1e-9)
    assert cs.dt_crit == pytest.approx(oscillator_dt_limit(lam, mat.eta_p / mat.k_p * lam, 1.0), rel=1e-9)
    if n <= 7:   # (dense eigenvalues of the 12n x 12n update matrix)
        exact = discrete_dt_limit(linearise(sim), 0.5 * cs.dt_crit, 2 * cs.dt_crit, rtol=1e-4)
        assert exact == pytest.approx(cs.dt_crit, rel=2e-4)


@pytest.fixture(scope="module")
def block():
    shape = Box([0, 0, 0.3], [0.12, 0.06, 0.12])
    return shape, packing.fill(shape, 200, R, seed=11)


def test_small_block_on_the_floor_against_the_exact_limit():
    # 12 elements resting into the floor: floor contacts add tangential dashpots (damping
    # not proportional): dt_crit is then an estimate and dt_bound below the exact limit
    shape = Box([0, 0, 0.06], [0.04, 0.03, 0.04])
    pr = packing.fill(shape, 12, R, seed=5)
    sim = EdemSim(dt=1e-5, gravity=(0, 0, -9.81))
    sim.add_floor(float(pr.positions[:, 2].min()) - R + 2e-4)
    sim.add_edem_object("b", shape, pr, _mat())
    cs = critical_dt(sim)
    assert cs.n_contacts > 0 and not cs.proportional
    op = linearise(sim)
    exact = discrete_dt_limit(op, 0.5 * cs.dt_crit, 2 * cs.dt_crit, rtol=1e-3)
    assert cs.dt_bound <= exact * (1 + 1e-3)
    assert cs.dt_crit == pytest.approx(exact, rel=0.03)
    assert amplification_radius(op, 0.98 * exact) <= 1 + 1e-6 < amplification_radius(op, 1.02 * exact)


def _energy_history(block, factor, steps=3000, chunk=50, seed=0):
    """Mechanical energy every ``chunk`` substeps of the free block (no gravity) run at
    factor x its measured dt_crit, from small random velocities; stops once it has grown 1e8x."""
    shape, pr = block
    sim = EdemSim(dt=1e-5, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat(break_strain=10.0, break_angle=3.0, c_b=1e12))
    cs = critical_dt(sim)
    rng = np.random.default_rng(seed)
    sim.state.vel[:] = rng.normal(0, 1e-3, sim.state.vel.shape)
    sim.state.omega[:] = rng.normal(0, 1e-1, sim.state.omega.shape)
    # run past EdemSim's own (conservative) check, as the stability test of test_edem_physics
    sim.dt = factor * cs.dt_crit
    sim._dirty = False
    e = []
    try:
        for _ in range(steps // chunk):
            sim._run(chunk)
            en = sim.energy()
            e.append(en["kinetic"] + en["spring"] + en["contact"])
            if e[-1] > 1e8 * e[0]:
                break
    except FloatingPointError:
        e.append(np.inf)
    assert sim.springs_broken == 0
    return cs, np.array(e)


def test_packed_block_is_stable_just_below_and_unstable_just_above(block):
    cs, below = _energy_history(block, 0.99)
    assert cs.n_springs > 900 and cs.proportional   # no contact between unbonded elements at rest
    assert np.all(np.isfinite(below)) and below.max() <= 10 * below[0] and below[-1] <= below[0]
    _, above = _energy_history(block, 1.01)
    assert above[-1] > 1e8 * above[0]


def test_kinematic_and_fractured_elements_have_no_freedom():
    sim = _hand_built([[2 * R * i, 0, 0] for i in range(3)], [[0, 1], [1, 2]])
    sim.state.active[2] = 0          # left EDEM: its spring no longer acts
    sim.state.intact[1] = 0
    cs = critical_dt(sim)
    assert cs.n_dof == 12 and cs.n_springs == 1
    with pytest.raises(ValueError, match="modes must be >= 1"):
        critical_dt(sim, modes=0)


# ---------------------------------------------------------------- EdemSim's dt check uses it

def _wall_without_ball(**kw):
    from destruction_sim.core.scene import build, load_scene_file   # deferred: the module's other tests build by hand
    cfg = load_scene_file(Path(__file__).resolve().parents[2] / "config" / "wall_ball.yaml")
    cfg.objects = [o for o in cfg.objects if o.name == "wall"]
    cfg.sleep = False
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg, build


def _springs_broken_at(cfg, build, dt, steps=2000):
    """The wall at rest with 1 cm/s of noise, run at ``dt`` past the check: springs broken."""
    sim = build(cfg)
    sim.state.vel[:] += np.random.default_rng(0).normal(0, 0.01, sim.state.vel.shape)
    sim.dt = dt
    sim._dirty = False
    for _ in range(steps // 50):
        sim._run(50)
    return sim.springs_broken


def test_the_dt_check_uses_the_measured_step_where_the_pair_formula_is_above_it():
    # wall_ball's wall: the pair formula (the "bound" check) puts the limit 11 % above the
    # network's real critical step. Run there, the resting wall shakes itself apart; 3 %
    # below the measured step it stays intact. With safety 1 the measured check refuses that
    # dt, the pair formula would let it through.
    cfg, build = _wall_without_ball(stability_safety=1.0)
    sim = build(cfg)
    measured = critical_dt(sim).dt_bound
    pair, what = sim.stability_limit()
    assert "pore spring" in what and pair > 1.05 * measured
    assert sim.dt_limit == pytest.approx(measured, rel=1e-9)
    assert "measured critical step of the spring network" in sim.dt_limit_source
    assert _springs_broken_at(cfg, build, 0.97 * measured) == 0
    assert _springs_broken_at(cfg, build, pair, steps=1000) > 100
    cfg.dt = 0.5 * (measured + pair)
    with pytest.raises(ValueError, match=r"measured critical step of the spring network .* allows dt <="):
        build(cfg)
    cfg.stability_check = "bound"
    assert build(cfg).dt_limit == pytest.approx(pair, rel=1e-9)


def test_the_network_is_measured_again_only_for_a_new_bonded_object(block, monkeypatch, tmp_path):
    from destruction_sim.core.edem import critical_dt as cd
    monkeypatch.setenv("DSIM_CACHE_DIR", str(tmp_path))    # no measurement stored by another test
    calls = []
    real = cd.critical_dt
    monkeypatch.setattr(cd, "critical_dt", lambda s, *a, **k: calls.append(1) or real(s, *a, **k))
    shape, pr = block
    sim = EdemSim(dt=1e-5, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat())
    sim.advance_frame()
    assert len(calls) == 1
    sim.spawn_rigid_sphere([0, -0.5, 0.3], 0.05, mass=1.0, velocity=[0, 5, 0])   # contacts: pair formulas
    sim.advance_frame()
    assert len(calls) == 1
    sim.add_edem_object("second", Box([0, 0, 1.3], [0.12, 0.06, 0.12]), PackResult(
        pr.positions + [0, 0, 1.0], pr.springs, pr.radius, {}), _mat())
    sim.advance_frame()
    assert len(calls) == 2


def test_the_measurement_is_kept_on_disk_for_the_same_network_only(block, monkeypatch, tmp_path):
    """A second build of the same network reads the stored critical step (no eigsh); a
    different stiffness, or the cache off, measures again, and both give what a fresh
    measurement gives."""
    from destruction_sim.core.edem import critical_dt as cd
    monkeypatch.setenv("DSIM_CACHE_DIR", str(tmp_path))
    calls = []
    real = cd.critical_dt
    monkeypatch.setattr(cd, "critical_dt", lambda s, *a, **k: calls.append(1) or real(s, *a, **k))
    shape, pr = block

    def built(**ov):
        sim = EdemSim(dt=1e-5, gravity=(0, 0, 0))
        sim.add_edem_object("block", shape, pr, _mat(**ov))
        sim.advance_frame()
        return sim
    first, again = built(), built()
    assert len(calls) == 1 and again.dt_limit == first.dt_limit
    assert again.dt_limit == pytest.approx(0.6 * real(again).dt_bound, rel=1e-9)
    stiffer = built(k_p=4.0e5)
    assert len(calls) == 2 and stiffer._measured[1] < first._measured[1]
    assert stiffer._measured[1] == pytest.approx(real(stiffer).dt_bound, rel=1e-9)
    monkeypatch.setenv("DSIM_CACHE_DIR", "off")
    built()
    assert len(calls) == 3


def test_above_the_measured_size_the_pair_formulas_decide_and_say_so(block, monkeypatch):
    from destruction_sim.core.edem import sim as edem_sim
    monkeypatch.setattr(edem_sim, "MEASURE_MAX_ELEMENTS", 100)
    shape, pr = block
    sim = EdemSim(dt=1e-5, gravity=(0, 0, 0))
    sim.add_edem_object("block", shape, pr, _mat())
    sim.advance_frame()
    lim, what = sim.stability_limit()
    assert sim.dt_limit == pytest.approx(0.6 * lim) and "pore spring" in sim.dt_limit_source
    assert f"{len(pr.positions)} elements, more than the 100 measured" in sim.dt_limit_source
    with pytest.raises(ValueError, match="stability_check must be one of"):
        EdemSim(stability_check="exact")
