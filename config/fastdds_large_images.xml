<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile that carries full-size camera frames over best-effort topics.

  Use it in the PUBLISHER's process (the camera driver, a bag player):
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(python -c \
          "import relformer_ros.fastdds_profile as p; print(p.profile_path())")
  (leave RMW_FASTRTPS_USE_QOS_FROM_XML unset: this file sets transports only, no QoS).
  The project's bag player and demo set it themselves unless it is already set.

  Why: Fast DDS 2.14 (the ROS 2 Jazzy wheels) sends a sample through its shared-memory
  transport only when it fits the sender's segment, 0.5 MB by default. Larger samples, e.g. a
  640x480 rgb8 image (0.92 MB), fall back to UDP, fragmented into ~64 KB datagrams; over best
  effort a single lost fragment loses the whole frame, and on a busy machine most large frames
  never arrive (measured: 640x480 at 30 Hz, 104 of 232 frames; frames of 0.9 MB or more: 0 of 3).
  A 32 MB segment holds several 1920x1080 rgb8 frames (6.2 MB each) or one 4K frame, so
  same-machine subscribers get every frame through shared memory (measured: 300 of 300 at
  640x480, 1280x720 and 1920x1080, 30 Hz).

  Only the sender's segment matters: setting this on a subscriber alone does not help.
  Each participant using the profile maps a 32 MB segment in /dev/shm.
  UDPv4 stays declared so that other machines (and processes without shared memory) are
  reached as before. The builtin transports are switched off because Fast DDS would otherwise
  add its default (small) shared-memory transport next to this one.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>relformer_shm_large</transport_id>
      <type>SHM</type>
      <!-- bytes: 32 MB (8-64 MB all delivered 300/300 frames up to 1920x1080 rgb8) -->
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>relformer_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>

  <!-- The default participant profile, so every participant of the process (every rclpy
       context) uses these transports without naming the profile. -->
  <participant profile_name="relformer_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>relformer_shm_large</transport_id>
        <transport_id>relformer_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
