"""One self-describing HDF5 results file per run, written while the run goes.

Layout (every dataset has a ``units`` attribute: one unit, or one per component along
the last axis for a variable whose components differ, ``["m", "m/s"]``; and named
dimensions, :mod:`railcosim.master.dimensions`, so netCDF tools read it)::

    /                      attrs: format, format_version, status, created,
                                  railcosim_version, protocol_version,
                                  config (JSON), scenario (JSON), summary (JSON),
                                  scenario_source (the scenario file's text, when given)
    /solvers/<role>        attrs: server, address, hello (JSON), configure (JSON),
                                  summary (JSON, at finalize); point_positions
    /time                  (N+1,)  s    macro grid t_0..t_N of the outputs
    /outputs/<role>/<var>  (N+1, *shape) every output of every solver
    /inputs/<role>/<var>   (N, order+1, *shape) the input samples sent
    /stats/<role>/<field>  (N,)  microsteps, iterations, wall_time, wall_start, wall_end
    /steps/t_start, /steps/passes, /steps/coupling_residual, /steps/master_wall_time  (N,)
    /monitor/<name>        (N,)  power_*, work_*, residual at t_{n+1}
    /receivers/velocity    (S, n_rec, 3) m/s  every receiver sample of the run, concatenated
    /receivers/time        (S,)  s    the sample times (strictly increasing)
    /receivers/samples_per_step (N+1,)  samples in (t_{n-1}, t_n] (row 0: at t0)
    /receivers/positions   (n_rec, 3) m  attrs names (JSON); distance = y (from the track
                                  centre line); the last receiver is the point under the
                                  mid-track sleeper ("mid_sleeper")
    /samples/<role>/<var>  any other output of varying length (configure shape (-1, ...)),
                           concatenated, with <var>_per_step beside it
    /statistics/<name>     derived figures written after the run (PPV per receiver, ...)

``status`` is "running" until the run ends, then "completed",
"failed: <message>", "interrupted" or "unstable: <verdict>" (the instability
alarm stopped the run; ``summary`` holds the verdict). ``kind`` is
"cosimulation", or "monolithic" for a reference written by
:func:`write_reference`. Rows are appended to resizable
datasets; they are buffered and written + flushed at least every
``flush_interval`` seconds (0 = every step) and always when the run ends or
fails, so an interrupted file is readable and, on a solver failure, holds every
completed step; the buffer is also written (not flushed) every ``max_buffered``
steps, so a fast run's buffer is bounded in steps, not only in time. (HDF5 is not
crash-safe against a kill of the master mid-write; the buffer bounds what such a kill
loses.)

Results are never overwritten by accident. A run claims its file
(:class:`ResultsClaim`) before any server starts: created exclusively
(``O_EXCL``), so an existing file — a results file, or anything else at that
path — is refused with a :class:`ResultsFileError` naming it unless
``overwrite`` is asked for; and locked for as long as the run writes it, so a
second run given the same path, even with ``overwrite``, is refused while the
first one holds it instead of both writing one corrupt file. The lock is an
open-file-description lock (Linux ``F_OFD_SETLK``; ``flock`` elsewhere):
HDF5's own ``flock`` of a reader is another kind of lock and does not clash
with it, so a reader still opens the file mid-run, and closing HDF5's own
descriptor does not drop it (a POSIX ``lockf`` would). A claim that ends
before anything was written removes the empty file it created, so a run that
never started (a server that did not come up) leaves no file to refuse the
next one.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import struct
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from railcosim.protocol.codec import PROTOCOL_VERSION
from railcosim.protocol.variables import VARIABLES

from .file_error import FileError
from .record import STAT_FIELDS, StepRecord

__all__ = [
    "FORMAT",
    "RECEIVER_OUTPUTS",
    "ResultsClaim",
    "ResultsFileError",
    "ResultsResumeError",
    "ResultsWriter",
    "add_statistics",
    "attr_json",
    "read_status",
    "versions",
    "write_reference",
]

log = logging.getLogger(__name__)

FORMAT = "railcosim-results"
FORMAT_VERSION = 1

_MONITOR_UNITS = {"power": "W", "work": "J", "residual": "J"}

#: Varying-length receiver outputs (railcosim.soil_server.receivers) and where they are stored.
RECEIVER_OUTPUTS = {"receiver_velocity": "receivers/velocity", "receiver_times": "receivers/time"}
#: configure ``info`` keys naming the receivers and their node coordinates (soil_server).
_RECEIVER_INFO = ("receiver_names", "receiver_positions")
_STAT_UNITS = {
    "microsteps": "1",
    "iterations": "1",
    "wall_time": "s",
    "wall_start": "s (unix time)",
    "wall_end": "s (unix time)",
}


def versions() -> dict[str, Any]:
    try:
        rc = metadata.version("railcosim")
    except metadata.PackageNotFoundError:
        rc = "0+unknown"
    return {
        "railcosim": rc,
        "protocol": list(PROTOCOL_VERSION),
        "h5py": h5py.__version__,
        "numpy": np.__version__,
    }


def _json(obj: Any) -> str:
    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Mapping):
            return dict(o)
        if isinstance(o, tuple | set):
            return list(o)
        return repr(o)

    return json.dumps(obj, default=default, sort_keys=True)


def attr_json(obj: Any) -> str:
    """``obj`` as the JSON text of a results file's attribute (``config``, ``scenario``)."""
    return _json(obj)


def read_status(path: str | Path) -> str:
    with h5py.File(path, "r") as f:
        return str(f.attrs["status"])


def unit_attribute(unit: str) -> str | np.ndarray:
    """A dataset's ``units`` attribute: one unit, or for a variable of several components
    with different units (the catalogue's "m, m/s" for [value, rate]) one unit per
    component along the last axis, as an array of strings that a tool parses entry by
    entry (``["m", "m/s"]``)."""
    parts = [u.strip() for u in str(unit).split(",")]
    if len(parts) == 1:
        return parts[0]
    return np.array(parts, dtype=h5py.string_dtype())


def _write_header(f: h5py.File, kind: str, config: Mapping[str, Any],
                  scenario: Mapping[str, Any] | None, source_text: str | None) -> None:
    """The root attributes every results file starts with (module doc's layout)."""
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["kind"] = kind
    f.attrs["created"] = datetime.now(UTC).isoformat()
    v = versions()
    f.attrs["railcosim_version"] = v["railcosim"]
    f.attrs["protocol_version"] = ".".join(str(x) for x in v["protocol"])
    f.attrs["versions"] = _json(v)
    f.attrs["config"] = _json(config)
    f.attrs["scenario"] = _json(scenario or {})
    if source_text is not None:
        f.attrs["scenario_source"] = source_text


def _label(f: h5py.File) -> None:
    """Named dimensions (:mod:`railcosim.master.dimensions`); a file is never lost over
    them: a failure is logged and the file closed as it is."""
    from .dimensions import label_dimensions

    try:
        label_dimensions(f)
    except Exception as exc:  # the results matter more than their labels
        log.warning("results: dimension scales not written to %s: %s", f.filename, exc)


class ResultsFileError(FileError):
    """A results file this run may not write: ``reason`` is "exists" (and overwriting was
    not asked for), "locked" (another run is writing it) or "os" (the system refused:
    a directory, no permission, ...); ``path`` names it. Raised before any server starts.
    """


_refusal = ResultsFileError.of


try:  # Not on every platform: without it a claim still creates exclusively, unlocked.
    import fcntl
except ImportError:  # pragma: no cover (Windows)
    fcntl = None  # type: ignore[assignment]


def _lock(fd: int, path: Path) -> bool:
    """An exclusive lock on the whole file, not waited for; False while another holder has
    it. Open-file-description lock where there is one (module doc), else ``flock``."""
    if fcntl is None:  # pragma: no cover
        return True
    try:
        if hasattr(fcntl, "F_OFD_SETLK"):
            # struct flock: l_type, l_whence, l_start, l_len, l_pid (0 for OFD locks);
            # the trailing zeros pad it to at least its C size.
            arg = struct.pack("@hhqqi", fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0) + bytes(8)
            fcntl.fcntl(fd, fcntl.F_OFD_SETLK, arg)
        else:  # pragma: no cover (not Linux)
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (BlockingIOError, PermissionError):
        return False
    except OSError as exc:  # a file system without locks: the exclusive create still holds
        log.warning("results: cannot lock %s (%s); writing it unlocked", path, exc)
    return True


class ResultsClaim:
    """The right to write one results file (module doc): :meth:`acquire` creates it
    exclusively — with ``overwrite``, takes an existing one over, untouched until the
    writer starts — and locks it; :meth:`release` unlocks it, removing the file if this
    claim created it and nothing was written. Also a context manager."""

    def __init__(self, path: str | Path, *, overwrite: bool = False):
        self.path = Path(path)
        self.overwrite = bool(overwrite)
        self._fd: int | None = None
        self._created = False

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> ResultsClaim:
        """Claim the file (no-op when held); :class:`ResultsFileError` when it may not."""
        if self._fd is not None:
            return self
        flags = os.O_RDWR | getattr(os, "O_CLOEXEC", 0)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                fd, created = os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o666), True
            except FileExistsError:
                if not self.overwrite:
                    raise _refusal(self.path, "exists", f"results file {self.path} already "
                                   "exists and is not overwritten unless asked to "
                                   "(overwrite)") from None
                fd, created = os.open(self.path, flags), False
        except OSError as exc:
            raise _refusal(self.path, "os", f"cannot write results file {self.path}: "
                           f"{exc.strerror or exc}") from None
        if not _lock(fd, self.path):
            os.close(fd)  # a file this claim just created is the other holder's now
            raise _refusal(self.path, "locked", f"results file {self.path} is being written "
                           "by another run (it holds the file's lock)")
        self._fd, self._created = fd, created
        return self

    def release(self) -> None:
        """Unlock; remove the file if this claim created it and it is still empty."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            if self._created and os.fstat(fd).st_size == 0:
                with contextlib.suppress(OSError):
                    if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                        self.path.unlink()
        finally:
            os.close(fd)  # drops the lock

    def __enter__(self) -> ResultsClaim:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


#: Bytes a dataset's chunk aims at (rows per chunk: this over the row's size, at most 1024).
_CHUNK_BYTES = 1 << 18
#: HDF5's chunk cache per dataset: the chunk being filled and the one before. The rows are
#: appended, never read back, and HDF5's default (8 MiB per dataset with HDF5 2) only keeps
#: written chunks around: tens of datasets made a master's memory grow with the run by
#: that much, 230 MB for the oscillator's 29.
_CHUNK_CACHE = {"rdcc_nbytes": 2 * _CHUNK_BYTES, "rdcc_w0": 1.0}


class _Series:
    """A resizable dataset fed row by row through a buffer."""

    def __init__(
        self,
        group: h5py.Group,
        name: str,
        row_shape: tuple[int, ...],
        units: str,
        dtype: Any = np.float64,
        **attrs: Any,
    ):
        chunk_rows = max(1, min(1024, _CHUNK_BYTES // max(1, 8 * int(np.prod(row_shape)))))
        self.ds = group.create_dataset(
            name,
            shape=(0, *row_shape),
            maxshape=(None, *row_shape),
            dtype=dtype,
            chunks=(chunk_rows, *row_shape),
        )
        self.ds.attrs["units"] = unit_attribute(units)
        for k, v in attrs.items():
            self.ds.attrs[k] = v
        self.row_shape = row_shape
        self.dtype = self.ds.dtype  # h5py's property is slow: read once, not per row
        self.buffer: list[np.ndarray] = []  # blocks of rows (k, *row_shape)
        self.broken = False

    @classmethod
    def existing(cls, ds: h5py.Dataset) -> _Series:
        """A series continuing the resizable dataset ``ds`` (a resumed file)."""
        self = cls.__new__(cls)
        self.ds = ds
        self.row_shape = tuple(ds.shape[1:])
        self.dtype = ds.dtype
        self.buffer = []
        self.broken = False
        return self

    def add(self, row: Any) -> None:
        a = np.asarray(row, dtype=self.dtype)
        self.extend(a[None, ...])

    def extend(self, rows: Any) -> None:
        """Append a block of rows (k, *row_shape), k >= 0."""
        if self.broken:
            return
        a = np.asarray(rows, dtype=self.dtype)
        if a.shape[1:] != self.row_shape:
            log.warning(
                "results: %s changed shape %s -> %s; not recorded further",
                self.ds.name,
                self.row_shape,
                a.shape[1:],
            )
            self.broken = True
            return
        if a.shape[0]:
            self.buffer.append(a)

    def write(self) -> None:
        if not self.buffer:
            return
        n0 = self.ds.shape[0]
        block = np.concatenate(self.buffer, axis=0)
        self.ds.resize(n0 + block.shape[0], axis=0)
        self.ds[n0:] = block
        self.buffer.clear()


class ResultsWriter:
    """See module doc. Use :meth:`start`, :meth:`write_initial`, :meth:`append`, :meth:`close`.

    The file is claimed (:class:`ResultsClaim`) at :meth:`reserve`, which a caller that
    starts servers calls first so that a refused file costs no server start, else at
    :meth:`start`; ``overwrite``: replace an existing file. The writer releases its own
    claim at :meth:`close` (or :meth:`release`, when it never started); a ``claim``
    given by the caller stays the caller's (held on, e.g., while statistics are added
    to the closed file).
    """

    def __init__(self, path: str | Path, *, flush_interval: float = 1.0,
                 overwrite: bool = False, claim: ResultsClaim | None = None,
                 max_buffered: int = 1024, source_text: str | None = None):
        self.path = Path(path)
        self.source_text = source_text  # the scenario file's text: attrs scenario_source
        self.max_buffered = max(1, int(max_buffered))
        self._buffered = 0  # steps appended since the last write
        self.claim = claim if claim is not None else ResultsClaim(self.path, overwrite=overwrite)
        self._own_claim = claim is None
        self.flush_interval = float(flush_interval)
        self._f: h5py.File | None = None
        self._series: dict[str, _Series] = {}
        self._units: dict[tuple[str, str], str] = {}
        self._sampled: set[tuple[str, str]] = set()  # outputs of varying length
        self._last_flush = time.monotonic()
        self.rows = 0

    # ---- lifecycle ----------------------------------------------------------------

    def reserve(self) -> None:
        """Claim the file now (:class:`ResultsFileError` if it may not be written)."""
        self.claim.acquire()

    def release(self) -> None:
        """Give up this writer's own claim (a no-op once :meth:`close` did)."""
        if self._own_claim:
            self.claim.release()

    def start(self, config: Mapping[str, Any], scenario: Mapping[str, Any] | None = None) -> None:
        self.claim.acquire()
        # locking=False: a reader (plot, another process) may open the file mid-run; the
        # claim's lock, not HDF5's, keeps other writers out.
        try:
            f = h5py.File(self.path, "w", locking=False, **_CHUNK_CACHE)
        except BaseException:
            self.release()
            raise
        self._f = f
        _write_header(f, "cosimulation", config, scenario, self.source_text)
        f.attrs["status"] = "running"
        for g in ("solvers", "outputs", "inputs", "stats", "steps", "monitor"):
            f.create_group(g)
        f.flush()

    def write_solver(
        self,
        role: str,
        *,
        server: str,
        address: str,
        hello: Mapping[str, Any],
        configure: Mapping[str, Any],
        point_positions: np.ndarray | None,
    ) -> None:
        g = self._file.require_group(f"solvers/{role}")
        g.attrs["server"] = server
        g.attrs["address"] = address
        g.attrs["hello"] = _json(hello)
        g.attrs["configure"] = _json(configure)
        self.note_outputs(role, configure)
        if point_positions is not None:
            ds = g.create_dataset("point_positions", data=np.asarray(point_positions, float))
            ds.attrs["units"] = "m"
        info = configure.get("info") or {}
        if all(k in info for k in _RECEIVER_INFO) and "receivers/positions" not in self._file:
            _write_receiver_positions(
                self._file, info["receiver_names"], info["receiver_positions"], role
            )
        self._file.flush()

    def note_outputs(self, role: str, configure: Mapping[str, Any]) -> None:
        """The units of ``role``'s outputs, and which vary in length, from its configure
        result (:meth:`write_solver` does it; a resumed file has the solvers written)."""
        for name, info in (configure.get("outputs") or {}).items():
            unit = info.get("unit") if isinstance(info, Mapping) else None
            self._units[(role, name)] = str(unit) if unit else self._catalogue_unit(name)
            shape = info.get("shape") if isinstance(info, Mapping) else None
            if shape and shape[0] == -1:
                self._sampled.add((role, name))

    # ---- checkpoints: the rows written, and a file reopened at them ----------------

    def sync(self) -> dict[str, list[int]]:
        """Write and flush every buffered row and make the file durable (fsync); the rows of
        every series now, ``path -> [rows, broken]``, for a checkpoint."""
        self._flush_all()
        fd = os.open(self.path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        return {path: [int(se.ds.shape[0]), int(se.broken)]
                for path, se in self._series.items()}

    def resume(self, rows: Mapping[str, Any], *, created: str, config: str, steps: int) -> None:
        """Reopen the file a checkpoint was taken of (instead of :meth:`start`): the claim
        taken, every series cut back to the checkpoint's ``rows`` (what was written after
        it is computed again), series begun after it removed, the appending continued.
        ``created`` / ``config``: the file's attributes the checkpoint recorded; ``steps``:
        the macro steps done. Raises :class:`ResultsResumeError` naming the file when it
        cannot be opened or does not match, having changed nothing. The file exists: this
        writer's own claim takes it over (a caller's claim must allow ``overwrite``)."""
        if self._own_claim:
            self.claim.overwrite = True
        self.claim.acquire()
        try:
            f = self._open_for_resume()
        except BaseException:
            self.release()
            raise
        try:
            self._check_resumable(f, rows, created, config)
        except BaseException:
            f.close()
            self.release()
            raise
        self._f = f
        for path in _series_paths(f):
            if path not in rows:
                del f[path]  # begun after the checkpoint
        for path, (n, broken) in rows.items():
            se = _Series.existing(f[path])
            se.ds.resize(int(n), axis=0)
            se.broken = bool(broken)
            self._series[path] = se
        self.rows = int(steps)
        self._buffered = 0
        f.attrs["status"] = "running"
        resumed = json.loads(str(f.attrs.get("resumed_at_steps", "[]")))
        f.attrs["resumed_at_steps"] = _json([*resumed, int(steps)])
        self._flush_all()

    def _open_for_resume(self) -> h5py.File:
        try:
            return h5py.File(self.path, "r+", locking=False, **_CHUNK_CACHE)
        except (OSError, ValueError) as exc:
            raise ResultsResumeError.of(
                self.path, "unreadable", f"results file {self.path} cannot be opened to "
                f"resume ({exc}): a kill while it was being written can leave an HDF5 file "
                "unreadable; nothing was changed") from None

    def _check_resumable(self, f: h5py.File, rows: Mapping[str, Any], created: str,
                         config: str) -> None:
        def refuse(why: str) -> ResultsResumeError:
            return ResultsResumeError.of(
                self.path, "mismatch", f"results file {self.path} does not match the "
                f"checkpoint: {why}; nothing was changed")

        if f.attrs.get("format") != FORMAT or f.attrs.get("kind") != "cosimulation":
            raise refuse("it is not a co-simulation results file")
        status = str(f.attrs.get("status", ""))
        if status == "completed" or status.startswith("unstable"):
            raise refuse(f"its run has ended ({status}): there is nothing to resume")
        if str(f.attrs.get("created", "")) != created:
            raise refuse(f"it was created at {f.attrs.get('created')!r}, the checkpoint's "
                         f"run at {created!r} (another run's file)")
        if str(f.attrs.get("config", "")) != config:
            raise refuse("its run configuration differs from the checkpoint's")
        for path, (n, _) in rows.items():
            if path not in f or not isinstance(f[path], h5py.Dataset):
                raise refuse(f"it lacks the series {path!r}")
            if f[path].shape[0] < int(n):
                raise refuse(f"series {path!r} has {f[path].shape[0]} rows, fewer than the "
                             f"checkpoint's {int(n)}")

    def write_initial(self, t0: float, outputs: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        f = self._file
        self._series["time"] = _Series(
            f, "time", (), "s", description="macro grid t_0..t_n of /outputs"
        )
        self._series["time"].add(t0)
        for role, outs in outputs.items():
            for var, arr in outs.items():
                if (role, var) in self._sampled:
                    self._add_samples(role, var, arr)
                    continue
                key = f"outputs/{role}/{var}"
                unit = self._units.get((role, var), self._catalogue_unit(var))
                s = _Series(
                    f.require_group(f"outputs/{role}"),
                    var,
                    np.shape(arr),
                    unit,
                    **self._var_attrs(var),
                )
                s.add(arr)
                self._series[key] = s
        self._flush_all()

    def append(self, rec: StepRecord) -> None:
        if "steps/t_start" not in self._series:
            self._create_step_series(rec)
        self._add("time", rec.t_next)
        self._add("steps/t_start", rec.t)
        self._add("steps/passes", rec.passes)
        self._add("steps/coupling_residual", rec.coupling_residual)
        self._add("steps/master_wall_time", rec.master_wall_time)
        for role, outs in rec.outputs.items():
            for var, arr in outs.items():
                if (role, var) in self._sampled:
                    self._add_samples(role, var, arr)
                else:
                    self._add(f"outputs/{role}/{var}", arr)
        for role, ins in rec.inputs.items():
            for var, arr in ins.items():
                self._add(f"inputs/{role}/{var}", arr)
        for role, st in rec.stats.items():
            for name in STAT_FIELDS:
                self._add(f"stats/{role}/{name}", getattr(st, name))
        for name, value in rec.monitor.items():
            self._add(f"monitor/{name}", value)
        self.rows += 1
        self._buffered += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:
            self._flush_all()
        elif self._buffered >= self.max_buffered:  # memory, not durability: no HDF5 flush
            self._write_all()

    def flush(self) -> None:
        self._flush_all()

    def close(
        self,
        status: str = "completed",
        summary: Mapping[str, Any] | None = None,
        solver_summaries: Mapping[str, Any] | None = None,
    ) -> None:
        if self._f is None:
            self.release()  # reserved, never started: nothing to mark
            return
        try:
            self._flush_all()
            self._f.attrs["status"] = status
            self._f.attrs["steps_written"] = self.rows
            if summary is not None:
                self._f.attrs["summary"] = _json(summary)
            for role, s in (solver_summaries or {}).items():
                self._f.require_group(f"solvers/{role}").attrs["summary"] = _json(s)
            _label(self._f)
            self._f.flush()
        finally:
            self._f.close()
            self._f = None
            self.release()

    def fail(self, message: str) -> None:
        """Write what is buffered and mark the file ``failed: <message>``."""
        self.close(status=f"failed: {message}")

    # ---- helpers ------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._f is not None

    def attribute(self, name: str) -> Any:
        """An attribute of the open file's root (``config``, ``created``, ...)."""
        return self._file.attrs[name]

    @property
    def _file(self) -> h5py.File:
        if self._f is None:
            raise RuntimeError(f"results file {self.path} is not open (call start first)")
        return self._f

    def _add(self, key: str, value: Any) -> None:
        s = self._series.get(key)
        if s is None:  # an output that appeared after t0: start it now (rows differ; attr says)
            group, name = key.rsplit("/", 1)
            role = group.split("/")[1] if "/" in group else ""
            s = _Series(
                self._file.require_group(group),
                name,
                np.shape(value),
                self._units.get((role, name), self._catalogue_unit(name)),
                first_row=self.rows,
            )
            self._series[key] = s
        s.add(value)

    def _add_samples(self, role: str, var: str, value: Any) -> None:
        """A varying-length output: its rows are concatenated, their count kept per step."""
        a = np.asarray(value, dtype=np.float64)
        if a.ndim == 0:
            a = a[None]
        path = RECEIVER_OUTPUTS.get(var) if role == "lower" else None
        count_path: str | None
        if path is None:
            path = f"samples/{role}/{var}"
            count_path = f"{path}_per_step"
        else:  # one count for the receivers: that of their time axis
            count_path = "receivers/samples_per_step" if var == "receiver_times" else None
        s = self._series.get(path)
        if s is None:
            group, name = path.rsplit("/", 1)
            unit = self._units.get((role, var), self._catalogue_unit(var))
            s = self._series[path] = _Series(
                self._file.require_group(group), name, a.shape[1:], unit,
                description=f"{role} output {var}: every sample of the run, concatenated",
            )
        s.extend(a)
        if count_path is None:
            return
        c = self._series.get(count_path)
        if c is None:
            group, name = count_path.rsplit("/", 1)
            c = self._series[count_path] = _Series(
                self._file.require_group(group), name, (), "1", dtype=np.int64,
                description="samples in (t_{n-1}, t_n] on /time (row 0: at t0)",
            )
        c.add(a.shape[0])

    def _create_step_series(self, rec: StepRecord) -> None:
        f = self._file
        g = f["steps"]
        self._series["steps/t_start"] = _Series(g, "t_start", (), "s")
        self._series["steps/passes"] = _Series(
            g,
            "passes",
            (),
            "1",
            dtype=np.int64,
            description="passes of this macro step (>1: repeated start-up step or "
            "coupling iteration)",
        )
        self._series["steps/coupling_residual"] = _Series(
            g, "coupling_residual", (), "1",
            description="relative residual of the coupling iteration's last pass "
            "(NaN: explicit coupling)",
        )
        self._series["steps/master_wall_time"] = _Series(g, "master_wall_time", (), "s")
        for role, ins in rec.inputs.items():
            for var, arr in ins.items():
                self._series[f"inputs/{role}/{var}"] = _Series(
                    f.require_group(f"inputs/{role}"),
                    var,
                    np.shape(arr),
                    self._catalogue_unit(var),
                    **self._var_attrs(var),
                    samples="at railcosim.protocol.signals.sample_nodes(t_start, H, order)",
                )
        for role in rec.stats:
            gs = f.require_group(f"stats/{role}")
            for name in STAT_FIELDS:
                self._series[f"stats/{role}/{name}"] = _Series(gs, name, (), _STAT_UNITS[name])
        for name in rec.monitor:
            unit = _MONITOR_UNITS[name.split("_")[0]]
            self._series[f"monitor/{name}"] = _Series(f["monitor"], name, (), unit)

    def _write_all(self) -> None:
        for s in self._series.values():
            s.write()
        self._buffered = 0

    def _flush_all(self) -> None:
        self._write_all()
        if self._f is not None:
            self._f.flush()
        self._last_flush = time.monotonic()

    @staticmethod
    def _catalogue_unit(var: str) -> str:
        v = VARIABLES.get(var)
        return v.unit if v is not None else "unknown"

    @staticmethod
    def _var_attrs(var: str) -> dict[str, str]:
        v = VARIABLES.get(var)
        return {"sign": v.sign, "description": v.description} if v is not None else {}


class ResultsResumeError(FileError):
    """A results file a resumed run cannot continue: ``reason`` is "unreadable" (HDF5
    cannot open it) or "mismatch" (not the file of the checkpoint's run, or fewer rows than
    it recorded); ``path`` names it. Raised before anything in the file changes."""


#: The groups whose datasets are series appended per step (resumable).
_SERIES_GROUPS = ("time", "outputs", "inputs", "stats", "steps", "monitor", "receivers",
                  "samples")


def _series_paths(f: h5py.File) -> list[str]:
    """Every resizable (appended) dataset of a results file, by path."""
    out: list[str] = []

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and obj.maxshape and obj.maxshape[0] is None:
            out.append(name)

    for g in _SERIES_GROUPS:
        if g in f:
            obj = f[g]
            if isinstance(obj, h5py.Dataset):
                visit(g, obj)
            else:
                obj.visititems(lambda n, o, g=g: visit(f"{g}/{n}", o))
    return out


def _write_receiver_positions(
    f: h5py.File, names: Any, positions: Any, role: str = "lower"
) -> None:
    g = f.require_group("receivers")
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    ds = g.create_dataset("positions", data=pos)
    ds.attrs["units"] = "m"
    ds.attrs["description"] = "receiver node (x, y, z); y = distance from the track centre line"
    g.attrs["names"] = _json(list(names))
    g.attrs["role"] = role


def add_statistics(path: str | Path, values: Mapping[str, Any], units: Mapping[str, str]) -> None:
    """Write derived figures (``/statistics/<name>``, each with its unit) into a closed file.

    ``values``: name -> number or array; ``units``: name -> unit (every name needs one).
    Existing entries of the same name are replaced.
    """
    with h5py.File(path, "a", locking=False) as f:
        g = f.require_group("statistics")
        for name, value in values.items():
            if name in g:
                del g[name]
            ds = g.create_dataset(name, data=np.asarray(value, dtype=np.float64))
            ds.attrs["units"] = unit_attribute(units[name])
        _label(f)


def write_reference(
    path: str | Path,
    *,
    kind: str,
    config: Mapping[str, Any],
    scenario: Mapping[str, Any],
    time: np.ndarray,
    outputs: Mapping[str, Mapping[str, np.ndarray]],
    receiver_time: np.ndarray | None = None,
    receiver_velocity: np.ndarray | None = None,
    receiver_names: Any = None,
    receiver_positions: np.ndarray | None = None,
    point_positions: np.ndarray | None = None,
    summary: Mapping[str, Any] | None = None,
    units: Mapping[str, str] | None = None,
    overwrite: bool = False,
    claim: ResultsClaim | None = None,
    source_text: str | None = None,
) -> Path:
    """A complete results file, in the layout above, for a run computed at once (the
    monolithic reference): ``kind`` names it; no inputs, step statistics or monitors.
    ``units``: output name -> unit for outputs outside the variable catalogue;
    ``source_text``: the scenario file's text, kept as ``scenario_source``.

    Claimed like a run's file (module doc): an existing file is refused unless
    ``overwrite``; ``claim``: one the caller acquired already (before a long
    computation, so that a refusal comes first) and keeps."""
    p = Path(path)
    with contextlib.ExitStack() as stack:
        if claim is None:
            stack.enter_context(ResultsClaim(p, overwrite=overwrite))
        else:
            claim.acquire()
        with h5py.File(p, "w", locking=False) as f:
            _write_header(f, kind, config, scenario, source_text)
            ds = f.create_dataset("time", data=np.asarray(time, dtype=np.float64))
            ds.attrs["units"] = "s"
            for role, outs in outputs.items():
                g = f.require_group(f"outputs/{role}")
                for var, arr in outs.items():
                    ds = g.create_dataset(var, data=np.asarray(arr, dtype=np.float64))
                    unit = (units or {}).get(var) or ResultsWriter._catalogue_unit(var)
                    ds.attrs["units"] = unit_attribute(unit)
                    for k, val in ResultsWriter._var_attrs(var).items():
                        ds.attrs[k] = val
            if point_positions is not None:
                ds = f.require_group("solvers/upper").create_dataset(
                    "point_positions", data=np.asarray(point_positions, dtype=np.float64))
                ds.attrs["units"] = "m"
            if receiver_velocity is not None and receiver_time is not None:
                g = f.require_group("receivers")
                ds = g.create_dataset("velocity", data=np.asarray(receiver_velocity, np.float64))
                ds.attrs["units"] = "m/s"
                ds = g.create_dataset("time", data=np.asarray(receiver_time, np.float64))
                ds.attrs["units"] = "s"
                if receiver_positions is not None:
                    _write_receiver_positions(f, receiver_names or [], receiver_positions)
            f.attrs["summary"] = _json(summary or {})
            _label(f)
            f.attrs["status"] = "completed"
    return p
