"""Packed arrays (PROTOCOL.md §4.1, protocol 1.1): layout, round trips, typed rejection,
and who may pack (only towards a peer that speaks 1.1)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from proto_broken import OneOneRuntime, OneZeroRuntime
from proto_decay import CONFORMANCE_COUPLING, CONFORMANCE_MODEL, DecaySolver
from railcosim.protocol.codec import (
    DTYPES,
    PACK_MAX_BYTES,
    BadArraysError,
    BadHeaderError,
    Limits,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    packs,
)
from railcosim.protocol.local import LocalEndpoint
from railcosim.protocol.runtime import SolverRuntime


def _wire(frames):
    return [bytes(memoryview(f)) for f in frames]


def _header(frames):
    return msgpack.unpackb(bytes(memoryview(frames[1])))


def _raw(descs, *payload, **extra):
    h = {"v": [1, 1], "id": 7, "op": "step", "args": {}, "arrays": descs, **extra}
    return [b"", msgpack.packb(h), *payload]


def test_layout_is_the_one_the_spec_describes():
    # Offsets by hand (PROTOCOL.md §4.1): each array at the end of the previous one rounded
    # up to a multiple of 8; the frame ends where the last array ends (no trailing padding).
    k = np.array([7], dtype="<i4")  # bytes 0-3, padding 4-7
    x = np.array([1.5, -2.0], dtype="<f8")  # bytes 8-23
    b = np.array([True, False, True])  # bytes 24-26, padding 27-31
    e = np.zeros(0, dtype="<f8")  # empty: at 32, 0 bytes
    f = np.array([3.25], dtype="<f4")  # bytes 32-35
    frames = encode_request(1, "step", {}, {"k": k, "x": x, "b": b, "e": e, "f": f}, pack=True)
    assert len(frames) == 3 and _header(frames)["packed"] is True
    want = (k.tobytes() + bytes(4) + x.tobytes() + b.tobytes() + bytes(5) + f.tobytes())
    assert bytes(memoryview(frames[2])) == want and len(want) == 36
    got = decode_request(_wire(frames), Limits()).arrays
    for name, a in {"k": k, "x": x, "b": b, "e": e, "f": f}.items():
        assert got[name].dtype == a.dtype and got[name].shape == a.shape
        assert got[name].tobytes() == a.tobytes()


_arrays = st.dictionaries(
    st.text("abcdefgh", min_size=1, max_size=4),
    st.sampled_from(sorted(DTYPES)).flatmap(
        lambda d: hnp.arrays(DTYPES[d], hnp.array_shapes(min_dims=0, max_dims=3, max_side=4,
                                                         min_side=0))
    ),
    max_size=6,
)


@settings(max_examples=60, deadline=None)
@given(arrays=_arrays)
def test_packed_and_unpacked_decode_to_the_same_arrays(arrays):
    plain = decode_reply(_wire(encode_reply(3, "step", {}, arrays)))
    frames = encode_reply(3, "step", {}, arrays, pack=True)
    packed = decode_reply(_wire(frames))
    assert _header(frames).get("packed", False) is (len(arrays) >= 2)
    assert list(packed.arrays) == list(arrays) == list(plain.arrays)
    for name, a in arrays.items():
        for got in (plain.arrays[name], packed.arrays[name]):
            assert got.dtype == a.dtype and got.shape == a.shape
            assert got.tobytes() == a.tobytes()  # bit-exact, NaN payloads included
            assert not got.flags.writeable and got.flags.aligned


def test_packing_only_pays_for_several_small_arrays():
    two = {"a": np.ones(3), "b": np.ones(1)}
    assert packs([memoryview(a).cast("B") for a in two.values()])
    assert not packs([memoryview(np.ones(3)).cast("B")])  # one array: nothing to save
    big = {"a": np.ones(PACK_MAX_BYTES // 8), "b": np.ones(1)}
    frames = encode_request(1, "step", {}, big, pack=True)
    assert len(frames) == 4 and "packed" not in _header(frames)  # large data: zero-copy frames
    frames = encode_request(1, "step", {}, two)  # pack=False: a 1.0 peer
    assert len(frames) == 4 and "packed" not in _header(frames)


F8 = {"name": "x", "dtype": "float64", "shape": [2]}
I4 = {"name": "k", "dtype": "int32", "shape": [1]}
GOOD = np.array([7], "<i4").tobytes() + bytes(4) + np.array([1.0, 2.0]).tobytes()


@pytest.mark.parametrize(
    ("frames", "exc", "match"),
    [
        (_raw([I4, F8], GOOD[:-1], packed=True), BadArraysError, "has 23 bytes.*need 24"),
        (_raw([I4, F8], GOOD + b"\0", packed=True), BadArraysError, "has 25 bytes"),
        (_raw([I4, F8], GOOD[:8], GOOD[8:], packed=True), BadArraysError, "exactly one frame"),
        (_raw([I4, F8], packed=True), BadArraysError, "exactly one frame"),
        (_raw([I4, F8], GOOD[:4] + GOOD[8:], packed=True), BadArraysError, "has 20 bytes"),
        (_raw([], b"\0" * 8, packed=True), BadArraysError, "describes no arrays"),
        (_raw([I4, F8], GOOD, packed="yes"), BadHeaderError, "header.packed must be a bool"),
        (_raw([I4, F8], GOOD, packed=1), BadHeaderError, "header.packed must be a bool"),
        (_raw([{"name": "b", "dtype": "bool", "shape": [2]}, F8],
              b"\x01\x02" + bytes(6) + bytes(16), packed=True), BadArraysError, "0 or 1"),
    ],
    ids=["short", "long", "two-frames", "no-frame", "unpadded", "frame-without-descriptor",
         "str", "int", "bool-bytes"],
)
def test_bad_packed_messages_are_typed(frames, exc, match):
    with pytest.raises(exc, match=match) as info:
        decode_request(frames, Limits())
    assert info.value.request_id == 7 and info.value.op == "step"


def test_packed_false_and_no_arrays_are_the_plain_layout():
    req = decode_request(_raw([F8], GOOD[8:], packed=False), Limits())
    assert req.arrays["x"].tolist() == [1.0, 2.0]
    assert decode_request(_raw([], packed=True), Limits()).arrays == {}


def test_packed_arrays_from_an_unaligned_buffer_are_copied_aligned():
    frames = _raw([I4, F8], GOOD, packed=True)
    buf = bytearray(len(GOOD) + 1)
    buf[1:] = GOOD
    frames[2] = memoryview(buf)[1:]  # every array misaligned for its dtype
    x = decode_request(frames, Limits()).arrays["x"]
    assert x.flags.aligned and not x.flags.writeable and x.tolist() == [1.0, 2.0]


# ---- who may pack ----------------------------------------------------------------------


def test_the_runtime_packs_replies_only_for_1_1_requests():
    rt = SolverRuntime(DecaySolver())
    peer = b"p"

    def handle(rid, op, args=None, version=(1, 1)):
        frames = _wire(encode_request(rid, op, args or {}, version=version))
        out = rt.handle(frames, peer)
        assert out.ok, decode_reply(_wire(out.frames)).error
        return out.frames

    handle(1, "hello", {"protocol": [1, 0]}, version=(1, 0))
    handle(2, "configure", {"model": CONFORMANCE_MODEL, "coupling": CONFORMANCE_COUPLING.to_wire()})
    handle(3, "initialize", {"t0": 0.0})
    old = handle(4, "outputs", version=(1, 0))
    new = handle(5, "outputs", version=(1, 1))
    assert "packed" not in _header(old) and len(old) == 2 + len(_header(old)["arrays"])
    assert _header(new)["packed"] is True and len(new) == 3
    a, b = decode_reply(_wire(old)).arrays, decode_reply(_wire(new)).arrays
    assert {k: v.tobytes() for k, v in a.items()} == {k: v.tobytes() for k, v in b.items()}


class _Recording:
    """A runtime that notes whether each request came packed."""

    def __init__(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)  # type: ignore[call-arg]
        self.packed_seen: list[bool] = []

    def handle(self, frames, peer):  # type: ignore[no-untyped-def]
        self.packed_seen.append(bool(_header(frames).get("packed", False)))
        return super().handle(frames, peer)  # type: ignore[misc]


class _Recording11(_Recording, OneOneRuntime):
    pass


class _Recording10(_Recording, OneZeroRuntime):
    pass


@pytest.mark.parametrize("server_minor", [0, 1])
def test_the_client_packs_requests_only_after_a_1_1_hello(server_minor):
    ep = LocalEndpoint(DecaySolver(), "decay")
    ep.runtime = (_Recording10 if server_minor == 0 else _Recording11)(DecaySolver())
    assert ep.pack_arrays is False  # before hello: the server's version is unknown
    ep.hello()
    assert ep.pack_arrays is (server_minor == 1)
    ep.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
    rid = ep.send("ping", {}, {"a": np.ones(2), "b": np.zeros(3)})  # two small arrays
    assert ep.receive(rid).result["state"] == "CONFIGURED"
    assert ep.runtime.packed_seen[-1] is (server_minor == 1)
    assert not any(ep.runtime.packed_seen[:-1])  # hello and configure carry no arrays


def test_a_1_1_client_and_a_1_0_server_over_sockets_give_the_same_outputs():
    # The same solver behind a 1.1 server (replies packed) and a 1.0 one (never packed),
    # both over real sockets: hello negotiates, and every step's outputs are bit-identical.
    from proto_broken import threaded_server
    from railcosim.protocol.client import SolverClient, Timeouts

    runs = {}
    for runtime in (_Recording11, _Recording10):
        with threaded_server(DecaySolver(), runtime=runtime) as ep:
            c = SolverClient(ep, "decay", timeouts=Timeouts(connect=5, step=5, default=5))
            try:
                minor = c.hello().result["protocol"][1]
                c.configure(CONFORMANCE_MODEL, CONFORMANCE_COUPLING)
                outs = [c.initialize(0.0).arrays]
                for n in range(4):
                    u = np.full((3, 3), 1.0 + n)  # order 2: three samples, three points
                    outs.append(c.step(n * 0.01, 0.01, {"ballast_force": u}).arrays)
                assert c.pack_arrays is (minor == 1)
                runs[minor] = [{k: v.tobytes() for k, v in o.items()} for o in outs]
                c.finalize()
            finally:
                c.close()
    assert sorted(runs) == [0, 1]
    assert len(runs[1][0]) >= 2  # the decay solver's outputs: the 1.1 replies were packed
    assert runs[0] == runs[1]


class _OddMinorRuntime(SolverRuntime):
    def _op_hello(self, req, peer):  # type: ignore[no-untyped-def]
        result, arrays = super()._op_hello(req, peer)
        return {**result, "protocol": self.answer}, arrays


@pytest.mark.parametrize("answer", [[1, "1"], [1, True], [1, -1], [1, 1.0], [2, 1]])
def test_a_malformed_negotiated_version_is_a_typed_setup_error(answer):
    from railcosim.protocol.errors import SetupError

    ep = LocalEndpoint(DecaySolver(), "decay")
    ep.runtime = _OddMinorRuntime(DecaySolver())
    ep.runtime.answer = answer
    with pytest.raises(SetupError, match="server answered hello with protocol") as info:
        ep.hello()
    assert info.value.server == "decay" and info.value.op == "hello"
    assert ep.pack_arrays is False
