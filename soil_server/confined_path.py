"""Where a peer may make the soil server write: inside the server's own root, nowhere else.

A model's ``snapshots.directory`` comes over the network. It is taken relative to the
server's snapshot root (``railcosim serve soil --snapshot-root``) and refused, naming
``model.snapshots.directory``, when it is absolute (POSIX or Windows form), holds a
``..``, or leads out of the root through a symbolic link.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath

from railcosim.protocol.errors import InvalidArgument

__all__ = ["snapshot_directory"]


def snapshot_directory(root: str | Path, directory: str) -> Path:
    """``directory`` under ``root``, refused unless it is relative and stays inside."""
    key = "model.snapshots.directory"
    if not isinstance(directory, str) or not directory.strip():
        raise InvalidArgument(key, f"must be a non-empty relative path, got {directory!r}")
    if "\x00" in directory:
        raise InvalidArgument(key, "must not contain NUL characters")
    for flavour in (PurePosixPath(directory), PureWindowsPath(directory)):
        if flavour.is_absolute() or flavour.drive or flavour.anchor:
            raise InvalidArgument(key, f"must be relative to the server's snapshot root, got "
                                  f"the absolute path {directory!r}")
        if ".." in flavour.parts:
            raise InvalidArgument(key, f"must stay inside the server's snapshot root, got "
                                  f"{directory!r} (with '..')")
    base = Path(root).resolve()
    target = (base / directory).resolve()
    if target != base and base not in target.parents:  # a symbolic link that leads out
        raise InvalidArgument(key, f"{directory!r} leads outside the server's snapshot root")
    return target
