<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for the nodes of svm_friction_ros (loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE; the package's launcher sets it unless you did).

  Two things change, both measured on these machines:
  - Initial announcements: 20 every 200 ms (4 s) instead of 5 every 100 ms. With the default, a
    participant that existed before a node process started saw that node's publishers 3.2-4.1 s
    late in about half of the runs (it waited for the next periodic announcement); with this
    profile none of 14 runs took over 1.4 s (bench/bench_discovery.py).
  - Lease: a participant that stops announcing (a node killed with SIGKILL) is dropped after
    3 s instead of 20 s, announcing every 1 s instead of 3 s. While a killed controller's
    participant lingered, its restarted successor's commands reached the plant only in short
    bursts about once a second (the plant's watchdog tripping 25-45 times, for up to ~15 s);
    with the 3 s lease the watchdog test ran in 9 s instead of 13-40 s, 5 of 5 runs passing
    against 3 of 5.
  Everything else stays Fast DDS's and the ROS 2 middleware's default, including
  ROS_AUTOMATIC_DISCOVERY_RANGE.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="svm_friction_ros_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>20</count>
            <period><nanosec>200000000</nanosec></period>
          </initialAnnouncements>
          <leaseDuration><sec>3</sec></leaseDuration>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
