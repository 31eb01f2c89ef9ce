"""Soak: `dsim run` in realtime mode for a long time with repeated impacts, then checks.

    python -m destruction_sim.cli.soak [--minutes 10] [--scene test/e2e/soak_wall.yaml] [--out DIR]

(run it inside a private network namespace, as every multi-process command here:
``unshare -n -- bash -c 'ip link set lo up && ./dsim ...'``, or on a real host as is).

``analyze(out_dir)`` reads a finished run's summary.json and bag and returns:
- ``rss_mb``: per node, resident MiB after the first quarter of the run (warm-up: numba
  compilation, GL context, first allocations) and at the end, and the growth between;
- ``events``: for every event topic, messages published (the nodes' reports) and recorded
  (the bag): a realtime run may drop state frames, never events;
- ``latency_ms``: pipeline latency per rendered frame, the recorder's receive time of the
  image minus that of the element states of the same stamp; median over the second
  quarter and over the last quarter of the run.
``main`` starts the run with a simulated duration of as many seconds as wall seconds
asked and stops it with SIGINT when the wall time is up (the graph may run slower than
real time: the realtime factor is reported). ``check(result)`` lists what fails: RSS growth above ``max(20 MiB, 10 %)`` for a node (the
recorder also 1.1 kB per MCAP chunk written: CHUNK_INDEX_BYTES), an
event lost, a latency median grown by more than ``max(50 ms, 50 %)``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from destruction_sim.bag.reader import BagReader

ROOT = Path(__file__).resolve().parents[2]
EVENT_TOPICS = ("/edem/spring_breaks", "/edem/element_fractures", "/dust/sources")
# The recorder's MCAP writer keeps one chunk index per written chunk until the bag is closed
# (the summary needs them; rosbag2's MCAP plugin does the same): its memory grows with the
# bag, not with time. Allowed growth per chunk written: measured with tracemalloc, 1048 B
# per chunk of ~15 messages on 6 channels (mcap 1.x Writer).
CHUNK_INDEX_BYTES = 1100
__all__ = ["analyze", "check", "main"]


def _median(xs):
    xs = sorted(xs)
    return None if not xs else (xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2]))


def analyze(out: Path) -> dict:
    # deferred: rclpy and the message types take ~1 s to import; check() and the CLI start without them
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage  # deferred: as above
    from destruction_sim_msgs.msg import ElementStates  # deferred: as above
    out = Path(out)
    s = json.loads((out / "summary.json").read_text())
    rss = {}
    for node, series in (s.get("rss_mb") or {}).items():
        if len(series) < 4:
            continue
        t_end = series[-1][0]
        t0 = series[0][0] + 0.25 * (t_end - series[0][0])
        after = [mb for t, _f, mb in series if t >= t0]
        rss[node] = {"after_warmup": after[0], "end": series[-1][2], "max": max(mb for *_x, mb in series),
                     "growth": round(series[-1][2] - after[0], 1), "samples": len(series)}
    published = {}
    for counts in s.get("published", {}).values():
        published.update(counts)
    rec = s.get("messages_recorded", {})
    events = {t: {"published": published.get(t, 0), "recorded": rec.get(t, 0)} for t in EVENT_TOPICS}
    states, images = {}, {}
    for m in BagReader(out / "bag").messages(topics=["/edem/element_states", "/render/image/compressed"]):
        if m.topic == "/edem/element_states":
            h = deserialize_message(m.data, ElementStates).header
            states[(h.stamp.sec, h.stamp.nanosec)] = m.log_time
        else:
            h = deserialize_message(m.data, CompressedImage).header
            images[(h.stamp.sec, h.stamp.nanosec)] = m.log_time
    lat = sorted((k, (images[k] - states[k]) / 1e6) for k in images if k in states)
    chunks = 0
    try:
        for f in sorted((out / "bag").glob("*.mcap")):
            with open(f, "rb") as fh:
                summ = make_reader(fh).get_summary()
                chunks += len(summ.chunk_indexes) if summ is not None else 0
    except Exception:  # noqa: BLE001 - an unfinalized bag: no summary, no allowance
        pass
    if "bag_recorder" in rss:
        rss["bag_recorder"]["chunks_written"] = chunks
        rss["bag_recorder"]["allowance_mb"] = round(CHUNK_INDEX_BYTES * chunks / 2**20, 1)
    n = len(lat)
    latency = {"frames": n,
               "second_quarter": _median([v for _k, v in lat[n // 4:n // 2]]),
               "last_quarter": _median([v for _k, v in lat[3 * n // 4:]])}
    return {"duration_wall_s": s.get("wall_time_s"), "frames": s.get("frames"), "impacts": s.get("impacts"),
            "springs_broken": s.get("springs_broken"), "elements_fractured": s.get("elements_fractured"),
            "realtime_factor": s.get("realtime_factor"), "failure": s.get("failure"),
            "rss_mb": rss, "events": events, "latency_ms": latency}


def check(r: dict) -> list[str]:
    bad = []
    if r.get("failure"):  # an interruption by the soak's own SIGINT is not a failure
        bad.append(f"run failed: {r['failure']}")
    for node, m in r["rss_mb"].items():
        if m["growth"] > max(20.0, 0.10 * m["after_warmup"]) + m.get("allowance_mb", 0.0):
            bad.append(f"{node}: resident memory grew {m['growth']} MiB after warm-up ({m['after_warmup']} -> {m['end']})")
    for t, c in r["events"].items():
        if c["published"] != c["recorded"]:
            bad.append(f"{t}: {c['published']} published, {c['recorded']} recorded")
    lq, sq = r["latency_ms"]["last_quarter"], r["latency_ms"]["second_quarter"]
    if lq is None or sq is None:
        bad.append("no rendered frames to measure latency on")
    elif lq - sq > max(50.0, 0.5 * sq):
        bad.append(f"pipeline latency grew from {sq:.0f} ms to {lq:.0f} ms")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="wall-clock minutes to run (realtime mode; the "
                    "run is stopped with SIGINT, which finalizes it, if it has not finished by then)")
    ap.add_argument("--scene", default=str(ROOT / "test" / "e2e" / "soak_wall.yaml"))
    ap.add_argument("--out", default=f"runs/soak-{time.strftime('%Y%m%d-%H%M%S')}")
    a = ap.parse_args(argv)
    exe = ROOT / "install" / "destruction_sim" / "lib" / "destruction_sim" / "dsim"
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "destruction_sim.cli.dsim"]),
           "run", a.scene, "--mode", "realtime", "--duration", str(60.0 * a.minutes), "--out", a.out]
    print("soak:", " ".join(cmd), flush=True)
    p = subprocess.Popen(cmd, env=dict(os.environ))
    try:
        rc = p.wait(timeout=60.0 * a.minutes)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)           # a clean stop: every node closes, the bag is finalized
        rc = p.wait(timeout=300)
    if rc not in (0, 130):
        print(f"soak: dsim run exited {rc}", file=sys.stderr)
        return rc
    r = analyze(Path(a.out))
    (Path(a.out) / "soak.json").write_text(json.dumps(r, indent=2) + "\n")
    print(json.dumps(r, indent=2))
    bad = check(r)
    for b in bad:
        print("soak: FAIL", b, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
