"""Call edem_node's spawn service: throw a steel ball at the wall.

    ros2 run destruction_sim_examples spawn_impactor --ros-args -p speed:=15.0

Sends one destruction_sim_msgs/srv/SpawnImpactor request (a sphere of `radius` m and
`mass` kg at `position`, moving along +y at `speed` m/s) and prints the answer:

    SPAWNED object_id=2 name=thrown_ball
or  REJECTED reason=...
"""
import sys

import rclpy
from rclpy.node import Node

from destruction_sim_msgs.srv import SpawnImpactor

ATTEMPTS = 6
ATTEMPT_TIMEOUT_S = 5.0


def main(args=None):
    rclpy.init(args=args)
    node = Node("spawn_impactor")
    radius = float(node.declare_parameter("radius", 0.05).value)
    mass = float(node.declare_parameter("mass", 4.0).value)
    position = [float(v) for v in node.declare_parameter("position", [0.0, -0.3, 0.2]).value]
    speed = float(node.declare_parameter("speed", 15.0).value)
    name = node.declare_parameter("object_name", "thrown_ball").value   # keep it: a repeat is known by it
    client = node.create_client(SpawnImpactor, "/edem/spawn_impactor")
    if not client.wait_for_service(timeout_sec=30.0):
        print("NO_SERVICE /edem/spawn_impactor", flush=True)
        sys.exit(1)
    req = SpawnImpactor.Request(shape=SpawnImpactor.Request.SHAPE_SPHERE, radius=radius, mass=mass, name=name)
    req.pose.position.x, req.pose.position.y, req.pose.position.z = position
    req.pose.orientation.w = 1.0
    req.linear_velocity.y = speed
    # A service answer can be lost while discovery has not finished on both sides, so ask
    # again after a while: edem_node answers a repeat of a named request with the object it
    # spawned already, it does not spawn a second one.
    resp = None
    attempts = ATTEMPTS if name else 1      # an unnamed request is not known as a repeat
    for attempt in range(attempts):
        future = client.call_async(req)
        rclpy.spin_until_future_complete(node, future, timeout_sec=ATTEMPT_TIMEOUT_S)
        if future.done():
            resp = future.result()
            break
        client.remove_pending_request(future)
        print(f"no answer after {ATTEMPT_TIMEOUT_S} s, asking again ({attempt + 2}/{attempts})",
              file=sys.stderr, flush=True)
    if resp is None:
        print("NO_ANSWER", flush=True)
        rc = 1
    elif resp.accepted:
        print(f"SPAWNED object_id={resp.object_id} name={name}", flush=True)
        rc = 0
    else:
        print(f"REJECTED reason={resp.reason}", flush=True)
        rc = 2
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(rc)


if __name__ == "__main__":
    main()
