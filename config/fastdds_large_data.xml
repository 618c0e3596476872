<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for camera images between processes on one machine.

  Fast DDS's default shared-memory segment is 512 KiB per participant. A larger message
  (a 640x480 rgb8 image is 900 KiB) goes over UDP instead, where a best-effort
  (sensor-data QoS) subscription loses the samples whose fragments do not all arrive:
  measured here, 121-130 of 300 images at 30 fps arrived, on an idle machine. With this
  profile (16 MiB segment, UDP still there for other hosts) 300 of 300 arrived at 640x480
  and at 1280x960. docs/bringup.md, "Images between processes".

  The *publishing* participant's segment is the one that must be large: give this file to
  the camera driver too, e.g.
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix mocap_nodes)/share/mocap_nodes/config/fastdds_large_data.xml
  The launch file and mocap-bringup set it for the mocap nodes (launch argument
  fastdds_profile, default "auto": unless the environment already names a profile).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>mocap_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>mocap_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="mocap_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>mocap_shm_large</transport_id>
        <transport_id>mocap_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
