"""rclpy shells around the core: one small Node class per file."""
