<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for large images (remote_ros). install/setup.bash exports it as
  FASTRTPS_DEFAULT_PROFILES_FILE unless that variable is already set.

  Every participant gets two transports:
  - shared memory with a 64 MB segment, so a 1920x1080 rgb8 frame (6.2 MB) travels between
    processes on one host in one piece, also over BEST_EFFORT;
  - UDPv4, so discovery (small multicast/unicast packets) and traffic to other hosts work as with
    the built-in transports.
  The camera driver's process needs the same profile (same variable) for the shared-memory path.
  See docs/node.md, "Large images".
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>remote_shm_64mb</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>remote_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="remote_large_images" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>remote_shm_64mb</transport_id>
        <transport_id>remote_udp</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
