"""An engine component's state, captured attribute by attribute: what a checkpoint stores.

:func:`capture` returns ``{attribute: value}`` for every attribute of an object but those
it is told to leave out (what its constructor rebuilds from the run's configuration),
refusing, with a :class:`StateCaptureError` naming ``Class.attribute``, any value that is
not plain data: ``None``, ``bool``, ``int``, ``float``, ``str``, ``numpy`` arrays and
scalars, and ``dict`` / ``list`` / ``tuple`` / ``deque`` of those, plus objects of the
classes the caller lists (captured the same way, whole). A component whose internals
change (a new accumulator) is thus checkpointed without anyone editing a list of fields,
and one that grows a field of another kind fails loudly the first time it is captured.
:func:`restore` puts such a state back, refusing one whose attributes are not the live
object's (a checkpoint of another version of the component).

The captured tree goes to the checkpoint file through
:mod:`railcosim.protocol.state_tree` (no pickle: reading a file builds only these types).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["StateCaptureError", "capture", "restore"]

_PLAIN = (bool, int, float, str)


class StateCaptureError(TypeError):
    """A component holds a value a checkpoint cannot store, or a state does not fit it."""


def capture(obj: Any, *, exclude: Iterable[str] = (),
            classes: tuple[type, ...] = ()) -> dict[str, Any]:
    """``{attribute: value}`` of ``obj`` but ``exclude`` (module doc); values are not copied
    (the checkpoint encodes them at once)."""
    skip = set(exclude)
    out = {}
    for name, value in vars(obj).items():
        if name in skip:
            continue
        _check(value, classes, f"{type(obj).__name__}.{name}")
        out[name] = value
    return out


def restore(obj: Any, state: Mapping[str, Any], *, exclude: Iterable[str] = (),
            classes: tuple[type, ...] = ()) -> None:
    """Set ``obj``'s attributes from ``state`` (a :func:`capture` of an object of its class)."""
    skip = set(exclude)
    live = {k for k in vars(obj) if k not in skip}
    if set(state) != live:
        missing, extra = sorted(live - set(state)), sorted(set(state) - live)
        raise StateCaptureError(
            f"{type(obj).__name__}: the checkpoint's state does not fit this version: "
            + "; ".join(p for p in (missing and f"lacks {missing}",
                                    extra and f"has unknown {extra}") if p))
    for name, value in state.items():
        _check(value, classes, f"{type(obj).__name__}.{name}")
        object.__setattr__(obj, name, value)


def _check(value: Any, classes: tuple[type, ...], where: str) -> None:
    if value is None or isinstance(value, (*_PLAIN, np.ndarray, np.generic)):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            _check(k, classes, f"{where} key")
            _check(v, classes, f"{where}[{k!r}]")
        return
    if isinstance(value, list | tuple | deque):
        for i, v in enumerate(value):
            _check(v, classes, f"{where}[{i}]")
        return
    if classes and type(value) in classes:
        for k, v in vars(value).items():
            _check(v, classes, f"{where}.{k}")
        return
    raise StateCaptureError(
        f"{where}: a {type(value).__name__} cannot be checkpointed (plain values, arrays, "
        "dicts, lists, tuples and deques only); leave it out of the captured state if the "
        "constructor rebuilds it, or make it plain data")
