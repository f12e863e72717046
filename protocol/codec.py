"""Wire codec: one msgpack header frame plus one raw frame per numpy array.

A message is the ZeroMQ multipart ``[b"", header, *array_frames]``
(PROTOCOL.md §2-4); on the server's ROUTER socket the peer identity frame
comes in front and is not part of what this module sees. The header is a
msgpack map:

* request: ``{"v": [major, minor], "id": int, "op": str, "args": map,
  "arrays": [{"name", "dtype", "shape"}, ...]}``
* reply: ``{"v", "id", "op", "ok": bool, "result": map | "error": map,
  "arrays": [...]}``

Array ``i`` travels as frame ``2 + i``: its bytes, little-endian,
C-contiguous, exactly ``prod(shape) * itemsize`` long, with a dtype from
:data:`DTYPES` only. Protocol 1.1 adds the packed layout (PROTOCOL.md §4.1):
header ``"packed": true`` and all arrays in one frame, each starting at a
multiple of 8 bytes. The encoders pack only when told the peer reads 1.1
(``pack=True``) and only when it pays (:func:`packs`); the decoders accept
both layouts. Protocol 1.3 adds the header key ``session``: the token the
reply to a configure carries and every later request of that session
carries back (PROTOCOL.md §9).

Decoding treats every byte as untrusted: msgpack is unpacked with explicit
limits, the header's shape and types are validated, and each array frame's
count, dtype, shape and byte length are checked against its descriptor.
Failures raise a :class:`DecodeError` subclass (codes 100-103) that carries
whatever request id and op could be read, so the runtime can answer with a
typed error reply.

Zero-copy rules. Decoded arrays are read-only views on the received frames
(copied only when a frame is not aligned for its dtype). Encoded array frames
are memoryviews on the caller's arrays when they are already little-endian
C-contiguous: when such frames are sent with ``copy=False`` ZeroMQ may still
be reading the buffer after ``send`` returns, so **an array handed to the
encoder must not be mutated until the message has been sent** (the client
guarantees it by the time the reply has arrived; the server relies on
Solver rule 8: outputs are never mutated after being returned).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import msgpack
import numpy as np

from .errors import ErrorCode, NonFinite, SolverError
from .finite import all_finite

__all__ = [
    "CHECKPOINT_MINOR",
    "DTYPES",
    "MAX_SESSION_LEN",
    "PROTOCOL_VERSION",
    "SESSION_MINOR",
    "BadArraysError",
    "BadHeaderError",
    "DecodeError",
    "EncodeError",
    "Limits",
    "MalformedError",
    "Request",
    "StaleIdError",
    "TooLargeError",
    "UnknownOpError",
    "WireReply",
    "check_finite",
    "decode_reply",
    "decode_request",
    "encode_error",
    "encode_reply",
    "encode_request",
    "message_size",
    "packs",
]

#: The only dtypes allowed on the wire (name as in the descriptor -> numpy dtype).
DTYPES: dict[str, np.dtype[Any]] = {
    "float64": np.dtype("<f8"),
    "float32": np.dtype("<f4"),
    "int64": np.dtype("<i8"),
    "int32": np.dtype("<i4"),
    "uint8": np.dtype("u1"),
    "bool": np.dtype("?"),
}

# numpy returns this very object as the dtype of every native float64 array on a
# little-endian host (the encoder's identity test; anything else takes the general path).
_F8 = np.dtype(np.float64) if np.dtype(np.float64) == DTYPES["float64"] else None
_BOOL = DTYPES["bool"]

#: (major, minor) of the protocol this package speaks (PROTOCOL.md §12).
PROTOCOL_VERSION: tuple[int, int] = (1, 4)

#: The first minor version with packed arrays (PROTOCOL.md §4.1): a peer may be sent packed
#: messages only if it speaks at least (1, PACKED_MINOR).
PACKED_MINOR = 1

#: The first minor version with the ``validate`` op and the coupling interface (PROTOCOL.md
#: §5.2, §5.10): a client sends ``validate`` or ``coupling.interface`` only to a server that
#: negotiated at least (1, VALIDATE_MINOR); an older one answers UNKNOWN_OP to the op.
VALIDATE_MINOR = 2

#: The first minor version with session tokens (PROTOCOL.md §9): a configure whose ``v`` is
#: at least (1, SESSION_MINOR) starts a session whose token every later session op carries.
SESSION_MINOR = 3

#: The first minor version with the ``export`` and ``import`` ops (PROTOCOL.md §5.11): a client
#: sends them only to a server that negotiated at least (1, CHECKPOINT_MINOR).
CHECKPOINT_MINOR = 4

#: Longest ``session`` header value a receiver takes (the Python server issues 32 characters).
MAX_SESSION_LEN = 128

#: Largest array payload the encoder packs into one frame. Packing copies the arrays (the
#: copy of 64 KiB: 1.7 us, hot) and saves the receiver a frame per array (about 3 us each,
#: hot; docs/performance.md, "Packed arrays"); beyond this the copy is not worth it and
#: the arrays go zero-copy, one frame each.
PACK_MAX_BYTES = 64 * 2**10

#: Offsets of packed arrays are multiples of this (every wire dtype's itemsize divides it).
PACK_ALIGN = 8

#: Largest request id (ids are unsigned 63-bit so every language has a type for them).
MAX_ID = 2**63 - 1
MAX_OP_LEN = 64
MAX_NAME_LEN = 128

Frame = bytes | memoryview | bytearray


@dataclass(frozen=True)
class Limits:
    """Size limits a server enforces on every request (advertised in ``hello``).

    ``max_message_bytes`` caps the sum of all frames; ``max_header_bytes``
    the header frame; the ``max_*_len`` limits are handed to msgpack so that
    a small header cannot expand into a huge object; ``max_depth`` caps the
    nesting of maps/arrays in ``args``/``result``.
    """

    max_message_bytes: int = 64 * 2**20
    max_header_bytes: int = 2**20
    max_arrays: int = 64
    max_ndim: int = 8
    max_depth: int = 32
    max_str_len: int = 2**20
    max_bin_len: int = 2**20
    max_array_len: int = 2**17
    max_map_len: int = 2**16

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"Limits.{name} must be a positive integer, got {value!r}")

    def to_wire(self) -> dict[str, int]:
        return asdict(self)


#: Limits a client applies to replies: same structure, generous sizes (the server is trusted
#: more than arbitrary peers, but a corrupt reply must still not blow up the master).
REPLY_LIMITS = Limits(
    max_message_bytes=2**32,
    max_header_bytes=64 * 2**20,
    max_arrays=4096,
    max_str_len=64 * 2**20,
    max_bin_len=64 * 2**20,
    max_array_len=2**22,
    max_map_len=2**20,
)


# ---- typed decode errors (PROTOCOL.md §7, codes 100-105) ----------------------


class DecodeError(SolverError):
    """A request (or reply) that cannot be accepted as a message.

    ``request_id`` and ``op`` are what could be read of the header (0 and ""
    when nothing could), so the error reply can echo them.
    """

    code = ErrorCode.MALFORMED

    def __init__(self, message: str, *, request_id: int = 0, op: str = "", **details: Any):
        super().__init__(message, **details)
        self.request_id = request_id
        self.op = op


class MalformedError(DecodeError):
    code = ErrorCode.MALFORMED


class BadHeaderError(DecodeError):
    code = ErrorCode.BAD_HEADER


class BadArraysError(DecodeError):
    code = ErrorCode.BAD_ARRAYS


class TooLargeError(DecodeError):
    code = ErrorCode.TOO_LARGE


class UnknownOpError(DecodeError):
    code = ErrorCode.UNKNOWN_OP


class StaleIdError(DecodeError):
    code = ErrorCode.STALE_ID


class EncodeError(ValueError):
    """A value the codec cannot put on the wire (bad dtype, unpackable object)."""


# ---- messages -----------------------------------------------------------------


# Named tuples, not frozen dataclasses: as immutable, and built in half the time (one of
# each per message; docs/performance.md, "Per-message code runs cold").
class Request(NamedTuple):
    version: tuple[int, int]
    id: int
    op: str
    args: dict[str, Any]
    arrays: dict[str, np.ndarray]
    #: 1.3: the session token the request carries (header ``session``), None without one.
    session: str | None = None


class WireReply(NamedTuple):
    version: tuple[int, int]
    id: int
    op: str
    ok: bool
    result: dict[str, Any]
    error: dict[str, Any]
    arrays: dict[str, np.ndarray]
    #: 1.3: the token of the session a configure started (header ``session``), else None.
    session: str | None = None


# ---- encoding -----------------------------------------------------------------


#: Exact wire dtypes -> descriptor names (the fast path of the encoder).
_WIRE_NAMES: dict[np.dtype[Any], str] = {dt: name for name, dt in DTYPES.items()}


def _wire_dtype_name(dtype: np.dtype[Any]) -> str:
    name = _WIRE_NAMES.get(dtype)
    if name is not None:
        return name
    for name, wire in DTYPES.items():  # same kind and size, other byte order
        if dtype.kind == wire.kind and dtype.itemsize == wire.itemsize:
            return name
    raise EncodeError(f"dtype {dtype} is not allowed on the wire; allowed: {sorted(DTYPES)}")


def _array_frames(
    arrays: Mapping[str, np.ndarray] | None,
) -> tuple[list[dict[str, Any]], list[Frame]]:
    descs: list[dict[str, Any]] = []
    frames: list[Frame] = []
    if not arrays:
        return descs, frames
    for name, value in arrays.items():
        if type(value) is np.ndarray and value.dtype is _F8 and value.flags.c_contiguous:
            # The hot path (float64 outputs and inputs): already what the wire wants.
            a = value
            dname = "float64"
        else:
            a = np.asarray(value)
            dname = _wire_dtype_name(a.dtype)
            wire = DTYPES[dname]
            if a.dtype != wire:  # big-endian or native alias: convert (copies)
                a = a.astype(wire)
            if not a.flags.c_contiguous:  # (np.ascontiguousarray would turn 0-d into 1-d)
                a = a.copy(order="C")
        descs.append({"name": str(name), "dtype": dname, "shape": list(a.shape)})
        # A flat byte view on the array's memory (no copy); empty arrays have no buffer to view.
        frames.append(memoryview(a).cast("B") if a.size else b"")  # type: ignore[arg-type]
    return descs, frames


def packs(frames: Sequence[Frame]) -> bool:
    """Whether array frames of these sizes are sent packed to a peer that reads 1.1:
    at least two of them, together at most :data:`PACK_MAX_BYTES`."""
    if len(frames) < 2:
        return False
    total = 0
    for f in frames:
        total += len(f)  # byte views and bytes: len is the byte count
    return total <= PACK_MAX_BYTES


_PAD = bytes(PACK_ALIGN)


def _packed_frame(frames: Sequence[Frame]) -> bytes:
    """One frame holding every array, each at a multiple of PACK_ALIGN, zero padding between."""
    parts: list[Frame] = []
    end = 0
    for f in frames:
        pad = -end % PACK_ALIGN
        if pad:
            parts.append(_PAD[:pad])
            end += pad
        parts.append(f)
        end += len(f)
    return b"".join(parts)


def _layout(
    arrays: Mapping[str, np.ndarray] | None, pack: bool
) -> tuple[list[dict[str, Any]], list[Frame], bool]:
    """Descriptors, array frames and whether they are packed (``pack``: the peer reads 1.1)."""
    descs, frames = _array_frames(arrays)
    if pack and packs(frames):
        return descs, [_packed_frame(frames)], True
    return descs, frames, False


def _to_msgpack(obj: Any) -> Any:
    """msgpack ``default`` hook: numpy scalars/arrays and other mappings/sequences."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, set | frozenset):
        return sorted(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} in a msgpack header")


def _pack(header: Mapping[str, Any]) -> bytes:
    try:
        return msgpack.packb(header, use_bin_type=True, default=_to_msgpack)
    except (TypeError, ValueError, OverflowError) as exc:
        raise EncodeError(f"header not encodable: {exc}") from exc


_OWN_VERSION = list(PROTOCOL_VERSION)


def _version(version: Sequence[int]) -> list[int]:
    if version is PROTOCOL_VERSION:  # every message but the conformance kit's (msgpack
        return _OWN_VERSION  # only reads the list)
    return [int(version[0]), int(version[1])]


def encode_request(
    request_id: int,
    op: str,
    args: Mapping[str, Any] | None = None,
    arrays: Mapping[str, np.ndarray] | None = None,
    *,
    version: Sequence[int] = PROTOCOL_VERSION,
    pack: bool = False,
    session: str | None = None,
) -> list[Frame]:
    """Frames ``[b"", header, *array_frames]`` of one request.

    ``pack``: the server speaks 1.1 or later (its hello said so), so the arrays may go
    packed in one frame; they are when :func:`packs` says it pays. ``session``: the token
    the server issued at configure (1.3), sent back as header ``session``.
    """
    descs, frames, packed = _layout(arrays, pack)
    header: dict[str, Any] = {
        "v": _version(version),
        "id": int(request_id),
        "op": op,
        "args": dict(args or {}),
        "arrays": descs,
    }
    if packed:
        header["packed"] = True
    if session is not None:
        header["session"] = session
    return [b"", _pack(header), *frames]


def encode_reply(
    request_id: int,
    op: str,
    result: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray] | None = None,
    *,
    version: Sequence[int] = PROTOCOL_VERSION,
    pack: bool = False,
    session: str | None = None,
) -> list[Frame]:
    """Frames of a successful reply (``pack``: the request came from a 1.1 client;
    ``session``: the token of the session this configure started, 1.3)."""
    descs, frames, packed = _layout(arrays, pack)
    header: dict[str, Any] = {
        "v": _version(version),
        "id": int(request_id),
        "op": op,
        "ok": True,
        "result": dict(result),
        "arrays": descs,
    }
    if packed:
        header["packed"] = True
    if session is not None:
        header["session"] = session
    return [b"", _pack(header), *frames]


def encode_error(
    request_id: int, op: str, error: Mapping[str, Any], *, version: Sequence[int] = PROTOCOL_VERSION
) -> list[Frame]:
    """Frames of an error reply; ``error`` is ``{"code", "name", "message", "details"}``."""
    header = {
        "v": _version(version),
        "id": int(request_id),
        "op": op,
        "ok": False,
        "error": dict(error),
        "arrays": [],
    }
    try:
        return [b"", _pack(header)]
    except EncodeError:
        # Details a solver put in its exception may not be encodable; the code and message are.
        header["error"] = {
            "code": int(error.get("code", ErrorCode.INTERNAL)),
            "name": str(error.get("name", "")),
            "message": str(error.get("message", "")),
            "details": {"unencodable_details": repr(error.get("details"))[:4096]},
        }
        return [b"", _pack(header)]


# ---- decoding -----------------------------------------------------------------


def _nbytes(frame: Any) -> int:
    kind = type(frame)
    if kind is bytes or kind is bytearray:
        return len(frame)
    if kind is memoryview:
        return int(frame.nbytes)
    return memoryview(frame).nbytes  # zmq.Frame and any other buffer


def message_size(frames: Sequence[Any]) -> int:
    """Total bytes of all frames (the quantity ``max_message_bytes`` caps)."""
    total = 0
    for f in frames:
        total += len(f) if type(f) is bytes else _nbytes(f)
    return total


def _reject_ext(code: int, data: bytes) -> Any:
    raise ValueError(f"msgpack extension type {code} is not allowed")


def _unpack(header: Any, limits: Limits) -> Any:
    try:
        return msgpack.unpackb(
            header if type(header) is bytes else memoryview(header),
            raw=False,
            strict_map_key=True,
            use_list=True,
            ext_hook=_reject_ext,
            timestamp=0,
            max_str_len=limits.max_str_len,
            max_bin_len=limits.max_bin_len,
            max_array_len=limits.max_array_len,
            max_map_len=limits.max_map_len,
            max_ext_len=0,
        )
    except Exception as exc:  # any failure to unpack untrusted bytes is "malformed"
        raise MalformedError(f"header is not valid msgpack: {exc}") from exc


def _depth_ok(value: Any, max_depth: int) -> bool:
    """True when maps/arrays in ``value`` nest at most ``max_depth`` deep (iterative)."""
    if type(value) is dict and max_depth >= 1:
        for v in value.values():
            if type(v) is dict or type(v) is list:
                break
        else:  # a flat map (every step's args): depth 1
            return True
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            children: Any = v.values()
        elif isinstance(v, list):
            children = v
        else:
            continue
        if d > max_depth:
            return False
        stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))
    return True


def _is_int(v: Any) -> bool:
    return type(v) is int  # msgpack decodes integers to exactly int; excludes bool


def _peek(header: dict[str, Any]) -> dict[str, Any]:
    """Best-effort request id and op of a header, for the error reply (0 and "" if unreadable)."""
    rid: Any = header.get("id")
    op: Any = header.get("op")
    return {
        "request_id": rid if _is_int(rid) and 0 <= rid <= MAX_ID else 0,
        "op": op if isinstance(op, str) and len(op) <= MAX_OP_LEN else "",
    }


def _header_map(frames: Sequence[Any], limits: Limits) -> dict[str, Any]:
    if len(frames) < 2 or _nbytes(frames[0]) != 0:
        raise MalformedError(
            f"a message is [empty delimiter, header, *arrays]; got {len(frames)} frame(s)"
            + ("" if len(frames) < 2 else " with a non-empty first frame")
        )
    hsize = _nbytes(frames[1])
    if hsize > limits.max_header_bytes:
        raise TooLargeError(
            f"header of {hsize} bytes exceeds max_header_bytes = {limits.max_header_bytes}",
            size=hsize,
            limit=limits.max_header_bytes,
        )
    header = _unpack(frames[1], limits)
    if not isinstance(header, dict):
        raise BadHeaderError(f"header must be a msgpack map, got {type(header).__name__}")
    # The header is small and already checked, so the oversize error can echo id and op.
    size = message_size(frames)
    if size > limits.max_message_bytes:
        raise TooLargeError(
            f"message of {size} bytes exceeds max_message_bytes = {limits.max_message_bytes}",
            size=size,
            limit=limits.max_message_bytes,
            **_peek(header),
        )
    return header


def _common_fields(
    header: dict[str, Any], *, reply: bool = False
) -> tuple[tuple[int, int], int, str]:
    # A reply to a request whose id/op could not be read carries id 0 and op "".
    min_id, min_op = (0, 0) if reply else (1, 1)
    rid: Any = header.get("id")
    op: Any = header.get("op")
    v: Any = header.get("v")
    if not (
        type(v) is list and len(v) == 2 and type(v[0]) is int and type(v[1]) is int
        and v[0] >= 0 and v[1] >= 0
    ):
        raise BadHeaderError(
            f"header.v must be [major, minor] (non-negative ints), got {v!r}", **_peek(header)
        )
    if not (type(rid) is int and min_id <= rid <= MAX_ID):
        raise BadHeaderError(
            f"header.id must be an integer in {min_id}..2**63-1, got {rid!r}", **_peek(header)
        )
    if not (type(op) is str and min_op <= len(op) <= MAX_OP_LEN):
        raise BadHeaderError(
            f"header.op must be a string of {min_op}..{MAX_OP_LEN} chars, got {op!r}",
            **_peek(header),
        )
    return (v[0], v[1]), rid, op


def _shape_bytes(
    name: str, shape: Any, dtype: np.dtype[Any], limits: Limits, ctx: dict[str, Any]
) -> int:
    """Bytes an array of ``shape`` needs, after checking the shape is a list of ints >= 0."""
    if type(shape) is not list:
        raise BadArraysError(f"array {name!r}: shape must be a list of non-negative ints", **ctx)
    if len(shape) > limits.max_ndim:
        raise BadArraysError(
            f"array {name!r}: {len(shape)} dimensions exceed {limits.max_ndim}", **ctx
        )
    count = 1
    for n in shape:
        if type(n) is not int or n < 0:
            raise BadArraysError(
                f"array {name!r}: shape must be a list of non-negative ints", **ctx
            )
        count *= n  # Python ints: no overflow
    nbytes = count * dtype.itemsize
    if nbytes > limits.max_message_bytes:
        raise TooLargeError(f"array {name!r}: shape {shape} needs {nbytes} bytes", **ctx)
    return nbytes


_Layout = list[tuple[str, np.dtype[Any], tuple[int, ...], int]]


class _LayoutMemo:
    """The last few validated descriptor lists, with their decoded layout.

    A solver's step requests (and a master's step replies) carry the same
    descriptor list every macro step; a list *equal* to one already validated
    under the same limits is valid, so its layout is reused instead of checking
    every name, dtype and shape again (equality plus a type test of the shape
    entries, since 2.0 == 2 in Python); a few entries, most recent first.
    """

    size = 8

    def __init__(self) -> None:
        self._entries: list[tuple[Limits, list[Any], _Layout]] = []

    def get(self, descs: list[Any], limits: Limits) -> _Layout | None:
        for lim, known, layout in self._entries:
            if lim is limits and known == descs:
                # == is not type-exact for numbers (2.0 == 2, True == 1): a shape must
                # still hold ints only. Names and dtypes compare equal only as str.
                for d in descs:
                    for n in d["shape"]:
                        if type(n) is not int:
                            return None
                return layout
        return None

    def put(self, descs: list[Any], limits: Limits, layout: _Layout) -> None:
        # A copy: the caller's header may be changed later; the layout's tuples are immutable.
        entry = (limits, [dict(d) | {"shape": list(d["shape"])} for d in descs], layout)
        self._entries.insert(0, entry)
        del self._entries[self.size :]


_MEMO = _LayoutMemo()


def _descriptors(
    header: dict[str, Any], limits: Limits, ctx: dict[str, Any]
) -> list[tuple[str, np.dtype[Any], tuple[int, ...], int]]:
    descs = header.get("arrays", [])
    if type(descs) is list and descs:
        layout = _MEMO.get(descs, limits)
        if layout is not None:
            return layout
        layout = _validate_descriptors(descs, limits, ctx)
        _MEMO.put(descs, limits, layout)
        return layout
    return _validate_descriptors(descs, limits, ctx)


def _validate_descriptors(
    descs: Any, limits: Limits, ctx: dict[str, Any]
) -> list[tuple[str, np.dtype[Any], tuple[int, ...], int]]:
    if type(descs) is not list:
        raise BadHeaderError(f"header.arrays must be a list, got {type(descs).__name__}", **ctx)
    if len(descs) > limits.max_arrays:
        raise BadArraysError(f"{len(descs)} arrays exceed max_arrays = {limits.max_arrays}", **ctx)
    out = []
    seen: set[str] = set()
    for i, d in enumerate(descs):
        if type(d) is not dict:
            raise BadHeaderError(f"header.arrays[{i}] must be a map {{name, dtype, shape}}", **ctx)
        name, dname = d.get("name"), d.get("dtype")
        shape: Any = d.get("shape")
        if not (type(name) is str and 1 <= len(name) <= MAX_NAME_LEN):
            raise BadHeaderError(
                f"header.arrays[{i}].name must be a string of 1..{MAX_NAME_LEN} chars", **ctx
            )
        if name in seen:
            raise BadHeaderError(f"array {name!r} appears twice", **ctx)
        seen.add(name)
        dtype = DTYPES.get(dname) if type(dname) is str else None
        if dtype is None:
            raise BadArraysError(
                f"array {name!r}: dtype {dname!r} not allowed; allowed: {sorted(DTYPES)}", **ctx
            )
        nbytes = _shape_bytes(name, shape, dtype, limits, ctx)
        out.append((name, dtype, tuple(shape), nbytes))
    return out


def _arrays(
    frames: Sequence[Any], header: dict[str, Any], limits: Limits, ctx: dict[str, Any]
) -> dict[str, np.ndarray]:
    descs = _descriptors(header, limits, ctx)
    payload = frames[2:]
    packed = header.get("packed", False)
    if packed is not False:
        if packed is not True:
            raise BadHeaderError(f"header.packed must be a bool, got {packed!r}", **ctx)
        return _packed_arrays(payload, descs, ctx)
    if len(payload) != len(descs):
        raise BadArraysError(
            f"header describes {len(descs)} array(s) but {len(payload)} array frame(s) follow",
            **ctx,
        )
    arrays: dict[str, np.ndarray] = {}
    for (name, dtype, shape, nbytes), frame in zip(descs, payload, strict=True):
        buf = memoryview(frame)
        if buf.nbytes != nbytes:
            raise BadArraysError(
                f"array {name!r}: frame has {buf.nbytes} bytes, descriptor "
                f"{dtype.name}{list(shape)} needs {nbytes}",
                **ctx,
            )
        arrays[name] = _view(buf if buf.readonly else buf.toreadonly(), 0, name, dtype, shape,
                             nbytes, ctx)
    return arrays


def _packed_arrays(payload: Sequence[Any], descs: _Layout, ctx: dict[str, Any]
                   ) -> dict[str, np.ndarray]:
    """The arrays of a packed message (PROTOCOL.md §4.1): one frame, 8-byte aligned offsets."""
    if not descs:
        if payload:
            raise BadArraysError(
                f"packed header describes no arrays but {len(payload)} array frame(s) follow",
                **ctx,
            )
        return {}
    if len(payload) != 1:
        raise BadArraysError(
            f"packed arrays travel in exactly one frame; {len(payload)} array frames follow",
            **ctx,
        )
    need = 0
    for _, _, _, nbytes in descs:
        need += -need % PACK_ALIGN + nbytes
    buf = memoryview(payload[0])
    if buf.nbytes != need:
        raise BadArraysError(
            f"packed frame has {buf.nbytes} bytes; its {len(descs)} arrays, each at a "
            f"multiple of {PACK_ALIGN} bytes, need {need}",
            **ctx,
        )
    if not buf.readonly:
        buf = buf.toreadonly()
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for name, dtype, shape, nbytes in descs:
        offset += -offset % PACK_ALIGN
        arrays[name] = _view(buf, offset, name, dtype, shape, nbytes, ctx)
        offset += nbytes
    return arrays


def _view(buf: memoryview, offset: int, name: str, dtype: np.dtype[Any],
          shape: tuple[int, ...], nbytes: int, ctx: dict[str, Any]) -> np.ndarray:
    """Array ``name`` on ``nbytes`` bytes of the read-only ``buf`` from ``offset`` (checked)."""
    # A view on a received frame is nobody's to change: viewed through a read-only buffer
    # (cheaper than clearing the array's flag), built by one call (no frombuffer + reshape).
    if nbytes:
        a = np.ndarray(shape, dtype, buf, offset)
        if not a.flags.aligned:
            a = a.copy()
            a.flags.writeable = False
    else:
        a = np.empty(shape, dtype)
        a.flags.writeable = False
    if dtype is _BOOL and a.size and a.view(np.uint8).max() > 1:
        raise BadArraysError(f"array {name!r}: bool bytes must be 0 or 1", **ctx)
    return a


def decode_request(frames: Sequence[Any], limits: Limits) -> Request:
    """Validate and decode request frames (identity frame already removed)."""
    header = _header_map(frames, limits)
    version, rid, op = _common_fields(header)
    ctx: dict[str, Any] = {"request_id": rid, "op": op}
    args = header.get("args", {})
    if not isinstance(args, dict):
        raise BadHeaderError(f"header.args must be a map, got {type(args).__name__}", **ctx)
    if not _depth_ok(args, limits.max_depth):
        raise BadHeaderError(f"header.args nests deeper than max_depth = {limits.max_depth}", **ctx)
    arrays = _arrays(frames, header, limits, ctx)
    session = header.get("session")
    if session is not None:
        _check_session(session, ctx)
    return Request(version, rid, op, args, arrays, session)


def decode_reply(frames: Sequence[Any], limits: Limits = REPLY_LIMITS) -> WireReply:
    """Validate and decode reply frames (what a DEALER receives)."""
    header = _header_map(frames, limits)
    version, rid, op = _common_fields(header, reply=True)
    ctx: dict[str, Any] = {"request_id": rid, "op": op}
    ok = header.get("ok")
    if not isinstance(ok, bool):
        raise BadHeaderError(f"reply header.ok must be a bool, got {ok!r}", **ctx)
    result: dict[str, Any] = {}
    error: dict[str, Any] = {}
    if ok:
        result = header.get("result", {})
        if not isinstance(result, dict):
            raise BadHeaderError("reply header.result must be a map", **ctx)
    else:
        error = header.get("error")  # type: ignore[assignment]
        if not (
            isinstance(error, dict)
            and _is_int(error.get("code"))
            and isinstance(error.get("message"), str)
            and isinstance(error.get("details", {}), dict)
        ):
            raise BadHeaderError(
                "reply header.error must be a map {code: int, message: str, details: map}", **ctx
            )
    arrays = _arrays(frames, header, limits, ctx)
    session = header.get("session")
    if session is not None:
        _check_session(session, ctx)
    return WireReply(version, rid, op, ok, result, error, arrays, session)


def _check_session(session: Any, ctx: dict[str, Any]) -> None:
    # The value is a secret: an error names its type and length, never the value.
    if not (type(session) is str and 1 <= len(session) <= MAX_SESSION_LEN):
        what = f"a string of {len(session)} chars" if type(session) is str else (
            type(session).__name__)
        raise BadHeaderError(
            f"header.session must be a string of 1..{MAX_SESSION_LEN} chars, got {what}", **ctx
        )


def check_finite(arrays: Mapping[str, np.ndarray]) -> None:
    """Raise :class:`NonFinite` naming the first floating array holding NaN or infinity."""
    for name, a in arrays.items():
        if a.dtype.kind == "f" and not all_finite(a):
            raise NonFinite(f"arrays.{name}", "contains NaN or infinity")
