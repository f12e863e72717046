"""SIGINT and SIGTERM as one exception, and the few places it must wait for.

A terminal's Ctrl-C sends SIGINT, which Python raises as KeyboardInterrupt;
``docker stop``, ``timeout`` and supervisors send SIGTERM, which by default
kills the process where it stands: the results file stays "running" and a
remote server keeps the session of a master that will never end it (it is
BUSY to every other master for its idle timeout). :func:`interrupt_signals`
makes both signals raise :class:`RunInterrupted`, a KeyboardInterrupt, so
every ``except KeyboardInterrupt`` clean-up runs for both, and the signal
travels with it: a command exits 128 + signum (130, 143) as shells expect.

After the first signal the clean-up runs (the results file closed, every
session finalized under a short deadline, spawned servers stopped): a second
signal would cut it short and lose what the first one is saving, so further
signals are logged and ignored. Every step of that clean-up has a deadline of
its own; a clean-up that still hangs is for SIGKILL.

:func:`deferred` marks a section a signal must not land in: one step's
bookkeeping (record, results rows, alarm), so an interrupted file never
holds half a step; and every message sent to a solver (the protocol's send
guard), so no solver ever receives half a message — the finalize sent after the
interrupt would otherwise complete it into one the server cannot answer. A
signal that arrives inside it is raised as it ends.
Outside :func:`interrupt_signals` (a Python caller's own process) both are
no-ops and SIGINT is the caller's KeyboardInterrupt, as Python makes it.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator
from types import FrameType, TracebackType

from railcosim.protocol.transport import set_send_guard

__all__ = ["SIGNALS", "RunInterrupted", "deferred", "interrupt_signals"]

log = logging.getLogger(__name__)

#: The signals :func:`interrupt_signals` turns into :class:`RunInterrupted`.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by ``signum`` (SIGINT: Ctrl-C, SIGTERM: docker stop, timeout).

    The engine fills in what its clean-up did: ``steps_done`` (macro steps in the
    results file; None until the engine has seen it) and ``sessions`` (each solver,
    "name (address)", -> what became of its session), for the message a command prints.
    """

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        self.steps_done: int | None = None
        self.sessions: dict[str, str] = {}
        super().__init__(self.signal_name)

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_status(self) -> int:
        """The shell's status of a process ended by the signal: 128 + signum."""
        return 128 + self.signum

    @classmethod
    def of(cls, exc: BaseException) -> RunInterrupted:
        """``exc`` itself, or a plain KeyboardInterrupt (Python's SIGINT) as one."""
        return exc if isinstance(exc, cls) else cls(signal.SIGINT)


class _Handler:
    """The signal handler of one :func:`interrupt_signals` block (module doc)."""

    def __init__(self) -> None:
        self.raised = False
        self.depth = 0  # nesting of deferred sections
        self.pending: int | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.raised:
            log.warning("%s: already stopping (results file, sessions, servers); "
                        "not interrupting that", signal.Signals(signum).name)
            return
        if self.depth:
            self.pending = signum
            return
        self.raised = True
        raise RunInterrupted(signum)

    def leave(self, failing: bool) -> None:
        self.depth -= 1
        if self.depth or self.pending is None or failing:
            return
        signum, self.pending = self.pending, None
        self.raised = True
        raise RunInterrupted(signum)


_active: _Handler | None = None


@contextlib.contextmanager
def interrupt_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`RunInterrupted` inside the block (module doc).
    Only the main thread receives signals: elsewhere the block changes nothing."""
    global _active
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler = _Handler()
    previous = {s: signal.signal(s, handler) for s in SIGNALS}
    outer, _active = _active, handler
    # A message to a solver goes out whole: a signal between its frames waits for the last.
    previous_guard = set_send_guard(deferred)
    try:
        yield
    finally:
        set_send_guard(previous_guard)
        _active = outer
        for s, h in previous.items():
            signal.signal(s, h)


class deferred:  # noqa: N801 (used as a statement: ``with deferred():``)
    """A section a signal does not interrupt: it is raised as the section ends (module
    doc). Cheap (once per macro step); a no-op outside :func:`interrupt_signals`."""

    __slots__ = ("_handler",)

    def __enter__(self) -> None:
        self._handler = _active
        if self._handler is not None:
            self._handler.depth += 1

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._handler is not None:
            # A section that fails anyway keeps its failure: the run stops on it.
            self._handler.leave(failing=kind is not None)
