"""
rosbag2-format MCAP bags written and read with the mcap library (no ROS needed).

    from svm_friction_ros.bag import BagReader
    with BagReader("out/run1") as bag:                 # bag folder or .mcap file
        bag.require_topics("/servo/state")             # BagError naming the topic if absent
        for message in bag.messages(["/servo/state"]):  # BagMessage: topic, type, log_time, data
            ...
        for message, state in bag.decoded(["/servo/state"]):  # needs rclpy: JointState objects
            ...

`read_joint_states(bag, topic)` gives a whole JointState topic as numpy arrays.
"""
from .definitions import DefinitionNotFoundError, MessageDefinitions
from .joint_states import JointStateSeries, read_joint_states
from .metadata import BagMetadata, MetadataError, TopicInfo
from .reader import BagError, BagMessage, BagReader
from .repair import repair_bag, RepairReport
from .topic_filter import TopicFilter
from .writer import BagWriteError, BagWriter, DEFAULT_CHUNK_SIZE, McapBagFile

__all__ = [
    "BagError", "BagMessage", "BagMetadata", "BagReader", "BagWriteError", "BagWriter",
    "DEFAULT_CHUNK_SIZE", "DefinitionNotFoundError", "JointStateSeries", "McapBagFile",
    "MessageDefinitions", "MetadataError", "RepairReport", "TopicFilter", "TopicInfo",
    "read_joint_states", "repair_bag",
]
