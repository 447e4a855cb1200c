"""remote_ros: the rclpy nodes and the `remote` command line of the REMOTE endoscope tracker."""
