<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of formation_control runs on one host (the orchestrator sets
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless `run network` is asked for or the
  variable is already set). Only timing is changed; every QoS still comes from the nodes.

  - Discovery: participants announce themselves every 50 ms a few times at start and then
    every 0.5 s, instead of Fast DDS's defaults: a start no longer waits seconds for a
    lost first announcement to be repeated.
  - Participant lease 3 s (Fast DDS: 20 s; six announcements at 0.5 s): a killed process
    leaves everybody's graph within 3 s. Until then its peers keep sending to its
    shared-memory port, and after a SIGKILL that stalled a live follower's publishing for
    2 s or more (the plant then gave up on it) in 2 of 10 lockstep runs with a 10 s lease,
    in 0 of 20 with 3 s; a stall at the moment of the kill (1 of 20) remains.
  - Reliable writers: heartbeat every 50 ms instead of every 3 s. A lockstep step that
    needs a repaired sample no longer stalls for up to 3 s, and the acknowledgements a
    node waits for when it stops (so the recorder has everything) come within ~50 ms.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="formation_control_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>3</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
            <initialAnnouncements>
              <count>10</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="formation_control_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
