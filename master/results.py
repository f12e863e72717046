"""One self-describing HDF5 results file per run, written while the run goes.

Layout (every dataset has a ``units`` attribute)::

    /                      attrs: format, format_version, status, created,
                                  railcosim_version, protocol_version,
                                  config (JSON), scenario (JSON), summary (JSON)
    /solvers/<role>        attrs: server, address, hello (JSON), configure (JSON),
                                  summary (JSON, at finalize); point_positions
    /time                  (N+1,)  s    macro grid t_0..t_N of the outputs
    /outputs/<role>/<var>  (N+1, *shape) every output of every solver
    /inputs/<role>/<var>   (N, order+1, *shape) the input samples sent
    /stats/<role>/<field>  (N,)  microsteps, iterations, wall_time, wall_start, wall_end
    /steps/t_start, /steps/passes, /steps/master_wall_time  (N,)
    /monitor/<name>        (N,)  power_*, work_*, residual at t_{n+1}

``status`` is "running" until the run ends, then "completed",
"failed: <message>" or "interrupted". Rows are appended to resizable
datasets; they are buffered and written + flushed at least every
``flush_interval`` seconds (0 = every step) and always when the run ends
or fails, so an interrupted file is readable and, on a solver failure,
holds every completed step. (HDF5 is not crash-safe against a kill of the
master mid-write; the buffer bounds what such a kill loses.)
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import protocol
from protocol.variables import VARIABLES

from .record import STAT_FIELDS, StepRecord

__all__ = ["ResultsWriter", "read_status", "versions"]

log = logging.getLogger(__name__)

FORMAT = "railcosim-results"
FORMAT_VERSION = 1

_MONITOR_UNITS = {"power": "W", "work": "J", "residual": "J"}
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
        "protocol": list(protocol.PROTOCOL_VERSION),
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


def read_status(path: str | Path) -> str:
    with h5py.File(path, "r") as f:
        return str(f.attrs["status"])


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
        chunk_rows = max(1, min(1024, (1 << 18) // max(1, 8 * int(np.prod(row_shape)))))
        self.ds = group.create_dataset(
            name,
            shape=(0, *row_shape),
            maxshape=(None, *row_shape),
            dtype=dtype,
            chunks=(chunk_rows, *row_shape),
        )
        self.ds.attrs["units"] = units
        for k, v in attrs.items():
            self.ds.attrs[k] = v
        self.row_shape = row_shape
        self.buffer: list[np.ndarray] = []
        self.broken = False

    def add(self, row: Any) -> None:
        if self.broken:
            return
        a = np.asarray(row, dtype=self.ds.dtype)
        if a.shape != self.row_shape:
            log.warning(
                "results: %s changed shape %s -> %s; not recorded further",
                self.ds.name,
                self.row_shape,
                a.shape,
            )
            self.broken = True
            return
        self.buffer.append(a)

    def write(self) -> None:
        if not self.buffer:
            return
        n0 = self.ds.shape[0]
        block = np.stack(self.buffer)
        self.ds.resize(n0 + block.shape[0], axis=0)
        self.ds[n0:] = block
        self.buffer.clear()


class ResultsWriter:
    """See module doc. Use :meth:`start`, :meth:`write_initial`, :meth:`append`, :meth:`close`."""

    def __init__(self, path: str | Path, *, flush_interval: float = 1.0):
        self.path = Path(path)
        self.flush_interval = float(flush_interval)
        self._f: h5py.File | None = None
        self._series: dict[str, _Series] = {}
        self._units: dict[tuple[str, str], str] = {}
        self._last_flush = time.monotonic()
        self.rows = 0

    # ---- lifecycle ----------------------------------------------------------------

    def start(self, config: Mapping[str, Any], scenario: Mapping[str, Any] | None = None) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # locking=False: a reader (plot, another process) may open the file mid-run.
        f = h5py.File(self.path, "w", locking=False)
        self._f = f
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["status"] = "running"
        f.attrs["created"] = datetime.now(UTC).isoformat()
        v = versions()
        f.attrs["railcosim_version"] = v["railcosim"]
        f.attrs["protocol_version"] = ".".join(str(x) for x in v["protocol"])
        f.attrs["versions"] = _json(v)
        f.attrs["config"] = _json(config)
        f.attrs["scenario"] = _json(scenario or {})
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
        for name, info in (configure.get("outputs") or {}).items():
            unit = info.get("unit") if isinstance(info, Mapping) else None
            self._units[(role, name)] = str(unit) if unit else self._catalogue_unit(name)
        if point_positions is not None:
            ds = g.create_dataset("point_positions", data=np.asarray(point_positions, float))
            ds.attrs["units"] = "m"
        self._file.flush()

    def write_initial(self, t0: float, outputs: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        f = self._file
        self._series["time"] = _Series(
            f, "time", (), "s", description="macro grid t_0..t_n of /outputs"
        )
        self._series["time"].add(t0)
        for role, outs in outputs.items():
            for var, arr in outs.items():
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
        self._add("steps/master_wall_time", rec.master_wall_time)
        for role, outs in rec.outputs.items():
            for var, arr in outs.items():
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
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:
            self._flush_all()

    def flush(self) -> None:
        self._flush_all()

    def close(
        self,
        status: str = "completed",
        summary: Mapping[str, Any] | None = None,
        solver_summaries: Mapping[str, Any] | None = None,
    ) -> None:
        if self._f is None:
            return
        try:
            self._flush_all()
            self._f.attrs["status"] = status
            self._f.attrs["steps_written"] = self.rows
            if summary is not None:
                self._f.attrs["summary"] = _json(summary)
            for role, s in (solver_summaries or {}).items():
                self._f.require_group(f"solvers/{role}").attrs["summary"] = _json(s)
            self._f.flush()
        finally:
            self._f.close()
            self._f = None

    def fail(self, message: str) -> None:
        """Write what is buffered and mark the file ``failed: <message>``."""
        self.close(status=f"failed: {message}")

    # ---- helpers ------------------------------------------------------------------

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
            description="passes of this macro step (>1: repeated start-up step)",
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
                    samples="at protocol.signals.sample_nodes(t_start, H, order)",
                )
        for role in rec.stats:
            gs = f.require_group(f"stats/{role}")
            for name in STAT_FIELDS:
                self._series[f"stats/{role}/{name}"] = _Series(gs, name, (), _STAT_UNITS[name])
        for name in rec.monitor:
            unit = _MONITOR_UNITS[name.split("_")[0]]
            self._series[f"monitor/{name}"] = _Series(f["monitor"], name, (), unit)

    def _flush_all(self) -> None:
        for s in self._series.values():
            s.write()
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
