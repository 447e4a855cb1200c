<?xml version="1.0"?>
<!-- The REMOTE tracker (share/remote_ros/launch/tracker.launch.xml), the same as tracker.launch.py:
       ros2 launch remote_ros tracker.launch.xml namespace:=endoscope params_file:=my_tracker.yaml
         autostart:=false base_frame:=tool0 camera_to_base:="[0.0, 0.0, 0.12, 0.0, 0.0, 0.0, 1.0]"
     It declares the same arguments and includes tracker.launch.py with them: the XML frontend of
     launch_ros (Jazzy) has no lifecycle_node tag, reads respawn_delay as a number when it parses
     the file (not from an argument), and its on_exit="shutdown" ends a launch with exit status 0
     after a failure; the Python file does all three. docs/node.md lists the arguments. -->
<launch>
  <arg name="params_file" default="$(find-pkg-share remote_ros)/config/tracker.yaml"
       description="ROS 2 parameter file of the node (default: the installed tracker.yaml)"/>
  <arg name="namespace" default="" description="namespace of the node and of its ~/ topics"/>
  <arg name="image" default="/camera/image_raw" description="image topic to track (sensor_msgs/Image)"/>
  <arg name="camera_info" default="" description="camera_info topic; empty: the one beside the image topic (.../camera_info)"/>
  <arg name="autostart" default="true" description="configure and activate at start (false: wait for ros2 lifecycle set)"/>
  <arg name="checkpoint" default="" description="REMOTE checkpoint file; empty: the params_file's (the shipped one)"/>
  <arg name="base_frame" default="" description="frame id of the tracked body (tool, flange); empty: the params_file's"/>
  <arg name="camera_to_base" default="" description="[x, y, z, qx, qy, qz, qw]: camera pose in base_frame (m); empty: the params_file's"/>
  <arg name="use_sim_time" default="false" description="use /clock (true when replaying a bag with --clock)"/>
  <arg name="log_level" default="info" description="log level of the node: debug, info, warn, error, fatal"/>
  <arg name="respawn" default="false" description="start the node again when it exits"/>
  <arg name="respawn_delay" default="2.0" description="seconds to wait before a respawn"/>
  <arg name="respawn_max_retries" default="3" description="respawns before the launch gives up on a node that keeps exiting (-1: no limit)"/>
  <arg name="use_rviz" default="false" description="also start rviz2 with config/tracker.rviz (rviz2 must be installed)"/>
  <include file="$(find-pkg-share remote_ros)/launch/tracker.launch.py">
    <arg name="params_file" value="$(var params_file)"/>
    <arg name="namespace" value="$(var namespace)"/>
    <arg name="image" value="$(var image)"/>
    <arg name="camera_info" value="$(var camera_info)"/>
    <arg name="autostart" value="$(var autostart)"/>
    <arg name="checkpoint" value="$(var checkpoint)"/>
    <arg name="base_frame" value="$(var base_frame)"/>
    <arg name="camera_to_base" value="$(var camera_to_base)"/>
    <arg name="use_sim_time" value="$(var use_sim_time)"/>
    <arg name="log_level" value="$(var log_level)"/>
    <arg name="respawn" value="$(var respawn)"/>
    <arg name="respawn_delay" value="$(var respawn_delay)"/>
    <arg name="respawn_max_retries" value="$(var respawn_max_retries)"/>
    <arg name="use_rviz" value="$(var use_rviz)"/>
  </include>
</launch>
