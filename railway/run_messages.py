"""What a command says when a results file is refused or a run is interrupted.

Shared by ``railcosim run``, ``study``, ``oscillator`` and ``monolithic``, and light:
it imports neither the scenario nor any solver, so the oscillator demo loads none of
the railway models to say it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from railcosim.master.interrupts import RunInterrupted
from railcosim.master.results import ResultsFileError

__all__ = ["interrupt_message", "refusal_message"]


def interrupt_message(exc: RunInterrupted, path: Path, spawned: Sequence[str] = (),
                      ended: bool = False) -> str:
    """What an interrupted run did, in one paragraph: the results file, each session,
    the servers it spawned. ``ended``: the co-simulation had ended (the report was
    being written) when the signal came."""
    what = f"interrupted by {exc.signal_name}"
    if ended:
        text = f"{what} after the run: its results file {path} is complete"
    elif exc.steps_done is None:
        text = f"{what} before the run started: no results written"
    else:
        text = (f"{what} after {exc.steps_done} macro step(s): results file {path} closed "
                "with status 'interrupted', every completed step in it")
    if exc.sessions:
        text += "; sessions: " + ", ".join(
            f"{k} {_session_outcome(k, v, spawned)}" for k, v in exc.sessions.items())
    elif not ended:
        text += "; no solver session had started"
    if spawned:
        text += f"; the servers this run spawned ({', '.join(spawned)}) stopped"
    return text


def _session_outcome(label: str, outcome: str, spawned: Sequence[str]) -> str:
    """A spawned server is stopped with the run whatever its finalize did (a Ctrl-C at a
    terminal reaches it too, and it may be gone before the master asks): its session
    ends with it. A remote one's outcome is what it is."""
    if outcome == "finalized" or not any(label.startswith(f"{n} (") for n in spawned):
        return outcome
    return "ended with its server"


def refusal_message(exc: ResultsFileError, flag: str = "--overwrite",
                    other: str = "another results file with -o") -> str:
    """Why a results file is refused, and what to do: for a command line's message."""
    if exc.reason == "exists":
        return (f"{exc.path} already exists: not overwritten (pass {flag} to replace it, "
                f"or choose {other})")
    if exc.reason == "locked":
        return (f"{exc.path} is being written by another run right now: not touched "
                f"(wait for it, or choose {other})")
    return exc.message
