"""Peer process of test_roundtrip: `pub` publishes seeded messages of every type of
destruction_sim_msgs; `sub` rebuilds the same messages and checks what arrives.

usage: python roundtrip_peer.py pub|sub N_LARGE TIMEOUT_S
`sub` prints one line per type: "OK Type" or "FAIL Type reason", then "DONE".
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

sys.path.insert(0, str(Path(__file__).parent))
from msgfill import fill, msg_class  # noqa: E402

MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
TYPES = sorted(p.stem for p in MSG_DIR.glob("*.msg"))
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


def same(a, b) -> bool:
    if hasattr(a, "shape") or hasattr(b, "shape"):
        import numpy as np
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b


def expected(name: str, n_large: int):
    n = n_large if name == "ElementStates" else 7
    return fill(msg_class(f"destruction_sim_msgs/msg/{name}"), seed=len(name) * 7919, n=n)


def main() -> int:
    role, n_large, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node(f"roundtrip_{role}")
    got: dict[str, object] = {}
    if role == "pub":
        pubs = {t: node.create_publisher(msg_class(f"destruction_sim_msgs/msg/{t}"), f"/rt/{t}", QOS)
                for t in TYPES}
        for t, p in pubs.items():
            p.publish(expected(t, n_large))
        srv_t = msg_class("destruction_sim_msgs/srv/SpawnImpactor")

        def serve(req, resp):
            want_req = fill(srv_t.Request, seed=11, n=2)
            r = fill(srv_t.Response, seed=12, n=2)
            if req != want_req:
                r.reason = "request differs: " + str([f for f in req.get_fields_and_field_types()
                                                       if not same(getattr(req, f), getattr(want_req, f))])
            return r
        node.create_service(srv_t, "/rt/spawn", serve)
        done = node.create_subscription(msg_class("std_msgs/msg/String"), "/rt/done", lambda m: got.setdefault("x", m), 1)
        t0 = time.monotonic()
        while "x" not in got and time.monotonic() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.1)
        del done
    else:
        subs = [node.create_subscription(msg_class(f"destruction_sim_msgs/msg/{t}"), f"/rt/{t}",
                                         lambda m, t=t: got.setdefault(t, m), QOS) for t in TYPES]
        t0 = time.monotonic()
        while len(got) < len(TYPES) and time.monotonic() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.1)
        for t in TYPES:
            if t not in got:
                print(f"FAIL {t} not received within {timeout} s")
                continue
            want = expected(t, n_large)
            bad = [f for f in want.get_fields_and_field_types() if not same(getattr(got[t], f), getattr(want, f))]
            print(f"OK {t}" if not bad and got[t] == want else f"FAIL {t} fields differ: {bad}")
        srv_t = msg_class("destruction_sim_msgs/srv/SpawnImpactor")
        cli = node.create_client(srv_t, "/rt/spawn")
        if not cli.wait_for_service(timeout_sec=timeout):
            print("FAIL SpawnImpactor service not available")
        else:
            fut = cli.call_async(fill(srv_t.Request, seed=11, n=2))
            rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
            resp = fut.result()
            print("OK SpawnImpactor" if resp == fill(srv_t.Response, seed=12, n=2)
                  else f"FAIL SpawnImpactor {resp.reason if resp else 'no response'}")
        done = node.create_publisher(msg_class("std_msgs/msg/String"), "/rt/done", 1)
        for _ in range(20):
            done.publish(msg_class("std_msgs/msg/String")(data="done"))
            rclpy.spin_once(node, timeout_sec=0.05)
        print("DONE", flush=True)
        del subs
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
