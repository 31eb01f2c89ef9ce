"""Count messages on a topic until N arrive or T seconds pass; print RECEIVED n."""
import importlib
import sys
import time

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

topic, typ, want, timeout = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
pkg, ns, name = typ.split("/")
cls = getattr(importlib.import_module(f"{pkg}.{ns}"), name)
rclpy.init()
node = rclpy.create_node("count_sub")
got = []
node.create_subscription(cls, topic, lambda m: got.append(m.frame if hasattr(m, "frame") else 0),
                         QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
t0 = time.monotonic()
while len(got) < want and time.monotonic() - t0 < timeout:
    rclpy.spin_once(node, timeout_sec=0.1)
print(f"RECEIVED {len(got)}", flush=True)
node.destroy_node()
rclpy.shutdown()
