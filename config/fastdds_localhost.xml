<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of capture_planner: DDS traffic stays on this machine.

  UDPv4 restricted to the loopback interface (interface allow-list 127.0.0.1) plus shared memory;
  Fast DDS's built-in transports (UDPv4 on every interface) are off.  The suite, the Makefile, CI
  and the tests point FASTDDS_DEFAULT_PROFILES_FILE at this file (unless it is already set).
  To run the nodes over a robot's network, add the robot's interface address to
  <interfaceWhiteList> (or point FASTDDS_DEFAULT_PROFILES_FILE at a profile of your own) and set
  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET: see README, "DDS stays on this machine".
-->
<dds>
  <profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>capture_planner_udp_loopback</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>capture_planner_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="capture_planner_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>capture_planner_shm</transport_id>
          <transport_id>capture_planner_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>
