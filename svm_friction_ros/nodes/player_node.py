"""Player node: replays a bag onto its topics with the recorded timing.

Messages are published as the raw CDR bytes from the bag (no decoding), in log-time order,
each at `start + (log_time - first) / rate`, with the QoS the recorded publishers offered
(rosbag2's rule: their common profile, else reliable/volatile). Options: `rate` (changeable
while playing), `start_offset`, `loop`, include/exclude topic patterns, `clock_frequency`
(publish /clock from bag time, replacing any recorded /clock), and a start that waits for
subscribers. When playback ends it waits for reliable subscribers to acknowledge, then exits,
saying how late its messages went out (`report_file` has the figures as JSON). On a loaded
machine `realtime_priority` (SCHED_FIFO) keeps the playback thread on time.
"""
from __future__ import annotations

import itertools
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from svm_friction_ros.bag import BagError, BagReader, TopicFilter
from svm_friction_ros.bag.rclpy_bridge import message_class, publisher_qos
from svm_friction_ros.nodes.common import (MicrosecondHistogram, apply_scheduling_or_warn,
                                            check_report_file, create_or_report, declare_all,
                                            describe, flush_publishers, init_stoppable, time_msg,
                                            write_report)

CLOCK_TOPIC = "/clock"
LATENESS_CEILING_US = 1_000_000   # lateness histogram in 1 µs bins up to 1 s (beyond: the max)


class PlayerConfigError(ValueError):
    """A parameter or bag the player cannot start with."""


class PlaybackClock:
    """Maps bag time to wall time at a rate that may change while playing (thread-safe)."""

    def __init__(self, rate: float):
        self._lock = threading.Lock()
        self._rate = rate
        self._anchor_bag = 0
        self._anchor_wall = time.monotonic_ns()

    def start(self, bag_time: int) -> None:
        """Bag time `bag_time` is now."""
        with self._lock:
            self._anchor_bag, self._anchor_wall = bag_time, time.monotonic_ns()

    def set_rate(self, rate: float) -> None:
        """Keep the current bag time, continue at `rate`."""
        with self._lock:
            now = time.monotonic_ns()
            self._anchor_bag += int((now - self._anchor_wall) * self._rate)
            self._anchor_wall, self._rate = now, rate

    def seconds_until(self, bag_time: int) -> float:
        """Wall seconds until `bag_time` is due (negative when late)."""
        with self._lock:
            due = self._anchor_wall + (bag_time - self._anchor_bag) / self._rate
        return (due - time.monotonic_ns()) / 1e9


class PlayerNode(Node):
    """Publishes the selected topics of one bag; `play` runs in its own thread."""

    def __init__(self, stop: threading.Event):
        super().__init__("player")
        self._stop = stop
        self._declare_parameters()
        p = {name: self.get_parameter(name).value for name in (
            "bag", "rate", "start_offset", "loop", "include_regex", "exclude_regex",
            "clock_frequency", "queue_depth", "start_delay", "wait_for_subscribers",
            "realtime_priority", "report_file")}
        if not p["bag"]:
            raise PlayerConfigError("parameter 'bag' (bag folder or .mcap file) is required")
        check_report_file(p["report_file"])
        try:
            topic_filter = TopicFilter(p["include_regex"], p["exclude_regex"], include_hidden=True)
            self._bag = BagReader(p["bag"])
        except (BagError, ValueError) as error:
            raise PlayerConfigError(str(error)) from None
        self._options = p
        self.report_file = p["report_file"]
        self._timeline = PlaybackClock(p["rate"])
        self._clock_period_ns = int(1e9 / p["clock_frequency"]) if p["clock_frequency"] > 0 else 0
        self._clock_publisher = (self.create_publisher(Clock, CLOCK_TOPIC, 10)
                                 if self._clock_period_ns else None)
        self._topic_publishers = {}
        for name, topic in sorted(self._bag.topics.items()):
            if not topic_filter(name) or (self._clock_publisher and name == CLOCK_TOPIC):
                continue
            try:
                msg_type = message_class(topic.type)
                self._topic_publishers[name] = self.create_publisher(
                    msg_type, name, publisher_qos(topic.offered_qos_profiles, p["queue_depth"]))
            except (LookupError, InvalidTopicNameException) as error:  # a bag's names are data
                self.get_logger().warning(f"not playing {name}: {error}")
        if not self._topic_publishers:
            raise PlayerConfigError(f"{self._bag.path}: no topic to play (bag has "
                                    f"{', '.join(sorted(self._bag.topics)) or 'none'})")
        self.published = 0
        self.lateness = MicrosecondHistogram(LATENESS_CEILING_US)
        apply_scheduling_or_warn(self, -1, p["realtime_priority"])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"playing {self._bag.path}: {', '.join(self._topic_publishers)} at "
                               f"rate {p['rate']}")

    def _declare_parameters(self) -> None:
        declarations = [
            ("bag", "", describe("bag folder or .mcap file to play", read_only=True)),
            ("rate", 1.0, describe("playback speed factor (2 = twice as fast)", low=0.001, high=1000.0)),
            ("start_offset", 0.0, describe("seconds of the bag to skip", low=0.0, high=1e9,
                                           read_only=True)),
            ("loop", False, describe("start again at the end", read_only=True)),
            ("include_regex", ".*", describe("play topics fully matching this regex", read_only=True)),
            ("exclude_regex", "", describe("never play topics fully matching this regex",
                                           read_only=True)),
            ("clock_frequency", 0.0, describe("publish /clock from bag time at this many Hz of bag "
                                              "time (0 = no clock)", low=0.0, high=10000.0,
                                              read_only=True)),
            ("queue_depth", 1000, describe("publisher history depth", low=1, high=1_000_000,
                                           integer=True, read_only=True)),
            ("start_delay", 0.0, describe("seconds to wait before playing (after the subscribers, if "
                                          "waiting for them: lets new connections settle)",
                                          low=0.0, high=3600.0, read_only=True)),
            ("wait_for_subscribers", 0, describe(
                "before playing, wait until every played topic has this many subscribers",
                low=0, high=1000, integer=True, read_only=True)),
            ("realtime_priority", 0, describe("SCHED_FIFO priority of the process (0: normal "
                                              "scheduling)", low=0, high=99, integer=True,
                                              read_only=True)),
            ("report_file", "", describe("write the end-of-run figures here as JSON ('' : none)",
                                         read_only=True)),
        ]
        declare_all(self, declarations)

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == "rate":
                self._timeline.set_rate(float(parameter.value))
        return SetParametersResult(successful=True)

    def _wait(self, seconds: float) -> bool:
        """Sleep unless stopped; False when stopped."""
        return not (seconds > 0 and self._stop.wait(seconds)) and not self._stop.is_set()

    def _wait_for_subscribers(self) -> bool:
        wanted = self._options["wait_for_subscribers"]
        while any(p.get_subscription_count() < wanted for p in self._topic_publishers.values()):
            if not self._wait(0.02):
                return False
        return True

    def play(self) -> None:
        """The playback loop: once, or until stopped when looping."""
        if not (self._wait_for_subscribers() and self._wait(self._options["start_delay"])):
            return
        start = self._bag.start_time + int(self._options["start_offset"] * 1e9)
        while self._play_once(start) and self._options["loop"] and not self._stop.is_set():
            pass

    def _play_once(self, start: int) -> bool:
        """One pass from bag time `start`; False if there was nothing to play."""
        next_tick = start
        messages = self._bag.messages(self._topic_publishers, start_time=start)
        first = next(messages, None)
        if first is None:
            self.get_logger().warning(f"nothing to play after the start offset in {self._bag.path}")
            return False
        self._timeline.start(start)  # after the first chunk is read, so it does not delay the start
        for message in itertools.chain([first], messages):
            while self._clock_period_ns and next_tick <= message.log_time:
                if not self._wait(self._timeline.seconds_until(next_tick)):
                    return True
                self._clock_publisher.publish(Clock(clock=time_msg(next_tick)))
                next_tick += self._clock_period_ns
            if not self._wait(self._timeline.seconds_until(message.log_time)):
                return True
            self.lateness.add(int(-1e9 * self._timeline.seconds_until(message.log_time)))
            self._topic_publishers[message.topic].publish(message.data)
            self.published += 1
        return True

    def figures(self, seconds: float) -> dict:
        """What the run's end reports: messages published and how late they went out."""
        return {"published": self.published, "duration_s": seconds,
                **self.lateness.summary("lateness")}

    def close(self) -> None:
        self._bag.close()


def main(args=None) -> int:
    stop = init_stoppable(args)
    node = create_or_report("player_node", lambda: PlayerNode(stop))
    if node is None:
        return 1
    failure: list[BagError] = []

    def play():
        try:
            node.play()
        except BagError as error:
            failure.append(error)
        finally:
            stop.set()

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    player = threading.Thread(target=play, name="playback")
    started = time.monotonic()
    player.start()
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    finally:
        stop.set()
        player.join()
        flush_publishers(node, executor)
        if failure:
            node.get_logger().error(str(failure[0]))
        figures = node.figures(time.monotonic() - started)
        node.get_logger().info(
            f"published {figures['published']} messages in {figures['duration_s']:.3f} s; late by "
            f"p50 {figures['lateness_p50_us']:.0f} µs, p99 {figures['lateness_p99_us']:.0f} µs, "
            f"max {figures['lateness_max_us']:.0f} µs")
        write_report(node.report_file, figures)
        node.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 1 if failure else 0


if __name__ == "__main__":
    sys.exit(main())
