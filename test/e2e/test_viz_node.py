"""viz_node (issue 6): RViz2 / Foxglove messages of a live run and of a replayed bag.

One `dsim run --viz` of the small wall scene (module fixture) records /viz/elements
(MarkerArray), /viz/debris and /viz/dust (PointCloud2) next to the inputs they were made
from; every /viz message is checked against the recorded input of the same stamp: frame
ids, field names and offsets, debris count, dust cells above the threshold, triangles and
vertex positions of the eq. (8) mesh with the springs broken by that frame. A second check
plays the bag (inputs only) into a fresh viz_node with culling off and counts the
triangles against the geometry's own faces.
"""
import json
import os
import subprocess
import time

import numpy as np
import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns]
SCENE = ROOT / "test" / "e2e" / "small_wall_ball.yaml"   # 128 elements hit by a ball: breaks, fractures
FRAMES = 30
LIB = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
INPUTS = ["/edem/element_geometry", "/edem/element_states", "/edem/spring_breaks", "/debris/states",
          "/dust/grid"]      # what viz_node subscribes to (the player waits for a subscriber on each)


def _types():
    from destruction_sim_msgs.msg import DebrisStates, DustGrid, ElementGeometry, ElementStates, SpringBreaks
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import MarkerArray
    return {"/edem/element_geometry": ElementGeometry, "/edem/element_states": ElementStates,
            "/edem/spring_breaks": SpringBreaks, "/debris/states": DebrisStates, "/dust/grid": DustGrid,
            "/viz/elements": MarkerArray, "/viz/debris": PointCloud2, "/viz/dust": PointCloud2}


def read_bag(bag):
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    types = _types()
    out = {t: [] for t in types}
    for m in BagReader(bag).messages(topics=list(types)):
        out[m.topic].append(deserialize_message(m.data, types[m.topic]))
    return out


def stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from conftest import next_domain_id
    out = tmp_path_factory.mktemp("viz") / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    res = subprocess.run(netns_cmd([str(LIB / "dsim"), "run", str(SCENE), "--frames", str(FRAMES), "--viz",
                                    "--out", str(out)]), env=env, capture_output=True, text=True, timeout=300,
                         cwd=ROOT)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), read_bag(out / "bag")


def _geometry(msgs):
    from destruction_sim.messages import conversions as cv
    g, springs, *_ = cv.geometry_from_msg(msgs["/edem/element_geometry"][0])
    return g, springs


def _intact_at(msgs, n_springs, frame):
    from destruction_sim.messages import conversions as cv
    intact = np.ones(n_springs, bool)
    for b in msgs["/edem/spring_breaks"]:
        if b.frame <= frame:
            intact[np.asarray(cv.get(b, "springs"), np.int64)] = False
    return intact


def _triangles(arr):
    """(T, 3, 3) corners of every TRIANGLE_LIST marker of a MarkerArray (checked on the way)."""
    from visualization_msgs.msg import Marker
    assert arr.markers[0].action == Marker.DELETEALL and arr.markers[0].header.frame_id == "world"
    tris = []
    for m in arr.markers[1:]:
        assert m.header.frame_id == "world" and m.type == Marker.TRIANGLE_LIST and m.action == Marker.ADD
        assert len(m.points) % 3 == 0 and 0 < len(m.points) <= 3 * 20000
        assert m.pose.orientation.w == 1.0 and m.scale.x == 1.0 and m.color.a == 1.0
        tris.append(np.array([[p.x, p.y, p.z] for p in m.points]).reshape(-1, 3, 3))
    assert [m.id for m in arr.markers[1:]] == list(range(len(arr.markers) - 1))
    return np.concatenate(tris) if tris else np.zeros((0, 3, 3))


def test_the_run_records_what_viz_node_published_and_the_lockstep_ignores_it(live):
    out, s, msgs = live
    rep = s["viz"]
    assert rep is not None and s["failure"] is None
    for t in ("/viz/elements", "/viz/debris", "/viz/dust"):
        assert rep["published"][t] >= 1, rep
        assert s["messages_recorded"][t] == rep["published"][t] == len(msgs[t]), t
    # every state frame it received was shown or counted as dropped
    for t_in, t_out in (("/debris/states", "/viz/debris"), ("/dust/grid", "/viz/dust")):
        assert rep["received"][t_in] - rep["published"][t_out] == rep["frames_superseded"][t_in]
    launch = json.loads((out / "launch.json").read_text())
    consumers = next(a for a in launch["edem_node"] if a.startswith("consumers:="))
    assert "viz_node" in launch and "viz_node" not in consumers
    assert s["frames"] == FRAMES and s["messages_recorded"]["/edem/element_states"] == FRAMES + 1


def test_element_markers_are_the_eq8_mesh_of_their_frame(live):
    from destruction_sim.messages import conversions as cv
    from destruction_sim.render.markers import MeshState
    _, _, msgs = live
    g, springs = _geometry(msgs)
    mesh = MeshState(g, springs)
    states = {stamp_ns(m): m for m in msgs["/edem/element_states"]}
    broken_shown = False
    for arr in msgs["/viz/elements"]:
        st = states[stamp_ns(arr.markers[0])]
        n = st.count
        active = np.asarray(cv.get(st, "active"), bool)
        intact = _intact_at(msgs, len(springs), st.frame)
        broken_shown |= not intact.all()
        keep = mesh.visible_triangles(intact, active)
        tris = _triangles(arr)
        assert len(tris) == keep.sum() > 0
        assert keep.sum() < (active[mesh.tri_owner]).sum()          # interior faces culled
        v = mesh.vertex_positions(cv.get(st, "positions", (n, 3)), cv.get(st, "orientations", (n, 4)),
                                  intact, active)
        assert np.allclose(tris, v[mesh.tris[keep]], atol=1e-9)
    assert broken_shown, "no /viz/elements message after the first spring breaks"


def test_debris_cloud_has_one_point_per_debris(live):
    from sensor_msgs.msg import PointField
    from destruction_sim.messages import conversions as cv
    from destruction_sim.render.markers import read_cloud
    _, _, msgs = live
    debris = {stamp_ns(m): m for m in msgs["/debris/states"]}
    assert any(d.count for d in debris.values())
    for c in msgs["/viz/debris"]:
        assert c.header.frame_id == "world" and c.height == 1 and not c.is_bigendian
        assert [(f.name, f.offset, f.datatype, f.count) for f in c.fields] == \
            [(nm, 4 * i, PointField.FLOAT32, 1) for i, nm in enumerate(("x", "y", "z", "size", "rgb"))]
        assert c.point_step == 20 and c.row_step == 20 * c.width and len(c.data) == c.row_step
        d = debris[stamp_ns(c)]
        assert c.width == d.count
        p = read_cloud(c)
        pos = np.asarray(cv.get(d, "positions", (-1, 3)))
        assert np.array_equal(np.stack([p["x"], p["y"], p["z"]], axis=1), pos)
        assert np.array_equal(p["size"], np.asarray(cv.get(d, "sizes")))
    assert any(c.width for c in msgs["/viz/debris"])


def test_dust_cloud_is_the_cells_above_the_threshold(live):
    from sensor_msgs.msg import PointField
    from destruction_sim.core.dust.sim import decode
    from destruction_sim.messages import conversions as cv
    from destruction_sim.render.markers import read_cloud
    _, _, msgs = live
    grids = {stamp_ns(m): m for m in msgs["/dust/grid"]}
    for c in msgs["/viz/dust"]:
        assert c.header.frame_id == "world" and c.point_step == 16 and len(c.data) == 16 * c.width
        assert [(f.name, f.offset, f.datatype) for f in c.fields] == \
            [(nm, 4 * i, PointField.FLOAT32) for i, nm in enumerate(("x", "y", "z", "intensity"))]
        g = grids[stamp_ns(c)]
        dims = tuple(int(x) for x in g.dims)
        dens = decode(int(g.encoding), float(g.scale), cv.get(g, "data"), dims)
        assert c.width == int((dens > 1e-4).sum())
        p = read_cloud(c)
        assert np.all(p["intensity"] > 1e-4)
        assert np.isclose(p["intensity"].sum(), dens[dens > 1e-4].sum(), rtol=1e-5)
        lo = np.asarray(g.origin)
        hi = lo + np.asarray(dims) * g.cell_size
        xyz = np.stack([p["x"], p["y"], p["z"]], axis=1)
        assert np.all(xyz > lo) and np.all(xyz < hi)
    assert any(c.width for c in msgs["/viz/dust"])


def test_a_replayed_bag_gives_viz_messages_of_every_cell_face(live, tmp_path):
    """From a bag: the inputs played (at 1/4 speed) into a fresh viz_node (culling off, 20 Hz) give markers
    whose triangle count is that of the faces of the active elements, from the geometry."""
    from conftest import next_domain_id
    from destruction_sim.messages import conversions as cv
    out, _, msgs = live
    rec = tmp_path / "viz_bag"
    topics = "[" + ",".join(f"'{t}'" for t in INPUTS) + "]"
    script = (
        f'"{LIB / "viz_node"}" --ros-args -p cull_hidden_faces:=false -p rate_hz:=20.0 '
        f'-p report_file:={tmp_path / "viz.json"} > {tmp_path / "viz.log"} 2>&1 & V=$!; '
        f'"{LIB / "bag_recorder"}" --ros-args -p output:={rec} '
        f'-p "topics:=[\'/viz/elements\',\'/viz/debris\']" > {tmp_path / "rec.log"} 2>&1 & R=$!; '
        f'for i in $(seq 100); do grep -q "recording /viz/elements" {tmp_path / "rec.log"} && '
        f'grep -q "recording /viz/debris" {tmp_path / "rec.log"} && break; sleep 0.1; done; '
        f'"{LIB / "bag_player"}" --ros-args -p bag:={out / "bag"} -p rate:=0.25 -p "topics:={topics}" '
        f'-p wait_for_subscribers_s:=20.0 '
        f'> {tmp_path / "player.log"} 2>&1; sleep 1; kill -INT $V $R; wait $V $R')
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    t0 = time.monotonic()
    res = subprocess.run(netns_cmd(["bash", "-c", script]), env=env, capture_output=True, text=True, timeout=120)
    logs = "".join((tmp_path / f).read_text()[-1500:] for f in ("viz.log", "rec.log", "player.log"))
    assert res.returncode == 0, res.stderr[-2000:] + logs
    got = read_bag(rec)
    assert len(got["/viz/elements"]) >= 2, logs
    g, springs = _geometry(msgs)
    tri_per_cell = np.zeros(g.n_elements, np.int64)
    fo = np.asarray(g.face_vertex_offsets)
    cfo = np.asarray(g.cell_face_offsets)
    for e in range(g.n_elements):
        tri_per_cell[e] = sum(fo[f + 1] - fo[f] - 2 for f in range(cfo[e], cfo[e + 1]))
    states = {stamp_ns(m): m for m in msgs["/edem/element_states"]}
    for arr in got["/viz/elements"]:
        st = states[stamp_ns(arr.markers[0])]
        active = np.asarray(cv.get(st, "active"), bool)
        assert len(_triangles(arr)) == tri_per_cell[active].sum()
    debris = {stamp_ns(m): m.count for m in msgs["/debris/states"]}
    assert all(c.width == debris[stamp_ns(c)] for c in got["/viz/debris"])
    rep = json.loads((tmp_path / "viz.json").read_text())
    assert rep["published"]["/viz/elements"] == len(got["/viz/elements"])
    assert time.monotonic() - t0 < 60
