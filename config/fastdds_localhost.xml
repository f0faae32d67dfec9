<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of formation_control runs on one host (the orchestrator sets
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless `run network` is asked for or the
  variable is already set). Timing and the data locators are changed; every QoS still
  comes from the nodes.

  - Data on UDP loopback, not shared memory: every reader's locator is 127.0.0.1 (rmw's
    LOCALHOST range keeps discovery there too). With shared memory a writer that sends to
    the port of a reader that does not run (frozen, starved, killed) waits in Fast DDS's
    1 s port health check, and then resets the port: the live followers of a run with one
    follower stopped 5 s stalled with it, and the plant gave up on them, in 3 of 17 runs
    (0 of 10 on UDP); the stopped one heard nothing more after a reset; and a reset port
    taken by another process made a node deaf to the graph's node names (README
    "Failures at run time"). A UDP port is the kernel's: nobody waits on a reader, a full
    socket buffer drops and reliability repairs. Lockstep paper runs of 30 s took the same
    wall time either way (4.6-5.1 s, 3 runs each). Each participant still creates its
    shared-memory segment (Fast DDS's transport is there), but no port.
  - Discovery: participants announce themselves every 50 ms a few times at start and then
    every 0.5 s, instead of Fast DDS's defaults: a start no longer waits seconds for a
    lost first announcement to be repeated.
  - Participant lease 3 s (Fast DDS: 20 s; six announcements at 0.5 s): a killed process
    leaves everybody's graph within 3 s (measured with shared memory: until then its peers
    kept sending to its port, and a SIGKILL stalled a live follower's publishing for 2 s or
    more in 2 of 10 lockstep runs with a 10 s lease, in 0 of 20 with 3 s).
  - Reliable writers: heartbeat every 50 ms instead of every 3 s. A lockstep step that
    needs a repaired sample no longer stalls for up to 3 s, and the acknowledgements a
    node waits for when it stops (so the recorder has everything) come within ~50 ms.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="formation_control_participant" is_default_profile="true">
      <rtps>
        <defaultUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </defaultUnicastLocatorList>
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
