# tracker_node parameters (a ROS 2 parameter file), every parameter at its default.
#   ros2 run remote_ros tracker_node --ros-args --params-file config/tracker.yaml \
#       -r image:=/camera/image_raw
# (here, without the ros2 CLI: tracker_node --ros-args --params-file ... after
# `source install/setup.bash`). All parameters are read once at start-up.
# Descriptions and ranges: `tracker_node --help`, docs/node.md.
remote_tracker:
  ros__parameters:
    # REMOTE checkpoint file; empty: the shipped remote_ros/data/remote_sim.pt
    checkpoint: ""
    # torch device: cpu, cuda, cuda:N, or auto (cuda when available)
    device: "cpu"
    # CPU threads for inference; 0: torch's default (all cores)
    torch_threads: 0
    # network arithmetic: auto (bf16 where the device has native bf16, else fp32), fp32, bf16
    precision: "auto"
    # k: a pose for every k-th frame by stamp (the paper: 4)
    frame_stride: 4
    # network input size in pixels; 0 and 0: the model's (its config's input_size)
    input_height: 0
    input_width: 0
    # [x, y, width, height] cut from each image (native pixels) before resizing;
    # width or height 0: no crop. NEPose 1920x1080: [420, 0, 1080, 1080]
    crop: [0, 0, 0, 0]
    # raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage on `image`
    image_transport: "raw"
    # image subscription reliability: auto (match the publishers), reliable, best_effort
    qos: "auto"
    # image subscription history depth
    qos_depth: 5
    # seconds between checks of the image publishers' QoS
    qos_check_period: 1.0
    # poses kept in ~/path (oldest dropped)
    path_max_size: 1024
    # [x, y, z, qx, qy, qz, qw] of the first frame's camera in world_frame
    # (metres; ROS quaternion order, w last)
    initial_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # frame periods a keyframe's stamp may be late (early side: at most 0.5) before a
    # gap re-anchors; 1.0 bridges one dropped keyframe
    pairing_tolerance: 1.0
    # nominal camera frame period in seconds; 0: estimated from the received stamps
    frame_period: 0.0
    # frame id of the poses, path and odometry
    world_frame: "odom"
    # odometry child frame id; empty: the image header's frame id
    camera_frame: ""
    # odometry covariance: variances added per chained pair (position m^2, orientation rad^2)
    position_variance_per_pair: 1.0e-6
    orientation_variance_per_pair: 1.0e-4
    # degenerate ("lost") frames: mean intensity (0..1) below dark_level or above
    # bright_level, or intensity std below min_contrast
    dark_level: 0.02
    bright_level: 0.98
    min_contrast: 0.004
    # seconds between /diagnostics messages
    diagnostics_period: 1.0
    # warn when fewer than this fraction of the publisher's frames arrive
    rate_warning_ratio: 0.5
    # extra seconds of work per processed frame (to test behaviour under load)
    processing_delay: 0.0
