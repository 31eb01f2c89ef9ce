"""rosbag2-compatible MCAP bags: writer, reader, metadata.yaml (no rclpy in the pure modules)."""
