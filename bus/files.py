"""Files a process is told to read: they must be regular files. A FIFO or a device named where a
file is expected would block the reader (a Zenoh config read in Rust does not even give way to
SIGTERM), so it is refused before it is opened."""

from __future__ import annotations

from pathlib import Path


def not_a_regular_file(path: Path | str) -> str | None:
    """Why ``path`` must not be read as a file (None if it can be tried - also when there is no such
    file: the reader says so in its own words)."""
    p = Path(path)
    if not p.exists():
        return None
    if p.is_dir():
        return "a directory, not a file"
    if not p.is_file():
        return "not a regular file (a FIFO, a socket or a device would block its reader)"
    return None
