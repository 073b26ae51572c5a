<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant profile the package's processes load unless FASTRTPS_DEFAULT_PROFILES_FILE
     or FASTDDS_DEFAULT_PROFILES_FILE names another (pam_actuator_ros.nodes._runtime.network_defaults).
     Discovery timing: a participant announces itself every 0.5 s (Fast DDS: 3 s) and 10 times
     at 50 ms when it starts (5 at 100 ms). A restarted node whose first announcements another
     process missed was otherwise found at that process's next announcement: back 1.5-4.2 s after
     a kill -9 and respawn instead of 1.0-2.5 s (docs/reliability.md). A participant that stops
     announcing is dropped after 3 s (Fast DDS: 20 s): until then every writer of the graph goes on
     sending to a killed node's readers, and in the processes graph on 2 cores that extra CPU delayed
     the CAN path past the controller's max_sample_age (docs/reliability.md, 2026-12-24).
     Topic data goes over UDP, not shared memory (defaultUnicastLocatorList, no address: every
     interface's, so two hosts work as before; on one host the kernel delivers it locally): a process
     killed while its shared-memory port was locked stalled every publisher to it for 0.3-2 s, and
     once for good (Fast DDS 2.14; docs/reliability.md, twentieth session). The discovery range
     (ROS_AUTOMATIC_DISCOVERY_RANGE) and the transports stay as rmw_fastrtps sets them. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pam_fast_discovery" is_default_profile="true">
    <rtps>
      <defaultUnicastLocatorList>
        <locator><udpv4/></locator>
      </defaultUnicastLocatorList>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>3</sec><nanosec>0</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          <initialAnnouncements><count>10</count><period><sec>0</sec><nanosec>50000000</nanosec></period></initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
