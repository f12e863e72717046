"""The checkpoint file: everything a killed run needs to go on, written atomically.

Every ``checkpoint_every`` macro steps (:class:`~railcosim.master.cosimulation.Cosimulation`)
the master saves each solver's state (tag :data:`CHECKPOINT_TAG`), exports it
(protocol 1.4, PROTOCOL.md §5.11), takes its own state and writes all of it, with the
number of rows of every series of the results file (flushed and fsynced first), to
``<results>.checkpoint.h5`` (:func:`checkpoint_path`)::

    /            attrs: format, format_version, steps (macro steps done), config (JSON,
                        the results file's), results (its path), results_created (its
                        ``created``), rows (JSON: series -> [rows, broken]),
                        application (JSON: what the caller needs to start the run again)
    /engine/meta            uint8: msgpack of the master's state tree
    /engine/arrays/<name>   its arrays
    /solvers/<role>/meta    uint8: msgpack of the solver's exported state (its own map)
    /solvers/<role>/arrays/<name>

The master's state (history, energy monitor, instability alarm, coupling iteration,
record totals, solver times) is a tree of plain values and arrays encoded by
:mod:`railcosim.protocol.state_tree`: reading a checkpoint builds only those types and
the few engine classes :data:`ENGINE_CLASSES` names, never anything of the file's
choosing (no pickle). The file is written to a temporary name beside it, fsynced and
renamed over the previous checkpoint, so a kill at any moment leaves the previous
checkpoint or the new one, whole.

Every refusal is a :class:`CheckpointError` naming the file and why (``reason``).

Test hook: with the environment variable ``RAILCOSIM_TEST_KILL_AFTER_STEP=k`` (an integer)
a run with checkpoints kills its own process with SIGKILL once macro step k is done (after
any checkpoint due then), so a test can kill the master at a known step and resume it. It
is for tests only; nothing else reads it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import msgpack
import numpy as np
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.state_tree import decode, encode

from .file_error import FileError
from .iteration import STATE_CLASSES as _ITERATION_CLASSES
from .stability import STATE_CLASSES as _ALARM_CLASSES

__all__ = [
    "CHECKPOINT_TAG",
    "ENGINE_CLASSES",
    "FORMAT",
    "Checkpoint",
    "CheckpointError",
    "RunCheckpoints",
    "checkpoint_path",
    "engine_state",
    "load_engine_state",
    "read_checkpoint",
    "write_checkpoint",
]

FORMAT = "railcosim-checkpoint"
FORMAT_VERSION = 1

#: The tag each solver's checkpointed state is saved, exported and imported under.
CHECKPOINT_TAG = "checkpoint"

#: Test hook (module doc): the master kills itself after this macro step.
KILL_AFTER_ENV = "RAILCOSIM_TEST_KILL_AFTER_STEP"

#: The engine classes a checkpoint's state may hold (the alarm's, the iteration's).
ENGINE_CLASSES: tuple[type, ...] = (*_ALARM_CLASSES, *_ITERATION_CLASSES)


class CheckpointError(FileError):
    """A checkpoint that cannot be written or resumed from: ``reason`` is "missing", "unreadable"
    (not an HDF5 checkpoint), "format" (another format or version, or a state that does
    not decode), "mismatch" (not of this results file or configuration) or "capability"
    (a solver that cannot export or import); ``path`` names the file."""


_error = CheckpointError.of


def checkpoint_path(results: str | Path) -> Path:
    """Where the checkpoint of the results file ``results`` goes: beside it."""
    p = Path(results)
    return p.with_name(f"{p.name}.checkpoint.h5")


@dataclass
class Checkpoint:
    """One checkpoint (module doc). ``engine``: the master's state tree; ``solvers``:
    role -> (exported meta, arrays); ``rows``: series -> [rows, broken]."""

    steps: int
    config: str
    results: str
    results_created: str
    rows: dict[str, list[int]]
    engine: Any
    solvers: dict[str, tuple[dict[str, Any], dict[str, np.ndarray]]]
    application: dict[str, Any] = field(default_factory=dict)


def write_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Write ``ckpt`` to ``path`` atomically (temporary file, fsync, rename, fsync of the
    directory); the path."""
    p = Path(path)
    meta, arrays = encode(ckpt.engine, prefix="e.", classes=ENGINE_CLASSES, path="engine")
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w", locking=False) as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["steps"] = int(ckpt.steps)
            f.attrs["config"] = ckpt.config
            f.attrs["results"] = ckpt.results
            f.attrs["results_created"] = ckpt.results_created
            f.attrs["rows"] = json.dumps(ckpt.rows, sort_keys=True)
            f.attrs["application"] = json.dumps(ckpt.application, sort_keys=True)
            _write_state(f.create_group("engine"), meta, arrays)
            for role, (m, a) in ckpt.solvers.items():
                _write_state(f.create_group(f"solvers/{role}"), m, a)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # the rename itself durable (not every FS allows it)
        dfd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return p


def _write_state(g: h5py.Group, meta: Any, arrays: Mapping[str, np.ndarray]) -> None:
    g.create_dataset("meta", data=np.frombuffer(msgpack.packb(meta, use_bin_type=True),
                                                dtype=np.uint8))
    a = g.create_group("arrays")
    for name, arr in arrays.items():
        a.create_dataset(name, data=np.asarray(arr))


def read_checkpoint(path: str | Path) -> Checkpoint:
    """The checkpoint at ``path``; a :class:`CheckpointError` naming it when there is none,
    it is no checkpoint or one this version cannot read."""
    p = Path(path)
    if not p.is_file():
        raise _error(p, "missing", f"no checkpoint at {p} (was the run started with "
                     "checkpoints, e.g. --checkpoint-every N, and did it pass one?)")
    try:
        f = h5py.File(p, "r", locking=False)
    except (OSError, ValueError) as exc:
        raise _error(p, "unreadable", f"checkpoint {p} cannot be read: {exc}") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise _error(p, "format", f"{p} is not a railcosim checkpoint (format "
                         f"{f.attrs.get('format')!r})")
        if f.attrs.get("format_version") != FORMAT_VERSION:
            raise _error(p, "format", f"checkpoint {p} has format version "
                         f"{f.attrs.get('format_version')!r}; this railcosim reads "
                         f"{FORMAT_VERSION}")
        try:
            engine_meta, engine_arrays = _read_state(f["engine"])
            engine = decode(engine_meta, engine_arrays, classes=ENGINE_CLASSES, path="engine")
            solvers = {role: _read_state(g) for role, g in f["solvers"].items()}
            return Checkpoint(
                steps=int(f.attrs["steps"]),
                config=str(f.attrs["config"]),
                results=str(f.attrs["results"]),
                results_created=str(f.attrs["results_created"]),
                rows={k: [int(n), int(b)] for k, (n, b) in
                      json.loads(str(f.attrs["rows"])).items()},
                engine=engine,
                solvers=solvers,
                application=json.loads(str(f.attrs["application"])),
            )
        except InvalidArgument as exc:
            raise _error(p, "format", f"checkpoint {p}: the master's state does not decode "
                         f"at {exc.field}: {exc.message}") from None
        except (KeyError, ValueError, TypeError, msgpack.UnpackException) as exc:
            raise _error(p, "format", f"checkpoint {p} is incomplete or damaged: "
                         f"{type(exc).__name__}: {exc}") from None


def _read_state(g: h5py.Group) -> tuple[Any, dict[str, np.ndarray]]:
    raw = bytes(np.asarray(g["meta"][()], dtype=np.uint8))
    meta = msgpack.unpackb(raw, raw=False)
    arrays = {name: np.asarray(ds[()]) for name, ds in g["arrays"].items()}
    return meta, arrays


class RunCheckpoints:
    """A run's checkpoints (module doc): taken every ``every`` macro steps into ``path``,
    and, with ``resume_from``, the one the run goes on from. ``application``: JSON-able data
    of the caller's, stored in every checkpoint (what it needs to start the run again).
    The :class:`~railcosim.master.cosimulation.Cosimulation` calls it at its set-up, its
    results file's start, after each booked step and at its end."""

    def __init__(self, path: str | Path, *, every: int | None = None,
                 application: Mapping[str, Any] | None = None,
                 resume_from: Checkpoint | None = None):
        if every is not None and (isinstance(every, bool) or not isinstance(every, int)
                                  or every < 1):
            raise ValueError(f"checkpoint_every must be an integer >= 1 (macro steps), "
                             f"got {every!r}")
        self.path = Path(path)
        self.every = every
        self.application = dict(application or {})
        self.resume_from = resume_from
        self.written = 0  # checkpoints written by this run
        kill = os.environ.get(KILL_AFTER_ENV)
        self._kill_after = int(kill) if kill else None  # the test hook (module doc)

    # ---- set-up --------------------------------------------------------------------

    def check_config(self, config_json: str) -> None:
        """A run resumed with another configuration than its checkpoint's is refused."""
        ck = self.resume_from
        if ck is not None and ck.config != config_json:
            raise _error(self.path, "mismatch", f"checkpoint {self.path} is of a run "
                         "configured otherwise (run section, models or iteration differ)")

    def require_solvers(self, endpoints: Mapping[str, Any], solvers: Mapping[str, Any]) -> None:
        """Every solver must export and import states (protocol 1.4, ``checkpoint``)."""
        from railcosim.protocol.errors import CapabilityMismatch

        lacking = [solvers[r].describe() for r, ep in endpoints.items()
                   if not getattr(ep, "checkpoints", False)]
        if lacking:
            what = "resuming from a checkpoint" if self.resume_from is not None else (
                f"checkpoints every {self.every} macro steps")
            raise CapabilityMismatch(
                f"{what} need(s) every solver to export and import its state (protocol 1.4, "
                f"capability checkpoint), but {' and '.join(lacking)} does not: run without "
                "checkpoints, or use a solver that declares them", op="hello")

    def reopen(self, results: Any, config: Mapping[str, Any]) -> None:
        """The results file of the checkpoint, cut back to it (instead of its start), for a
        run of ``config`` (its :meth:`~railcosim.master.config.CosimConfig.to_mapping`)."""
        from .results import attr_json

        ck = self.resume_from
        if ck is None:
            raise RuntimeError("reopen without a checkpoint to resume from")
        self.check_config(attr_json(config))
        results.resume(ck.rows, created=ck.results_created, config=ck.config, steps=ck.steps)

    # ---- during the run ----------------------------------------------------------------

    def due(self, steps_done: int, n_steps: int) -> bool:
        """Whether a checkpoint is taken once ``steps_done`` steps are booked (none after
        the last: the run ends there)."""
        return self.every is not None and steps_done % self.every == 0 and steps_done < n_steps

    def after_step(self, steps_done: int) -> None:
        """The test hook (module doc): SIGKILL this process once ``steps_done`` reaches it."""
        if self._kill_after is not None and steps_done >= self._kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    def take(self, sim: Any, steps_done: int, history: Any) -> Path:
        """Save and export both solvers' states, take the master's, sync the results file
        and write the checkpoint (module doc)."""
        from .macro_step import gather

        n = steps_done - 1
        for op in ("save", "export"):
            pending = {}
            for role, ep in sim.endpoints.items():
                ep.macro_step = n
                pending[role] = ep.send(op, {"tag": CHECKPOINT_TAG}, {})
            replies = gather(sim.endpoints, pending)
        solvers = {r: (dict(rep.result.get("state") or {}), dict(rep.arrays))
                   for r, rep in replies.items()}
        for role, (meta, arrays) in solvers.items():
            _check_importable(self.path, sim.solvers[role].describe(),
                              sim.hello_of(role).get("limits") or {}, meta, arrays)
        rows = sim.results.sync()
        ckpt = Checkpoint(
            steps=steps_done,
            config=str(sim.results.attribute("config")),
            results=str(sim.results.path),
            results_created=str(sim.results.attribute("created")),
            rows=rows,
            engine=engine_state(sim, history),
            solvers=solvers,
            application=self.application,
        )
        write_checkpoint(self.path, ckpt)
        self.written += 1
        return self.path

    def resume(self, sim: Any, history: Any) -> int:
        """Import and restore both solvers' states and load the master's; the macro steps
        done (the loop goes on from there)."""
        ck = self.resume_from
        if ck is None:
            return 0
        from railcosim.protocol.errors import CosimError, ErrorCode

        for role, ep in sim.endpoints.items():
            meta, arrays = ck.solvers[role]
            ep.macro_step = ck.steps - 1
            try:
                ep.import_state(CHECKPOINT_TAG, meta, arrays)
            except CosimError as exc:
                if exc.code != ErrorCode.INVALID_ARGUMENT:
                    raise
                raise _error(self.path, "mismatch", f"{sim.solvers[role].describe()} refused "
                             f"the checkpoint's state: {exc.message}") from None
            ep.restore(CHECKPOINT_TAG)
        load_engine_state(sim, history, ck.engine, self.path)
        return ck.steps

    def finished(self) -> None:
        """The run reached its end: its checkpoint is of no further use."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


def engine_state(sim: Any, history: Any) -> dict[str, Any]:
    """The master's state between two macro steps (module doc), as plain data."""
    return {
        "history": history.state_dict(),
        "monitor": sim.monitor.state_dict(),
        "alarm": None if sim.alarm is None else sim.alarm.state_dict(),
        "iteration": None if sim.iteration is None else sim.iteration.state_dict(),
        "record": sim.record_state(),
        "solver_time": dict(sim.solver_time),
        "critical_time": float(sim.critical_time),
    }


def load_engine_state(sim: Any, history: Any, state: Mapping[str, Any], path: Path) -> None:
    """Put :func:`engine_state` back; a state of another run's set-up is refused."""
    from .state import StateCaptureError

    keys = {"history", "monitor", "alarm", "iteration", "record", "solver_time",
            "critical_time"}
    if not isinstance(state, Mapping) or set(state) != keys:
        raise _error(path, "format", f"checkpoint {path}: the master's state holds "
                     f"{sorted(state) if isinstance(state, Mapping) else state!r}, not "
                     f"{sorted(keys)}")
    for name, live in (("alarm", sim.alarm), ("iteration", sim.iteration)):
        if (state[name] is None) != (live is None):
            had = "has" if state[name] is not None else "has no"
            raise _error(path, "mismatch", f"checkpoint {path} {had} {name} state, and this "
                         f"run {'has' if live is not None else 'has no'} {name}")
    try:
        history.load_state_dict(state["history"])
        sim.monitor.load_state_dict(state["monitor"])
        if sim.alarm is not None:
            sim.alarm.load_state_dict(state["alarm"])
        if sim.iteration is not None:
            sim.iteration.load_state_dict(state["iteration"])
        sim.load_record_state(state["record"])
        sim.solver_time.update({r: float(v) for r, v in state["solver_time"].items()})
        sim.critical_time = float(state["critical_time"])
    except (StateCaptureError, KeyError, ValueError, TypeError) as exc:
        raise _error(path, "format", f"checkpoint {path}: the master's state does not fit "
                     f"this run: {exc}") from None


def _check_importable(path: Path, solver: str, limits: Mapping[str, Any],
                      meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    """A state the server could not take back (its advertised limits) is refused at the
    checkpoint, not found out at the resume."""
    size = sum(int(a.nbytes) for a in arrays.values())
    most = limits.get("max_message_bytes")
    if isinstance(most, int) and size + len(msgpack.packb(meta)) > most:
        raise _error(path, "capability", f"{solver}'s state is {size} bytes, more than the "
                     f"max_message_bytes = {most} its server takes: it could not be imported "
                     "to resume; start that server with a larger --max-message-bytes")
    count = limits.get("max_arrays")
    if isinstance(count, int) and len(arrays) > count:
        raise _error(path, "capability", f"{solver}'s state has {len(arrays)} arrays, more "
                     f"than the max_arrays = {count} its server takes in one request")
