"""msg_bridge: ROS messages and rosbag2 MCAP bags <-> numpy arrays, for rclpy and rosbags types."""
