"""Pure simulation code (numpy/numba). Nothing under core/ imports rclpy."""
