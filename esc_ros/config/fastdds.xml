<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile esc_ros nodes use unless one is configured (nodes/common.py).
     A reliable writer learns that a reader has a sample only from the reader's
     acknowledgement, which the reader sends when the writer's heartbeat asks for it. At the
     default heartbeat period (3 s) a node that waits, stopping, for its last samples to be
     acknowledged (so a recorder misses none) waits up to 3 s; at 50 ms it waits a few
     milliseconds, for about 20 heartbeats per second per writer while idle. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="esc_ros_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="esc_ros_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
