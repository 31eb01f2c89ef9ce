"""Peer of test_edem_io: talks to a running edem_node like a robot's software would.

1. calls /edem/spawn_impactor with a NaN velocity: must be refused with a reason;
2. calls it with a sane kinematic sphere: must be accepted;
3. streams PoseStamped on /edem/impactor_pose along a line and reads /edem/element_states:
   the impactor element must follow the commanded positions;
4. sends a pose in an unknown frame: ignored (the element does not jump there);
5. floods the spawn service with 20 requests at once: at most 5 accepted, the rest refused
   as rate limited, every one answered;
6. sends the sane request of 2 again (as a client whose answer was lost would): answered with
   the object spawned in 2, not a second one.
Prints one line per check: "OK name" or "FAIL name why", then "DONE".
"""
import math
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from destruction_sim.messages import conversions as cv
from destruction_sim_msgs.msg import ElementStates
from destruction_sim_msgs.srv import SpawnImpactor


def main():
    timeout = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("io_peer")
    last = {}
    node.create_subscription(ElementStates, "/edem/element_states", lambda m: last.__setitem__("s", m),
                             QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                        reliability=ReliabilityPolicy.BEST_EFFORT))
    pose_pub = node.create_publisher(PoseStamped, "/edem/impactor_pose", 10)
    cli = node.create_client(SpawnImpactor, "/edem/spawn_impactor")
    if not cli.wait_for_service(timeout_sec=timeout):
        print("FAIL service not available"); print("DONE"); return
    t0 = time.monotonic()
    while "s" not in last and time.monotonic() - t0 < timeout:   # frames flowing (kernels compiled)
        rclpy.spin_once(node, timeout_sec=0.1)

    def call(req):
        fut = cli.call_async(req)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=timeout)
        return fut.result()

    bad = SpawnImpactor.Request(shape=0, radius=0.05, mass=2.0)
    bad.pose.position.z, bad.pose.orientation.w = 0.5, 1.0
    bad.linear_velocity.x = math.nan
    r = call(bad)
    print("OK nan_refused" if r and not r.accepted and "not finite" in r.reason
          else f"FAIL nan_refused {r}")
    good = SpawnImpactor.Request(shape=0, radius=0.05, mass=2.0, kinematic=True, name="probe")
    good.pose.position.x, good.pose.position.y, good.pose.position.z = 0.0, -0.6, 0.5
    good.pose.orientation.w = 1.0
    r = call(good)
    ok = r is not None and r.accepted
    print("OK spawn_accepted" if ok else f"FAIL spawn_accepted {r}")
    oid = r.object_id if ok else None
    # stream poses: x goes from 0 to 0.3 m over 1.5 s of wall time, then stays; the element
    # must settle within 2 cm of the last pose (a later frame than the pose, whatever the lag)
    t0 = time.monotonic()
    errs = []
    while time.monotonic() - t0 < 30.0:
        t = time.monotonic() - t0
        x = min(t, 1.5) / 1.5 * 0.3
        p = PoseStamped()
        p.header.frame_id = "world"
        p.header.stamp = node.get_clock().now().to_msg()
        p.pose.position.x, p.pose.position.y, p.pose.position.z = x, -0.6, 0.5
        p.pose.orientation.w = 1.0
        pose_pub.publish(p)
        rclpy.spin_once(node, timeout_sec=0.02)
        if t > 1.6 and "s" in last and oid is not None:
            s = last["s"]
            idx = np.nonzero(cv.get(s, "object_ids") == oid)[0]
            if len(idx):
                errs.append(float(np.linalg.norm(cv.get(s, "positions", (-1, 3))[idx[0]] - [0.3, -0.6, 0.5])))
                if len(errs) > 5 and max(errs[-5:]) < 0.02:
                    break
    errs = errs[-5:]
    print("OK pose_followed" if errs and max(errs) < 0.02 else f"FAIL pose_followed errors {errs[:5]}")
    # a pose in another frame is ignored
    for _ in range(20):
        p = PoseStamped()
        p.header.frame_id = "base_link"
        p.pose.position.x, p.pose.position.y, p.pose.position.z = 5.0, 5.0, 5.0
        p.pose.orientation.w = 1.0
        pose_pub.publish(p)
        rclpy.spin_once(node, timeout_sec=0.02)
    time.sleep(0.3)
    for _ in range(20):
        rclpy.spin_once(node, timeout_sec=0.02)
    s = last.get("s")
    idx = np.nonzero(cv.get(s, "object_ids") == oid)[0] if s is not None and oid is not None else []
    far = len(idx) and np.linalg.norm(cv.get(s, "positions", (-1, 3))[idx[0]] - [5, 5, 5]) < 1.0
    print("OK foreign_frame_ignored" if len(idx) and not far else "FAIL foreign_frame_ignored")
    # a flood: 20 spawn requests at once; the node accepts at most spawn_rate_limit_hz (5)
    # per second and refuses the rest with a reason, and keeps running
    flood = SpawnImpactor.Request(shape=0, radius=0.02, mass=0.1)
    flood.pose.position.x, flood.pose.position.y, flood.pose.position.z = 1.5, 1.5, 0.1
    flood.pose.orientation.w = 1.0
    futs = [cli.call_async(flood) for _ in range(20)]
    t0 = time.monotonic()
    while not all(f.done() for f in futs) and time.monotonic() - t0 < timeout:
        rclpy.spin_once(node, timeout_sec=0.05)
    res = [f.result() for f in futs if f.done()]
    acc = sum(r.accepted for r in res)
    limited = sum((not r.accepted) and "rate limited" in r.reason for r in res)
    print("OK flood_rate_limited" if len(res) == 20 and 1 <= acc <= 5 and acc + limited == 20
          else f"FAIL flood_rate_limited answered {len(res)} accepted {acc} rate-limited {limited}")
    r = call(good)  # the node is still up and answering: the same named request is a repeat
    print("OK still_serving" if r is not None else "FAIL still_serving")
    print("OK repeat_same_object" if r is not None and r.accepted and r.object_id == oid
          else f"FAIL repeat_same_object {r} (first: {oid})")
    print("DONE", flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
