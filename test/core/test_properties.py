"""Property-based tests (hypothesis) of the cores' inputs: whatever numbers arrive (from
a message, a scene file, another program), a core either refuses them with a ValueError
that names the argument, or accepts them and keeps its invariants (mass bookkeeping,
finite state). Never another exception, never a NaN inside."""
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from destruction_sim.core.cells import compute_cells
from destruction_sim.core.debris import DebrisSim
from destruction_sim.core.dust import DustParams, DustSim, Grid
from destruction_sim.core.edem.sim import EdemSim

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                     st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e-300, -1.0, 1.0]))
sane = st.floats(-2.0, 2.0)


def _box_cells():
    rng = np.random.default_rng(7)
    v = np.array([[x, y, z] for z in (0, 0.2) for y in (0, 1) for x in (0, 1)], float)
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return compute_cells(rng.uniform((0.05, 0.05, 0.05), (0.95, 0.95, 0.15), (40, 3)), v, t)


CELLS = _box_cells()


@st.composite
def fractures(draw):
    k = draw(st.integers(0, 5))
    vals = lambda n: draw(st.lists(anything, min_size=n, max_size=n))  # noqa: E731
    el = draw(st.lists(st.integers(-2, 45), min_size=k, max_size=k))
    kw = dict(elements=el, positions=np.reshape(vals(3 * k), (k, 3)), velocities=np.reshape(vals(3 * k), (k, 3)),
              masses=vals(k), r_max=vals(k), r_dust=draw(anything), gs_modulus=draw(anything))
    if draw(st.booleans()):
        kw["positions"] = np.reshape(vals(2 * k), (k, 2)) if k else np.zeros((1, 3))   # wrong shape
    return kw


@SETTINGS
@given(fractures())
def test_debris_spawn_refuses_or_conserves_mass(kw):
    sim = DebrisSim()
    try:
        dust = sim.spawn_from_fractures(cells=CELLS, **kw)
    except ValueError as e:
        assert str(e).split(":")[0] in ("fracture elements", "fracture positions", "fracture velocities",
                                        "fracture masses", "fracture r_max", "fracture r_dust",
                                        "fracture gs_modulus"), str(e)
        assert sim.state.n == 0                            # nothing half-spawned
        return
    m = np.asarray(kw["masses"], float)
    assert sim.mass_spawned + dust.masses.sum() == pytest.approx(m.sum(), rel=1e-12, abs=1e-300)
    s = sim.state
    for a in (s.positions, s.velocities, s.sizes, s.masses):
        assert np.isfinite(a).all()


@SETTINGS
@given(st.integers(0, 4), st.data())
def test_dust_sources_refuse_or_add_exactly_their_mass(k, data):
    sim = DustSim(Grid(origin=(0.0, 0.0, 0.0), cell_size=0.125, dims=(8, 8, 8)),
                  DustParams(boundary="closed", detail=False))
    pos = np.array(data.draw(st.lists(st.one_of(anything, st.floats(-5, 5)), min_size=3 * k, max_size=3 * k)))
    vel = np.array(data.draw(st.lists(anything, min_size=3 * k, max_size=3 * k)))
    m = np.array(data.draw(st.lists(anything, min_size=k, max_size=k)))
    before = sim.density.sum()
    try:
        sim.add_sources(pos.reshape(k, 3), vel.reshape(k, 3), m)
    except ValueError as e:
        assert str(e).startswith(("dust source masses", "dust source positions", "dust source velocities")), str(e)
        assert sim.density.sum() == before                 # refused as a whole
        return
    cell_vol = 0.125 ** 3
    # the grid is float32: its sum keeps ~7 digits
    assert float(sim.density.astype(np.float64).sum()) * cell_vol == pytest.approx(before * cell_vol + m.sum(),
                                                                                  rel=1e-6, abs=1e-30)
    sim.step(1 / 60)
    assert np.isfinite(sim.density).all() and np.isfinite(sim.u).all()


huge = st.one_of(anything, st.floats(-1e308, 1e308), st.sampled_from([1.77e308, -1e300, 1e20, 1.0e4, 1.0e6]))


@SETTINGS
@given(center=st.lists(huge, min_size=3, max_size=3), radius=anything,
       velocity=st.lists(huge, min_size=3, max_size=3), omega=st.lists(huge, min_size=3, max_size=3),
       mass=st.one_of(st.none(), huge))
# the case Hypothesis found accepted, the state then overflowing in the first frame
@example(center=[1.77e308, 0.0, 0.0], radius=1.0, velocity=[1.77e308, 0.0, 0.0], omega=[0.0, 0.0, 0.0], mass=None)
@example(center=[1.0e6, 0.0, 0.0], radius=1.0e3, velocity=[1.0e4, 0.0, 0.0], omega=[1.0e3, 0.0, 0.0], mass=1.0e15)
@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_rigid_spawn_refuses_or_is_finite(kind, center, radius, velocity, omega, mass):
    # refused with an error naming the field (non-finite, or beyond sim.MAX_RIGID_*), or
    # accepted and finite after a frame; the largest accepted magnitudes (second example)
    # are accepted
    sim = EdemSim(dt=1 / 30000)
    try:
        if kind == "sphere":
            sim.spawn_rigid_sphere(center, radius, mass=mass, velocity=velocity, angular_velocity=omega)
        else:
            sim.spawn_rigid_box(center, [radius, 0.5 * radius, 0.1], mass=mass, velocity=velocity,
                                angular_velocity=omega)
    except ValueError as e:
        assert any(w in str(e) for w in ("center", "radius", "half_extents", "velocity", "mass", "density")), str(e)
        assert sim.state.n_elements == 0                   # nothing half-spawned
        assert center != [1.0e6, 0.0, 0.0] or mass != 1.0e15, str(e)
        return
    s = sim.state
    assert np.isfinite(s.pos).all() and np.isfinite(s.vel).all() and (s.radius > 0).all() and (s.mass > 0).all()
    assert (s.inertia > 0).all() and np.isfinite(s.inertia).all() and (s.large_inertia > 0).all()
    sim.advance_frame()
    assert np.isfinite(s.pos).all() and np.isfinite(s.vel).all() and np.isfinite(s.quat).all()
    assert np.isfinite(s.omega).all()
