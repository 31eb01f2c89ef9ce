"""Transport rate of ElementStates between two processes (DDS on this machine).

    . tools/env.sh
    unshare -n -- bash -c 'ip link set lo up && python -m destruction_sim.bench.bench_transport'

For each element count (2048, 100 000) and each Fast DDS builtin transport setting
(DEFAULT: shared memory 512 KiB segment + UDP; LARGE_DATA: shared memory + TCP for
discovery-level large samples), a publisher process sends M reliable keep_last(8) messages
as fast as the subscriber takes them (at most ACK_WINDOW unacknowledged); the subscriber reports messages/s and MB/s.
Prints a table and writes bench_transport.json (or --json PATH).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from destruction_sim_msgs.msg import ElementStates

from destruction_sim.messages import conversions as cv


PEER = [sys.executable, "-m", "destruction_sim.bench.bench_transport", "--peer"]   # a child process per side
ACK_WINDOW = 7   # messages in flight at most (< the QoS depth 8)


def peer(role: str, n: int, count: int) -> None:
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=8, reliability=ReliabilityPolicy.RELIABLE)
    rclpy.init()
    node = rclpy.create_node(f"bench_{role}")
    if role == "pub":
        msg = ElementStates(count=n)
        rng = np.random.default_rng(0)
        for f, k in (("positions", 3), ("orientations", 4), ("linear_velocities", 3),
                     ("angular_velocities", 3), ("radii", 1)):
            cv.put(msg, f, rng.normal(size=n * k))
        cv.put(msg, "ids", np.arange(n))
        cv.put(msg, "object_ids", np.zeros(n))
        cv.put(msg, "active", np.ones(n))
        pub = node.create_publisher(ElementStates, "/bench/states", qos)
        while pub.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.5)
        for k in range(count + 20):
            msg.frame = k
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0)
            if (k + 1) % ACK_WINDOW == 0:
                # keep_last(8): unpaced, the writer overwrote samples not yet delivered (a quick
                # run got 9 of 20 6.5 MB messages); waiting for the acks every ACK_WINDOW keeps
                # the pipe full without losing any
                pub.wait_for_all_acked(Duration(seconds=30))
        time.sleep(2.0)
    else:
        got = []
        size = {}

        def cb(m):
            got.append(time.perf_counter())
            if not size:
                size["b"] = len(serialize_message(m))
        node.create_subscription(ElementStates, "/bench/states", cb, qos)
        t0 = time.monotonic()
        while len(got) < count and time.monotonic() - t0 < 120:
            rclpy.spin_once(node, timeout_sec=0.1)
        dt = got[-1] - got[min(10, len(got) - 1)] if len(got) > 11 else float("nan")
        k = len(got) - 1 - min(10, len(got) - 1)
        print(json.dumps({"received": len(got), "msgs_per_s": k / dt if dt > 0 else 0.0,
                          "MB_per_s": k * size.get("b", 0) / dt / 1e6 if dt > 0 else 0.0,
                          "message_bytes": size.get("b", 0)}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def run_case(n: int, count: int, transport: str, domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if transport != "DEFAULT":
        env["FASTDDS_BUILTIN_TRANSPORTS"] = transport
    else:
        env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
    sub = subprocess.Popen(PEER + ["sub", str(n), str(count)], env=env,
                           stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen(PEER + ["pub", str(n), str(count)], env=env)
    out, _ = sub.communicate(timeout=300)
    pub.wait(timeout=60)
    r = json.loads(out.strip().splitlines()[-1])
    r.update(elements=n, transport=transport)
    return r


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer", nargs=3)
    ap.add_argument("--json", default="bench_transport.json")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.peer:
        peer(a.peer[0], int(a.peer[1]), int(a.peer[2]))
        return 0
    rows = []
    d = 60
    for n, count in ((2048, 100 if a.quick else 600), (100_000, 20 if a.quick else 100)):
        for tr in ("DEFAULT", "LARGE_DATA"):
            d += 1
            rows.append(run_case(n, count, tr, d))
            r = rows[-1]
            print(f"{n:>7} elements  {tr:10s}  {r['msgs_per_s']:8.1f} msg/s  {r['MB_per_s']:8.1f} MB/s  "
                  f"({r['message_bytes'] / 1e6:.2f} MB/msg, {r['received']} received)", flush=True)
    with open(a.json, "w") as f:
        json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
