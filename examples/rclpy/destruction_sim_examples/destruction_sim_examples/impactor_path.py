"""Drive the kinematic impactor along a path: a tool pushed through the wall.

    ros2 run destruction_sim_examples impactor_path --ros-args -p speed:=2.0

Publishes geometry_msgs/PoseStamped on /edem/impactor_pose at 100 Hz along a straight
line from `start` to `end` (m, frame `world`) at `speed` m/s, then holds the end pose.
edem_node moves its kinematic object (or spawns a ball of `impactor_radius` on the first
pose) there and takes its velocity from successive poses. It starts once `min_subscribers`
(default 1: edem_node) subscriptions have matched. Prints each pose it sends:

    POSE i=0 t=0.000 x=0.0000 y=-0.3000 z=0.2000
"""
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

RATE_HZ = 100.0


class ImpactorPath(Node):
    def __init__(self):
        super().__init__("impactor_path")
        self.start = [float(v) for v in self.declare_parameter("start", [0.0, -0.3, 0.2]).value]
        self.end = [float(v) for v in self.declare_parameter("end", [0.0, 0.3, 0.2]).value]
        self.speed = float(self.declare_parameter("speed", 2.0).value)           # m/s
        self.hold_s = float(self.declare_parameter("hold_s", 1.0).value)          # s at the end, then exit
        # subscriptions to wait for before moving: edem_node's; 2 when a recorder should have the
        # whole path (it subscribes once discovery shows it this publisher, ~0.1-2 s)
        self.min_subscribers = int(self.declare_parameter("min_subscribers", 1).value)
        length = sum((b - a) ** 2 for a, b in zip(self.start, self.end)) ** 0.5
        self.duration = length / self.speed
        # edem_node takes the newest pose only (best effort, keep_last(1)): no need to queue
        self.pub = self.create_publisher(PoseStamped, "/edem/impactor_pose",
                                         QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.i = 0
        self.t0 = None
        self.done = False
        self.timer = self.create_timer(1.0 / RATE_HZ, self.step)

    def step(self):
        # wait for edem_node's subscription (and min_subscribers in all), or the first poses go nowhere
        if self.t0 is None:
            if self.pub.get_subscription_count() < max(1, self.min_subscribers):
                return
            self.t0 = time.monotonic()
        t = time.monotonic() - self.t0
        s = min(1.0, t / self.duration) if self.duration > 0 else 1.0
        p = [a + s * (b - a) for a, b in zip(self.start, self.end)]
        msg = PoseStamped()
        msg.header.frame_id = "world"
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p
        msg.pose.orientation.w = 1.0
        self.pub.publish(msg)
        print(f"POSE i={self.i} t={t:.3f} x={p[0]:.4f} y={p[1]:.4f} z={p[2]:.4f}", flush=True)
        self.i += 1
        if t >= self.duration + self.hold_s:
            self.done = True


def main(args=None):
    rclpy.init(args=args)
    node = ImpactorPath()
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):   # Ctrl-C, SIGTERM
        pass
    print(f"SENT {node.i}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
