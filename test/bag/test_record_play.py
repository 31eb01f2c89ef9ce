"""bag_recorder and bag_player as processes, each test in its own network namespace.

Every process of a test runs inside one ``unshare -n`` namespace with only ``lo`` up
(DDS cannot leave it) and the test's own ROS_DOMAIN_ID (100-130 are this file's).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from destruction_sim.bag.reader import BagReader
from destruction_sim.bag.rosbag2 import BagTruncatedError
from destruction_sim.bag.writer import BagWriter

pytestmark = [pytest.mark.ros, pytest.mark.netns]

ROOT = Path(__file__).resolve().parents[2]


def _netns_ok() -> bool:
    try:
        return subprocess.run(["unshare", "-n", "--", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


if not _netns_ok():
    pytest.skip("needs unshare -n (a private network namespace)", allow_module_level=True)


def run_netns(script: str, domain: int, cwd: Path, timeout: float = 90) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               PY=sys.executable, PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    cmd = ["unshare", "-n", "--", "bash", "-c",
           "ip link set lo up && exec bash -euo pipefail -c \"$0\"", script]
    p = subprocess.run(cmd, env=env, cwd=cwd, timeout=timeout, capture_output=True, text=True)
    if p.returncode != 0:
        raise AssertionError(f"netns script failed ({p.returncode}):\nSTDOUT:\n{p.stdout}\n"
                             f"STDERR:\n{p.stderr[-6000:]}")
    return p


def _slope(bag_ns: list[int], wall_s: list[float]) -> float:
    """d(wall time)/d(bag time): 1/rate when timing is kept. Theil-Sen (the median of the
    pairwise slopes), robust to the bursts a process makes when it waits for a core
    (2 cores, several processes). A player that ignores the rate (1) or does not pace (~0)
    fails."""
    xs = [(t - bag_ns[0]) / 1e9 for t in bag_ns]
    ys = wall_s
    slopes = sorted((ys[j] - ys[i]) / (xs[j] - xs[i]) for i in range(len(xs)) for j in range(i + 1, len(xs))
                    if xs[j] > xs[i])
    return slopes[len(slopes) // 2]


def _player_timing(path: Path, topic: str) -> tuple[list[int], list[float]]:
    """bag_player's timing_file for one topic: (log times in ns, publish wall times in s).

    Pacing is judged here, where the player decides it. Subscriber arrival times were
    used before and flaked under a loaded suite (slopes 0.197-0.23 for 1/3): the
    subscriber's process bunches arrivals whenever it waits for a core, which says nothing
    about the player."""
    lines = path.read_text().splitlines()
    assert lines[0] == "topic,log_time_ns,wall_ns", lines[:1]
    rows = [ln.split(",") for ln in lines[1:]]
    return ([int(r[1]) for r in rows if r[0] == topic],
            [int(r[2]) / 1e9 for r in rows if r[0] == topic])


def _check_pacing(timing: Path, topic: str, bag_ns: list[int], rate: float,
                  arrivals: list[float]) -> None:
    """The player published ``topic``'s messages at the recorded times over ``rate``, and
    each arrival at the subscriber (the same CLOCK_MONOTONIC) came after its publish."""
    log_ns, wall = _player_timing(timing, topic)
    assert log_ns == bag_ns
    slope = _slope(log_ns, wall)
    assert 1 / rate * 0.75 < slope < 1 / rate * 1.25, slope
    assert len(arrivals) == len(wall)
    early = [k for k, (a, w) in enumerate(zip(arrivals, wall)) if a < w]
    assert not early, f"arrived before publish: {early[:5]}"


def _json_lines(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("{"):
            out.append(json.loads(line))
    return out


PUBLISHER = textwrap.dedent("""
    import json, sys, time, rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy, HistoryPolicy
    from std_msgs.msg import String
    from geometry_msgs.msg import PoseStamped
    rclpy.init()
    n = rclpy.create_node("test_publisher")
    latched = n.create_publisher(String, "/static", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data="static geometry"))       # before anyone listens
    chat = n.create_publisher(String, "/chatter", QoSProfile(
        history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    pose = n.create_publisher(PoseStamped, "/pose", QoSProfile(
        depth=50, reliability=ReliabilityPolicy.RELIABLE))
    t0 = time.time()
    while (chat.get_subscription_count() < 1 or pose.get_subscription_count() < 1) \\
            and time.time() - t0 < 30:
        time.sleep(0.02)
    N = int(sys.argv[1])
    for i in range(N):
        chat.publish(String(data=f"msg {i}"))
        if i % 3 == 0:
            p = PoseStamped()
            p.header.frame_id = "world"
            p.pose.position.x = float(i)
            pose.publish(p)
        time.sleep(0.002)
    for pub in (chat, pose, latched):
        pub.wait_for_all_acked(Duration(seconds=10))
    print(json.dumps({"/chatter": N, "/pose": len(range(0, N, 3)), "/static": 1}), flush=True)
""")

SUBSCRIBER = textwrap.dedent("""
    import json, sys, time, rclpy
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy, HistoryPolicy
    from std_msgs.msg import String
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    rclpy.init()
    n = rclpy.create_node(sys.argv[1])
    want = json.loads(sys.argv[2])
    got = {k: [] for k in want}
    got["/clock"] = []
    rel = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    lat = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if "/chatter" in want:
        n.create_subscription(String, "/chatter", lambda m: got["/chatter"].append(
            [m.data, time.monotonic()]), rel)
    if "/pose" in want:
        n.create_subscription(PoseStamped, "/pose", lambda m: got["/pose"].append(
            m.pose.position.x), rel)
    if "/static" in want:
        n.create_subscription(String, "/static", lambda m: got["/static"].append(m.data), lat)
    n.create_subscription(Clock, "/clock", lambda m: got["/clock"].append(
        m.clock.sec * 10**9 + m.clock.nanosec), 100)
    deadline = time.time() + float(sys.argv[3])
    while time.time() < deadline and any(len(got[k]) < v for k, v in want.items()):
        rclpy.spin_once(n, timeout_sec=0.05)
    for _ in range(10):
        rclpy.spin_once(n, timeout_sec=0.01)
    print(json.dumps(got), flush=True)
""")


def test_record_then_play(tmp_path):
    """publisher -> recorder -> bag -> player -> subscriber, every message; /static re-latched."""
    (tmp_path / "pub.py").write_text(PUBLISHER)
    (tmp_path / "sub.py").write_text(SUBSCRIBER)
    want = {"/chatter": 300, "/pose": 100, "/static": 1}
    script = f"""
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=bag \\
        -p "topics:=[/chatter,/pose,/static]" -p stats_file:=rec_stats.json > rec.out 2> rec.err &
    REC=$!
    $PY pub.py 300 > pub.out
    kill -INT $REC        # at once: what DDS acknowledged must still reach the bag
    wait $REC
    $PY sub.py sub1 '{json.dumps(want)}' 40 > sub1.out &
    SUB=$!
    $PY -m destruction_sim.nodes.bag_player --ros-args -p bag:=bag -p rate:=3.0 \\
        -p wait_for_subscribers_s:=30.0 -p exit_at_end:=false -p timing_file:=timing.csv > play.out 2> play.err &
    PLAY=$!
    wait $SUB
    $PY sub.py late_joiner '{{"/static": 1}}' 30 > sub2.out
    kill -INT $PLAY
    wait $PLAY
    """
    run_netns(textwrap.dedent(script), domain=111, cwd=tmp_path, timeout=110)
    published = _json_lines(tmp_path / "pub.out")[-1]
    rec = _json_lines(tmp_path / "rec.out")[-1]
    assert rec["finalized"] and rec["counts"] == published == want
    assert json.loads((tmp_path / "rec_stats.json").read_text())["counts"] == want
    # the bag, independently: rosbags through metadata.yaml
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / "bag") as rb:
        assert {c.topic: c.msgcount for c in rb.connections} == want
        static = next(c for c in rb.connections if c.topic == "/static")
        assert static.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
        assert static.digest.startswith("RIHS01_")
    info = BagReader(tmp_path / "bag").info()
    assert info.counts() == want and info.problems == []
    # playback: every message, in order, with the recorded content
    sub1 = _json_lines(tmp_path / "sub1.out")[-1]
    assert [d for d, _t in sub1["/chatter"]] == [f"msg {i}" for i in range(300)]
    assert sub1["/pose"] == [float(i) for i in range(0, 300, 3)]
    assert sub1["/static"] == ["static geometry"]
    assert len(sub1["/clock"]) > 10 and sub1["/clock"] == sorted(sub1["/clock"])
    assert info.start_ns <= sub1["/clock"][0] and sub1["/clock"][-1] <= info.end_ns
    # recorded timing at rate 3: publish time against bag time has slope 1/3
    chatter_times = [m.log_time for m in BagReader(tmp_path / "bag").messages(topics=["/chatter"])]
    _check_pacing(tmp_path / "timing.csv", "/chatter", chatter_times, 3.0,
                  [t for _d, t in sub1["/chatter"]])
    # a subscriber that joins after playback still gets the latched message
    assert _json_lines(tmp_path / "sub2.out")[-1]["/static"] == ["static geometry"]
    play = _json_lines(tmp_path / "play.out")[-1]
    assert play["published"] == want and play["problems"] == [] and play["skipped"] == {}


def _damaged_bag(bag: Path) -> tuple[Path, int]:
    """/chatter over 1 s, /mystery of a type nobody has, /changed recorded with another
    type hash, no /clock; then truncated."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    with BagWriter(bag, chunk_size=600, compression="none") as w:
        w.add_topic("/chatter", "std_msgs/msg/String")
        w.add_topic("/mystery", "nonexistent_pkg/msg/Thing", schema_text="int32 x\n")
        w.add_topic("/changed", "std_msgs/msg/String", type_hash="RIHS01_" + "ab" * 32)
        for i in range(100):
            t = 5_000_000_000 + i * 10_000_000
            w.write("/chatter", serialize_message(String(data=f"msg {i}")), t)
            w.write("/mystery", b"\x00\x01\x00\x00\x07\x00\x00\x00", t)
            w.write("/changed", serialize_message(String(data="old layout")), t)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.5)])
    (bag / "metadata.yaml").unlink()                     # as a crashed recorder leaves it
    readable = sum(1 for m in BagReader(bag).messages() if m.topic == "/chatter")
    return bag, readable


def test_play_damaged_bag(tmp_path):
    """Truncated bag, an unknown type, a changed type: named and skipped, the rest plays."""
    bag, readable = _damaged_bag(tmp_path / "damaged")
    assert 10 < readable < 100
    (tmp_path / "sub.py").write_text(SUBSCRIBER)
    want = {"/chatter": readable}
    script = f"""
    $PY sub.py sub '{json.dumps(want)}' 40 > sub.out &
    SUB=$!
    $PY -m destruction_sim.nodes.bag_player --ros-args -p bag:=damaged -p rate:=2.0 \\
        -p wait_for_subscribers_s:=30.0 -p timing_file:=timing.csv > play.out 2> play.err
    wait $SUB
    """
    run_netns(textwrap.dedent(script), domain=112, cwd=tmp_path)
    play = _json_lines(tmp_path / "play.out")[-1]
    assert set(play["skipped"]) == {"/mystery", "/changed"}
    assert "nonexistent_pkg/msg/Thing" in play["skipped"]["/mystery"]
    assert "RIHS01_abab" in play["skipped"]["/changed"]              # recorded hash differs
    assert any("BagTruncatedError" in p for p in play["problems"])
    assert any("MetadataError" in p for p in play["problems"])        # no metadata.yaml
    assert play["published"] == {"/chatter": readable}
    err = (tmp_path / "play.err").read_text()
    assert "/mystery" in err and "BagTruncatedError" in err
    sub = _json_lines(tmp_path / "sub.out")[-1]
    assert [d for d, _ in sub["/chatter"]] == [f"msg {i}" for i in range(readable)]
    bag_ns = [5_000_000_000 + i * 10_000_000 for i in range(readable)]
    _check_pacing(tmp_path / "timing.csv", "/chatter", bag_ns, 2.0, [t for _d, t in sub["/chatter"]])
    # /clock came from the bag's times (the bag has none of its own)
    clock = sub["/clock"]
    assert clock and clock == sorted(clock) and clock[0] >= 5_000_000_000
    assert clock[-1] <= 5_000_000_000 + (readable - 1) * 10_000_000


LOCKSTEP = textwrap.dedent("""
    import json, sys, time, rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from destruction_sim_msgs.msg import FrameAck
    rclpy.init()
    n = rclpy.create_node("frame_source")
    q = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    frames = n.create_publisher(FrameAck, "/test/frames", q)
    acks = {"ready": 0, "frames": []}
    def on_ack(m):
        if m.node != "/bag_recorder":
            return
        if m.kind == FrameAck.KIND_READY:
            acks["ready"] += 1
        else:
            acks["frames"].append([m.frame, m.header.stamp.sec])
    n.create_subscription(FrameAck, "/pipeline/ack", on_ack, q)
    t0 = time.time()
    while acks["ready"] == 0 and time.time() - t0 < 30:      # lockstep: wait for READY
        rclpy.spin_once(n, timeout_sec=0.05)
    K = int(sys.argv[1])
    for k in range(K):
        msg = FrameAck(kind=FrameAck.KIND_FRAME, node="/frame_source", frame=k)
        msg.header.stamp.sec = 100 + k
        frames.publish(msg)
        t1 = time.time()
        while len(acks["frames"]) <= k and time.time() - t1 < 10:   # wait for its ack
            rclpy.spin_once(n, timeout_sec=0.01)
    print(json.dumps(acks), flush=True)
""")


def test_recorder_acks_frames_and_survives_kill(tmp_path):
    """READY, then one FrameAck per written frame; after SIGKILL every acked frame is on disk."""
    (tmp_path / "lockstep.py").write_text(LOCKSTEP)
    script = """
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=bag \\
        -p "topics:=[/test/frames]" -p ack:=true -p ack_topic_frame_source:=/test/frames \\
        -p flush_interval_s:=0.0 -p chunk_size:=1048576 > rec.out 2> rec.err &
    REC=$!
    $PY lockstep.py 40 > lock.out
    kill -KILL $REC
    wait $REC || true
    """
    run_netns(textwrap.dedent(script), domain=113, cwd=tmp_path)
    acks = _json_lines(tmp_path / "lock.out")[-1]
    assert acks["ready"] >= 1
    assert acks["frames"] == [[k, 100 + k] for k in range(40)]     # frame and stamp from the msg
    # killed: not finalized, yet every acknowledged frame is readable (flush before ack,
    # though chunk_size is 1 MiB and the flush interval is off)
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    r = BagReader(tmp_path / "bag")
    from rclpy.serialization import deserialize_message
    from destruction_sim_msgs.msg import FrameAck
    frames = [deserialize_message(m.data, FrameAck).frame for m in r.messages()]
    assert frames == list(range(40))
    assert any(isinstance(p, BagTruncatedError) for p in r.problems)


def test_recorder_refuses_unwritable_output(tmp_path):
    (tmp_path / "a_file").write_text("x")
    script = """
    set +e
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=a_file/bag > rec.out 2> rec.err
    echo "rc=$?" > rc.txt
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p chunk_size:=5 > rec2.out 2> rec2.err
    echo "rc=$?" >> rc.txt
    """
    run_netns(textwrap.dedent(script), domain=114, cwd=tmp_path)
    assert (tmp_path / "rc.txt").read_text().split() == ["rc=2", "rc=2"]
    assert "cannot create the bag" in (tmp_path / "rec.err").read_text()
    err2 = (tmp_path / "rec2.err").read_text()
    assert "chunk_size" in err2 and "5" in err2


BURST = textwrap.dedent("""
    import json, os, sys, time, rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image
    rclpy.init()
    n = rclpy.create_node("burst")
    pub = n.create_publisher(Image, "/img", QoSProfile(
        depth=1, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    t0 = time.time()
    while pub.get_subscription_count() < 1 and time.time() - t0 < 30:
        time.sleep(0.02)
    size, count = int(sys.argv[1]), int(sys.argv[2])
    noise = os.urandom(size)                     # incompressible: the recorder works hardest
    raws = []
    for i in range(count):
        img = Image(height=1, width=size, step=size, encoding="mono8")
        img.header.frame_id = str(i)
        img.data = noise[i:] + noise[:i]
        raws.append(serialize_message(img))
    for raw in raws:
        pub.publish(raw)                         # raw bytes, as fast as DDS takes them
    ok = pub.wait_for_all_acked(Duration(seconds=30))
    print(json.dumps({"sent": count, "acked": ok}), flush=True)
""")


def test_recorder_stop_keeps_what_dds_delivered(tmp_path):
    """SIGINT right after the publisher's messages were acknowledged: none is missing."""
    (tmp_path / "burst.py").write_text(BURST)
    script = """
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=bag \\
        -p "topics:=[/img]" -p drain_s:=10.0 > rec.out 2> rec.err &
    REC=$!
    $PY burst.py 3000000 40 > burst.out
    kill -INT $REC
    wait $REC
    """
    run_netns(textwrap.dedent(script), domain=115, cwd=tmp_path)
    sent = _json_lines(tmp_path / "burst.out")[-1]
    assert sent == {"sent": 40, "acked": True}
    rec = _json_lines(tmp_path / "rec.out")[-1]
    assert rec["finalized"] and rec["counts"] == {"/img": 40}
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    frames = [deserialize_message(m.data, Image).header.frame_id
              for m in BagReader(tmp_path / "bag").messages()]
    assert frames == [str(i) for i in range(40)]


def test_player_filter_remap_offset(tmp_path):
    """topics filter, remap, start_offset; latched data from before the offset re-published."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from destruction_sim.bag import rosbag2 as r2
    latched = [r2.qos_dict(history="unknown", depth=0, durability="transient_local")]
    with BagWriter(tmp_path / "bag") as w:
        w.add_topic("/raw_chatter", "std_msgs/msg/String")
        w.add_topic("/static", "std_msgs/msg/String", offered_qos_profiles=latched)
        w.add_topic("/other", "std_msgs/msg/String")
        w.write("/static", serialize_message(String(data="static geometry")), 1_000_000_000)
        for i in range(100):
            t = 1_000_000_000 + i * 10_000_000
            w.write("/raw_chatter", serialize_message(String(data=f"msg {i}")), t)
            w.write("/other", serialize_message(String(data="no")), t)
    (tmp_path / "sub.py").write_text(SUBSCRIBER)
    want = {"/chatter": 50, "/static": 1}
    script = f"""
    $PY sub.py sub '{json.dumps(want)}' 40 > sub.out &
    SUB=$!
    $PY -m destruction_sim.nodes.bag_player --ros-args -p bag:=bag -p rate:=5.0 \\
        -p start_offset:=0.5 -p "topics:=[/raw_chatter,/static]" \\
        -p 'remaps:=["/raw_chatter:=/chatter"]' -p wait_for_subscribers_s:=30.0 > play.out 2> play.err
    wait $SUB
    """
    run_netns(textwrap.dedent(script), domain=116, cwd=tmp_path)
    play = _json_lines(tmp_path / "play.out")[-1]
    assert play["published"] == {"/raw_chatter": 50, "/static": 1} and play["problems"] == []
    sub = _json_lines(tmp_path / "sub.out")[-1]
    assert [d for d, _ in sub["/chatter"]] == [f"msg {i}" for i in range(50, 100)]
    assert sub["/static"] == ["static geometry"]
    assert sub["/clock"][0] >= 1_500_000_000


def test_recorder_all_topics(tmp_path):
    """Recording everything discovered: excludes /rosout, /parameter_events and hidden topics."""
    (tmp_path / "pub.py").write_text(PUBLISHER + textwrap.dedent("""
        hidden = n.create_publisher(String, "/_hidden/x", 10)
        hidden.publish(String(data="h"))
    """))
    script = """
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=bag > rec.out 2> rec.err &
    REC=$!
    $PY pub.py 50 > pub.out
    kill -INT $REC
    wait $REC
    """
    run_netns(textwrap.dedent(script), domain=117, cwd=tmp_path)
    rec = _json_lines(tmp_path / "rec.out")[-1]
    assert rec["counts"] == {"/chatter": 50, "/pose": 17, "/static": 1}
    info = BagReader(tmp_path / "bag").info()
    assert {t.name: t.type for t in info.topics} == {
        "/chatter": "std_msgs/msg/String", "/pose": "geometry_msgs/msg/PoseStamped",
        "/static": "std_msgs/msg/String"}


FEW = textwrap.dedent("""
    import sys, time, rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from std_msgs.msg import String
    rclpy.init()
    n = rclpy.create_node("few")
    pub = n.create_publisher(String, "/chatter", QoSProfile(
        history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    t0 = time.time()
    while pub.get_subscription_count() < 1 and time.time() - t0 < 30:
        time.sleep(0.02)
    for i in range(5):
        pub.publish(String(data=f"msg {i}"))
    pub.wait_for_all_acked(Duration(seconds=10))
""")


def test_recorder_timed_flush_bounds_loss(tmp_path):
    """Without acks, a quiet recorder still puts received data on disk within ~1.5 x interval."""
    (tmp_path / "few.py").write_text(FEW)
    script = """
    $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=bag \\
        -p "topics:=[/chatter]" -p flush_interval_s:=0.2 -p chunk_size:=1048576 \\
        > rec.out 2> rec.err &
    REC=$!
    $PY few.py
    sleep 0.6
    kill -KILL $REC
    wait $REC || true
    """
    run_netns(textwrap.dedent(script), domain=118, cwd=tmp_path)
    r = BagReader(tmp_path / "bag")
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    assert [deserialize_message(m.data, String).data for m in r.messages()] == \
        [f"msg {i}" for i in range(5)]
    assert any(isinstance(p, BagTruncatedError) for p in r.problems)   # killed, not finalized


def test_recorder_on_a_full_disk_stops_cleanly_and_keeps_what_it_wrote(tmp_path):
    """The bag's file system fills up mid-run (a 3 MiB tmpfs in a private mount namespace):
    the recorder says so, exits non-zero, and every message up to its last written chunk is
    readable, in order."""
    (tmp_path / "burst.py").write_text(BURST)
    (tmp_path / "small").mkdir()
    script = """
    unshare -m -- bash -euo pipefail -c '
      mount -t tmpfs -o size=3m tmpfs small
      set +e
      $PY -m destruction_sim.nodes.bag_recorder --ros-args -p output:=small/bag \\
          -p "topics:=[/img]" -p compression:=none -p chunk_size:=262144 -p flush_interval_s:=0.0 \\
          > rec.out 2> rec.err &
      REC=$!
      $PY burst.py 100000 80 > burst.out
      wait $REC
      echo "rc=$?" > rc.txt
      cp -r small/bag kept
    '
    """
    run_netns(textwrap.dedent(script), domain=121, cwd=tmp_path, timeout=120)
    assert (tmp_path / "rc.txt").read_text().split() == ["rc=1"]
    err = (tmp_path / "rec.err").read_text()
    assert "write failed, stopping" in err and "No space left on device" in err, err[-2000:]
    rec = _json_lines(tmp_path / "rec.out")[-1]
    assert rec["finalized"] is False and "No space left on device" in rec["error"]
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    r = BagReader(tmp_path / "kept")
    frames = [int(deserialize_message(m.data, Image).header.frame_id) for m in r.messages()]
    assert 10 <= len(frames) < 80 and frames == list(range(len(frames)))     # a readable prefix, ~2.5 MB
    assert r.problems                                                        # and it says it was cut short


def test_player_refuses_an_unwritable_timing_file(tmp_path):
    """A timing_file that cannot be written: exit 2 with a line naming the parameter,
    before anything is published."""
    bag, _readable = _damaged_bag(tmp_path / "damaged")
    script = """
    set +e
    $PY -m destruction_sim.nodes.bag_player --ros-args -p bag:=damaged \\
        -p timing_file:=no_such_dir/timing.csv > play.out 2> play.err
    echo "rc=$?" > rc.txt
    """
    run_netns(textwrap.dedent(script), domain=119, cwd=tmp_path)
    assert (tmp_path / "rc.txt").read_text().strip() == "rc=2"
    err = (tmp_path / "play.err").read_text()
    assert "timing_file" in err and "no_such_dir/timing.csv" in err, err
    assert "Traceback" not in err


EVENT_SUB = textwrap.dedent("""
    import json, sys, time, rclpy
    from rclpy.qos import QoSProfile, HistoryPolicy, ReliabilityPolicy
    from destruction_sim_msgs.msg import ElementFractures, SpringBreaks, DustSources, ElementStates
    rclpy.init()
    n = rclpy.create_node("early_subscriber")
    want = json.loads(sys.argv[1])
    types = {"/edem/element_fractures": ElementFractures, "/edem/spring_breaks": SpringBreaks,
             "/dust/sources": DustSources, "/edem/element_states": ElementStates}
    got = {t: [] for t in want}
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    for t in want:
        n.create_subscription(types[t], t, lambda m, t=t: got[t].append([int(m.frame), int(m.count)]), qos)
    open(sys.argv[2], "w").close()                 # subscribed: the player may start
    deadline = time.time() + float(sys.argv[3])
    while time.time() < deadline and any(len(got[t]) < k for t, k in want.items()):
        rclpy.spin_once(n, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
""")


def test_play_loses_nothing_for_a_subscriber_already_running(tmp_path):
    """A subscriber started before `dsim play` gets every event message of the bag (the
    fractures are in its first 33 ms) and every frame: the player waits for the matching."""
    from rclpy.serialization import deserialize_message
    from destruction_sim.bag.reader import BagReader
    from destruction_sim.nodes.bag_recorder import import_type
    bag = ROOT / "bags" / "samples" / "wall_ball_3frames"
    topics = ["/edem/element_fractures", "/edem/spring_breaks", "/dust/sources", "/edem/element_states"]
    r = BagReader(bag)
    types = {t.name: t.type for t in r.info().topics}
    expect = {t: [] for t in topics}
    for m in r.messages(topics=topics):
        msg = deserialize_message(m.data, import_type(types[m.topic]))
        expect[m.topic].append([int(msg.frame), int(msg.count)])
    assert len(expect["/edem/element_fractures"]) >= 2 and len(expect["/edem/element_states"]) == 4
    (tmp_path / "sub.py").write_text(EVENT_SUB)
    want = json.dumps({t: len(v) for t, v in expect.items()})
    script = (f"$PY sub.py '{want}' ready 60 > got.json & S=$!; "
              "for i in $(seq 600); do [ -f ready ] && break; sleep 0.1; done; "
              f"$PY -m destruction_sim.cli.dsim play {bag} --log-dir play > play.txt 2>&1; wait $S")
    run_netns(script, domain=112, cwd=tmp_path, timeout=120)
    got = _json_lines(tmp_path / "got.json")[-1]
    assert got == expect, (got, (tmp_path / "play.txt").read_text()[-2000:])
    assert "matched" in (tmp_path / "play" / "logs" / "bag_player.log").read_text()
