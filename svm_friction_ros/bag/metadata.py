"""
rosbag2 `metadata.yaml` (version 9, as ROS 2 Jazzy writes it) and the QoS profile records in it.

Jazzy's metadata version 9 stores `offered_qos_profiles` as a YAML list of profiles with policy
names (`keep_last`, `reliable`, ...); the MCAP channel metadata holds the same list dumped to a
string. Older bags (version <= 8) used the enum integers; `normalize_qos_profile` accepts both.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
ROOT_KEY = "rosbag2_bagfile_information"
STORAGE_IDENTIFIER = "mcap"
ROS_DISTRO = "jazzy"
SERIALIZATION_FORMAT = "cdr"
INFINITE_DURATION_NS = 2**63 - 1  # RMW_DURATION_INFINITE

# rmw enum values of metadata versions <= 8, by policy
_POLICY_NAMES_BY_VALUE = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                    4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
                   4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
                   5: "best_available"},
}
_DURATION_POLICIES = ("deadline", "lifespan", "liveliness_lease_duration")


class MetadataError(ValueError):
    """A metadata.yaml that is missing, unreadable or not rosbag2's; the message names the file."""


def duration_record(nanoseconds: int) -> dict:
    """{sec, nsec} as rosbag2 writes a QoS duration (infinite = 9223372036 s 854775807 ns)."""
    return {"sec": nanoseconds // 1_000_000_000, "nsec": nanoseconds % 1_000_000_000}


def duration_nanoseconds(record: dict) -> int:
    return int(record["sec"]) * 1_000_000_000 + int(record["nsec"])


def qos_profile_record(history: str, depth: int, reliability: str, durability: str,
                       deadline_ns: int = INFINITE_DURATION_NS,
                       lifespan_ns: int = INFINITE_DURATION_NS,
                       liveliness: str = "automatic",
                       liveliness_lease_duration_ns: int = INFINITE_DURATION_NS,
                       avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile in the version-9 layout, keys in rosbag2's order."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": duration_record(deadline_ns),
        "lifespan": duration_record(lifespan_ns),
        "liveliness": liveliness,
        "liveliness_lease_duration": duration_record(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def normalize_qos_profile(profile: dict) -> dict:
    """Return a profile from any metadata version, with policy names instead of enum integers."""
    result = dict(profile)
    for policy, names in _POLICY_NAMES_BY_VALUE.items():
        value = result.get(policy, "unknown")
        result[policy] = (names.get(value, "unknown") if isinstance(value, int)
                          else str(value).lower())
    for policy in _DURATION_POLICIES:
        result.setdefault(policy, duration_record(INFINITE_DURATION_NS))
    result.setdefault("depth", 0)
    result.setdefault("avoid_ros_namespace_conventions", False)
    return result


def dump_qos_profiles(profiles: list[dict]) -> str:
    """
    Return the `offered_qos_profiles` MCAP channel-metadata string.

    A YAML list, as rosbag2 dumps it.
    """
    if not profiles:
        return ""
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False).rstrip("\n")


def load_qos_profiles(text) -> list[dict]:
    """Profiles from channel metadata or metadata.yaml: a YAML string (any version) or a list."""
    if not text:
        return []
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else text
    except yaml.YAMLError as error:  # e.g. a python/object tag: refused, never constructed
        raise ValueError(f"offered_qos_profiles is not plain YAML ({error})") from None
    if not isinstance(items, list):
        raise ValueError(f"offered_qos_profiles is not a list: {text!r}")
    return [normalize_qos_profile(item) for item in items if isinstance(item, dict)]


@dataclass
class TopicInfo:
    """One recorded topic: what rosbag2 keeps per topic, plus its message count."""

    name: str
    type: str  # noqa: A003 (rosbag2's field name, part of the API)
    offered_qos_profiles: list[dict] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = SERIALIZATION_FORMAT
    message_count: int = 0

    def to_record(self) -> dict:
        return {
            "topic_metadata": {
                "name": self.name,
                "type": self.type,
                "serialization_format": self.serialization_format,
                "offered_qos_profiles": [dict(p) for p in self.offered_qos_profiles],
                "type_description_hash": self.type_description_hash,
            },
            "message_count": int(self.message_count),
        }


@dataclass
class BagMetadata:
    """The content of a rosbag2 metadata.yaml for a single-file MCAP bag."""

    relative_file_path: str
    topics: list[TopicInfo]
    starting_time_ns: int
    duration_ns: int
    compression_format: str = ""
    compression_mode: str = ""

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics)

    def to_record(self) -> dict:
        """Return the mapping under `rosbag2_bagfile_information`, keys in rosbag2's order."""
        starting_time = {"nanoseconds_since_epoch": int(self.starting_time_ns)}
        duration = {"nanoseconds": int(self.duration_ns)}
        return {
            "version": METADATA_VERSION,
            "storage_identifier": STORAGE_IDENTIFIER,
            "duration": duration,
            "starting_time": starting_time,
            "message_count": self.message_count,
            "topics_with_message_count": [t.to_record() for t in self.topics],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": [self.relative_file_path],
            "files": [{
                "path": self.relative_file_path,
                "starting_time": dict(starting_time),
                "duration": dict(duration),
                "message_count": self.message_count,
            }],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }

    def to_yaml(self, root: bool = True) -> str:
        """metadata.yaml text (root=True) or the bare mapping rosbag2 embeds in the MCAP file."""
        record = {ROOT_KEY: self.to_record()} if root else self.to_record()
        return yaml.safe_dump(record, sort_keys=False, default_flow_style=False)

    def write(self, bag_dir: Path) -> Path:
        """
        Write `<bag_dir>/metadata.yaml` through a temporary file.

        So it is never half written.
        """
        path = Path(bag_dir) / METADATA_FILE
        partial = path.with_name(path.name + ".partial")
        partial.write_text(self.to_yaml(), encoding="utf-8")
        partial.replace(path)
        return path

    @classmethod
    def read(cls, bag_dir: Path) -> "BagMetadata":
        """Parse a metadata.yaml of any rosbag2 version; refuses what this package cannot read."""
        path = Path(bag_dir) / METADATA_FILE
        try:
            document = yaml.safe_load(path.read_text(encoding="utf-8"))
            info = document[ROOT_KEY]
            storage = info.get("storage_identifier")
            if storage != STORAGE_IDENTIFIER:
                raise MetadataError(
                    f"{path}: storage {storage!r} is not supported, only MCAP bags")
            files = info.get("relative_file_paths") or []
            if len(files) != 1:
                raise MetadataError(f"{path}: lists {len(files)} bag files; only single-file bags "
                                    "are supported")
            topics = [TopicInfo(name=t["topic_metadata"]["name"],
                                type=t["topic_metadata"]["type"],
                                serialization_format=t["topic_metadata"].get(
                                    "serialization_format", SERIALIZATION_FORMAT),
                                offered_qos_profiles=load_qos_profiles(
                                    t["topic_metadata"].get("offered_qos_profiles")),
                                type_description_hash=t["topic_metadata"].get(
                                    "type_description_hash", ""),
                                message_count=int(t.get("message_count", 0)))
                      for t in info.get("topics_with_message_count") or []]
            return cls(relative_file_path=str(files[0]), topics=topics,
                       starting_time_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
                       duration_ns=int(info["duration"]["nanoseconds"]),
                       compression_format=info.get("compression_format") or "",
                       compression_mode=info.get("compression_mode") or "")
        except MetadataError:
            raise
        except FileNotFoundError:
            raise MetadataError(f"{path}: missing") from None
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
            raise MetadataError(f"{path}: unreadable ({error})") from None
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise MetadataError(
                f"{path}: not a rosbag2 metadata file (bad or missing {error})") from None
