"""rosbag2-format MCAP bags written and read with the mcap library (no ROS needed)."""
