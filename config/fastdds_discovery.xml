<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for the nodes of svm_friction_ros (loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE; the package's launcher sets it unless you did).

  Only the initial announcements change: 20 every 200 ms (4 s) instead of 5 every 100 ms. With
  the default, a participant that existed before a node process started saw that node's
  publishers 3.2-4.1 s late in about half of the runs (it waited for the next periodic
  announcement); with this profile none of 14 runs took over 1.4 s (bench/bench_discovery.py).
  A 3 s lease (1 s announcements) was tried and taken out again: it shortened the bumpy seconds
  after a controller's SIGKILL, but in CI rehearsals the plant's parameter services then failed
  to answer the tests for 10-30 s.
  Writers send a heartbeat every 100 ms instead of every 3 s while a reader has not acknowledged
  their samples. A reader acknowledges only on a heartbeat, so a node stopping on SIGINT (which
  waits until its last samples are acknowledged, for the recorder's sake) took 3.2 s to exit
  and, on a loaded machine, more than 5 s; with 100 ms it exits in 0.3 s, and a recorder that
  missed samples asks for them 30 times sooner (bench/bench_shutdown.py).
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
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="svm_friction_ros_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
