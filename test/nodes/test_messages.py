"""Core arrays -> our messages -> CDR -> back: what nodes send is what they meant."""
import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial import Delaunay

from destruction_sim.core.cells import compute_cells
from destruction_sim.messages import conversions as cv
from destruction_sim.nodes.edem_node import element_geometry_msg, validate_spawn
from destruction_sim.nodes.qos import markdown_table
from destruction_sim_msgs.msg import ElementGeometry
from destruction_sim_msgs.srv import SpawnImpactor
from builtin_interfaces.msg import Time


def box_mesh(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], float)
    t = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return v, t


def test_element_geometry_round_trip():
    rng = np.random.default_rng(3)
    c = rng.uniform(0.05, 0.95, (40, 3)) * [1.0, 1.0, 0.2]
    tri = Delaunay(c)
    edges = set()
    for s in tri.simplices:
        for i in range(4):
            for j in range(i + 1, 4):
                edges.add((min(s[i], s[j]), max(s[i], s[j])))
    springs = np.array(sorted(edges))
    v, t = box_mesh((0, 0, 0), (1, 1, 0.2))
    g = compute_cells(c, v, t, springs=springs, convex=True)
    n = len(c)
    msg = element_geometry_msg(g, np.zeros(n, int), np.full(n, 0.02), np.full(n, 0.1), c, ["wall"],
                               ["concrete"], springs, np.linalg.norm(c[springs[:, 0]] - c[springs[:, 1]], axis=1),
                               Time(sec=1))
    back = deserialize_message(serialize_message(msg), ElementGeometry)
    g2, sp2, radii, masses, oids = cv.geometry_from_msg(back)
    np.testing.assert_array_equal(sp2, springs)
    np.testing.assert_array_equal(g2.cell_face_offsets, g.cell_face_offsets)
    np.testing.assert_array_equal(g2.face_springs, g.face_springs)
    np.testing.assert_array_equal(g2.vertex_elements, g.vertex_elements)
    np.testing.assert_allclose(g2.vertex_relative, g.vertex_relative, atol=1e-6)
    np.testing.assert_allclose(g2.face_normals, g.face_normals, atol=1e-6)
    assert g2.face_count(5) == g.face_count(5)
    assert back.object_names == ["wall"] and back.spring_count == len(springs)


def test_truncated_geometry_message_is_refused_with_the_field_named():
    msg = ElementGeometry(element_count=3)
    cv.put(msg, "object_ids", np.zeros(3))
    cv.put(msg, "radii", np.zeros(2))
    with pytest.raises(cv.ConversionError, match="radii"):
        cv.geometry_from_msg(msg)


def spawn(**kw):
    r = SpawnImpactor.Request(shape=0, radius=0.1, mass=5.0)
    r.pose.orientation.w = 1.0
    r.pose.position.z = 0.5
    for k, v in kw.items():
        obj, attr = (r, k) if "." not in k else (eval("r." + k.rsplit(".", 1)[0]), k.rsplit(".", 1)[1])
        setattr(obj, attr, v)
    return r


@pytest.mark.parametrize("kw, why", [
    ({"linear_velocity.x": math.nan}, "linear_velocity is not finite"),
    ({"mass": 0.0}, "mass 0.0 kg"),
    ({"mass": -1.0}, "mass -1.0"),
    ({"radius": 1e9}, "radius"),
    ({"shape": 7}, "unknown shape 7"),
    ({"pose.position.x": 1e7}, "more than 1 km"),
    ({"linear_velocity.x": 1e5}, "exceeds max_impactor_speed"),
    ({"name": "../../etc"}, "name must be"),
])
def test_spawn_requests_are_validated_with_a_reason(kw, why):
    reason = validate_spawn(spawn(**kw), max_speed=500.0)
    assert reason is not None and why in reason


def test_a_sane_spawn_request_passes():
    assert validate_spawn(spawn(**{"linear_velocity.y": 12.0}), max_speed=500.0) is None


def test_readme_topic_table_is_the_code_table():
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    for line in markdown_table().splitlines():
        assert line in readme, f"README topic table is out of date: {line}"


def test_element_velocities_are_empty_unless_asked_for():
    """edem_node leaves ElementStates' velocity arrays empty by default (publish_velocities);
    the rest of the message, and the count check a consumer makes, do not depend on them."""
    from destruction_sim.core import packing, params
    from destruction_sim.core.edem.sim import EdemSim
    from destruction_sim.core.shapes import Box
    from destruction_sim.nodes.edem_node import states_msg, stamp_of
    from destruction_sim_msgs.msg import ElementStates

    shape = Box([0, 0, 0.1], [0.08, 0.04, 0.08])
    sim = EdemSim(dt=1 / 30000)
    sim.add_floor(0.0)
    sim.add_edem_object("wall", shape, packing.fill(shape, 30, 0.017, seed=2), params.make_material("concrete"))
    sim.velocities[:] = [0.0, 0.5, -0.25]
    n = sim.state.n_elements
    full, bare = (deserialize_message(serialize_message(states_msg(sim, 3, stamp_of(0.1), (1, 2), v)), ElementStates)
                  for v in (True, False))
    assert np.allclose(cv.get(full, "linear_velocities", (n, 3)), [0.0, 0.5, -0.25])
    assert len(full.angular_velocities) == 3 * n
    assert len(bare.linear_velocities) == 0 and len(bare.angular_velocities) == 0
    for f in ("ids", "object_ids", "positions", "orientations", "radii", "active"):
        assert np.array_equal(cv.get(bare, f), cv.get(full, f)), f
    assert (bare.frame, bare.count, bare.spring_breaks_in_frame, bare.fractures_in_frame) == (3, n, 1, 2)
    assert cv.check_count(bare, {"positions": 3, "orientations": 4, "active": 1}) == n


def test_frame_stamps_carry_into_the_next_second():
    """A frame's stamp from sim time summed substep by substep (417 a frame: 1.0 s comes out just
    below 1, 0.9999999999999999 as 25020 x dt) is the frame's time to the nanosecond, increasing; it went back to 0 s at
    t = 1 s once (two frames of one stamp in a bag)."""
    from destruction_sim.nodes.edem_node import stamp_of

    assert (stamp_of(0.99999999999).sec, stamp_of(0.99999999999).nanosec) == (1, 0)
    assert (stamp_of(2.5).sec, stamp_of(2.5).nanosec) == (2, 500_000_000)
    dt, t, prev = 1.0 / 60.0 / 417, 0.0, -1
    for k in range(1, 181):
        for _ in range(417):
            t += dt
        s = stamp_of(t)
        ns = s.sec * 10**9 + s.nanosec
        assert 0 <= s.nanosec < 10**9 and ns > prev and abs(ns - k * 1e9 / 60) <= 1, (k, s)
        prev = ns
