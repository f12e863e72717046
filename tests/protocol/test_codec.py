"""Codec: round trips, zero-copy, and typed rejection of every kind of bad frame."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from railcosim.protocol.codec import (
    DTYPES,
    BadArraysError,
    BadHeaderError,
    EncodeError,
    Limits,
    MalformedError,
    TooLargeError,
    check_finite,
    decode_reply,
    decode_request,
    encode_error,
    encode_reply,
    encode_request,
    message_size,
)
from railcosim.protocol.errors import ErrorCode, NonFinite

LIMITS = Limits(max_message_bytes=1 << 16, max_header_bytes=4096)


def _wire(frames):
    return [bytes(memoryview(f)) for f in frames]


def _raw(header, *frames):
    return [b"", msgpack.packb(header), *frames]


def _header(**over):
    h = {"v": [1, 0], "id": 7, "op": "step", "args": {}, "arrays": []}
    h.update(over)
    return h


@settings(max_examples=40, deadline=None)
@given(
    dtype=st.sampled_from(sorted(DTYPES)),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5),
    data=st.data(),
)
def test_array_round_trip_is_bit_exact(dtype, shape, data):
    dt = DTYPES[dtype]
    a = data.draw(hnp.arrays(dt, shape))
    frames = _wire(encode_request(3, "step", {"t": 0.5}, {"u": a}))
    req = decode_request(frames, Limits())
    b = req.arrays["u"]
    assert b.dtype == dt and b.shape == a.shape
    assert b.tobytes() == a.tobytes()  # bit-exact, NaN payloads included
    assert req.args == {"t": 0.5} and req.id == 3 and req.op == "step"


def test_big_endian_and_non_contiguous_inputs_are_converted():
    a = np.arange(12, dtype=">f8").reshape(3, 4)[:, ::2]
    req = decode_request(_wire(encode_request(1, "x", {}, {"a": a})), Limits())
    np.testing.assert_array_equal(req.arrays["a"], a)
    assert req.arrays["a"].dtype == np.dtype("<f8")


def test_contiguous_array_is_encoded_without_copy_and_decoded_as_readonly_view():
    a = np.arange(1000, dtype=np.float64)
    frames = encode_request(1, "x", {}, {"a": a})
    assert np.shares_memory(np.frombuffer(frames[2], dtype=np.float64), a)
    buf = bytearray(memoryview(frames[2]))
    req = decode_request([b"", frames[1], buf], Limits())
    out = req.arrays["a"]
    assert np.shares_memory(out, np.frombuffer(buf, dtype=np.float64))
    with pytest.raises(ValueError):
        out[0] = 1.0  # read-only: the frame is not the solver's to change


def test_unaligned_frame_is_copied_to_aligned_memory():
    a = np.arange(5, dtype=np.float64)
    raw = bytearray(1 + a.nbytes)
    raw[1:] = a.tobytes()
    frame = memoryview(raw)[1:]
    header = msgpack.packb(_header(arrays=[{"name": "a", "dtype": "float64", "shape": [5]}]))
    out = decode_request([b"", header, frame], Limits()).arrays["a"]
    assert out.flags.aligned
    assert not out.flags.writeable  # the copy is as read-only as a view would be
    np.testing.assert_array_equal(out, a)
    empty = msgpack.packb(_header(arrays=[{"name": "e", "dtype": "float64", "shape": [0, 3]}]))
    e = decode_request([b"", empty, b""], Limits()).arrays["e"]
    assert e.shape == (0, 3) and not e.flags.writeable


def test_reply_round_trip_and_error_reply():
    frames = _wire(encode_reply(9, "outputs", {"t": 1.5}, {"y": np.ones((2, 2))}))
    rep = decode_reply(frames)
    assert rep.ok and rep.id == 9 and rep.result == {"t": 1.5}
    np.testing.assert_array_equal(rep.arrays["y"], np.ones((2, 2)))
    err = {"code": 300, "name": "WRONG_STATE", "message": "no", "details": {"state": "NEW"}}
    rep = decode_reply(_wire(encode_error(4, "step", err)))
    assert not rep.ok and rep.error == err and rep.arrays == {}


def test_numpy_scalars_in_results_are_encoded_as_plain_values():
    frames = _wire(encode_reply(1, "step", {"stats": {"n": np.int64(3), "w": np.float32(0.5)}}))
    assert decode_reply(frames).result == {"stats": {"n": 3, "w": 0.5}}


def test_unencodable_values_raise_encode_error():
    with pytest.raises(EncodeError, match="complex128"):
        encode_reply(1, "x", {}, {"c": np.zeros(2, dtype=complex)})
    with pytest.raises(EncodeError):
        encode_reply(1, "x", {"obj": object()})
    # An error reply whose details cannot be encoded still goes out with code and message.
    rep = decode_reply(
        _wire(encode_error(1, "x", {"code": 500, "message": "m", "details": {"o": object()}}))
    )
    assert rep.error["code"] == 500 and "unencodable_details" in rep.error["details"]


@pytest.mark.parametrize(
    ("frames", "exc", "code"),
    [
        ([b"", b"\xc1"], MalformedError, ErrorCode.MALFORMED),  # never-used msgpack byte
        ([b"", b"\x92\x01"], MalformedError, ErrorCode.MALFORMED),  # truncated
        ([b"", msgpack.packb({"a": 1}) + b"\x00"], MalformedError, ErrorCode.MALFORMED),  # extra
        ([b"", msgpack.packb({1: 2})], MalformedError, ErrorCode.MALFORMED),  # int map key
        ([b"", msgpack.packb(msgpack.ExtType(1, b"x"))], MalformedError, ErrorCode.MALFORMED),
        ([b"", b"\x91" * 3000 + b"\xc0"], MalformedError, ErrorCode.MALFORMED),  # nesting
        ([msgpack.packb(_header())], MalformedError, ErrorCode.MALFORMED),  # no delimiter
        ([b"x", msgpack.packb(_header())], MalformedError, ErrorCode.MALFORMED),
        ([b""], MalformedError, ErrorCode.MALFORMED),
        ([b"", msgpack.packb([1, 2])], BadHeaderError, ErrorCode.BAD_HEADER),
    ],
)
def test_undecodable_frames_are_typed(frames, exc, code):
    with pytest.raises(exc) as info:
        decode_request(frames, LIMITS)
    assert info.value.code == code
    assert info.value.to_wire()["code"] == int(code)


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"v": "1.0"}, "header.v"),
        ({"v": [1]}, "header.v"),
        ({"v": [1, -1]}, "header.v"),
        ({"id": 0}, "header.id"),
        ({"id": -3}, "header.id"),
        ({"id": True}, "header.id"),
        ({"id": 1.5}, "header.id"),
        ({"op": 5}, "header.op"),
        ({"op": ""}, "header.op"),
        ({"op": "x" * 65}, "header.op"),
        ({"args": [1]}, "header.args"),
        ({"args": {"a": [[[[[[]]]]]]}}, "max_depth"),
        ({"arrays": {}}, "header.arrays"),
        ({"arrays": [5]}, "header.arrays[0]"),
        ({"arrays": [{"name": 1, "dtype": "float64", "shape": []}]}, "name"),
    ],
)
def test_bad_headers_name_the_field(over, field):
    limits = Limits(max_depth=4)
    with pytest.raises(BadHeaderError, match=field.replace("[", r"\[").replace("]", r"\]")):
        decode_request(_raw(_header(**over)), limits)


def test_bad_header_keeps_the_readable_id_and_op():
    with pytest.raises(BadHeaderError) as info:
        decode_request(_raw(_header(args=3, id=42, op="step")), LIMITS)
    assert info.value.request_id == 42 and info.value.op == "step"


def _arr(name="a", dtype="float64", shape=(2,)):
    return {"name": name, "dtype": dtype, "shape": list(shape)}


@pytest.mark.parametrize(
    ("descs", "payload", "match"),
    [
        ([_arr(dtype="complex128")], [b"\0" * 32], "dtype 'complex128' not allowed"),
        ([_arr(dtype=">f8")], [b"\0" * 16], "not allowed"),
        ([_arr(dtype=["float64"])], [b"\0" * 16], "not allowed"),  # unhashable: no crash
        ([{"name": "a", "shape": [2]}], [b"\0" * 16], "dtype None not allowed"),
        ([_arr()], [b"\0" * 15], "frame has 15 bytes"),
        ([_arr(shape=(3,))], [b"\0" * 16], "needs 24"),
        ([_arr()], [], "1 array.s. but 0 array frame"),
        ([_arr()], [b"\0" * 16, b"\0" * 16], "but 2 array frame"),
        ([_arr(shape=(-1,))], [b""], "non-negative"),
        ([_arr(shape=[2.0])], [b"\0" * 16], "non-negative ints"),
        ([_arr(shape=(1,) * 9)], [b"\0" * 8], "dimensions exceed"),
        ([_arr(dtype="bool", shape=(2,))], [b"\x00\x02"], "bool bytes"),
    ],
)
def test_array_frames_are_checked_against_descriptors(descs, payload, match):
    with pytest.raises(BadArraysError, match=match) as info:
        decode_request(_raw(_header(arrays=descs), *payload), LIMITS)
    assert info.value.request_id == 7


@pytest.mark.parametrize("shape", [[2.0], [True, 2], [2, 1.0]])
def test_a_remembered_layout_does_not_admit_equal_but_non_int_shapes(shape):
    # The decoder reuses the layout of a descriptor list equal to one already validated;
    # 2.0 == 2 and True == 1 in Python, so equality alone must not let these through.
    good = [_arr(shape=[2]) if len(shape) == 1 else _arr(shape=[1, 2])]
    for _ in range(3):  # validated once, then served from the memo
        req = decode_request(_raw(_header(arrays=good), b"\0" * 16), LIMITS)
        assert req.arrays["a"].shape == tuple(good[0]["shape"])
    with pytest.raises(BadArraysError, match="non-negative ints"):
        decode_request(_raw(_header(arrays=[_arr(shape=shape)]), b"\0" * 16), LIMITS)


def test_a_remembered_layout_is_not_changed_by_the_caller_mutating_its_header():
    descs = [_arr(shape=[2])]
    header = _header(arrays=descs)
    decode_request(_raw(header, b"\0" * 16), LIMITS)
    descs[0]["shape"][0] = 3  # the memo holds its own copy
    with pytest.raises(BadArraysError, match="needs 24"):
        decode_request(_raw(_header(arrays=descs), b"\0" * 16), LIMITS)
    assert decode_request(_raw(_header(arrays=[_arr(shape=[2])]), b"\0" * 16), LIMITS)


def test_duplicate_array_names_are_rejected():
    with pytest.raises(BadHeaderError, match="twice"):
        decode_request(_raw(_header(arrays=[_arr(), _arr()]), b"\0" * 16, b"\0" * 16), LIMITS)


def test_size_limits():
    big = np.zeros(LIMITS.max_message_bytes // 8, dtype=np.float64)  # frame = limit, + header
    with pytest.raises(TooLargeError, match="exceeds max_message_bytes") as info:
        decode_request(_wire(encode_request(1, "step", {}, {"a": big})), LIMITS)
    assert info.value.code == ErrorCode.TOO_LARGE
    with pytest.raises(TooLargeError, match="max_header_bytes"):
        decode_request(_wire(encode_request(1, "x", {"s": "y" * 5000})), LIMITS)
    # A descriptor that claims a huge shape is refused before any frame is looked at.
    huge = [_arr(shape=(2**40, 2**40))]
    with pytest.raises(TooLargeError):
        decode_request(_raw(_header(arrays=huge), b""), LIMITS)
    # msgpack's own length limits stop a small header from expanding.
    with pytest.raises(MalformedError, match="max_array_len"):
        decode_request(_raw(_header(args={"x": [0] * 100})), Limits(max_array_len=50))


def test_message_size_counts_all_frames():
    frames = encode_request(1, "x", {}, {"a": np.zeros(10)})
    assert message_size(frames) == sum(len(bytes(memoryview(f))) for f in frames)


def test_check_finite_names_the_array():
    check_finite({"a": np.zeros(3), "i": np.array([1, 2])})
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(NonFinite, match=r"arrays\.b"):
            check_finite({"a": np.zeros(2), "b": np.array([0.0, bad])})


def test_limits_validate_themselves():
    with pytest.raises(ValueError, match="max_arrays"):
        Limits(max_arrays=0)
