"""
Full message definitions for `ros2msg` schemas, concatenated the way rosbag2 writes them.

rosbag2_storage_mcap stores, per type, the type's own `.msg` text followed by every type it
depends on (recursively, each once, depth first in sorted order), each introduced by an
80-character `=` line and `MSG: pkg/Type`. Readers such as Foxglove and mcap-ros2-support need
that whole text to decode a message without the ROS installation that wrote it.
"""
from __future__ import annotations

import os
from pathlib import Path
import re
import sys

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
SEPARATOR = "=" * 80 + "\n"
# A field's type at the start of a line: "std_msgs/Header header", "Point[] points",
# "float64[3] x".
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_MAX_DEPTH = 50


class DefinitionNotFoundError(LookupError):
    """No `.msg` file for a type under any share directory searched."""


def share_directories() -> list[Path]:
    """`<prefix>/share` of every ament prefix (AMENT_PREFIX_PATH), then of this Python's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share not in seen:
            seen.append(share)
    return seen


def split_type_name(type_name: str) -> tuple[str, str]:
    """
    Return (package, type) of a type name.

    ("sensor_msgs", "JointState") from "sensor_msgs/msg/JointState" or "sensor_msgs/JointState".
    """
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise DefinitionNotFoundError(f"not a message type name: {type_name!r}")
    return match.group(1), match.group(2)


def _field_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a `.msg` text as "pkg/Type", sorted as rosbag2 orders them."""
    dependencies = set()
    for field_type in _FIELD_TYPE.findall(text):
        if field_type in PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(dependencies)


class MessageDefinitions:
    """Finds `.msg` files under share directories and builds (and caches) full definitions."""

    def __init__(self, share_dirs: list[Path] | None = None):
        self._share_dirs = (share_directories() if share_dirs is None
                            else [Path(p) for p in share_dirs])
        self._texts: dict[tuple[str, str], str] = {}
        self._full: dict[str, str] = {}

    def msg_text(self, type_name: str) -> str:
        """Return the `.msg` file text of one type, as stored on disk."""
        key = split_type_name(type_name)
        if key not in self._texts:
            package, name = key
            for share in self._share_dirs:
                path = share / package / "msg" / f"{name}.msg"
                if path.is_file():
                    self._texts[key] = path.read_text(encoding="utf-8")
                    break
            else:
                searched = ", ".join(str(s) for s in self._share_dirs)
                raise DefinitionNotFoundError(
                    f"no {package}/msg/{name}.msg under {searched} (set AMENT_PREFIX_PATH)")
        return self._texts[key]

    def full_text(self, type_name: str) -> str:
        """Return the type's `.msg` text with all its dependencies appended, rosbag2 style."""
        if type_name not in self._full:
            seen: set[str] = set()
            self._full[type_name] = self._append_dependencies(type_name, seen, _MAX_DEPTH)
        return self._full[type_name]

    def _append_dependencies(self, type_name: str, seen: set[str], depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f"dependencies of {type_name} nest deeper than "
                                          f"{_MAX_DEPTH}")
        text = self.msg_text(type_name)
        package, _ = split_type_name(type_name)
        result = [text]
        for dependency in _field_dependencies(text, package):
            if dependency in seen:
                continue
            seen.add(dependency)
            result += ["\n", SEPARATOR, f"MSG: {dependency}\n",
                       self._append_dependencies(dependency, seen, depth - 1)]
        return "".join(result)
