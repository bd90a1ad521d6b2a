"""
Reading rosbag2 MCAP bags (a bag folder or a single .mcap file), refusing bad ones clearly.

Every problem (missing, empty, truncated, corrupt, not a rosbag2 MCAP, a topic that is not in
the bag) raises `BagError`, a `ValueError` whose message names the file or topic, so command
line tools print one line instead of a traceback.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import struct
from typing import Iterable, Iterator

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.well_known import MessageEncoding, Profile
import zstandard

from .metadata import BagMetadata, load_qos_profiles, METADATA_FILE, MetadataError, TopicInfo

# What the mcap library raises on damaged input: its own errors, CRC mismatches (ValueError),
# short reads, bad compressed data, and records pointing at ids that were never defined.
DAMAGE_ERRORS = (McapError, ValueError, struct.error, zstandard.ZstdError, EOFError, KeyError,
                 UnicodeDecodeError, RuntimeError)


class BagError(ValueError):
    """A bag that cannot be read as asked; the message names the file or topic and the problem."""


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its topic and type, times in ns since the epoch, raw CDR bytes."""

    topic: str
    type: str  # noqa: A003 (the field name of the API)
    log_time: int       # when the recorder received it
    publish_time: int   # the publisher's source timestamp
    sequence: int
    data: bytes


def find_bag_file(path: Path) -> tuple[Path, Path]:
    """(bag folder, .mcap file) of a bag folder or of a .mcap path; refuses what is not a bag."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag (folder or .mcap file)")
    if path.is_file():
        return path.parent, path
    metadata_path = path / METADATA_FILE
    if not metadata_path.exists():
        if list(path.glob("*.mcap")):
            raise BagError(f"{path}: no {METADATA_FILE}; if its recording was killed, "
                           f"run `bag_repair {path}`")
        raise BagError(f"{path}: not a bag folder (no {METADATA_FILE} and no .mcap file)")
    try:
        metadata = BagMetadata.read(path)
    except MetadataError as error:
        raise BagError(str(error)) from None
    bag_file = (path / metadata.relative_file_path).resolve()
    if path.resolve() not in bag_file.parents:
        raise BagError(f"{metadata_path}: bag file {metadata.relative_file_path!r} lies outside "
                       "the bag folder; refused")
    if not bag_file.is_file():
        raise BagError(f"{bag_file}: listed in {metadata_path} but missing")
    return path, bag_file


class BagReader:
    """
    An open bag. `topics` maps name -> TopicInfo (type, QoS offered, message count).

    Chunk CRCs are checked on every read when `validate_crcs` (the default).
    """

    def __init__(self, path: Path, validate_crcs: bool = True):
        self.bag_dir, self.path = find_bag_file(Path(path))
        self.validate_crcs = validate_crcs
        if self.path.stat().st_size == 0:
            raise BagError(f"{self.path}: empty file")
        self._stream = open(self.path, "rb")
        try:
            self._read_summary()
        except BaseException:
            self._stream.close()
            raise

    def _read_summary(self) -> None:
        try:
            reader = SeekingReader(self._stream, validate_crcs=self.validate_crcs)
        except DAMAGE_ERRORS:
            raise BagError(f"{self.path}: not an MCAP file") from None
        try:
            header = reader.get_header()
            summary = reader.get_summary()
        except DAMAGE_ERRORS as error:
            raise BagError(f"{self.path}: truncated or unfinished MCAP ({describe_error(error)}); "
                           "if its recording was killed, run "
                           f"`bag_repair {self.bag_dir}`") from None
        if header.profile != Profile.ROS2:
            raise BagError(f"{self.path}: MCAP profile {header.profile!r} is not rosbag2's 'ros2'")
        if summary is None or summary.statistics is None:
            raise BagError(f"{self.path}: no summary or statistics; run `bag_repair "
                           f"{self.bag_dir}`")
        self._reader = reader
        self._summary = summary
        counts = summary.statistics.channel_message_counts
        self.topics: dict[str, TopicInfo] = {}
        self._types: dict[int, str] = {}
        self.definitions: dict[str, str] = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None:
                raise BagError(f"{self.path}: topic {channel.topic} has no schema (no type)")
            if channel.message_encoding != MessageEncoding.CDR:
                raise BagError(f"{self.path}: topic {channel.topic} is "
                               f"{channel.message_encoding!r}, not rosbag2's 'cdr'")
            try:
                qos = load_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
            except ValueError:
                raise BagError(
                    f"{self.path}: topic {channel.topic} has unreadable offered QoS") from None
            self._types[channel.id] = schema.name
            self.definitions[schema.name] = schema.data.decode("utf-8", errors="replace")
            self.topics[channel.topic] = TopicInfo(
                name=channel.topic, type=schema.name, offered_qos_profiles=qos,
                type_description_hash=channel.metadata.get("topic_type_hash", ""),
                message_count=self.topics.get(channel.topic, TopicInfo("", "")).message_count
                + counts.get(channel.id, 0))

    @property
    def message_count(self) -> int:
        return self._summary.statistics.message_count

    @property
    def start_time(self) -> int:
        """Log time (ns) of the first message."""
        return self._summary.statistics.message_start_time

    @property
    def end_time(self) -> int:
        """Log time (ns) of the last message."""
        return self._summary.statistics.message_end_time

    @property
    def duration(self) -> float:
        return (self.end_time - self.start_time) / 1e9

    def require_topics(self, *names: str) -> None:
        """Refuse a bag that lacks a topic the caller needs, naming the topic and the bag."""
        missing = [n for n in names if n not in self.topics]
        if missing:
            raise BagError(f"{self.path}: topic {', '.join(missing)} not in bag "
                           f"(it has {', '.join(sorted(self.topics)) or 'no topics'})")

    def messages(self, topics: Iterable[str] | None = None, start_time: int | None = None,
                 end_time: int | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, optionally of some topics and in [start_time, end_time)."""
        wanted = None if topics is None else list(topics)
        if wanted is not None:
            self.require_topics(*wanted)
        try:
            for _, channel, message in self._reader.iter_messages(
                    topics=wanted, starting_at=start_time, ending_before=end_time,
                    log_time_order=True):
                yield BagMessage(channel.topic, self._types[channel.id], message.log_time,
                                 message.publish_time, message.sequence, message.data)
        except DAMAGE_ERRORS as error:
            raise BagError(f"{self.path}: corrupt data ({describe_error(error)})") from None

    def decoded(self, topics: Iterable[str] | None = None, **time_range):
        """(BagMessage, ROS message object) pairs; needs rclpy and the message packages."""
        from .rclpy_bridge import deserialize

        for message in self.messages(topics, **time_range):
            yield message, deserialize(message.data, message.type)

    def verify(self) -> int:
        """
        Read the whole file, checking every CRC (chunks, data section).

        Returns messages seen.
        """
        count = 0
        try:
            with open(self.path, "rb") as stream:
                for _ in NonSeekingReader(stream, validate_crcs=True).iter_messages(
                        log_time_order=False):
                    count += 1
        except DAMAGE_ERRORS as error:
            raise BagError(f"{self.path}: corrupt data ({describe_error(error)})") from None
        if count != self.message_count:
            raise BagError(f"{self.path}: holds {count} messages but its summary says "
                           f"{self.message_count}")
        return count

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def describe_error(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
