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


def main(args=None):
    rclpy.init(args=args)
    node = Node("spawn_impactor")
    radius = float(node.declare_parameter("radius", 0.05).value)
    mass = float(node.declare_parameter("mass", 4.0).value)
    position = [float(v) for v in node.declare_parameter("position", [0.0, -0.3, 0.2]).value]
    speed = float(node.declare_parameter("speed", 15.0).value)
    name = node.declare_parameter("object_name", "thrown_ball").value
    client = node.create_client(SpawnImpactor, "/edem/spawn_impactor")
    if not client.wait_for_service(timeout_sec=30.0):
        print("NO_SERVICE /edem/spawn_impactor", flush=True)
        sys.exit(1)
    req = SpawnImpactor.Request(shape=SpawnImpactor.Request.SHAPE_SPHERE, radius=radius, mass=mass, name=name)
    req.pose.position.x, req.pose.position.y, req.pose.position.z = position
    req.pose.orientation.w = 1.0
    req.linear_velocity.y = speed
    future = client.call_async(req)
    rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
    resp = future.result()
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
