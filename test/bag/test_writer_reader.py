"""BagWriter / BagReader without a running node: rosbag2 layout, independent readers, damage.

Independent checks: ``mcap`` (foxglove's reader, summary and records), ``mcap_ros2``'s
decoder (parses our schema text and decodes every message), ``rosbags`` (reads the bag
directory through metadata.yaml, parses the schema text, decodes with its own CDR code).
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from destruction_sim.bag import rosbag2 as r2
from destruction_sim.bag.reader import BagReader, format_info
from destruction_sim.bag.rosbag2 import (BagCorruptError, BagEmptyError, BagError,
                                         BagFormatError, BagTruncatedError, BagWriteError,
                                         MetadataError, UnknownSchemaError)
from destruction_sim.bag.writer import BagWriter

from rclpy.serialization import deserialize_message, serialize_message
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import String

ROOT = Path(__file__).resolve().parents[2]


def _pose(i: int) -> PoseStamped:
    p = PoseStamped()
    p.header.frame_id = "world"
    p.header.stamp.sec = i
    p.header.stamp.nanosec = 7 * i
    p.pose.position.x = float(i)
    p.pose.position.y = -0.5 * i
    p.pose.orientation.z = 0.25
    return p


def _write_sample(bag: Path, n: int = 60, **kw) -> list[tuple[str, bytes, int]]:
    """A bag with /chatter (String) and /pose (PoseStamped); returns what was written."""
    written = []
    qos_latched = r2.qos_dict(history="unknown", depth=0, durability="transient_local")
    with BagWriter(bag, **kw) as w:
        w.add_topic("/chatter", "std_msgs/msg/String",
                    offered_qos_profiles=[r2.qos_dict(history="unknown", depth=0)])
        w.add_topic("/pose", "geometry_msgs/msg/PoseStamped", offered_qos_profiles=[qos_latched])
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 10_000_000
            for topic, msg in (("/chatter", String(data=f"hello {i} " + "x" * (i % 7))),
                               ("/pose", _pose(i))):
                data = serialize_message(msg)
                w.write(topic, data, t + (topic == "/pose"))
                written.append((topic, data, t + (topic == "/pose")))
    return written


def _triples(reader: BagReader) -> list[tuple[str, bytes, int]]:
    return [(m.topic, m.data, m.log_time) for m in reader.messages()]


def _chunks(mcap_path: Path):
    """Chunk indexes of a finalized file, from foxglove's reader (independent of ours)."""
    from mcap.reader import make_reader
    with open(mcap_path, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes,
                      key=lambda c: c.chunk_start_offset)


# ------------------------------------------------------------------------ round trips
def test_round_trip_own_reader(tmp_path):
    bag = tmp_path / "sample"
    written = _write_sample(bag, chunk_size=4096)
    r = BagReader(bag)
    assert _triples(r) == written
    assert r.problems == []
    types = {m.topic: m.type for m in r.messages()}
    assert types == {"/chatter": "std_msgs/msg/String", "/pose": "geometry_msgs/msg/PoseStamped"}
    last = [m for m in r.messages() if m.topic == "/pose"][-1]
    assert deserialize_message(last.data, PoseStamped) == _pose(59)
    info = r.info()
    assert info.finalized and info.message_count == 120
    assert info.counts() == {"/chatter": 60, "/pose": 60}
    assert info.start_ns == written[0][2] and info.end_ns == written[-1][2]
    assert info.duration_ns == written[-1][2] - written[0][2]
    text = format_info(info)
    assert "Topic: /pose | Type: geometry_msgs/msg/PoseStamped | Count: 60" in text
    assert len(_chunks(bag / "sample_0.mcap")) > 3          # chunk_size honoured
    # time and topic filters
    mid = written[60][2]
    assert [m.log_time for m in r.messages(start_ns=mid)] == [w[2] for w in written if w[2] >= mid]
    assert {m.topic for m in r.messages(topics=["/pose"])} == {"/pose"}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressions(tmp_path, compression):
    bag = tmp_path / compression
    written = _write_sample(bag, n=20, compression=compression, chunk_size=2048)
    from mcap.reader import make_reader
    with open(bag / f"{compression}_0.mcap", "rb") as f:
        comp = {c.compression for c in make_reader(f).get_summary().chunk_indexes}
    assert comp == {"" if compression == "none" else compression}
    assert _triples(BagReader(bag)) == written


def test_rosbag2_mcap_layout_with_mcap_ros2(tmp_path):
    """What rosbag2's MCAP plugin needs: profile, encodings, channel metadata, Statistics."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bag = tmp_path / "layout"
    written = _write_sample(bag, n=10)
    mcap_path = bag / "layout_0.mcap"
    with open(mcap_path, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        assert rd.get_header().profile == "ros2"
        s = rd.get_summary()
        assert s.statistics is not None and s.statistics.message_count == 20
        assert s.statistics.channel_message_counts == {1: 10, 2: 10}
        assert s.chunk_indexes and all(c.compression == "zstd" for c in s.chunk_indexes)
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert ch.schema_id in s.schemas                    # a schema on every channel
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert qos[0]["history"] == "unknown" and qos[0]["reliability"] == "reliable"
            assert qos[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        names = {sc.name: sc for sc in s.schemas.values()}
        assert set(names) == {"std_msgs/msg/String", "geometry_msgs/msg/PoseStamped"}
        assert all(sc.encoding == "ros2msg" for sc in names.values())
        # the pose channel says transient_local
        pose_ch = next(c for c in s.channels.values() if c.topic == "/pose")
        assert "durability: transient_local" in pose_ch.metadata["offered_qos_profiles"]
        # rosbag2 metadata records: ROS_DISTRO at open, serialized_metadata at close
        mds = [m for m in rd.iter_metadata() if m.name == "rosbag2"]
        assert any(m.metadata.get("ROS_DISTRO") for m in mds)
        ser = [m.metadata["serialized_metadata"] for m in mds if "serialized_metadata" in m.metadata]
        assert len(ser) == 1
        on_disk = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert yaml.safe_load(ser[0]) == on_disk
        decoded = [(ch.topic, msg.log_time, dec) for _sc, ch, msg, dec in rd.iter_decoded_messages()]
    assert [(t, lt) for t, lt, _ in decoded] == [(w[0], w[2]) for w in written]
    assert decoded[0][2].data.startswith("hello 0")
    last_pose = decoded[-1][2]
    assert last_pose.header.frame_id == "world" and last_pose.pose.position.x == 9.0
    assert last_pose.header.stamp.nanosec == 63 and last_pose.pose.orientation.z == 0.25


def test_rosbags_reads_bag_directory(tmp_path):
    """rosbags: an independent rosbag2 reader that goes through metadata.yaml v9."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg
    bag = tmp_path / "rb"
    written = _write_sample(bag, n=15)
    store = get_typestore(Stores.EMPTY)                 # learn the types from the bag only
    with Reader(bag) as rd:
        assert rd.message_count == 30
        conns = {c.topic: c for c in rd.connections}
        assert conns["/chatter"].msgtype == "std_msgs/msg/String"
        assert conns["/pose"].digest.startswith("RIHS01_")
        q = conns["/pose"].ext.offered_qos_profiles[0]
        assert q.durability.name == "TRANSIENT_LOCAL" and q.history.name == "UNKNOWN"
        for c in rd.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        got = []
        for conn, t, raw in rd.messages():
            got.append((conn.topic, bytes(raw), t))
            msg = store.deserialize_cdr(raw, conn.msgtype)
        assert got == written
        assert msg.pose.position.x == 14.0 and msg.header.frame_id == "world"


def test_schema_text_is_rosbag2s(tmp_path):
    share = Path(r2.find_msg_file("geometry_msgs/msg/PoseStamped")).parents[1]
    text = r2.message_definition("geometry_msgs/msg/PoseStamped")
    parts = text.split("\n" + "=" * 80 + "\n")
    assert parts[0] == (share / "msg" / "PoseStamped.msg").read_text()      # verbatim, comments kept
    heads = [p.split("\n", 1)[0] for p in parts[1:]]
    # depth first, each file's dependencies sorted, names as written in the .msg
    assert heads == ["MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
                     "MSG: geometry_msgs/Quaternion", "MSG: std_msgs/Header",
                     "MSG: builtin_interfaces/Time"]
    assert parts[1].split("\n", 1)[1] == (share / "msg" / "Pose.msg").read_text()
    assert r2.message_definition("std_msgs/msg/String") == \
        Path(r2.find_msg_file("std_msgs/msg/String")).read_text()
    with pytest.raises(r2.SchemaNotFoundError):
        r2.message_definition("no_such_pkg/msg/Nope")


def test_qos_yaml_strings():
    q = [r2.qos_dict(history=3, depth=0, reliability=2, durability=1, deadline_ns=1_500_000_000)]
    s = r2.qos_profiles_to_yaml(q)
    assert s.splitlines()[:4] == ["- history: unknown", "  depth: 0", "  reliability: best_effort",
                                  "  durability: transient_local"]
    assert "  deadline:\n    sec: 1\n    nsec: 500000000" in s
    assert r2.qos_profiles_from_yaml(s) == q
    # v8 integer enums are understood
    v8 = yaml.safe_dump([{**q[0], "history": 1, "reliability": 1, "durability": 2,
                          "liveliness": 1}])
    assert r2.qos_profiles_from_yaml(v8)[0]["durability"] == "volatile"
    assert r2.qos_profiles_to_yaml([]) == "[]" and r2.qos_profiles_from_yaml("") == []
    with pytest.raises(ValueError):
        r2.qos_dict(reliability="sometimes")


def test_metadata_yaml_v9(tmp_path):
    bag = tmp_path / "meta"
    _write_sample(bag, n=5)
    raw = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert raw["version"] == 9 and raw["storage_identifier"] == "mcap"
    assert raw["relative_file_paths"] == ["meta_0.mcap"]
    assert raw["files"][0]["path"] == "meta_0.mcap" and raw["files"][0]["message_count"] == 10
    for key in ("duration", "starting_time", "message_count", "compression_format",
                "compression_mode", "custom_data", "ros_distro", "topics_with_message_count"):
        assert key in raw
    tm = raw["topics_with_message_count"][0]["topic_metadata"]
    assert isinstance(tm["offered_qos_profiles"], list)       # v9: a sequence, not a string
    assert tm["type_description_hash"].startswith("RIHS01_")
    md = r2.read_metadata(bag)
    assert md["topics_with_message_count"][1]["offered_qos_profiles"][0]["durability"] == \
        "transient_local"
    # a file name in metadata.yaml must not leave the bag directory
    for evil in ("../outside.mcap", "/etc/passwd", "sub/dir.mcap"):
        bad = dict(raw, relative_file_paths=[evil])
        (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": bad}))
        with pytest.raises(MetadataError, match="leave the bag directory"):
            r2.read_metadata(bag)


# ------------------------------------------------------------------------ misuse, safety
def test_writer_refuses_bad_input(tmp_path):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("x")
    with pytest.raises(BagWriteError, match="not empty"):
        BagWriter(busy)
    w = BagWriter(tmp_path / "w")
    w.add_topic("/a", "std_msgs/msg/String")
    with pytest.raises(BagWriteError, match="not added"):
        w.write("/b", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagWriteError, match="integer nanoseconds"):
        w.write("/a", b"\x00\x01\x00\x00", 1.5)
    with pytest.raises(BagWriteError, match="integer nanoseconds"):
        w.write("/a", b"\x00\x01\x00\x00", -1)
    with pytest.raises(BagWriteError, match="already recorded"):
        w.add_topic("/a", "std_msgs/msg/Bool")
    with pytest.raises(BagWriteError):
        w.add_topic("/c", "not a type")
    w.close()
    with pytest.raises(BagWriteError, match="closed"):
        w.write("/a", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagWriteError, match="compression"):
        BagWriter(tmp_path / "c", compression="gzip")
    assert issubclass(BagWriteError, BagError)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")                     # unwritable output: a path under a file
    with pytest.raises(BagWriteError, match="cannot create"):
        BagWriter(blocker / "bag")


def test_topic_names_never_become_paths(tmp_path):
    outer = tmp_path / "outer"
    outer.mkdir()
    bag = outer / "bag with spaces & ..dots"
    evil = ["/../../escape", "../../../etc/passwd", "/a/../../b", "/\u00e9t\u00e9/x"]
    with BagWriter(bag) as w:
        for i, t in enumerate(evil):
            w.add_topic(t, "std_msgs/msg/String")
            w.write(t, serialize_message(String(data=t)), i)
    assert sorted(p.name for p in outer.iterdir()) == [bag.name]
    names = sorted(p.name for p in bag.iterdir())
    assert names == ["bag_with_spaces_..dots_0.mcap", "metadata.yaml"]
    assert not list(tmp_path.glob("escape*")) and not (tmp_path / "b").exists()
    r = BagReader(bag)
    assert [m.topic for m in r.messages()] == evil and r.problems == []


# ------------------------------------------------------------------------ damage
def test_empty_and_not_mcap(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    r = BagReader(empty)
    assert list(r.messages()) == []
    assert [type(p) for p in r.problems] == [BagEmptyError]
    with pytest.raises(BagEmptyError):
        list(BagReader(empty, strict=True).messages())
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not a bag at all" * 10)
    r = BagReader(junk)
    assert list(r.messages()) == [] and isinstance(r.problems[0], BagFormatError)
    # a valid bag with no messages is not an error
    with BagWriter(tmp_path / "none") as w:
        w.add_topic("/a", "std_msgs/msg/String")
    r = BagReader(tmp_path / "none")
    info = r.info()
    assert info.message_count == 0 and info.counts() == {"/a": 0} and r.problems == []
    d = tmp_path / "nothing"
    d.mkdir()
    with pytest.raises(r2.BagNotFoundError):
        BagReader(d)


def test_truncated_every_where(tmp_path):
    bag = tmp_path / "t"
    written = _write_sample(bag, n=80, chunk_size=3000)
    data = (bag / "t_0.mcap").read_bytes()
    cut_dir = tmp_path / "cuts"
    cut_dir.mkdir()
    chunk_ends = [c.chunk_start_offset + c.chunk_length for c in _chunks(bag / "t_0.mcap")]
    rng = random.Random(4)
    cuts = sorted(set(rng.sample(range(9, len(data) - 1), 25) + [e + 1 for e in chunk_ends]))
    best = 0
    for cut in cuts:
        p = cut_dir / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        r = BagReader(p)
        got = _triples(r)
        assert got == written[:len(got)], cut                      # a prefix, in order
        assert r.problems, cut
        assert all(isinstance(e, (BagTruncatedError, BagCorruptError)) for e in r.problems)
        assert any(isinstance(e, BagTruncatedError) and e.offset is not None
                   for e in r.problems), (cut, r.problems)
        # everything in chunks that ended before the cut is there
        whole = sum(1 for e in chunk_ends if e < cut)
        if whole:
            assert len(got) > 0
        best = max(best, len(got))
        assert r.info().message_count == len(got)
    assert best > len(written) * 0.8


def _flip_in_chunk(data: bytes, chunk, frac: float = 0.5) -> bytes:
    b = bytearray(data)
    pos = chunk.chunk_start_offset + int(chunk.chunk_length * frac)
    b[pos] ^= 0x5A
    return bytes(b)


@pytest.mark.parametrize("finalized", [True, False])
def test_bit_flipped_chunk(tmp_path, finalized):
    bag = tmp_path / "f"
    written = _write_sample(bag, n=60, chunk_size=2500)
    path = bag / "f_0.mcap"
    data = path.read_bytes()
    chunks = _chunks(path)
    victim = chunks[len(chunks) // 2]
    # the messages of the victim chunk, known from foxglove's reader
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        all_msgs = [(ch.topic, m.data, m.log_time) for _s, ch, m in make_reader(f).iter_messages()]
    lost = [w for w in all_msgs if victim.message_start_time <= w[2] <= victim.message_end_time]
    damaged = _flip_in_chunk(data, victim)
    if not finalized:                       # no footer: the linear scan must cope
        damaged = damaged[:chunks[-1].chunk_start_offset + chunks[-1].chunk_length]
    p = tmp_path / "damaged.mcap"
    p.write_bytes(damaged)
    r = BagReader(p)
    got = _triples(r)
    assert got == [w for w in written if w not in lost]
    corrupt = [e for e in r.problems if isinstance(e, BagCorruptError)]
    assert len(corrupt) == 1 and corrupt[0].offset == victim.chunk_start_offset
    assert corrupt[0].topic and set(corrupt[0].topic.split(", ")) <= {"/chatter", "/pose"}
    with pytest.raises(BagCorruptError):
        list(BagReader(p, strict=True).messages())


def test_unknown_schema(tmp_path):
    """Channels without a schema or with a foreign encoding: reported by topic, rest read."""
    from mcap.writer import Writer
    path = tmp_path / "unknown.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        good = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        proto = w.register_schema("foo.Bar", "protobuf", b"\x00")
        c_good = w.register_channel("/good", "cdr", good)
        c_none = w.register_channel("/no_schema", "cdr", 0)
        c_proto = w.register_channel("/proto", "protobuf", proto)
        c_json = w.register_channel("/json", "json", good)
        for i in range(5):
            w.add_message(c_good, i, serialize_message(String(data=str(i))), i)
            w.add_message(c_none, i, b"\x00\x01\x00\x00", i)
            w.add_message(c_proto, i, b"\x08\x01", i)
            w.add_message(c_json, i, b"{}", i)
        w.finish()
    r = BagReader(path)
    got = list(r.messages())
    assert [m.topic for m in got] == ["/good"] * 5
    unknown = {e.topic for e in r.problems if isinstance(e, UnknownSchemaError)}
    assert unknown == {"/no_schema", "/proto", "/json"}
    assert all("skipped" in str(e) for e in r.problems)
    assert r.info().counts()["/no_schema"] == 5


def test_fuzz_bit_flips(tmp_path):
    """Seeded random damage, bounded in time: only BagErrors, never invented messages."""
    bag = tmp_path / "fz"
    written = _write_sample(bag, n=40, chunk_size=1500)
    data = (bag / "fz_0.mcap").read_bytes()
    originals = set(written)
    rng = random.Random(20240613)
    p = tmp_path / "fuzz.mcap"
    deadline = time.monotonic() + 12.0
    runs = partial = 0
    while time.monotonic() < deadline and runs < 3000:
        b = bytearray(data)
        for _ in range(rng.choice((1, 1, 1, 2, 8))):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        if rng.random() < 0.2:
            b = b[:rng.randrange(len(b))]
        p.write_bytes(bytes(b))
        try:
            r = BagReader(p)
            got = _triples(r)
            r.info()
        except BagError:
            continue                              # e.g. damaged magic: refused, named
        runs += 1
        assert set(got) <= originals, "reader yielded a message that was never written"
        assert len(got) == len(set(got))
        partial += len(got) < len(written)
        if len(got) < len(written):
            assert r.problems, "messages lost without a reported problem"
    assert runs > 200 and partial > 0


# ------------------------------------------------------------------------ crash safety
def test_flush_interval_puts_data_on_disk(tmp_path):
    bag = tmp_path / "fi"
    w = BagWriter(bag, chunk_size=1 << 20, flush_interval_s=0.2)
    w.add_topic("/a", "std_msgs/msg/String")
    w.write("/a", serialize_message(String(data="first")), 1)
    snap = tmp_path / "snap1.mcap"
    snap.write_bytes(w.mcap_path.read_bytes())
    assert list(BagReader(snap).messages()) == []          # still in the open chunk
    time.sleep(0.25)
    w.write("/a", serialize_message(String(data="second")), 2)   # age > interval: flushed
    snap.write_bytes(w.mcap_path.read_bytes())
    assert [m.log_time for m in BagReader(snap).messages()] == [1, 2]
    w.write("/a", serialize_message(String(data="third")), 3)
    w.flush()
    snap.write_bytes(w.mcap_path.read_bytes())
    assert [m.log_time for m in BagReader(snap).messages()] == [1, 2, 3]
    w.close()


_KILL_CHILD = textwrap.dedent("""
    import sys, time
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String, UInt64
    from destruction_sim.bag.writer import BagWriter
    w = BagWriter(sys.argv[1], chunk_size=8192, flush_interval_s=0.05)
    w.add_topic("/data", "std_msgs/msg/UInt64")
    w.add_topic("/blob", "std_msgs/msg/String")
    i = 0
    while True:
        w.write("/data", serialize_message(UInt64(data=i)), 1000 + i)
        if i % 10 == 0:
            w.write("/blob", serialize_message(String(data="blob %d " % i + "y" * 300)), 1000 + i)
        if i % 200 == 199:
            w.flush()
            print("flushed", i, flush=True)
        i += 1
        if i % 50 == 0:
            time.sleep(0.001)
""")


def test_kill9_writer_leaves_readable_prefix(tmp_path):
    from std_msgs.msg import UInt64
    bag = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, str(bag)], stdout=subprocess.PIPE,
                            text=True, env=env)
    last_flushed = -1
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            last_flushed = int(line.split()[1])
            if last_flushed >= 1999:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert last_flushed >= 1999, "writer child did not get far"
    assert not (bag / "metadata.yaml").exists()           # killed: never finalized
    r = BagReader(bag)
    got = list(r.messages())
    data = [deserialize_message(m.data, UInt64).data for m in got if m.topic == "/data"]
    assert data == list(range(len(data)))                   # a gap-free prefix
    assert len(data) >= last_flushed + 1                    # everything flushed before the kill
    assert [m.log_time for m in got if m.topic == "/data"] == [1000 + i for i in data]
    blobs = [deserialize_message(m.data, String).data for m in got if m.topic == "/blob"]
    assert blobs and all(b.startswith(f"blob {10 * k} ") for k, b in enumerate(blobs))
    kinds = {type(e) for e in r.problems}
    assert MetadataError in kinds and (BagTruncatedError in kinds)
    info = r.info()
    assert not info.finalized and info.counts()["/data"] == len(data)
