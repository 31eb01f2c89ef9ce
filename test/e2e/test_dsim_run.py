"""End to end: `dsim run` through the whole node graph in a private network namespace.

One recorded run (module fixture) of wall_ball serves several checks: the bag's per-topic
counts equal what every node says it published, every message deserializes with two
independent readers, the spring breaks in the bag add up to the core's count, the bag
replays into a subscriber that gets every message, and the summary holds what it must.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import ROOT, netns_cmd

pytestmark = [pytest.mark.ros, pytest.mark.netns, pytest.mark.slow]

FRAMES = int(os.environ.get("DSIM_E2E_FRAMES", "60"))


def dsim(args, domain, timeout=900, wrap=netns_cmd):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    exe = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
    return subprocess.run(wrap([str(exe)] + args), env=env, capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from conftest import next_domain_id
    out = tmp_path_factory.mktemp("wall_ball") / "run"
    res = dsim(["run", "wall_ball", "--frames", str(FRAMES), "--out", str(out)], next_domain_id())
    assert res.returncode == 0, f"dsim run failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return out, res


def summary(out):
    return json.loads((out / "summary.json").read_text())


def test_summary_has_every_field(run_dir):
    out, res = run_dir
    s = summary(out)
    for k in ("scene", "mode", "elements", "pore_springs_initial", "springs_broken", "elements_fractured",
              "debris_spawned", "dust_mass_injected", "frames", "sim_time_s", "wall_time_s", "messages_recorded"):
        assert k in s, k
    assert s["scene"] == "wall_ball" and s["mode"] == "offline" and s["frames"] == FRAMES
    assert s["elements"] >= 2048 and s["pore_springs_initial"] > 4 * 2048
    assert s["bag_finalized"] is True and s["failure"] is None
    assert abs(s["sim_time_s"] - FRAMES / 60.0) < 1e-6
    assert s["video_fps"] == 60.0 and s["slow_motion"] == 1.0          # run.mp4 at the simulated speed
    assert "frame" in res.stdout and "springs broken" in res.stdout          # progress was shown


def test_bag_counts_equal_what_the_nodes_published(run_dir):
    out, _ = run_dir
    s = summary(out)
    rec = s["messages_recorded"]
    published = {}
    for node, counts in s["published"].items():
        published.update({t: n for t, n in counts.items() if t != "/tf_static"})
    assert published, "no node reported its counts"
    for topic, n in published.items():
        assert rec.get(topic, 0) == n, f"{topic}: published {n}, recorded {rec.get(topic, 0)}"
    assert rec["/edem/element_states"] == FRAMES + 1          # frame 0 (initial state) .. FRAMES


def test_every_message_deserializes_with_rosbags_and_mcap_ros2(run_dir):
    out, _ = run_dir
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    store = get_typestore(Stores.ROS2_JAZZY)
    n_rosbags = 0
    with Reader(out / "bag") as r:
        add = {}
        for c in r.connections:
            add.update(get_types_from_msg(c.msgdef.data, c.msgtype) if c.msgdef.data else {})
        store.register(add)
        for conn, _t, raw in r.messages():
            store.deserialize_cdr(raw, conn.msgtype)
            n_rosbags += 1
    n_mcap = 0
    mcap_file = next((out / "bag").glob("*.mcap"))
    with open(mcap_file, "rb") as f:
        for _s, _c, _m, _decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n_mcap += 1
    assert n_rosbags == n_mcap == sum(summary(out)["messages_recorded"].values())


def test_spring_breaks_in_the_bag_equal_the_cores_count(run_dir):
    out, _ = run_dir
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    from destruction_sim_msgs.msg import ElementFractures, SpringBreaks
    breaks = fractures = 0
    for m in BagReader(out / "bag").messages(topics=["/edem/spring_breaks", "/edem/element_fractures"]):
        if m.topic == "/edem/spring_breaks":
            breaks += deserialize_message(m.data, SpringBreaks).count
        else:
            fractures += deserialize_message(m.data, ElementFractures).count
    s = summary(out)
    assert breaks == s["springs_broken"] > 0
    assert fractures == s["elements_fractured"]


def test_bag_replays_into_a_subscriber_that_gets_every_message(run_dir):
    out, _ = run_dir
    from conftest import next_domain_id
    n_states = summary(out)["messages_recorded"]["/edem/element_states"]
    sub = Path(__file__).with_name("count_sub.py")
    player = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "bag_player"
    script = (f'"{sys.executable}" "{sub}" /edem/element_states destruction_sim_msgs/msg/ElementStates {n_states} 60 & '
              f'S=$!; sleep 1; "{player}" --ros-args -p bag:={out / "bag"} -p rate:=5.0 '
              f'-p wait_for_subscribers_s:=20.0 -p "topics:=[\'/edem/element_states\']" > /dev/null; wait $S')
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    res = subprocess.run(netns_cmd(["bash", "-c", script]), env=env, capture_output=True, text=True, timeout=180)
    assert f"RECEIVED {n_states}" in res.stdout, res.stdout + res.stderr[-2000:]


def test_two_offline_runs_give_the_same_messages(run_dir, tmp_path):
    """Same seeded scene twice: every topic carries the same bytes in the same order.

    (Only receive times, which are not in the messages, may differ; per-topic order is
    what DDS guarantees, so that is what is compared.)"""
    from conftest import next_domain_id
    from destruction_sim.bag.reader import BagReader
    out1, _ = run_dir
    frames = min(FRAMES, 20)
    out2 = tmp_path / "again"
    res = dsim(["run", "wall_ball", "--frames", str(frames), "--out", str(out2)], next_domain_id())
    assert res.returncode == 0, res.stderr[-3000:]

    def per_topic(out, last_frame):
        from rclpy.serialization import deserialize_message
        seqs = {}
        for m in BagReader(out / "bag").messages():
            seqs.setdefault(m.topic, []).append(m.data)
        return seqs
    a, b = per_topic(out1, frames), per_topic(out2, frames)
    assert set(a) == set(b)
    for topic in b:
        n = len(b[topic])
        if topic in ("/edem/element_geometry", "/tf_static"):
            assert a[topic] == b[topic], topic
            continue
        assert a[topic][:n] == b[topic], f"{topic} differs between two runs of the same seeded scene"


def test_replayed_fractures_give_the_same_debris_and_dust(run_dir, tmp_path):
    """The recorded fracture stream, replayed into debris_node and dust_node, gives the same
    debris count and dust mass as the live run and as the cores fed in-process."""
    import numpy as np
    from conftest import next_domain_id
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.core.debris.sim import DebrisSim
    from destruction_sim.messages import conversions as cv
    from destruction_sim_msgs.msg import ElementFractures, ElementGeometry
    out, _ = run_dir
    live = summary(out)
    lib = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
    rep = tmp_path
    topics = "['/edem/element_geometry','/edem/element_fractures','/edem/element_states','/clock']"
    script = (f'"{lib / "debris_node"}" --ros-args -p use_sim_time:=true -p report_file:={rep / "debris.json"} '
              f'> {rep / "debris.log"} 2>&1 & D=$!; '
              f'"{lib / "dust_node"}" --ros-args -p use_sim_time:=true -p report_file:={rep / "dust.json"} '
              f'> {rep / "dust.log"} 2>&1 & U=$!; sleep 2; '
              f'"{lib / "bag_player"}" --ros-args -p bag:={out / "bag"} -p rate:=2.0 '
              f'-p "lockstep_consumers:=[\'/debris_node\',\'/dust_node\']" '
              f'-p "topics:={topics}" > {rep / "player.log"} 2>&1; sleep 2; kill -INT $D $U; wait $D $U')
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()))
    res = subprocess.run(netns_cmd(["bash", "-c", script]), env=env, capture_output=True, text=True, timeout=300)
    d = json.loads((rep / "debris.json").read_text())
    u = json.loads((rep / "dust.json").read_text())
    assert d["frames"] == live["frames"] + 1, (rep / "debris.log").read_text()[-2000:]
    assert d["debris_spawned"] == live["debris_spawned"] > 0
    # in-process: the same core on the same recorded messages
    geom = fr = None
    sim = DebrisSim()
    dust = 0.0
    for m in BagReader(out / "bag").messages(topics=["/edem/element_geometry", "/edem/element_fractures"]):
        if m.topic == "/edem/element_geometry":
            geom, _s, radii, masses, _o = cv.geometry_from_msg(deserialize_message(m.data, ElementGeometry))
            density = masses / (4.0 / 3.0 * np.pi * radii ** 3)
            continue
        f = deserialize_message(m.data, ElementFractures)
        el = np.array(cv.get(f, "elements"), dtype=np.int64)
        src = sim.spawn_from_fractures(el, cv.get(f, "positions", (-1, 3)), cv.get(f, "velocities", (-1, 3)),
                                       cv.get(f, "masses"), cv.get(f, "r_max"), cv.get(f, "r_dust"),
                                       cv.get(f, "gs_modulus"), cells=geom,
                                       orientations=cv.get(f, "orientations", (-1, 4)), density=density[el])
        dust += float(np.sum(src.masses))
    assert sim.spawned_total == d["debris_spawned"]
    assert dust == pytest.approx(d["dust_mass_emitted"], rel=1e-12)
    assert u["dust_mass_injected"] == pytest.approx(dust, rel=1e-6)      # float32 on the wire
    assert u["dust_mass_injected"] == pytest.approx(live["dust_mass_injected"], rel=1e-12)


def test_dsim_render_redraws_the_recorded_images_from_the_bag_alone(run_dir, tmp_path):
    """`dsim render BAG`: the scene stored in the bag, the node's drawing code, the same pixels."""
    out, _ = run_dir
    rr = tmp_path / "rerender"
    res = dsim(["render", str(out / "bag"), "--out", str(rr), "--compare", "--png-every", "30"], 0,
               wrap=lambda c: c)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    st = json.loads((rr / "render.json").read_text())
    assert st["recorded_images"] == summary(out)["messages_recorded"]["/render/image/compressed"] > 0
    assert st["compared_with"] == "/render/image/compressed"
    assert st["compared"] == st["recorded_images"] == st["frames_drawn"] and st["mismatched"] == 0
    assert (rr / "render.mp4").stat().st_size > 0 and (rr / "contact_sheet.png").is_file()
    assert len(list((rr / "frames").glob("*.png"))) == -(-st["frames_drawn"] // 30)


def test_dsim_render_of_a_bag_without_a_scene_says_what_to_give(tmp_path):
    sample = ROOT / "bags" / "samples" / "wall_ball_3frames"
    res = dsim(["render", str(sample), "--out", str(tmp_path / "rr")], 0, wrap=lambda c: c)
    assert res.returncode == 2
    assert "no scene stored in the bag" in res.stderr and "--scene" in res.stderr
