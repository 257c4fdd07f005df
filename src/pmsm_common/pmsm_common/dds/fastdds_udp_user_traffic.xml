<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of every pmsm process (pmsm_common.dds.PROFILE; scripts/isolated,
  run_node, the controller and the pmsm command point FASTRTPS_DEFAULT_PROFILES_FILE here
  unless it is already set).

  User traffic (topics, services) goes over UDPv4 only, never over the shared-memory transport.
  That transport hands each sample to the receiving process through a ring buffer guarded by
  a mutex that lives in shared memory; a process killed (SIGKILL) while its receive thread
  holds that mutex leaves it locked, and every publish to that process then blocks until
  Fast DDS's lock timeout (1 s, BOOST_INTERPROCESS_TIMEOUT_WHEN_LOCKING_DURATION_MS) throws,
  inside rcl_publish, which rclpy calls with the GIL held: the whole surviving process stalls,
  its watchdog with it. UDP has no state shared between processes; a dead peer's socket is
  simply closed. (rmw_fastrtps adds the shared-memory transport itself when
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and then ignores FASTDDS_BUILTIN_TRANSPORTS; the
  participant's default unicast locators below are what it keeps.) Discovery is UDPv4 already.
  The empty udpv4 locator means any address: Fast DDS expands it to every interface and picks
  the participant's usual user-traffic port, so two hosts still talk.

  Reliable writers send a HEARTBEAT every 50 ms while samples are not yet acknowledged
  (Fast DDS's default: 3 s). A reader acknowledges, and asks for a lost sample, only in answer
  to a heartbeat, and a writer with a history of 1000 samples (the loop topics, PUB_QOS)
  piggybacks one only when that history is full: with 3 s a lost UDP datagram was repaired
  up to 3 s late, and wait_for_all_acked (the composed lockstep loop's back-pressure on the
  recorder) ran into its timeout every time, 50 samples per second.

  Participants announce themselves every 250 ms (Fast DDS's default: 3 s). With discovery on
  this machine only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) a new participant's first
  announcements reach only the few local ports of its initial peers; a peer outside them met
  it at the next periodic announcement of either, so a node started with `ros2 run` showed in
  the graph (`ros2 node list`, another node's wait for it) after 0.3 s or after up to 3 s, by
  the luck of the ports: 2.2 to 3.3 s in 4 of 15 starts of three nodes, 0.7 s at most with 250
  ms (bench/bench_start.py, `start_*`).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="pmsm_user_traffic_udp" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>250000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
        <defaultUnicastLocatorList>
          <locator>
            <udpv4/>
          </locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
    <data_writer profile_name="pmsm_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
