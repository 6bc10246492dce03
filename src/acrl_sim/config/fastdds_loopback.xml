<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The acrl graph's default Fast DDS profile: DDS on this host only.

  Set by acrl_sim.launch (graph_env, loopback_here) as FASTRTPS_DEFAULT_PROFILES_FILE, with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT so that rmw_fastrtps applies this profile as
  it is (under LOCALHOST it adds its own transports, whose sockets bind 0.0.0.0).

  - the builtin transports are replaced by shared memory and one UDPv4 transport allowed only
    on 127.0.0.1: every UDP socket binds 127.0.0.1, so no other host can reach one;
  - no multicast; discovery is unicast, to the initial peer 127.0.0.1 (participants 0..31
    of the domain on this host);
  - data and discovery locators on 127.0.0.1 only.

  Across hosts (the hosts option of ros2run, docs/graph.md) this file is not used.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>acrl_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>acrl_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="acrl_loopback" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>acrl_shm</transport_id>
          <transport_id>acrl_udp_loopback</transport_id>
        </userTransports>
        <builtin>
          <avoid_builtin_multicast>true</avoid_builtin_multicast>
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
