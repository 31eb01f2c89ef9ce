"""RViz/Foxglove messages (MarkerArray, PointCloud2), PNG, contact sheet and MP4."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from render_scenes import wall  # noqa: E402

from destruction_sim.render import video  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return wall(n=24, seed=2)


def test_element_markers_are_the_eq8_triangles(scene):
    pytest.importorskip("visualization_msgs.msg")
    from visualization_msgs.msg import Marker
    from destruction_sim.render.markers import MeshState, element_markers

    g, sp = scene
    ms = MeshState(g, sp)
    q = np.tile([0, 0, 0, 1.0], (g.n_elements, 1))
    act = np.ones(g.n_elements, bool)
    act[0] = False
    arr = element_markers(ms, g.centres, q, active=act, max_triangles=100)
    assert arr.markers[0].action == Marker.DELETEALL
    tri = [m for m in arr.markers[1:]]
    assert all(m.type == Marker.TRIANGLE_LIST and m.header.frame_id == "world" for m in tri)
    assert all(len(m.points) <= 300 and len(m.points) % 3 == 0 for m in tri)
    pts = np.array([[p.x, p.y, p.z] for m in tri for p in m.points])
    n_tri = int((act[ms.tri_owner]).sum())
    assert len(pts) == 3 * n_tri
    # at rest every marker vertex is a cell vertex, and the cells of element 0 are absent
    wv = g.world_vertices()
    keep = ms.tris[act[ms.tri_owner]].reshape(-1)
    assert np.allclose(pts, wv[keep], atol=1e-9)
    # a moved element moves its own vertices (owner weight 1, eq. 8 average with neighbours)
    p = g.centres.copy()
    p[5] += [0, 0.01, 0]
    moved = ms.vertex_positions(p, q)
    own5 = ms.owners == 5
    assert np.all(moved[own5, 1] > wv[own5, 1])
    assert np.allclose(moved[ms.owners != 5][~np.any(ms.elems[ms.owners != 5] == 5, axis=1)],
                       wv[ms.owners != 5][~np.any(ms.elems[ms.owners != 5] == 5, axis=1)])


def _roundtrip(msg):
    from rclpy.serialization import deserialize_message, serialize_message
    return deserialize_message(serialize_message(msg), type(msg))


def _broken_state(g, sp):
    rng = np.random.default_rng(4)
    p = g.centres + rng.normal(0, 1e-3, g.centres.shape)
    q = np.tile([0, 0, 0, 1.0], (g.n_elements, 1))
    intact = np.ones(len(sp), bool)
    intact[::4] = False
    act = np.ones(g.n_elements, bool)
    act[[3, 11]] = False
    return p, q, intact, act


@pytest.mark.parametrize("cull", [False, True])
def test_cdr_marker_array_is_the_message_rclpy_would_send(scene, cull):
    """element_markers_cdr (numpy CDR, for Publisher.publish(bytes)) decodes to the message
    element_markers builds, chunking, stamp and frame id included."""
    pytest.importorskip("visualization_msgs.msg")
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray
    from destruction_sim.render.markers import MeshState, element_markers, element_markers_cdr

    g, sp = scene
    ms = MeshState(g, sp)
    p, q, intact, act = _broken_state(g, sp)
    st = Time(sec=3, nanosec=16_666_667)
    kw = dict(stamp=st, max_triangles=97, cull=cull, frame_id="world")
    data, ntri = element_markers_cdr(ms, p, q, intact, act, **kw)
    slow = _roundtrip(element_markers(ms, p, q, intact, act, **kw))
    fast = deserialize_message(data, MarkerArray)
    assert fast == slow
    assert ntri == sum(len(m.points) for m in fast.markers[1:]) // 3 > 0
    assert len(fast.markers) == 1 + -(-ntri // 97)
    empty, n0 = element_markers_cdr(ms, p, q, intact, np.zeros(g.n_elements, bool))
    assert n0 == 0 and len(deserialize_message(empty, MarkerArray).markers) == 1      # DELETEALL only


def test_visible_triangles_are_the_renderers_culled_set(scene):
    """MeshState.visible_triangles (CPU, no GL) keeps exactly the triangles the renderer draws by
    the exact rule (seal_tolerance_px 0: the tolerance rule judges the vertices as drawn)."""
    moderngl = pytest.importorskip("moderngl")
    from destruction_sim.render.markers import MeshState
    from destruction_sim.render.renderer import Renderer, RenderParams
    try:
        ctx = moderngl.create_standalone_context(backend="egl")
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no EGL context: {e}")
    g, sp = scene
    ms = MeshState(g, sp)
    p, q, intact, act = _broken_state(g, sp)
    r = Renderer(64, 48, params=RenderParams(seal_tolerance_px=0.0), ctx=ctx)
    try:
        r.set_geometry(g, sp)
        for i, a in ((np.ones(len(sp), bool), np.ones(g.n_elements, bool)), (intact, act)):
            r.render(p, q, active=a, springs_intact=i)
            sealed = ms.sealed_triangles(i, a)
            assert (~sealed).sum() == r.n_drawn_triangles
            keep = ms.visible_triangles(i, a)
            assert np.array_equal(keep, ~sealed & a[ms.tri_owner])
            assert 0 < keep.sum() < a[ms.tri_owner].sum()
        assert ms.visible_triangles(intact, act) is ms.visible_triangles(intact.copy(), act.copy())   # cached
    finally:
        r.release()
        ctx.release()


def test_debris_and_dust_clouds():
    pytest.importorskip("sensor_msgs.msg")
    from destruction_sim.render.markers import debris_cloud, dust_cloud, read_cloud

    pos = np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]])
    msg = debris_cloud(pos, [0.01, 0.02], colors=[[1, 0, 0], [0, 0.5, 1]])
    assert [f.name for f in msg.fields] == ["x", "y", "z", "size", "rgb"]
    assert msg.point_step == 20 and msg.width == 2 and len(msg.data) == 40
    c = read_cloud(msg)
    assert np.allclose(c["x"], [0.1, 1.0]) and np.allclose(c["size"], [0.01, 0.02])
    rgb = c["rgb"].view(np.uint32)
    assert rgb[0] == 0xFF0000 and rgb[1] == (128 << 8 | 255)
    rho = np.zeros((4, 5, 6), np.float32)
    rho[1, 2, 3] = 0.5
    rho[3, 0, 5] = 2e-6
    m = dust_cloud(rho, origin=(1.0, 0.0, 0.0), cell_size=0.1, threshold=1e-5)
    d = read_cloud(m)
    assert m.width == 1 and np.allclose([d["x"][0], d["y"][0], d["z"][0]], [1.15, 0.25, 0.35])
    assert np.isclose(d["intensity"][0], 0.5)
    # flat x-fastest input gives the same cloud
    m2 = dust_cloud(rho.transpose(2, 1, 0).ravel(), (1.0, 0.0, 0.0), 0.1, 1e-5, dims=(4, 5, 6))
    assert bytes(m2.data) == bytes(m.data)


def test_png_roundtrip_and_contact_sheet(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)
    p = video.write_png(tmp_path / "a.png", img)
    assert np.array_equal(video.read_png(p), img)
    sheet = video.contact_sheet([img] * 5, columns=3, gap=2)
    assert sheet.shape == (2 * 17 + 3 * 2, 3 * 23 + 4 * 2, 3)
    assert np.array_equal(sheet[2:19, 2:25], img)
    assert list(video.key_frame_indices(10, 4)) == [0, 3, 6, 9]


@pytest.mark.skipif(shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None, reason="no ffmpeg")
def test_mp4_has_every_frame(tmp_path):
    out = tmp_path / "v.mp4"
    with video.VideoWriter(out, fps=10) as vw:
        for k in range(7):
            img = np.zeros((45, 81, 3), np.uint8)   # odd sizes get padded to even
            img[:, k * 10:(k + 1) * 10] = 255
            vw.write(img)
    r = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
                        "-show_entries", "stream=nb_read_frames,width,height", "-of", "csv=p=0", str(out)],
                       capture_output=True, text=True, check=True)
    w, h, n = r.stdout.strip().split(",")
    assert (int(w), int(h), int(n)) == (82, 46, 7)


@pytest.mark.skipif(shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None, reason="no ffmpeg")
def test_mp4_plays_at_the_given_rate_with_its_metadata(tmp_path):
    from destruction_sim.nodes.render_node import video_metadata
    out = tmp_path / "v.mp4"
    # 30 frames of a 60 Hz simulation shown 2x slowed: 30 fps, 1 s of video for 0.5 s simulated
    with video.VideoWriter(out, fps=60 / 2.0, metadata=video_metadata(2.0, 60.0, 1, 30.0)) as vw:
        for k in range(30):
            vw.write(np.full((36, 64, 3), 8 * k, np.uint8))
    r = subprocess.run(["ffprobe", "-v", "error", "-show_entries", "format=duration:format_tags:stream=r_frame_rate",
                        "-of", "json", str(out)], capture_output=True, text=True, check=True)
    info = json.loads(r.stdout)
    assert info["streams"][0]["r_frame_rate"] == "30/1"
    assert abs(float(info["format"]["duration"]) - 1.0) < 1e-6
    tags = info["format"]["tags"]
    assert tags["slow_motion"] == "2" and "1 s simulated = 2 s of video" in tags["comment"]
    with pytest.raises(ValueError, match="fps"):
        video.VideoWriter(tmp_path / "w.mp4", fps=0.0)
