"""Named dimensions for a results file, so that netCDF tools read it as it is meant.

HDF5 dimension scales (the netCDF-4 model) name every axis of every dataset and link
the time coordinate: ``xarray.open_datatree(path, engine="h5netcdf")`` then shows
``outputs/upper/ballast_force`` as ``(time, upper_point)`` with ``time`` in seconds,
instead of ``phony_dim_0``, ``phony_dim_1``. :func:`label_dimensions` attaches them to
every dataset that has none yet; it is idempotent and runs when a results file is
closed (also as failed or interrupted) and after statistics are added.

The scales live at the file's root, where netCDF makes a dimension visible to every
group:

=================  =================================================================
``time``           the macro grid t_0..t_N (s): dimension 0 of every output
``step``           the macro steps' start times t_0..t_{N-1} (s): inputs, step
                   statistics, monitors
``input_sample``   the samples of an input polynomial (order + 1)
``<role>_point``   a solver's coupling points (index; their x in
                   ``/solvers/<role>/point_positions``)
``pair``           [value, rate] of a catalogue variable with two components
``xyz``            the three directions x, y, z
``receiver``       the receivers (names in ``/receivers`` attrs)
``receiver_time``  the receivers' sample times (s), a copy of ``/receivers/time``
``distance``       the PPV receivers' distances from the track (m), a copy of
                   ``/statistics/receiver_distance``
=================  =================================================================

Any other axis gets a dimension of its own so that no two axes of different lengths
share a name: ``<role>_axis<k>_<n>`` for a solver's own outputs and inputs (axis k,
length n), ``<group>_<name>_dim<k>`` elsewhere.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import h5py
import numpy as np
from railcosim.protocol.variables import VARIABLES

__all__ = ["label_dimensions"]

#: Root scales that copy a series of the file (name -> source path, unit).
_COPIED = {"step": ("steps/t_start", "s"), "receiver_time": ("receivers/time", "s"),
           "distance": ("statistics/receiver_distance", "m")}


def _index(f: h5py.File, name: str, n: int, **attrs: Any) -> h5py.Dataset | None:
    """The root index scale ``name`` of length ``n`` (made if missing); None when one of
    that name exists with another length (the caller names the axis otherwise)."""
    if name in f:
        ds = f[name]
        return ds if ds.shape == (n,) else None
    ds = f.create_dataset(name, data=np.arange(n, dtype=np.int64), maxshape=(None,))
    ds.make_scale(name)
    ds.attrs["units"] = "1"
    for k, v in attrs.items():
        ds.attrs[k] = v
    return ds


def _copied(f: h5py.File, name: str) -> h5py.Dataset | None:
    """The root scale ``name`` holding a copy of its source series (made or refreshed)."""
    src, unit = _COPIED[name]
    if src not in f:
        return None
    values = f[src][()]
    if name in f:
        ds = f[name]
        if ds.shape != values.shape:
            ds.resize(values.shape)
        ds[...] = values
        return ds
    ds = f.create_dataset(name, data=values, maxshape=(None,))
    ds.make_scale(name)
    ds.attrs["units"] = unit
    ds.attrs["description"] = f"a copy of /{src}, as a netCDF coordinate"
    return ds


def _point_dims(f: h5py.File, role: str, var: str, shape: tuple[int, ...], fallback: Callable
                ) -> list[h5py.Dataset]:
    """The scales of a per-point variable's axes after the leading ones."""
    out = []
    catalogued = VARIABLES.get(var)
    for k, n in enumerate(shape):
        scale = None
        if k == 0 and catalogued is not None:
            scale = _index(f, f"{role}_point", n, description=f"the {role} solver's "
                           "coupling points")
        elif k == 1 and catalogued is not None and n == 2:
            scale = _index(f, "pair", 2, description="[value, rate]")
        out.append(scale if scale is not None else fallback(k, n))
    return out


def _receiver_axes(f: h5py.File, name: str, shape: tuple[int, ...], own: Callable
                   ) -> list[h5py.Dataset] | None:
    rtime, time = _copied(f, "receiver_time"), f.get("time")
    if name in ("velocity", "time") and rtime is not None and shape[:1] == rtime.shape:
        axes = [rtime]
        if len(shape) == 3:
            axes += [_index(f, "receiver", shape[1]) or own(1, shape[1]),
                     _index(f, "xyz", 3) if shape[2] == 3 else own(2, shape[2])]
        return axes if len(axes) == len(shape) else None
    if name == "samples_per_step" and time is not None and shape == time.shape:
        return [time]
    if name == "positions" and len(shape) == 2 and shape[1] == 3:
        return [_index(f, "receiver", shape[0]) or own(0, shape[0]), _index(f, "xyz", 3)]
    return None


def _axes(f: h5py.File, path: str, ds: h5py.Dataset) -> list[h5py.Dataset] | None:
    """The scales of each axis of ``ds`` (at ``path``), None to leave it unlabelled."""
    parts = path.split("/")
    group = parts[0]
    shape = ds.shape

    def own(k: int, n: int) -> h5py.Dataset:
        # A solver's own outputs and inputs share an axis by role, position and length.
        name = (f"{parts[1]}_axis{k}_{n}" if group in ("outputs", "inputs") and len(parts) == 3
                else f"{'_'.join(parts)}_dim{k}")
        return _index(f, name, n) or _index(f, f"{name}_{n}", n)

    def rest(start: int) -> list[h5py.Dataset]:
        return [own(start + k, n) for k, n in enumerate(shape[start:])]

    time, step = f.get("time"), _copied(f, "step")
    if group == "outputs" and len(parts) == 3 and time is not None \
            and shape[:1] == time.shape:
        return [time, *_point_dims(f, parts[1], parts[2], shape[1:],
                                   lambda k, n: own(k + 1, n))]
    if group == "inputs" and len(parts) == 3 and step is not None and len(shape) >= 2 \
            and shape[0] == step.shape[0]:
        sample = _index(f, "input_sample", shape[1], description="the samples of an "
                        "input polynomial over the step") or own(1, shape[1])
        return [step, sample, *_point_dims(f, parts[1], parts[2], shape[2:],
                                           lambda k, n: own(k + 2, n))]
    if group in ("stats", "steps", "monitor") and step is not None and len(shape) >= 1 \
            and shape[0] == step.shape[0]:
        return [step, *rest(1)]
    if group == "receivers":
        axes = _receiver_axes(f, parts[-1], shape, own)
        if axes is not None:
            return axes
    if group == "solvers" and parts[-1] == "point_positions" and len(shape) in (1, 2):
        pts = _index(f, f"{parts[1]}_point", shape[0]) or own(0, shape[0])
        if len(shape) == 1:
            return [pts]
        return [pts, _index(f, "xyz", 3) if shape[1] == 3 else own(1, shape[1])]
    if group == "statistics" and len(shape) == 1:
        distance = _copied(f, "distance")
        if distance is not None and shape == distance.shape:
            return [distance]  # per receiver distance: PPV, KB_Fmax
    return rest(0) if shape else None


def label_dimensions(f: h5py.File) -> None:
    """Attach dimension scales to every dataset of ``f`` that has none (module doc)."""
    paths: list[str] = []
    f.visititems(lambda name, obj: paths.append(name) if isinstance(obj, h5py.Dataset)
                 else None)
    if "time" in f and not f["time"].is_scale:
        f["time"].make_scale("time")
    for name in _COPIED:  # copies follow their sources (a resumed run appended steps)
        if name in f:
            _copied(f, name)
    for path in paths:
        ds = f[path]
        if "/" not in path or ds.is_scale or not ds.shape:
            continue  # the root's scales, and scalars
        if all(len(ds.dims[k]) for k in range(ds.ndim)):
            continue  # labelled already
        axes = _axes(f, path, ds)
        if axes is None:
            continue
        for k, scale in enumerate(axes):
            if not len(ds.dims[k]):
                ds.dims[k].attach_scale(scale)
