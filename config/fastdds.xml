<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of deva_ros's processes (nodes, bringup, replay): the builtin transports
  (shared memory, then UDPv4), with deeper shared-memory queues. Loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE when that is unset and the middleware is Fast DDS
  (deva_ros/nodes/middleware.py); set FASTRTPS_DEFAULT_PROFILES_FILE to your own file to
  replace it. RELIABILITY.md, entry 27.

  Fast DDS's defaults are a 512 KiB segment per process (the messages it has sent and a reader
  has not yet read) and 512 descriptors per receiving port (all the messages waiting for a
  process, from every writer). A writer that catches up in a burst after a stall (8 contract
  topics at 1 kHz held up 180 ms: 1 440 messages), or a reader busy with a flood's fragments,
  overflowed them: the transport dropped messages, which a best-effort or latched topic loses
  and a reliable one only repairs within its writer's history.
    segment_size        4 MiB: about 10 000 of the contract's messages in flight
    port_queue_capacity 16 384 descriptors: 2 s of every contract topic at 1 kHz
  Both take shared memory (/dev/shm) only as it is used. A port that already exists in
  /dev/shm (left by an earlier process) keeps the size it was created with. With
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST the ROS middleware adds its own default transports
  after these; a port is created with the first one's (this) capacity.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>deva_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
      <port_queue_capacity>16384</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>deva_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="deva_ros" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>deva_shm</transport_id>
        <transport_id>deva_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
