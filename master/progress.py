"""Live progress on stderr that fits the terminal, silent when stderr is not one.

Three pieces, for any command that runs for a while:

* :class:`ProgressBar` — one line: a label, a bar, the percentage, the steps done,
  the elapsed time, the time left (ETA) and a short note (the stability alarm's state).
  Before the first step it shows the set-up phase it is in (:meth:`ProgressBar.phase`:
  "starting servers", "configuring soil", ...) with a clock that keeps ticking, so a
  set-up that takes a minute (a first run compiles the solvers' kernels) does not look
  like a hang.
* :class:`ProgressBoard` — a block of lines redrawn in place (a study: one overall line
  and a line per running run); :meth:`ProgressBoard.print` puts a permanent line above
  the block.
* :func:`fit` — the rule both use to fit a line into the terminal's width: optional
  parts are dropped, lowest priority first, then the bar is narrowed, then the line is
  cut with an ellipsis. Every line drawn is at most ``columns - 1`` characters wide, so
  no terminal wraps it onto a new line (at 80 columns as at 200).

The width is the terminal's at each redraw (``os.get_terminal_size`` of the stream, else
``COLUMNS``, else 80), so resizing the window is followed.

Log records written to the same terminal while a display is shown would start in the
middle of its line: :class:`LiveLogHandler` (the ``railcosim`` command's stderr handler)
clears the display's line, writes the record, and draws the display again below it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from typing import TextIO

__all__ = ["LiveLogHandler", "ProgressBar", "ProgressBoard", "fit", "format_duration",
           "terminal_columns"]

#: ESC[K: clear from the cursor to the end of the line.
_CLEAR = "\x1b[K"
_MIN_BAR = 10
_MAX_BAR = 30


#: The display drawn on each stream now (id(stream) -> display), for LiveLogHandler.
_live: dict[int, ProgressBar | ProgressBoard] = {}


class LiveLogHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """A stream handler that keeps a live display on its stream whole (module doc)."""

    def emit(self, record: logging.LogRecord) -> None:
        display = _live.get(id(self.stream))
        if display is None:
            super().emit(record)
            return
        with display._lock:
            display._hide()
            super().emit(record)
            display._show()


def format_duration(seconds: float) -> str:
    """``mm:ss``, or ``h:mm:ss`` from an hour on; ``--:--`` when not known."""
    if not math.isfinite(seconds):
        return "--:--"
    seconds = max(0, round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def terminal_columns(stream: TextIO | None = None, default: int = 80) -> int:
    """The width of the terminal ``stream`` writes to (module doc)."""
    stream = sys.stderr if stream is None else stream
    with contextlib.suppress(AttributeError, OSError, ValueError):
        return max(20, os.get_terminal_size(stream.fileno()).columns)
    with contextlib.suppress(ValueError):
        return max(20, int(os.environ.get("COLUMNS", "")))
    return default


def _cut(text: str, width: int) -> str:
    if width <= 0:
        return ""
    return text if len(text) <= width else text[: max(0, width - 1)] + "…"


def fit(parts: Sequence[tuple[int, str]], columns: int, bar: tuple[int, float] | None = None
        ) -> str:
    """Join ``parts`` (priority, text) with spaces into at most ``columns - 1`` characters.

    Priority 0 parts are kept longest; higher numbers are dropped first, and of equal
    ones the first (a label goes before the note after it). ``bar``: (index
    into ``parts`` where a bar goes, fraction done): drawn ``[####----]`` between 10 and
    30 characters wide, narrowed before any part of priority <= 1 is dropped.
    """
    limit = max(1, columns - 1)
    keep = list(range(len(parts)))

    def line(bar_width: int) -> str:
        out = []
        for i in keep:
            if bar is not None and i == bar[0]:
                fill = int(min(1.0, max(0.0, bar[1])) * bar_width)
                out.append("[" + "#" * fill + "-" * (bar_width - fill) + "]")
            if parts[i][1]:
                out.append(parts[i][1])
        return " ".join(out)

    bar_width = _MAX_BAR if bar is not None else 0
    while True:
        text = line(bar_width)
        if len(text) <= limit:
            return text
        droppable = [i for i in keep if parts[i][0] > 1]
        if droppable:
            keep.remove(max(droppable, key=lambda i: (parts[i][0], -i)))
            continue
        if bar is not None and bar_width > _MIN_BAR:
            bar_width = max(_MIN_BAR, bar_width - (len(text) - limit))
            continue
        droppable = [i for i in keep if parts[i][0] > 0]
        if droppable:
            keep.remove(max(droppable, key=lambda i: (parts[i][0], -i)))
            continue
        return _cut(text, limit)


class ProgressBar:
    """``update(done, note)`` redraws at most every ``interval`` s; ``close()`` ends the line.

    ``label``: what runs, in words ("Gauss-Seidel X-T, order 0"); ``note``: a short live
    status after the ETA. :meth:`phase` shows a set-up phase until the first update.
    ``enabled``: None = when the stream is a terminal. ``columns``: a fixed width (None:
    the terminal's, module doc).
    """

    def __init__(
        self,
        total: int,
        *,
        label: str = "",
        stream: TextIO | None = None,
        enabled: bool | None = None,
        interval: float = 0.2,
        columns: int | None = None,
        unit: str = "steps",
    ):
        self.total = max(1, int(total))
        self.label = label
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.interval = interval
        self.columns = columns
        self._start = time.monotonic()
        self._last = -1.0
        self._lock = threading.RLock()
        self._line = ""  # what is drawn now ("" = nothing)
        self._phase: tuple[str, float] | None = None
        self._ticker: threading.Thread | None = None
        self._stop_ticking = threading.Event()
        self.started = False  # the first step is done: the bar, no longer the phase
        self._closed = False
        self.done = 0
        self.note = ""

    # ---- drawing --------------------------------------------------------------------

    def _columns(self) -> int:
        return self.columns if self.columns is not None else terminal_columns(self.stream)

    def render(self, done: int, now: float | None = None) -> str:
        """The bar's line (no carriage return, no clearing), fitted to the width."""
        now = time.monotonic() if now is None else now
        frac = min(1.0, done / self.total)
        elapsed = now - self._start
        eta = elapsed * (self.total - done) / done if done else float("nan")
        parts = [
            (1, self.label),
            (0, f"{100 * frac:3.0f}%"),
            (3, f"{done}/{self.total} {self.unit}"),
            (4, f"elapsed {format_duration(elapsed)}"),
            (0, f"ETA {format_duration(eta)}" if done < self.total else "done"),
            (1, f"· {self.note}" if self.note else ""),
        ]
        return fit(parts, self._columns(), bar=(1, frac))

    def render_phase(self, now: float | None = None) -> str:
        """The set-up phase's line: what it does and for how long it has."""
        assert self._phase is not None
        text, t0 = self._phase
        now = time.monotonic() if now is None else now
        parts = [(1, self.label), (0, f"{text} …"), (0, format_duration(now - t0))]
        return fit(parts, self._columns())

    def _write(self, line: str, end: str = "") -> None:
        self.stream.write(f"\r{line}{_CLEAR}{end}")
        self.stream.flush()
        self._line = "" if end else line
        if self._line:
            _live[id(self.stream)] = self
        elif _live.get(id(self.stream)) is self:
            del _live[id(self.stream)]

    def _hide(self) -> None:
        """Clear the drawn line (a log record is about to be written)."""
        if self._line:
            self.stream.write(f"\r{_CLEAR}")

    def _show(self) -> None:
        """Draw the line again (after a log record)."""
        if self._line:
            self.stream.write(f"\r{self._line}{_CLEAR}")
            self.stream.flush()

    # ---- set-up phases --------------------------------------------------------------

    def phase(self, text: str) -> None:
        """Show ``text`` ("configuring soil") as the current set-up phase, with a clock
        redrawn every second until the next phase or the first :meth:`update`."""
        with self._lock:
            if self.started:
                return
            self._phase = (text, time.monotonic())
            if not self.enabled:
                return
            self._write(self.render_phase())
            if self._ticker is None:
                self._ticker = threading.Thread(target=self._tick, name="progress-phase",
                                                daemon=True)
                self._ticker.start()

    def _tick(self) -> None:
        while not self._stop_ticking.wait(1.0):
            with self._lock:
                if self.started or self._phase is None:
                    return
                with contextlib.suppress(OSError, ValueError):  # a closed stream
                    self._write(self.render_phase())

    def _end_phase(self) -> None:
        self.started = True
        self._stop_ticking.set()

    # ---- steps ----------------------------------------------------------------------

    def update(self, done: int, note: str | None = None) -> None:
        with self._lock:
            if self._closed:
                return
            if not self.started:
                self._end_phase()
            self.done = done
            if note is not None:
                self.note = note
            if not self.enabled:
                return
            now = time.monotonic()
            if now - self._last < self.interval and done < self.total:
                return
            self._last = now
            self._write(self.render(done, now))

    def close(self) -> None:
        """End the display's line (once: later calls do nothing)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            was_started = self.started
            self._end_phase()
            if not self.enabled:
                return
            self._last = -1.0
            if was_started:
                self._write(self.render(self.done), "\n")
            elif self._phase is not None:  # stopped during set-up: leave the phase shown
                self._write(self.render_phase(), "\n")


class ProgressBoard:
    """A block of lines redrawn in place on a terminal (module doc); silent elsewhere.

    :meth:`draw` replaces the block; :meth:`print` writes a permanent line above it;
    :meth:`close` leaves the last block on screen.
    """

    def __init__(self, *, stream: TextIO | None = None, enabled: bool | None = None,
                 columns: int | None = None, interval: float = 0.5):
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.columns = columns
        self.interval = interval
        self._shown = 0  # lines of the block on screen
        self._lines: list[str] = []
        self._last = -1.0
        self._lock = threading.RLock()

    def _width(self) -> int:
        return self.columns if self.columns is not None else terminal_columns(self.stream)

    def _erase(self) -> str:
        if not self._shown:
            return ""
        # Up to the block's first line, then clear everything below the cursor.
        up = f"\x1b[{self._shown - 1}A" if self._shown > 1 else ""
        return f"\r{up}\x1b[J"

    def _block(self) -> str:
        limit = max(1, self._width() - 1)
        return "\n".join(_cut(ln, limit) for ln in self._lines)

    def _hide(self) -> None:
        if self._shown:
            self.stream.write(self._erase())
            self._shown = 0

    def _show(self) -> None:
        if self._lines:
            self.stream.write(self._block())
            self._shown = len(self._lines)
            self.stream.flush()

    def draw(self, lines: Sequence[str], force: bool = False) -> None:
        """Show ``lines`` as the block (redrawn at most every ``interval`` s unless
        ``force``)."""
        with self._lock:
            self._lines = list(lines)
            if not self.enabled:
                return
            now = time.monotonic()
            if not force and now - self._last < self.interval:
                return
            self._last = now
            self.stream.write(self._erase() + self._block())
            self._shown = len(self._lines)
            self.stream.flush()
            _live[id(self.stream)] = self

    def print(self, text: str) -> None:
        """A line that stays (a run finished), above the block (only when enabled: the
        caller writes it where it belongs otherwise)."""
        if not self.enabled:
            return
        with self._lock:
            self.stream.write(self._erase() + _cut(text, max(1, self._width() - 1)) + "\n")
            self._shown = 0
            self._show()
            self.stream.flush()

    def close(self) -> None:
        with self._lock:
            if self.enabled and self._shown:
                self.stream.write("\n")
                self.stream.flush()
            self._shown = 0
            if _live.get(id(self.stream)) is self:
                del _live[id(self.stream)]
