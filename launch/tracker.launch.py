"""Launch the REMOTE tracker (share/remote_ros/launch/tracker.launch.py).

    ros2 launch remote_ros tracker.launch.py namespace:=endoscope image:=/camera/image_raw \
        params_file:=my_tracker.yaml base_frame:=tool0 \
        camera_to_base:="[0.0, 0.0, 0.12, 0.0, 0.0, 0.0, 1.0]" autostart:=false
    ros2 launch remote_ros tracker.launch.py --show-args      (every argument, with its default)

tracker_node runs as a lifecycle node ``<namespace>/remote_tracker`` with ``params_file`` (the
installed config/tracker.yaml unless given) and, over it, the arguments given here. An empty
optional argument (``checkpoint``, ``camera_info``, ``base_frame``, ``camera_to_base``) passes
nothing, so the parameter file's value (or the node's default) holds. With ``autostart:=false``
the node waits unconfigured for ``ros2 lifecycle set <node> configure`` then ``activate``.

A node that exits with an error (a missing checkpoint, a bad parameter) ends the launch with a
non-zero exit status, unless ``respawn:=true`` starts it again after ``respawn_delay`` seconds,
at most ``respawn_max_retries`` times (default 3; -1: no limit), so that a node that cannot
start does not restart forever.
`launch` returns non-zero only for an error raised in the launch itself (a Shutdown event ends
it with 0), so the exit handler raises one that names the node and its exit code.
``use_rviz:=true`` also starts rviz2 with config/tracker.rviz (rviz2 must be installed).
tracker.launch.xml takes the same arguments and includes this file. docs/node.md has the rest.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "remote_ros"
NODE_NAME = "remote_tracker"
PARAMS_FILE_DESCRIPTION = "ROS 2 parameter file of the node (default: the installed tracker.yaml)"
# name, default, description: every argument but params_file, whose default is a path.
ARGUMENTS = (
    ("namespace", "", "namespace of the node and of its ~/ topics"),
    ("image", "/camera/image_raw", "image topic to track (sensor_msgs/Image)"),
    (
        "camera_info",
        "",
        "camera_info topic; empty: the one beside the image topic (.../camera_info)",
    ),
    ("autostart", "true", "configure and activate at start (false: wait for ros2 lifecycle set)"),
    ("checkpoint", "", "REMOTE checkpoint file; empty: the params_file's (the shipped one)"),
    ("base_frame", "", "frame id of the tracked body (tool, flange); empty: the params_file's"),
    (
        "camera_to_base",
        "",
        "[x, y, z, qx, qy, qz, qw]: camera pose in base_frame (m); empty: the params_file's",
    ),
    ("use_sim_time", "false", "use /clock (true when replaying a bag with --clock)"),
    ("log_level", "info", "log level of the node: debug, info, warn, error, fatal"),
    ("respawn", "false", "start the node again when it exits"),
    ("respawn_delay", "2.0", "seconds to wait before a respawn"),
    (
        "respawn_max_retries",
        "3",
        "respawns before the launch gives up on a node that keeps exiting (-1: no limit)",
    ),
    ("use_rviz", "false", "also start rviz2 with config/tracker.rviz (rviz2 must be installed)"),
)
TRUE_WORDS = ("true", "1", "yes", "on")
FALSE_WORDS = ("false", "0", "no", "off")


def _flag(name: str, text: str) -> bool:
    """A true/false launch argument; ValueError names it when it is neither."""
    if text.strip().lower() in TRUE_WORDS:
        return True
    if text.strip().lower() in FALSE_WORDS:
        return False
    raise ValueError(f"launch argument {name}:={text!r} is not true or false")


def _pose(name: str, text: str) -> list[float]:
    """A ``[x, y, z, qx, qy, qz, qw]`` launch argument as 7 floats (the node checks the rest)."""
    items = [item for item in text.strip().strip("[]").split(",") if item.strip()]
    try:
        pose = [float(item) for item in items]
    except ValueError:
        pose = []
    if len(pose) != 7:
        raise ValueError(
            f"launch argument {name}:={text!r} is not [x, y, z, qx, qy, qz, qw] (7 numbers)"
        )
    return pose


def _tracker(context) -> list:
    """The lifecycle node and its exit handler, from the launch arguments' values."""
    value = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    respawn_delay = float(value["respawn_delay"])
    if respawn_delay < 0.0:
        raise ValueError(f"launch argument respawn_delay:={respawn_delay} is negative")
    respawn = _flag("respawn", value["respawn"])
    try:
        max_retries = int(value["respawn_max_retries"])
    except ValueError:
        max_retries = -2
    if max_retries < -1:
        raise ValueError(
            f"launch argument respawn_max_retries:={value['respawn_max_retries']!r} is not a "
            "whole number >= -1"
        )
    overrides = {
        "autostart": _flag("autostart", value["autostart"]),
        "use_sim_time": _flag("use_sim_time", value["use_sim_time"]),
    }
    if value["checkpoint"]:
        overrides["checkpoint"] = value["checkpoint"]
    if value["base_frame"]:
        overrides["base_frame"] = value["base_frame"]
    if value["camera_to_base"]:
        overrides["camera_to_base"] = _pose("camera_to_base", value["camera_to_base"])
    remappings = [("image", value["image"])]
    if value["camera_info"]:
        remappings.append(("camera_info", value["camera_info"]))
    tracker = LifecycleNode(
        package=PACKAGE,
        executable="tracker_node",
        name=NODE_NAME,
        namespace=value["namespace"],
        output="screen",
        parameters=[LaunchConfiguration("params_file").perform(context), overrides],
        remappings=remappings,
        ros_arguments=["--log-level", value["log_level"]],
        respawn=respawn,
        respawn_delay=respawn_delay,
        respawn_max_retries=max_retries,
    )
    exits = 0

    def on_exit(event, exit_context) -> None:
        nonlocal exits
        exits += 1
        respawned = respawn and (max_retries < 0 or exits <= max_retries)
        if event.returncode == 0 or respawned or exit_context.is_shutdown:
            return
        after = f" after {exits - 1} respawn(s)" if respawn else ""
        raise RuntimeError(
            f"{NODE_NAME} (tracker_node) exited with code {event.returncode}{after}: its error "
            "is above; the launch ends"
        )

    return [tracker, RegisterEventHandler(OnProcessExit(target_action=tracker, on_exit=on_exit))]


def generate_launch_description() -> LaunchDescription:
    """The arguments, the tracker node (with its exit handler) and, with use_rviz, rviz2."""
    share = FindPackageShare(PACKAGE)
    declared = [
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([share, "config", "tracker.yaml"]),
            description=PARAMS_FILE_DESCRIPTION,
        ),
        *(
            DeclareLaunchArgument(name, default_value=default, description=description)
            for name, default, description in ARGUMENTS
        ),
    ]
    rviz = Node(
        package="rviz2",
        executable="rviz2",
        arguments=["-d", PathJoinSubstitution([share, "config", "tracker.rviz"])],
        output="screen",
        condition=IfCondition(LaunchConfiguration("use_rviz")),
    )
    # rviz2 first: without it installed, use_rviz:=true stops the launch before the node starts
    # (a node started after the failure would be left running).
    return LaunchDescription([*declared, rviz, OpaqueFunction(function=_tracker)])
