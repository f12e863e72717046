"""send_frames: the multipart send the server and the client use (protocol/transport.py)."""

from __future__ import annotations

import numpy as np
import pytest
import zmq
from railcosim.protocol.transport import recv_frames, send_frames


@pytest.fixture
def pair():
    ctx = zmq.Context.instance()
    a, b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    a.linger = b.linger = 0
    a.bind("inproc://send-frames")
    b.connect("inproc://send-frames")
    yield a, b
    a.close()
    b.close()


def test_parts_arrive_as_sent_small_large_and_empty(pair):
    a, b = pair
    big = np.arange(20_000, dtype=np.float64)  # 160 kB: above pyzmq's copy threshold
    frames = [b"", b"header", memoryview(np.ones(3)).cast("B"), memoryview(big).cast("B"),
              bytearray(b"xy"), b""]
    send_frames(a, frames)
    got = b.recv_multipart()
    assert got == [bytes(memoryview(f)) for f in frames]
    np.testing.assert_array_equal(np.frombuffer(got[3]), big)
    send_frames(a, [b"one"])  # a single part is a whole message
    assert b.recv_multipart() == [b"one"]
    send_frames(a, frames)
    send_frames(a, [b"next"])
    got = recv_frames(b)  # one message, as frames, not a byte more
    assert [f.bytes for f in got] == [bytes(memoryview(f)) for f in frames]
    assert [f.bytes for f in recv_frames(b)] == [b"next"]
    with pytest.raises(zmq.Again):
        recv_frames(b, zmq.NOBLOCK)


def test_nonblocking_send_without_a_peer_raises_again():
    ctx = zmq.Context.instance()
    dealer = ctx.socket(zmq.DEALER)
    dealer.linger = 0
    dealer.setsockopt(zmq.IMMEDIATE, 1)  # queue only on completed connections
    dealer.connect("tcp://127.0.0.1:9")  # nobody there: nothing to queue on
    try:
        with pytest.raises(zmq.Again):
            send_frames(dealer, [b"", b"h"], zmq.NOBLOCK)
    finally:
        dealer.close()
