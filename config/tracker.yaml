# tracker_node parameters (a ROS 2 parameter file), every parameter at its default.
#   ros2 run remote_ros tracker_node --ros-args --params-file config/tracker.yaml \
#       -r image:=/camera/image_raw
#   ros2 launch remote_ros tracker.launch.py image:=/camera/image_raw   (loads this file;
#       params_file:=my_tracker.yaml loads a user's copy instead)
# (here, without the ros2 CLI: tracker_node --ros-args --params-file ... after
# `source install/setup.bash`). "configure" parameters are read when the node is configured
# (at start with autostart); "run time" ones also change with `ros2 param set`.
# Descriptions and ranges: `tracker_node --help`, docs/node.md.
# Keyed `/**` (any node name, any namespace): it applies to remote_tracker as launched under
# namespace:=endoscope as well as to a node renamed with __node:=. A copy of it is the
# params_file:= of a launch.
/**:
  ros__parameters:
    # configure: REMOTE checkpoint file; empty: the shipped remote_ros/data/remote_sim.pt
    checkpoint: ""
    # configure: torch device: cpu, cuda, cuda:N, or auto (cuda when available)
    device: "cpu"
    # configure: CPU threads for inference; 0: auto (the free cores, timed 1 against N at
    # start-up)
    torch_threads: 0
    # configure: keyframe pairs run at once on the CPU, one engine thread each, while the
    # next frames come in (the same poses, published in order); 0: auto (the free cores at
    # configure, 1 on a GPU); 1: one pair at a time on torch_threads threads
    pair_workers: 0
    # configure: network arithmetic: auto (bf16 where the device has native bf16, else
    # fp32), fp32, bf16, int8 (backend onnxruntime)
    precision: "auto"
    # configure: inference engine: torch, onnxruntime (CPU; encoder and pair head exported
    # at start-up), auto (torch on a GPU or an AMX CPU, else ONNX Runtime int8 when it
    # passes its accuracy check)
    backend: "auto"
    # configure: k: a pose for every k-th frame by stamp (the paper: 4); 0: the
    # checkpoint's training stride (4 without one)
    frame_stride: 0
    # configure: keyframes by measured image motion (pixels at the network input): a frame
    # at or after frame_stride is the next keyframe once the image has moved this much;
    # 0: the fixed stride (the paper's); negative: the checkpoint's (0 without one)
    keyframe_motion_px: -1.0
    # configure: with keyframe_motion_px, the latest keyframe in frame periods; 0: the
    # checkpoint's (16 without one)
    keyframe_max_span: 0
    # configure: network input size in pixels; 0 and 0: the model's (its config's input_size)
    input_height: 0
    input_width: 0
    # configure: [x, y, width, height] cut from each image (native pixels) before resizing;
    # [0, 0, 0, 0]: the checkpoint's training crop (none without one; a checkpoint may
    # say "center": the centred square of each frame). NEPose 1920x1080:
    # [420, 0, 1080, 1080]; [0, 0, W, H] of the camera forces whole frames
    crop: [0, 0, 0, 0]
    # configure: raw: sensor_msgs/Image on `image`; compressed: CompressedImage on `image`
    image_transport: "raw"
    # configure: image subscription reliability: auto (match the publishers), reliable,
    # best_effort
    qos: "auto"
    # configure: image subscription history depth
    qos_depth: 5
    # configure: seconds between checks of the image publishers' QoS
    qos_check_period: 1.0
    # run time: poses kept in ~/path (oldest dropped)
    path_max_size: 1024
    # configure: axes of world_frame: optical (those of initial_pose's frame: with the
    # identity, the first camera optical frame, x right, y down, z forward; the bags' world)
    # or rep103 (rotated: x along the first view direction, y left, z up)
    world_axes: "optical"
    # configure: [x, y, z, qx, qy, qz, qw] of the tracked frame (base_frame if set, else
    # the camera) at the first frame, in world_frame before the world_axes rotation
    # (metres; ROS quaternion order, w last)
    initial_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # configure: frame periods a keyframe's stamp may be late (early side: at most 0.5)
    # before a gap re-anchors; 1.0 bridges one dropped keyframe
    pairing_tolerance: 1.0
    # configure: fuse each pair with the motion prior (the published covariance is the fused
    # one); false: the network's own motion (the paper's raw numbers)
    fusion: true
    # configure: nominal camera frame period in seconds; 0: estimated from the stamps
    frame_period: 0.0
    # run time: frame id of the poses, path, odometry and TF parent (the bags' too)
    world_frame: "world"
    # run time: the camera's optical frame id in TF and odometry; empty: the image
    # header's frame id
    camera_frame: ""
    # run time: the tracked body's frame id (e.g. the tool the endoscope is mounted on);
    # empty: the camera is tracked. Set it together with camera_to_base
    base_frame: ""
    # run time: [x, y, z, qx, qy, qz, qw]: pose of camera_frame in base_frame (metres; a
    # hand-eye calibration's camera-to-tool transform); used when base_frame is set
    camera_to_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    # run time: broadcast world -> camera (or world -> base, base -> camera on /tf_static)
    publish_tf: true
    # run time: odometry covariance at the initial pose (floor; position m^2, orientation
    # rad^2) and added per chained pair
    position_variance_floor: 1.0e-8
    orientation_variance_floor: 1.0e-6
    position_variance_per_pair: 1.0e-6
    orientation_variance_per_pair: 1.0e-4
    # run time: ~/odom while lost: held_pose (last pose, covariance 9999), null_pose
    # (identity, covariance 9999, as rtabmap) or none
    publish_when_lost: "held_pose"
    # run time: degenerate ("lost") frames: mean intensity (0..1) below dark_level or above
    # bright_level, or intensity std below min_contrast
    dark_level: 0.02
    bright_level: 0.98
    min_contrast: 0.004
    # run time: warn once when camera_info's field of view differs from the training
    # intrinsics' by more than this fraction
    fov_tolerance: 0.1
    # configure: seconds between /diagnostics messages
    diagnostics_period: 1.0
    # configure: warn when fewer than this fraction of the publisher's frames arrive
    rate_warning_ratio: 0.5
    # configure and activate at start-up (false: wait for `ros2 lifecycle set`)
    autostart: true
