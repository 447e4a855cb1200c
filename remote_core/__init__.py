"""remote_core: the REMOTE method as a pure library (torch, numpy, OpenCV; no ROS)."""
