"""The launch files and parameter file as installed, checked without the launch system.

launch and launch_ros are not on PyPI: test/test_ros2_launch.py (slow) runs the real
`ros2 launch` built from ../shared/vendor/ros2-tools. These fast checks run everywhere: ros2launch
finds a launch file in the package's share directory the way `os.walk` does (directory symlinks
not followed); the Python file compiles and uses only launch/launch_ros names; the XML file
declares the same arguments (names, defaults, descriptions) and passes each to the Python file;
config/tracker.yaml is keyed ``/**`` with only real parameters and applies to the node under a
namespace.
"""

from __future__ import annotations

import ast
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import rclpy
import yaml
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from rclpy.node import Node

from remote_ros.node_params import PARAMETERS, declare_parameters, read_settings

PACKAGE = "remote_ros"
SOURCE = Path(__file__).resolve().parents[1]
EXPECTED_ARGUMENTS = {
    "params_file",
    "autostart",
    "log_level",
    "respawn",
    "respawn_delay",
    "respawn_max_retries",
    "use_rviz",
    "image",
    "camera_info",
    "namespace",
    "use_sim_time",
    "checkpoint",
    "base_frame",
    "camera_to_base",
}
# Public names of launch / launch_ros (Jazzy) the Python launch file may import.
LAUNCH_API = {
    "launch": {"LaunchDescription"},
    "launch.actions": {
        "DeclareLaunchArgument",
        "GroupAction",
        "IncludeLaunchDescription",
        "OpaqueFunction",
        "RegisterEventHandler",
    },
    "launch.conditions": {"IfCondition", "UnlessCondition"},
    "launch.event_handlers": {"OnProcessExit"},
    "launch.substitutions": {"LaunchConfiguration", "PathJoinSubstitution", "TextSubstitution"},
    "launch_ros.actions": {"Node", "LifecycleNode", "PushRosNamespace"},
    "launch_ros.parameter_descriptions": {"ParameterValue", "ParameterFile"},
    "launch_ros.substitutions": {"FindPackageShare"},
}
# Tags and attributes of the launch XML frontend the XML launch file may use.
XML_API = {
    "launch": set(),
    "arg": {"name", "default", "description", "value"},
    "include": {"file"},
}
SHARE_PREFIX = f"$(find-pkg-share {PACKAGE})/"


def share() -> Path:
    return Path(get_package_share_directory(PACKAGE))


def python_tables() -> dict[str, object]:
    """The Python launch file's module-level constants (ARGUMENTS, ...), read without running it."""
    tree = ast.parse((share() / "launch" / "tracker.launch.py").read_text())
    return {
        node.targets[0].id: ast.literal_eval(node.value)
        for node in tree.body
        if isinstance(node, ast.Assign)
        and isinstance(node.targets[0], ast.Name)
        and isinstance(node.value, ast.Constant | ast.Tuple)
    }


def test_os_walk_finds_every_launch_and_config_file_without_following_links() -> None:
    # ros2launch's get_share_file_path_from_package: os.walk (followlinks=False) of the share dir.
    found: dict[str, list[Path]] = {}
    for root, _dirs, files in os.walk(share(), followlinks=False):
        for name in files:
            found.setdefault(name, []).append(Path(root) / name)
    shipped = sorted(SOURCE.glob("launch/*.launch.*")) + sorted(SOURCE.glob("config/*"))
    assert len(shipped) >= 5
    for source in shipped:
        where = found.get(source.name, [])
        assert len(where) == 1, (
            f"os.walk (no symlink following) finds {source.name} {len(where)} times under "
            f"{share()}; ros2launch needs it exactly once"
        )
        (installed,) = where
        assert installed.parent == share() / source.parent.name
        assert installed.read_bytes() == source.read_bytes()
    assert (Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / "tracker_node").is_file()


def test_python_launch_file_compiles_and_uses_only_launch_names() -> None:
    path = share() / "launch" / "tracker.launch.py"
    tree = ast.parse(path.read_text(), filename=str(path))
    compile(tree, str(path), "exec")
    imported: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            pytest.fail(f"plain import in the launch file: {[a.name for a in node.names]}")
        if isinstance(node, ast.ImportFrom):
            imported.setdefault(node.module, set()).update(a.name for a in node.names)
    for module, names in imported.items():
        assert module in LAUNCH_API, f"{module} is not launch/launch_ros"
        assert names <= LAUNCH_API[module], f"{module}: {names - LAUNCH_API[module]}"
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    assert {"tracker_node", "config", "tracker.yaml", "tracker.rviz", "params_file"} <= strings
    tables = python_tables()
    assert (tables["PACKAGE"], tables["NODE_NAME"]) == (PACKAGE, "remote_tracker")
    declared = {name for name, _, _ in tables["ARGUMENTS"]} | {"params_file"}
    assert declared == EXPECTED_ARGUMENTS
    # Node parameters the launch sets exist in the node's table.
    names = {spec.name for spec in PARAMETERS}
    assert {"autostart", "checkpoint", "base_frame", "camera_to_base"} <= names
    assert "LifecycleNode" in imported["launch_ros.actions"]


def test_xml_launch_file_declares_the_same_arguments_and_passes_each_on() -> None:
    root = ET.parse(share() / "launch" / "tracker.launch.xml").getroot()
    assert root.tag == "launch"
    for element in root.iter():
        assert element.tag in XML_API, f"<{element.tag}> is not a launch XML tag used here"
        assert set(element.attrib) <= XML_API[element.tag], (element.tag, element.attrib)
    tables = python_tables()
    declared = {
        arg.get("name"): (arg.get("default"), arg.get("description")) for arg in root.findall("arg")
    }
    expected = {name: (default, text) for name, default, text in tables["ARGUMENTS"]}
    expected["params_file"] = (
        f"{SHARE_PREFIX}config/tracker.yaml",
        tables["PARAMS_FILE_DESCRIPTION"],
    )
    assert declared == expected
    (include,) = root.findall("include")
    assert include.get("file") == f"{SHARE_PREFIX}launch/tracker.launch.py"
    assert (share() / include.get("file")[len(SHARE_PREFIX) :]).is_file()
    passed = {arg.get("name"): arg.get("value") for arg in include.findall("arg")}
    assert passed == {name: f"$(var {name})" for name in expected}
    used = set(re.findall(r"\$\(var (\w+)\)", ET.tostring(root, encoding="unicode")))
    assert used == set(expected), "every argument used, none undeclared"


def test_parameter_file_is_keyed_for_any_node_and_lists_only_real_parameters() -> None:
    content = yaml.safe_load((share() / "config" / "tracker.yaml").read_text())
    assert list(content) == ["/**"]
    assert list(content["/**"]) == ["ros__parameters"]
    listed = content["/**"]["ros__parameters"]
    specs = {spec.name: spec for spec in PARAMETERS}
    assert set(listed) - set(specs) == set(), "keys that are no parameter of the table"
    assert set(listed) == set(specs)
    for name, value in listed.items():
        assert type(value) is type(specs[name].default), (name, value)


def test_parameter_file_applies_under_a_namespace(tmp_path: Path) -> None:
    # A user's copy of the shipped file with changed values, loaded by the node as the launch
    # file starts it under namespace:=endoscope.
    content = yaml.safe_load((share() / "config" / "tracker.yaml").read_text())
    (key,) = content  # whatever the shipped file's key, the copy keeps it
    content[key]["ros__parameters"].update(base_frame="tool0", path_max_size=77)
    user_file = tmp_path / "my_tracker.yaml"
    user_file.write_text(yaml.safe_dump(content))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node(
            "remote_tracker",
            namespace="endoscope",
            context=context,
            cli_args=["--ros-args", "--params-file", str(user_file)],
        )
        try:
            declare_parameters(node)
            settings = read_settings(node)
            assert node.get_fully_qualified_name() == "/endoscope/remote_tracker"
            assert (settings.base_frame, settings.path_max_size) == ("tool0", 77)
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()


def test_rviz_config_shows_the_node_outputs_in_world() -> None:
    config = yaml.safe_load((share() / "config" / "tracker.rviz").read_text())
    manager = config["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "world"
    topics = {d["Topic"]["Value"] for d in manager["Displays"] if isinstance(d.get("Topic"), dict)}
    assert {"/remote_tracker/odom", "/remote_tracker/path", "/remote_tracker/pose"} <= topics
    tools = {t["Class"]: t for t in manager["Tools"]}
    assert tools["rviz_default_plugins/SetInitialPose"]["Topic"]["Value"] == "/initialpose"
