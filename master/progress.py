"""A small progress bar with ETA on stderr, silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["ProgressBar"]


def _fmt(seconds: float) -> str:
    seconds = max(0, round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ProgressBar:
    """``update(done, note)`` redraws at most every ``interval`` s; ``close()`` ends the line.

    ``note``: a short live status shown after the ETA (the stability indicator).
    """

    def __init__(
        self,
        total: int,
        *,
        label: str = "",
        stream: TextIO | None = None,
        enabled: bool | None = None,
        width: int = 30,
        interval: float = 0.2,
    ):
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.width = width
        self.interval = interval
        self._start = time.monotonic()
        self._last = -1.0
        self.done = 0
        self.note = ""

    def render(self, done: int, now: float | None = None) -> str:
        now = time.monotonic() if now is None else now
        frac = min(1.0, done / self.total)
        fill = int(frac * self.width)
        elapsed = now - self._start
        eta = elapsed * (self.total - done) / done if done else float("nan")
        eta_s = _fmt(eta) if done else "--:--"
        bar = "#" * fill + "-" * (self.width - fill)
        # ESC[K clears what a longer previous note left on the line.
        note = f" | {self.note}\x1b[K" if self.note else ""
        return (
            f"\r{self.label} [{bar}] {done}/{self.total} {100 * frac:5.1f}% "
            f"elapsed {_fmt(elapsed)} ETA {eta_s}{note}"
        )

    def update(self, done: int, note: str | None = None) -> None:
        self.done = done
        if note is not None:
            self.note = note
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.interval and done < self.total:
            return
        self._last = now
        self.stream.write(self.render(done, now))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._last = -1.0
            self.stream.write(self.render(self.done) + "\n")
            self.stream.flush()
