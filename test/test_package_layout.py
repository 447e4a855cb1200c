"""The package resolves the way `ros2 run` resolves it, and its executables start."""

import os
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory

EXECUTABLES = ["tracker_node", "remote"]


def test_ament_index_resolves_package() -> None:
    prefix = Path(get_package_prefix("remote_ros"))
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / "remote_ros"
    assert marker.is_file()
    share = Path(get_package_share_directory("remote_ros"))
    manifest = ET.parse(share / "package.xml").getroot()
    assert manifest.get("format") == "3"
    assert manifest.findtext("name") == "remote_ros"
    assert manifest.findtext("export/build_type") == "ament_python"
    depends = {e.text for e in manifest.findall("exec_depend")}
    for dep in ["rclpy", "sensor_msgs", "geometry_msgs", "nav_msgs", "std_srvs", "diagnostic_msgs"]:
        assert dep in depends


def test_executables_live_where_ros2_run_looks() -> None:
    lib = Path(get_package_prefix("remote_ros")) / "lib" / "remote_ros"
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f"{exe} missing"
        assert os.access(exe, os.X_OK), f"{exe} not executable"


def test_tracker_node_executable_runs_through_the_index() -> None:
    exe = Path(get_package_prefix("remote_ros")) / "lib" / "remote_ros" / "tracker_node"
    proc = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "tracker_node" in proc.stdout + proc.stderr


def test_remote_command_is_on_path() -> None:
    proc = subprocess.run(["remote", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "usage: remote" in proc.stdout
