"""The PLAYER (bag_player and `dsim play`), not only the reader, over corrupted bags:
empty file, not MCAP, truncated anywhere, bit-flipped chunks / summary / header, an
unknown schema, garbage metadata.yaml. Each variant is played in a private network
namespace under a timeout: the player must exit (never hang), never print a traceback,
and either refuse the bag with one `bag_player: error:` line naming the problem (exit 2)
or play exactly the messages our reader can read and report every problem (exit 0).
Bounded: 20 variants, 4 players at a time, 45 s each at most."""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from destruction_sim.bag import rosbag2 as r2
from destruction_sim.bag.reader import BagReader
from destruction_sim.bag.writer import BagWriter

pytestmark = [pytest.mark.ros, pytest.mark.netns]

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "test"))
from harness import netns_cmd  # noqa: E402

EXE = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim"
TIMEOUT_S = 45.0
PROBLEM_NAMES = ("BagEmptyError", "BagFormatError", "BagTruncatedError", "BagCorruptError",
                 "UnknownSchemaError", "MetadataError", "BagNotFoundError", "BagError")


def _base_bag(bag: Path, compression: str = "zstd") -> None:
    """/chatter (String, 120 messages over 1.2 s), /latched (transient_local), /mystery
    (a type nobody has); small chunks, so damage hits one chunk of many."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    latched = r2.qos_dict(history="unknown", depth=0, durability="transient_local")
    with BagWriter(bag, chunk_size=900, compression=compression) as w:
        w.add_topic("/chatter", "std_msgs/msg/String", offered_qos_profiles=[r2.qos_dict(history="unknown", depth=0)])
        w.add_topic("/latched", "std_msgs/msg/String", offered_qos_profiles=[latched])
        w.write("/latched", serialize_message(String(data="static")), 1_000_000_000)
        for i in range(120):
            t = 1_000_000_000 + i * 10_000_000
            w.write("/chatter", serialize_message(String(data=f"msg {i} " + "y" * (i % 13))), t)


def _chunk_spans(path: Path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in s.chunk_indexes), s


def _variants(tmp: Path) -> dict[str, Path]:
    """20 damaged bags (directories or single files), seeded."""
    rng = random.Random(8)
    base = tmp / "base"
    _base_bag(base)
    mcap = base / "base_0.mcap"
    data = mcap.read_bytes()
    meta = (base / "metadata.yaml").read_text()
    chunks, _ = _chunk_spans(mcap)
    out: dict[str, Path] = {}

    def bag_dir(name: str, blob: bytes, metadata: str | None = meta) -> None:
        d = tmp / name
        d.mkdir()
        (d / "base_0.mcap").write_bytes(blob)
        if metadata is not None:
            (d / "metadata.yaml").write_text(metadata)
        out[name] = d

    def single(name: str, blob: bytes) -> None:
        p = tmp / f"{name}.mcap"
        p.write_bytes(blob)
        out[name] = p

    def flip(blob: bytes, pos: int, mask: int = 0x5A) -> bytes:
        b = bytearray(blob)
        b[pos] ^= mask
        return bytes(b)

    single("empty_file", b"")
    bag_dir("empty_file_in_bag_dir", b"", metadata=None)
    single("not_mcap", bytes(rng.randrange(256) for _ in range(4000)))
    single("magic_only", data[:8])
    for frac in (0.03, 0.3, 0.61, 0.97):            # cut as a killed writer / short copy leaves it
        bag_dir(f"truncated_{int(frac * 100)}", data[:int(len(data) * frac)], metadata=None)
    bag_dir("truncated_keeps_metadata", data[:len(data) // 2])   # metadata.yaml disagrees with the file
    for k, (off, ln) in enumerate(rng.sample(chunks, 4)):         # one chunk damaged, footer intact
        bag_dir(f"flipped_chunk_{k}", flip(data, off + 9 + rng.randrange(ln - 9)))
    off, ln = chunks[len(chunks) // 2]
    bag_dir("flipped_chunk_no_footer", flip(data, off + ln // 2)[:chunks[-1][0] + chunks[-1][1]], metadata=None)
    bag_dir("flipped_summary", flip(data, len(data) - 200))
    bag_dir("flipped_header", flip(data, 12))
    b = bytearray(data)
    for _ in range(12):                              # scattered damage everywhere
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    bag_dir("flipped_everywhere", bytes(b))
    bag_dir("garbage_metadata", data, metadata=": : not yaml [")
    keep = int(len(data) * 0.7)                      # a crash on a file system that extends with zeros
    bag_dir("zeroed_tail", data[:keep] + bytes(len(data) - keep), metadata=None)

    # an unknown schema: a type nobody has, a channel without a schema, a non-cdr channel
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    p = tmp / "unknown_schema.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        good = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        alien = w.register_schema("nonexistent_pkg/msg/Thing", "ros2msg", b"int32 x\n")
        c_good = w.register_channel("/good", "cdr", good)
        c_alien = w.register_channel("/alien", "cdr", alien)
        c_none = w.register_channel("/no_schema", "cdr", 0)
        c_json = w.register_channel("/json", "json", good)
        for i in range(20):
            t = 1_000_000_000 + i * 10_000_000
            w.add_message(c_good, t, serialize_message(String(data=str(i))), t)
            w.add_message(c_alien, t, b"\x00\x01\x00\x00\x07\x00\x00\x00", t)
            w.add_message(c_none, t, b"\x00\x01\x00\x00", t)
            w.add_message(c_json, t, b"{}", t)
        w.finish()
    out["unknown_schema"] = p
    assert len(out) == 20, sorted(out)
    return out


def _expected(path: Path):
    """What our reader gets from the bag: (playable counts per topic, problem kinds), or
    None when the reader refuses it outright."""
    try:
        r = BagReader(path)
        counts: dict[str, int] = {}
        for m in r.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
    except r2.BagError:
        return None
    return counts, {type(e).__name__ for e in r.problems}


def _play(name: str, path: Path, logdir: Path, domain: int):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = netns_cmd([str(EXE / "bag_player"), "--ros-args", "-p", f"bag:={path}", "-p", "rate:=20.0",
                     "-p", "ack_timeout_s:=0.5"])
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, cwd=logdir)
    except subprocess.TimeoutExpired as e:
        return name, None, (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or ""), \
            "", time.monotonic() - t0
    return name, p.returncode, p.stdout, p.stderr, time.monotonic() - t0


def test_player_survives_20_corrupted_bags(tmp_path, ros_domain):
    variants = _variants(tmp_path)
    t0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=4) as ex:
        results = list(ex.map(lambda kv: _play(kv[0], kv[1], tmp_path, ros_domain), variants.items()))
    total = time.monotonic() - t0
    failures = []
    played_prefix = refused = 0
    for name, rc, out, err, dt in results:
        rep = [ln for ln in out.splitlines() if ln.startswith("{")]
        print(f"{name:26s} rc={rc} {dt:5.1f} s  {rep[-1][:160] if rep else err.strip().splitlines()[-1][:160]}")
        where = f"[{name}] rc={rc} {dt:.1f} s\nSTDOUT:\n{out[-1500:]}\nSTDERR:\n{err[-3000:]}"
        if rc is None:
            failures.append(f"hung past {TIMEOUT_S} s {where}")
            continue
        if "Traceback" in out + err:
            failures.append(f"traceback {where}")
            continue
        want = _expected(variants[name])
        if rc == 2:
            refused += 1
            line = [ln for ln in err.splitlines() if ln.startswith("bag_player: error:")]
            if not line or not any(k in line[-1] or "empty" in line[-1] or "not" in line[-1] for k in PROBLEM_NAMES):
                failures.append(f"refused without a clear error line {where}")
            elif want is not None and want[0]:
                failures.append(f"refused a bag our reader reads ({want}) {where}")
            continue
        if rc != 0:
            failures.append(f"exit status {rc} {where}")
            continue
        reports = [json.loads(ln) for ln in out.splitlines() if ln.startswith("{")]
        if not reports:
            failures.append(f"no report line {where}")
            continue
        rep = reports[-1]
        counts, kinds = want if want is not None else ({}, set())
        playable = {t: n for t, n in counts.items() if t not in rep["skipped"]}
        if rep["published"] != {t: playable.get(t, 0) for t in rep["published"]} or \
                sum(rep["published"].values()) != sum(playable.values()):
            failures.append(f"played {rep['published']}, our reader reads {playable} {where}")
        if kinds and not all(any(k in p for p in rep["problems"]) for k in kinds - {"UnknownSchemaError"}):
            failures.append(f"problems {sorted(kinds)} not all reported: {rep['problems']} {where}")
        if sum(playable.values()) < sum(counts.values()) and not rep["skipped"] and not rep["problems"]:
            failures.append(f"messages left out without a word {where}")
        played_prefix += 1
    assert not failures, "\n\n".join(failures)
    # the variants exercise both outcomes
    assert refused >= 3 and played_prefix >= 12, (refused, played_prefix)
    unknown = next(r for r in results if r[0] == "unknown_schema")
    rep = json.loads([ln for ln in unknown[2].splitlines() if ln.startswith("{")][-1])
    assert rep["published"] == {"/good": 20} and {"/alien", "/no_schema", "/json"} <= set(rep["skipped"]) | \
        {p.split()[1].rstrip(":") for p in rep["problems"] if p.startswith("topic ")} | \
        {t for t in ("/alien", "/no_schema", "/json") if any(t in p for p in rep["problems"])}
    assert total < 20 * TIMEOUT_S / 4 + 30


def test_dsim_play_names_the_problem(tmp_path, ros_domain):
    """Through `dsim play`: an empty file is refused with its name and a non-zero exit; a
    truncated bag plays its readable prefix and says what was damaged."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    base = tmp_path / "base"
    _base_bag(base)
    data = (base / "base_0.mcap").read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(data[:len(data) // 2])
    readable = sum(1 for m in BagReader(cut).messages() if m.topic == "/chatter")
    assert 10 < readable < 120
    res = {}
    for name, bag in (("empty", empty), ("cut", cut)):
        res[name] = subprocess.run(netns_cmd([str(EXE / "dsim"), "play", str(bag), "--rate", "20",
                                              "--log-dir", str(tmp_path / f"log_{name}")]),
                                   env=env, capture_output=True, text=True, timeout=TIMEOUT_S, cwd=ROOT)
    e = res["empty"]
    assert e.returncode == 1 and "Traceback" not in e.stdout + e.stderr, e.stdout + e.stderr
    assert "bag_player: error:" in e.stdout and "empty" in e.stdout.lower() and str(empty) in e.stdout
    c = res["cut"]
    assert c.returncode == 0 and "Traceback" not in c.stdout + c.stderr, c.stdout + c.stderr
    rep = json.loads([ln for ln in c.stdout.splitlines() if ln.startswith("{")][-1])
    assert rep["published"]["/chatter"] == readable
    assert any("BagTruncatedError" in p for p in rep["problems"]) and any("MetadataError" in p for p in rep["problems"])
