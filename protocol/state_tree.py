"""A state as a tree of plain values and arrays, to msgpack-able meta + array frames and back.

The ``export`` / ``import`` ops (PROTOCOL.md §5.11) carry a solver's saved state as a
msgpack map and array frames; the master's checkpoint file stores its own state the
same way. :func:`encode` turns a tree of

* ``None``, ``bool``, ``int``, ``float``, ``str`` (numpy scalars become Python ones),
* ``numpy.ndarray`` of a wire dtype (:data:`railcosim.protocol.codec.DTYPES`),
* ``tuple``, ``list``, ``dict`` (keys: any value of this list that is hashable),
  ``collections.deque`` (its ``maxlen`` kept),
* and, only where the caller names their class, objects (their ``__dict__``)

into a meta tree of msgpack values, every container a tagged map (``{"t": "tuple",
"v": [...]}``, ``{"t": "dict", "v": [[key, value], ...]}``, ``{"t": "deque", "v": [...],
"maxlen": n}``, ``{"t": "array", "ref": name}``, ``{"t": "object", "class": name, "v":
{attr: value}}``) and the arrays by name (``a0``, ``a1``, ... after ``prefix``).
:func:`decode` is its inverse: it builds only those types, and an object only of a class
the caller lists (made with ``cls.__new__`` and its attributes set; no constructor and
nothing of the file's choosing runs), so a state from anywhere cannot run code.
Anything else is refused with :class:`~railcosim.protocol.errors.InvalidArgument`
naming the path of the bad node (``state.inner.v[1]``).

:func:`check_like` holds a decoded tree against a template (the live state of the same
model): the same types, container lengths and keys, array shapes and dtypes, so a
state of another model or a truncated one is refused naming the first difference. Tuples
and dicts are records (their length and keys are the template's); a list or deque is
checked item by item when it is as long as the template's, and otherwise accepted only
where the template's items are all alike (a sequence whose length varies, such as a log),
every item then held against the template's first.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from .codec import DTYPES
from .errors import InvalidArgument

__all__ = ["check_like", "decode", "encode"]

_SCALARS = (bool, int, float, str)
_WIRE_DTYPES = frozenset(DTYPES.values())


def encode(tree: Any, *, prefix: str = "a", classes: tuple[type, ...] = (),
           path: str = "state") -> tuple[Any, dict[str, np.ndarray]]:
    """``(meta, arrays)`` of ``tree`` (module doc); arrays are named ``prefix`` + index.
    ``classes``: the object types that may appear (their ``__dict__`` is encoded)."""
    arrays: dict[str, np.ndarray] = {}
    return _enc(tree, arrays, prefix, classes, path), arrays


def _enc(x: Any, arrays: dict[str, np.ndarray], prefix: str, classes: tuple[type, ...],
         path: str) -> Any:
    if x is None or type(x) in _SCALARS:
        return x
    if isinstance(x, np.generic) and x.dtype in _WIRE_DTYPES:
        return x.item()
    for base in _SCALARS:  # a subclass (np.float64, an IntEnum): its plain value
        if isinstance(x, base):
            return base(x)
    if isinstance(x, np.ndarray):
        a = np.ascontiguousarray(x)
        if a.dtype.newbyteorder("<") not in _WIRE_DTYPES and a.dtype not in _WIRE_DTYPES:
            raise InvalidArgument(path, f"array dtype {a.dtype} is not one of {sorted(DTYPES)}")
        if a.dtype not in _WIRE_DTYPES:
            a = a.astype(a.dtype.newbyteorder("<"))
        name = f"{prefix}{len(arrays)}"
        arrays[name] = a
        return {"t": "array", "ref": name}
    if isinstance(x, tuple | list):
        kind = "tuple" if isinstance(x, tuple) else "list"
        return {"t": kind, "v": [_enc(v, arrays, prefix, classes, f"{path}[{i}]")
                                 for i, v in enumerate(x)]}
    if isinstance(x, deque):
        return {"t": "deque", "maxlen": x.maxlen,
                "v": [_enc(v, arrays, prefix, classes, f"{path}[{i}]") for i, v in enumerate(x)]}
    if isinstance(x, dict):
        return {"t": "dict", "v": [[_enc(k, arrays, prefix, classes, f"{path}.key"),
                                    _enc(v, arrays, prefix, classes, f"{path}[{k!r}]")]
                                   for k, v in x.items()]}
    if classes and type(x) in classes:
        return {"t": "object", "class": type(x).__name__,
                "v": {k: _enc(v, arrays, prefix, classes, f"{path}.{k}")
                      for k, v in vars(x).items()}}
    raise InvalidArgument(path, f"cannot be part of a state: {type(x).__name__} (plain values, "
                          "arrays, tuples, lists, dicts and deques only)")


def decode(meta: Any, arrays: Mapping[str, np.ndarray], *, classes: tuple[type, ...] = (),
           path: str = "state", copy: bool = True) -> Any:
    """The tree :func:`encode` made ``meta`` and ``arrays`` of; every array of ``arrays``
    referenced once (a missing, repeated or unused one is refused). ``copy``: own, writeable
    copies of the arrays (not views on a received message)."""
    dec = _Decoder(arrays, {c.__name__: c for c in classes}, copy)
    tree = dec.node(meta, path)
    unused = sorted(set(arrays) - dec.used)
    if unused:
        raise InvalidArgument(f"arrays.{unused[0]}", "is not referenced by the state")
    return tree


class _Decoder:
    """One :func:`decode`: the arrays, the classes allowed and the arrays used so far."""

    def __init__(self, arrays: Mapping[str, np.ndarray], classes: Mapping[str, type],
                 copy: bool):
        self.arrays, self.classes, self.copy = arrays, classes, copy
        self.used: set[str] = set()

    def node(self, m: Any, path: str) -> Any:
        if m is None or isinstance(m, _SCALARS):
            return m
        if not isinstance(m, Mapping) or not isinstance(m.get("t"), str):
            raise InvalidArgument(path, f"must be a plain value or a tagged map {{t: kind, "
                                  f"...}}, got {type(m).__name__}")
        kind = m["t"]
        method = getattr(self, f"kind_{kind}", None) if kind in _KINDS else None
        if method is None:
            raise InvalidArgument(f"{path}.t", f"unknown kind {kind!r}; known: {list(_KINDS)}")
        return method(m, path)

    def items(self, m: Mapping[str, Any], path: str) -> list[Any]:
        items = m.get("v")
        if not isinstance(items, list):
            raise InvalidArgument(f"{path}.v", f"must be a list, got {type(items).__name__}")
        return [self.node(v, f"{path}[{i}]") for i, v in enumerate(items)]

    def kind_array(self, m: Mapping[str, Any], path: str) -> np.ndarray:
        ref = m.get("ref")
        if not isinstance(ref, str) or ref not in self.arrays:
            raise InvalidArgument(f"{path}.ref", f"names no array of the message: {ref!r}")
        if ref in self.used:
            raise InvalidArgument(f"{path}.ref", f"array {ref!r} is referenced twice")
        self.used.add(ref)
        a = self.arrays[ref]
        return np.array(a) if self.copy else a

    def kind_tuple(self, m: Mapping[str, Any], path: str) -> tuple[Any, ...]:
        return tuple(self.items(m, path))

    def kind_list(self, m: Mapping[str, Any], path: str) -> list[Any]:
        return self.items(m, path)

    def kind_deque(self, m: Mapping[str, Any], path: str) -> deque[Any]:
        out = self.items(m, path)
        maxlen = m.get("maxlen")
        if maxlen is not None and (isinstance(maxlen, bool) or not isinstance(maxlen, int)
                                   or maxlen < len(out)):
            raise InvalidArgument(f"{path}.maxlen", f"must be nil or an integer >= "
                                  f"{len(out)}, got {maxlen!r}")
        return deque(out, maxlen)

    def kind_dict(self, m: Mapping[str, Any], path: str) -> dict[Any, Any]:
        items = m.get("v")
        if not (isinstance(items, list) and all(isinstance(p, list) and len(p) == 2
                                                for p in items)):
            raise InvalidArgument(f"{path}.v", "must be a list of [key, value] pairs")
        out: dict[Any, Any] = {}
        for i, (k, v) in enumerate(items):
            key = self.node(k, f"{path}.v[{i}][0]")
            try:
                hash(key)
            except TypeError:
                raise InvalidArgument(f"{path}.v[{i}][0]", "a key must be hashable") from None
            out[key] = self.node(v, f"{path}[{key!r}]")
        return out

    def kind_object(self, m: Mapping[str, Any], path: str) -> Any:
        name = m.get("class")
        cls = self.classes.get(name) if isinstance(name, str) else None
        if cls is None:
            raise InvalidArgument(f"{path}.class", f"{name!r} is not a class this state may "
                                  f"hold; known: {sorted(self.classes)}")
        items = m.get("v")
        if not isinstance(items, Mapping) or not all(isinstance(k, str) for k in items):
            raise InvalidArgument(f"{path}.v", "must be a map attribute -> value")
        obj = cls.__new__(cls)
        for k, v in items.items():
            object.__setattr__(obj, k, self.node(v, f"{path}.{k}"))
        return obj


_KINDS = ("array", "tuple", "list", "deque", "dict", "object")


def check_like(tree: Any, template: Any, path: str = "state") -> None:
    """Refuse ``tree`` unless it has ``template``'s shape (module doc), naming the first
    difference with :class:`InvalidArgument`."""
    if isinstance(template, np.generic):
        template = template.item()
    if isinstance(template, np.ndarray):
        _like_array(tree, template, path)
    elif template is None or isinstance(template, _SCALARS):
        _like_scalar(tree, template, path)
    elif isinstance(template, dict):
        if not isinstance(tree, dict):
            raise InvalidArgument(path, f"must be dict, got {type(tree).__name__}")
        _like_dict(tree, template, path)
    elif type(tree) is not type(template):
        raise InvalidArgument(path, f"must be {type(template).__name__}, "
                              f"got {type(tree).__name__}")
    elif isinstance(template, tuple):
        _like_tuple(tree, template, path)
    elif isinstance(template, list | deque):
        _like_sequence(tree, template, path)
    elif hasattr(template, "__dict__"):
        _like_dict(vars(tree), vars(template), path)


def _like_array(tree: Any, template: np.ndarray, path: str) -> None:
    if not isinstance(tree, np.ndarray):
        raise InvalidArgument(path, f"must be an array, got {type(tree).__name__}")
    if tree.shape != template.shape or tree.dtype != template.dtype:
        raise InvalidArgument(path, f"must be {template.dtype}{list(template.shape)} (this "
                              f"model's), got {tree.dtype}{list(tree.shape)}")


def _like_scalar(tree: Any, template: Any, path: str) -> None:
    want = type(template)
    ok = tree is None if template is None else (
        type(tree) is want or (want is float and type(tree) is int))
    if not ok:
        raise InvalidArgument(path, f"must be {want.__name__}, got {type(tree).__name__}")


def _like_tuple(tree: tuple[Any, ...], template: tuple[Any, ...], path: str) -> None:
    if len(tree) != len(template):
        raise InvalidArgument(path, f"must hold {len(template)} items (this model's), "
                              f"got {len(tree)}")
    for i, (a, b) in enumerate(zip(tree, template, strict=True)):
        check_like(a, b, f"{path}[{i}]")


def _like_sequence(tree: Any, template: Any, path: str) -> None:
    if len(tree) == len(template):
        for i, (a, b) in enumerate(zip(tree, template, strict=True)):
            check_like(a, b, f"{path}[{i}]")
        return
    if not _homogeneous(template):
        raise InvalidArgument(path, f"must hold {len(template)} items (this model's), "
                              f"got {len(tree)}")
    for i, a in enumerate(tree):  # a sequence whose length varies: items alike
        if template:
            check_like(a, template[0], f"{path}[{i}]")


def _like_dict(tree: Mapping[Any, Any], template: Mapping[Any, Any], path: str) -> None:
    missing = [k for k in template if k not in tree]
    extra = [k for k in tree if k not in template]
    if missing or extra:
        which = f"lacks {missing[0]!r}" if missing else f"has unknown key {extra[0]!r}"
        raise InvalidArgument(path, f"{which} (this model's keys: "
                              f"{sorted(map(str, template))})")
    for k, b in template.items():
        check_like(tree[k], b, f"{path}[{k!r}]")


def _homogeneous(items: Any) -> bool:
    """True when every item of ``items`` has the first one's shape (or there are none)."""
    try:
        for x in items:
            check_like(x, items[0])
    except InvalidArgument:
        return False
    return True
