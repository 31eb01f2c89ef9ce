"""debris_node and pipeline.InProcess share one coupling: the same fractures, as an
ElementFractures message or as the EDEM core's events, make the same debris and dust."""
import numpy as np

from destruction_sim_msgs.msg import ElementFractures

from destruction_sim.core.cells import compute_cells
from destruction_sim.core.coupling import Fractures, couple_fractures, element_densities
from destruction_sim.core.debris import DebrisSim
from destruction_sim.messages import conversions as cv
from destruction_sim.nodes.debris_node import fractures_from_msg


def test_message_batch_gives_the_core_batch_debris():
    rng = np.random.default_rng(5)
    c = rng.uniform(0.1, 0.9, (30, 3))
    v = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    t = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    cells = compute_cells(c, v, t)
    k = 9
    q = rng.normal(size=(k, 4))
    # values a float32 message field holds exactly, so the two paths see the same numbers
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    el = rng.choice(30, k, replace=False).astype(np.int64)
    core = Fractures(el, f32(c[el]), f32(rng.normal(size=(k, 3))), f32(rng.uniform(0.01, 0.1, k)),
                     f32(np.full(k, 3e-3)), f32(np.full(k, 1e-6)), f32(np.full(k, 0.6)),
                     f32(q / np.linalg.norm(q, axis=1)[:, None]))
    m = ElementFractures(count=k)
    for field, a in (("elements", core.element), ("positions", core.position), ("velocities", core.velocity),
                     ("masses", core.mass), ("r_max", core.r_max), ("r_dust", core.r_dust),
                     ("gs_modulus", core.gs_modulus), ("orientations", core.orientation)):
        cv.put(m, field, a)
    rho = element_densities(np.full(30, 0.05), np.full(30, 0.02))
    a, b = DebrisSim(), DebrisSim()
    sa = couple_fractures(a, core, cells, rho)
    sb = couple_fractures(b, fractures_from_msg(m), cells, rho)
    assert a.state.n == b.state.n > 0
    for name in ("positions", "velocities", "sizes", "masses", "angular_velocities", "drag_linear"):
        assert np.array_equal(getattr(a.state, name), getattr(b.state, name)), name
    assert np.array_equal(sa.masses, sb.masses)
