"""Output files are checked where a run starts, not where it ends."""
from __future__ import annotations

from pathlib import Path


def ensure_writable(path) -> None:
    """
    Create the folder of `path` and prove a file can be written there.

    So a bad output path is refused before the work (a fit, a run) instead of after it. Raises
    OSError.
    """
    target = Path(path)
    if target.is_dir():
        raise IsADirectoryError(21, "is a folder")
    folder = target.parent
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / f".{target.name}.writable"
    probe.write_bytes(b"")
    probe.unlink()
