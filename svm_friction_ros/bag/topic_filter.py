"""Include/exclude regular expressions over topic names, shared by the recorder and the player."""
from __future__ import annotations

import re


class TopicFilter:
    """
    A topic is selected when it fully matches `include` and does not fully match `exclude`.

    Hidden topics (a name part starting with `_`, e.g. `/_action/...`) are left out unless
    `include_hidden`, as `ros2 bag record -a` does. An empty `exclude` excludes nothing. Only
    topics under `namespace` are selected ("/": all), so a loop's recorder in /axis1 records
    that loop and not its neighbour in /axis2.
    """

    def __init__(self, include: str = ".*", exclude: str = "", include_hidden: bool = False,
                 namespace: str = "/"):
        try:
            self._include = re.compile(include)
            self._exclude = re.compile(exclude) if exclude else None
        except re.error as error:
            raise ValueError(f"bad topic pattern: {error}") from None
        self.include_hidden = include_hidden
        self._prefix = namespace.rstrip("/") + "/"

    def __call__(self, topic: str) -> bool:
        if self._prefix != "/" and not topic.startswith(self._prefix):
            return False
        if not self.include_hidden and any(part.startswith("_") for part in topic.split("/")):
            return False
        if self._exclude is not None and self._exclude.fullmatch(topic):
            return False
        return self._include.fullmatch(topic) is not None
