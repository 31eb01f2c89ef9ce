"""Thin rclpy nodes: messages -> arrays -> core -> messages."""
