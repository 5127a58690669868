<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (rmw_fastrtps_cpp) profile of the irld_ros estimator's participant.  The launch
  files point FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2.x, Jazzy) and
  FASTDDS_DEFAULT_PROFILES_FILE (3.x) at it (argument fastdds_profile).

  leaseDuration is how long the other participants keep this one without hearing from it.
  Fast DDS's default is 20 s: a node paused longer (SIGSTOP, a debugger, a swapped-out or
  throttled host) is dropped by its writers together with the samples it had not yet
  acknowledged, so even reliable keep_all loses them.  60 s keeps a pause well under a
  minute lossless (a 20 s SIGSTOP measured: docs/reliability.md); the cost is that a node
  that dies is forgotten by its writers 60 s after its last message rather than 20 s.
  leaseAnnouncement (how often it announces itself) is Fast DDS's default, 3 s.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="irld_ros_estimator" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>60</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>3</sec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
