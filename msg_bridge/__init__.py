"""msg_bridge: ROS messages and rosbag2 MCAP bags <-> numpy arrays, for rclpy and rosbags types.

Modules: ``types`` (the message classes of each backend), ``image`` (Image / CompressedImage <->
RGB), ``pose`` (4x4 poses <-> Pose, PoseStamped, PoseWithCovariance, Odometry, Path; camera info),
``camera_info`` (K <-> CameraInfo), ``stamp`` (Time <-> integer ns), ``bag`` (atomic MCAP bag
writing and bag-backed sequences). Quaternion order (ROS x, y, z, w) is converted here only.
msg_bridge does not import remote_core.
"""
