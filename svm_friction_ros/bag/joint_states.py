"""A recorded sensor_msgs/JointState topic as numpy arrays, for training and reports."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .reader import BagError, BagReader

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class JointStateSeries:
    """
    One joint of a JointState topic, one row per message in log-time order.

    `stamp` is the header stamp in seconds (the sample time the publisher assigned), `log_time`
    the recorder's receive time in ns. A field a message left empty is NaN.
    """

    topic: str
    stamp: np.ndarray
    log_time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return len(self.stamp)


def read_joint_states(bag: BagReader | Path | str, topic: str, joint: int = 0) -> JointStateSeries:
    """
    Decode every message of `topic` (needs rclpy).

    BagError if the topic is absent or not a JointState.
    """
    if not isinstance(bag, BagReader):
        with BagReader(Path(bag)) as reader:
            return read_joint_states(reader, topic, joint)
    bag.require_topics(topic)
    if bag.topics[topic].type != JOINT_STATE_TYPE:
        raise BagError(f"{bag.path}: topic {topic} is {bag.topics[topic].type}, not "
                       f"{JOINT_STATE_TYPE}")
    count = bag.topics[topic].message_count
    stamp = np.empty(count)
    log_time = np.empty(count, dtype=np.int64)
    columns = {name: np.full(count, np.nan) for name in ("position", "velocity", "effort")}
    row = 0
    for message, state in bag.decoded([topic]):
        stamp[row] = state.header.stamp.sec + state.header.stamp.nanosec * 1e-9
        log_time[row] = message.log_time
        for name, column in columns.items():
            values = getattr(state, name)
            if len(values) > joint:
                column[row] = values[joint]
        row += 1
    if row != count:
        raise BagError(f"{bag.path}: topic {topic} holds {row} messages, its summary says {count}")
    return JointStateSeries(topic=topic, stamp=stamp, log_time=log_time, **columns)
