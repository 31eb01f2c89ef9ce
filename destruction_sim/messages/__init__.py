"""Message conversion: numpy arrays <-> ROS message fields (``conversions``) and messages ->
renderer (``msg_frames``, the one drawing path of render_node and ``dsim render``).

The layer between the pure core and renderer below and the rclpy nodes above: it reads
and fills generated message objects but never creates ROS entities.
"""
__all__ = ["conversions", "msg_frames"]
