"""
The few places where bags meet rclpy: message classes, CDR decoding, QoS conversions.

Imported only by the nodes and by `BagReader.decoded`, so the rest of `bag` needs no ROS.
QoS adaptation follows rosbag2: the recorder requests what every publisher offers (reliable
only if all offer reliable, transient-local only if all do), the player re-offers the recorded
profile when all recorded publishers agreed, and the rosbag2 default otherwise.
"""
from __future__ import annotations

from functools import lru_cache
import importlib

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rclpy.serialization import deserialize_message

from .definitions import share_directories, split_type_name
from .metadata import duration_nanoseconds, INFINITE_DURATION_NS, qos_profile_record

_POLICIES = {"history": HistoryPolicy, "reliability": ReliabilityPolicy,
             "durability": DurabilityPolicy, "liveliness": LivelinessPolicy}


def _is_interface_package(package: str) -> bool:
    """
    Return whether `package` is a package of ROS interfaces.

    That is, registered as one in the ament index (rosidl_interfaces).
    """
    return any((share / "ament_index" / "resource_index" / "rosidl_interfaces" / package).is_file()
               for share in share_directories())


@lru_cache(maxsize=None)
def message_class(type_name: str):
    """
    Return the Python class of "pkg/msg/Type"; LookupError when its package is not installed.

    Type names come from bags and from the graph, so only packages the ament index lists as
    interface packages are imported: a name in a bag never makes an arbitrary module run.
    """
    try:
        package, name = split_type_name(type_name)
        if not _is_interface_package(package):
            raise LookupError
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (LookupError, ImportError, AttributeError):
        raise LookupError(f"message type {type_name} is not installed") from None


def deserialize(data: bytes, type_name: str):
    """Return a ROS message object from raw CDR bytes (e.g. a JointState from a bag)."""
    return deserialize_message(data, message_class(type_name))


def _nanoseconds(duration: Duration) -> int:
    return (INFINITE_DURATION_NS if duration.nanoseconds >= INFINITE_DURATION_NS
            else duration.nanoseconds)


def qos_to_record(qos: QoSProfile) -> dict:
    """Return an offered QoS profile (from graph discovery) as a rosbag2 version-9 record."""
    return qos_profile_record(
        history=qos.history.name.lower(), depth=qos.depth,
        reliability=qos.reliability.name.lower(), durability=qos.durability.name.lower(),
        deadline_ns=_nanoseconds(qos.deadline), lifespan_ns=_nanoseconds(qos.lifespan),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration_ns=_nanoseconds(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def _policy(record: dict, policy: str):
    """
    Return the rclpy enum member of a recorded policy name.

    Unknown names fall back to the default.
    """
    enum = _POLICIES[policy]
    name = str(record[policy]).upper()
    return enum[name] if name in enum.__members__ and name != "UNKNOWN" else enum.SYSTEM_DEFAULT


def subscription_qos(offered: list[QoSProfile], depth: int) -> QoSProfile:
    """Return what a recorder must request to match every publisher offering `offered`."""
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


QOS_OVERRIDE_KEYS = ("history", "depth", "reliability", "durability")


def load_qos_overrides(path: str) -> dict[str, dict]:
    """
    Read a recorder's QoS overrides file, rosbag2's `--qos-profile-overrides-path` format.

    A mapping of topic names to a profile's history, depth, reliability and durability
    (`/servo/state: {reliability: best_effort, depth: 100}`); ValueError names the file and
    the entry that is wrong. An empty path is no overrides.
    """
    if not path:
        return {}
    import yaml

    try:
        document = yaml.safe_load(open(path, encoding="utf-8"))
    except OSError as error:
        raise ValueError(f"{path}: cannot read the QoS overrides ({error.strerror})") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not YAML ({error})") from None
    if not isinstance(document, dict):
        raise ValueError(f"{path}: expected a mapping of topic names to QoS profiles")
    overrides = {}
    for topic, profile in document.items():
        if not isinstance(profile, dict) or set(profile) - set(QOS_OVERRIDE_KEYS):
            raise ValueError(f"{path}: {topic}: expected a mapping of "
                             f"{', '.join(QOS_OVERRIDE_KEYS)}; got {profile!r}")
        for name, value in profile.items():
            valid = (isinstance(value, int) and not isinstance(value, bool) and value > 0
                     if name == "depth" else
                     isinstance(value, str) and value.upper() in _POLICIES[name].__members__)
            if not valid:
                raise ValueError(f"{path}: {topic}: bad {name} {value!r}")
        overrides[str(topic)] = profile
    return overrides


def with_overrides(qos: QoSProfile, profile: dict) -> QoSProfile:
    """Return `qos` with the policies of one overrides entry (load_qos_overrides) applied."""
    for name, value in profile.items():
        setattr(qos, name, value if name == "depth" else _POLICIES[name][value.upper()])
    return qos


def publisher_qos(recorded: list[dict], depth: int) -> QoSProfile:
    """Return what a player offers for a topic recorded with the `recorded` offered profiles."""
    keys = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")
    if not recorded or any({k: p[k] for k in keys} != {k: recorded[0][k] for k in keys}
                           for p in recorded):
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    first = recorded[0]
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=_policy(first, "reliability"),
                         durability=_policy(first, "durability"),
                         liveliness=_policy(first, "liveliness"))
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        nanoseconds = duration_nanoseconds(first[name])
        if nanoseconds < INFINITE_DURATION_NS:
            setattr(profile, name, Duration(nanoseconds=nanoseconds))
    return profile
