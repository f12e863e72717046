"""The error of a file a run may not use, naming the file and why.

Shared by the results file (:class:`~railcosim.master.results.ResultsFileError`, and
:class:`~railcosim.master.results.ResultsResumeError` on resume) and the checkpoint
(:class:`~railcosim.master.checkpoint.CheckpointError`): each a
:class:`~railcosim.protocol.errors.SetupError`, raised before anything starts or
changes, carrying ``path`` and a ``reason`` word a command turns into its message
and exit status.
"""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

from railcosim.protocol.errors import SetupError

__all__ = ["FileError"]

E = TypeVar("E", bound="FileError")


class FileError(SetupError):
    """A file refused: :attr:`path` names it, :attr:`reason` says why (one word; each
    subclass lists its own)."""

    @classmethod
    def of(cls: type[E], path: str | Path, reason: str, message: str) -> E:
        return cls(message, details={"path": str(path), "reason": reason})

    @property
    def path(self) -> Path:
        return Path(self.details["path"])

    @property
    def reason(self) -> str:
        return str(self.details["reason"])
