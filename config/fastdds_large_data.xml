<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for the tgsformer mapper: every best-effort camera frame arrives.

  Why: between two processes on one machine Fast DDS uses shared memory by default, and a
  best-effort sample larger than the writer's shared-memory segment (512 KiB by default; a 640x480
  bgr8 image is 900 KiB, 32FC1 depth 1.2 MiB) is lost most of the time: measured here, 16 of 30
  colour and 9 of 30 depth frames at 5 Hz reached a plain subscriber (Jazzy wheels). The segment belongs to the
  *publisher* (the camera driver), which the node cannot configure. With this profile the node's
  participant offers only UDPv4 locators, so publishers send to it over loopback UDP, with a
  16 MiB socket receive buffer for the fragments: 30 of 30 and 30 of 30. Through the node
  (tests/test_ros_best_effort_input.py, 40 frames of 640x480 RGB-D at 5 Hz): 40 / 40 colour and
  depth with this profile, 13 / 16 of 40 without it (Jazzy wheels).

  The kernel caps the buffer at net.core.rmem_max: raise it (the node warns when it is below
  4 MiB):   sudo sysctl -w net.core.rmem_max=16777216
  (persist it in /etc/sysctl.d/60-tgsformer.conf). Measured at 5 Hz 640x480 RGB-D: a 2 MiB buffer
  lost nothing, 1 MiB lost 10 % of the depth frames, the Linux default 208 KiB most of them.

  Applied to the node only: `python -m tgsformer_ros.mapper` / `ros2 run tgsformer_ros mapper` set
  FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2.x, Jazzy) or FASTDDS_DEFAULT_PROFILES_FILE (3.x) to
  this file unless one is already set or TGSFORMER_DDS_PROFILE=off; the launch file does the same.
  Valid for Fast DDS 2.14 (Jazzy) and 3.x (Kilted, Rolling).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tgsformer_udpv4</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>16777216</sendBufferSize>
        <receiveBufferSize>16777216</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="tgsformer_mapper" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tgsformer_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
