<?xml version="1.0" encoding="UTF-8" ?>
<!-- delta_twin default Fast DDS profile: keep all DDS traffic on this machine.
     Shared memory plus UDPv4 whitelisted to 127.0.0.1; builtin transports off, so discovery
     multicast never leaves the loopback interface. To use a LAN, point
     FASTDDS_DEFAULT_PROFILES_FILE at a profile of your own and unset
     ROS_AUTOMATIC_DISCOVERY_RANGE (or set it to SUBNET). -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>delta_twin_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>delta_twin_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="delta_twin_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>delta_twin_shm</transport_id>
          <transport_id>delta_twin_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
