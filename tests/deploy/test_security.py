"""CurveZMQ security (railcosim.protocol.security) over real server processes.

::

    master key (admitted) ──CURVE──> upper server (upper.key_secret, clients/ = {master.key})
    intruder key         ──CURVE──X  refused by ZAP, logged by the server
    master + wrong key   ──CURVE──X  handshake fails: "authentication failed or server unreachable"
    plain client         ──NULL───X  refused

Encryption is checked on the wire: a TCP tap between client and server sees
the op names, variable names and input bytes in a plain session and none of
them in a CURVE session. A whole oscillator co-simulation with CURVE gives
results bit-identical to one without (encryption must not change a number).
"""

from __future__ import annotations

import contextlib
import os
import socket
import stat
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from deploy_support import OSC_ARGV, ROOT, spawn_all, wait_for_log
from railcosim.oscillator_server.solver import example_configure
from railcosim.protocol.client import SolverClient, Timeouts
from railcosim.protocol.errors import ServerUnreachable
from railcosim.protocol.security import CurveClient, generate_keys, load_public_key
from railcosim.protocol.solver import CouplingSpec
from railcosim.protocol.testing import spawn_server
from railcosim.railway import cli

CONNECT = 3.0  # s: connect timeout of the refused clients; refusals must come well before it


@pytest.fixture(scope="module")
def servers(keyring, tmp_path_factory):
    """Two CURVE oscillator servers and two plain ones: name -> (endpoint, log file)."""
    logs = tmp_path_factory.mktemp("server-logs")
    names, starts = [], []
    for name in ("upper", "lower"):
        curve = [
            *OSC_ARGV,
            "--idle-timeout",
            "5",
            "--curve-secret-key",
            str(keyring.secret(name)),
            "--curve-clients-dir",
            str(keyring.clients),
        ]
        sec = CurveClient(keyring.master_secret(), keyring.public(name))
        log = logs / f"curve-{name}.log"
        starts.append(spawn_server(curve, timeout=60, security=sec, log_file=log))
        names.append((f"curve-{name}", log))
        log = logs / f"plain-{name}.log"
        starts.append(spawn_server([*OSC_ARGV, "--idle-timeout", "5"], timeout=60, log_file=log))
        names.append((f"plain-{name}", log))
    with contextlib.ExitStack() as stack:
        started = spawn_all(stack, starts)  # at once: their imports dominate the start
        yield {name: (ep, log) for (name, log), (ep, _) in zip(names, started, strict=True)}


def test_keys_generate_writes_a_pair_and_keeps_existing_keys(tmp_path):
    runner = CliRunner()
    r = runner.invoke(cli.main, ["keys", "generate", "vehicle", "--dir", str(tmp_path / "k")])
    assert r.exit_code == 0, r.output
    pub, sec = tmp_path / "k" / "vehicle.key", tmp_path / "k" / "vehicle.key_secret"
    assert str(pub) in r.output and str(sec) in r.output
    assert sec.stat().st_mode & 0o077 == 0  # the secret is the owner's only
    key = load_public_key(pub)
    assert len(key) == 40 and load_public_key(sec) == key
    r = runner.invoke(cli.main, ["keys", "generate", "vehicle", "--dir", str(tmp_path / "k")])
    assert r.exit_code == 1 and "--force" in r.output
    assert load_public_key(pub) == key  # untouched
    r = runner.invoke(
        cli.main, ["keys", "generate", "vehicle", "--dir", str(tmp_path / "k"), "--force"]
    )
    assert r.exit_code == 0 and load_public_key(pub) != key


def test_bad_curve_options_are_usage_errors_naming_the_file(keyring, tmp_path):
    runner = CliRunner()
    serve = ["serve", "oscillator", "--bind", "tcp://127.0.0.1:*"]
    cases = [
        (["--curve-secret-key", str(keyring.secret("upper"))], "go together"),
        (
            ["--curve-secret-key", str(tmp_path / "nope.key_secret"), "--curve-clients-dir", "."],
            "nope.key_secret",
        ),
        (
            [
                "--curve-secret-key",
                str(keyring.public("upper")),
                "--curve-clients-dir",
                str(keyring.clients),
            ],
            "holds no secret key",
        ),
        (
            [
                "--curve-secret-key",
                str(keyring.secret("upper")),
                "--curve-clients-dir",
                str(tmp_path),
            ],
            "holds no *.key file",
        ),
    ]
    for extra, needle in cases:
        r = runner.invoke(cli.main, [*serve, *extra])
        assert r.exit_code == 2, (extra, r.output)
        assert needle in r.output, (extra, r.output)
    r = runner.invoke(
        cli.main,
        ["wait", "tcp://127.0.0.1:1", "--curve-server-key", str(keyring.public("upper"))],
    )
    assert r.exit_code == 2 and "go together" in r.output


def test_unknown_client_key_is_refused_and_logged(servers, keyring):
    ep, log = servers["curve-upper"]
    intruder = CurveClient(keyring.secret("intruder"), keyring.public("upper"))
    for name, sec in (("intruder", intruder), ("plain", None)):
        c = SolverClient(ep, name, timeouts=Timeouts(connect=CONNECT), security=sec)
        t0 = time.monotonic()
        with c, pytest.raises(ServerUnreachable) as info:
            c.hello()
        # The server answers the handshake with a refusal: no need to wait for the timeout.
        assert time.monotonic() - t0 < CONNECT
        assert "authentication failed or server unreachable" in str(info.value)
        assert info.value.server == name and info.value.endpoint == ep
    key = load_public_key(keyring.public("intruder")).decode()
    text = wait_for_log(log, f"refused CURVE client {key}", timeout=3.0)
    assert "WARNING railcosim.protocol.security[" in text and f"refused CURVE client {key}" in text
    # The admitted master is still served.
    admitted = CurveClient(keyring.master_secret(), keyring.public("upper"))
    with SolverClient(ep, "master", security=admitted) as c:
        assert c.hello().result["capabilities"]["name"] == "oscillator"


def test_a_key_refused_before_the_first_request_is_still_named_a_failed_authentication(
        servers, keyring):
    # The refusal comes within milliseconds of the connect; a master that sends its hello
    # later finds the connection gone ("send would block"), and must still be told why.
    ep, _ = servers["curve-upper"]
    intruder = CurveClient(keyring.secret("intruder"), keyring.public("upper"))
    for pause in (0.0, 0.3, 0.6):
        c = SolverClient(ep, "upper", timeouts=Timeouts(connect=CONNECT), security=intruder)
        with c:
            time.sleep(pause)
            with pytest.raises(ServerUnreachable) as info:
                c.hello()
        assert "authentication failed or server unreachable" in str(info.value), (pause, info)
        assert "refused this client's key" in str(info.value)


@pytest.mark.parametrize("command", ["oscillator", "run"])
def test_the_master_commands_report_a_refused_key_as_the_docs_say(servers, keyring, tmp_path,
                                                                    command):
    ep, _ = servers["curve-upper"]
    keys = ["--curve-secret-key", str(keyring.secret("intruder")),
            "--curve-server-key", str(keyring.public("upper"))]
    for i in range(3):  # the refusal races the first request: every outcome of the race
        out = str(tmp_path / f"{i}.h5")
        args = {
            "oscillator": ["oscillator", "--t-end", "0.01", "-H", "1e-3", "--no-progress",
                           "--upper", ep, "--lower", ep, "-o", out],
            "run": ["run", str(ROOT / "scenarios" / "quick.toml"), "--vehicle", ep,
                    "--soil", ep, "--out", out],
        }[command]
        r = CliRunner().invoke(cli.main, ["--log-level", "ERROR", *args, *keys])
        assert r.exit_code == 1, r.output
        assert "authentication failed or server unreachable" in r.output, r.output
        assert "send would block" not in r.output


def test_an_exposed_bind_with_curve_needs_no_insecure_flag(keyring, tmp_path):
    curve = [*OSC_ARGV, "--curve-secret-key", str(keyring.secret("upper")),
             "--curve-clients-dir", str(keyring.clients)]
    sec = CurveClient(keyring.master_secret(), keyring.public("upper"))
    log = tmp_path / "server.log"
    # "lo" is an interface name, which counts as exposed: the traffic stays on loopback.
    with (spawn_server(curve, bind="tcp://lo:*", security=sec, log_file=log) as (ep, _),
          SolverClient(ep, "upper", security=sec) as c):
        assert c.hello().result["capabilities"]["name"] == "oscillator"
    assert "without CURVE" not in log.read_text()


def test_the_secret_key_file_is_the_owners_from_its_creation(tmp_path, monkeypatch):
    # Written first and narrowed afterwards, a secret is readable by anyone for a moment,
    # and whoever opened it then keeps reading: it must be created 0600 (O_EXCL, so that
    # no file or link planted at its name is used).
    created = {}
    real_open = os.open

    def recording_open(path, flags, mode=0o777, *a, **kw):
        fd = real_open(path, flags, mode, *a, **kw)
        if flags & os.O_CREAT:
            created[Path(path).name] = (flags, stat.S_IMODE(os.fstat(fd).st_mode))
        return fd

    monkeypatch.setattr(os, "open", recording_open)
    old_umask = os.umask(0)  # the most permissive umask: the mode alone must protect it
    try:
        pub, sec = generate_keys("vehicle", tmp_path)
        generate_keys("vehicle", tmp_path, force=True)  # replaced under a temporary name
    finally:
        os.umask(old_umask)
    flags, mode = created["vehicle.key_secret"]
    assert flags & os.O_EXCL and mode == 0o600, (oct(flags), oct(mode))
    replaced = [(f, m) for name, (f, m) in created.items()
                if name.startswith(".vehicle.key_secret.")]
    assert replaced and all(f & os.O_EXCL and m == 0o600 for f, m in replaced)
    assert stat.S_IMODE(sec.stat().st_mode) == 0o600
    assert stat.S_IMODE(pub.stat().st_mode) == 0o644
    assert load_public_key(sec) == load_public_key(pub)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vehicle.key", "vehicle.key_secret"]


def test_wrong_server_key_fails_the_handshake_within_the_connect_timeout(servers, keyring):
    ep, log = servers["curve-upper"]
    wrong = CurveClient(keyring.master_secret(), keyring.public("lower"))
    c = SolverClient(ep, "upper", timeouts=Timeouts(connect=CONNECT), security=wrong)
    t0 = time.monotonic()
    with c, pytest.raises(ServerUnreachable) as info:
        c.hello()
    assert time.monotonic() - t0 < CONNECT
    msg = str(info.value)
    assert "authentication failed or server unreachable" in msg and "wrong server key" in msg
    text = wait_for_log(log, "handshake with a client failed", timeout=3.0)
    assert "handshake with a client failed" in text
    # `railcosim wait` gives up at once on a failed handshake instead of retrying.
    t0 = time.monotonic()
    r = CliRunner().invoke(
        cli.main,
        [
            "wait",
            f"upper={ep}",
            "--timeout",
            "30",
            "--curve-secret-key",
            str(keyring.master_secret()),
            "--curve-server-key",
            str(keyring.public("lower")),
        ],
    )
    assert r.exit_code == 1 and "authentication failed or server unreachable" in r.output
    assert time.monotonic() - t0 < 5.0


class Tap:
    """A TCP forwarder that records every byte in both directions."""

    def __init__(self, target: str):
        host, port = target.removeprefix("tcp://").rsplit(":", 1)
        self.target = (host, int(port))
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp://127.0.0.1:{self.listener.getsockname()[1]}"
        self.captured = bytearray()
        self.lock = threading.Lock()
        self.socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        with contextlib.suppress(OSError):
            while True:
                a, _ = self.listener.accept()
                b = socket.create_connection(self.target)
                self.socks += [a, b]
                for src, dst in ((a, b), (b, a)):
                    threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src, dst):
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                with self.lock:
                    self.captured += data
                dst.sendall(data)
        with contextlib.suppress(OSError):
            dst.shutdown(socket.SHUT_WR)

    def close(self):
        self.listener.close()
        for s in self.socks:
            s.close()


def _session_through(tap, name, security):
    payload = example_configure("x-t", "lower", order=0)
    model, spec = payload["model"], CouplingSpec.from_wire(payload["coupling"])
    marker = np.full((1, 1), 1234.5678125)  # an input sample with a recognisable byte pattern
    with SolverClient(tap.endpoint, name, security=security) as c:
        c.hello()
        c.configure(model, spec)
        c.initialize(0.0)
        c.step(0.0, 1e-3, {"ballast_force": marker})
        c.finalize()
    with tap.lock:
        return bytes(tap.captured), marker.tobytes()


def test_traffic_is_encrypted_on_the_wire(servers, keyring):
    plain_tap = Tap(servers["plain-upper"][0])
    curve_tap = Tap(servers["curve-upper"][0])
    try:
        wire, marker = _session_through(plain_tap, "plain", None)
        for needle in (b"configure", b"ballast_force", marker):
            assert needle in wire, needle  # the tap sees a plain session in clear
        sec = CurveClient(keyring.master_secret(), keyring.public("upper"))
        wire, marker = _session_through(curve_tap, "curve", sec)
        assert len(wire) > 1000  # a whole session went through the tap ...
        for needle in (b"configure", b"ballast_force", b"hello", marker):
            assert needle not in wire, needle  # ... and none of it is readable
    finally:
        plain_tap.close()
        curve_tap.close()


def _run_demo(path, upper, lower, extra=()):
    args = ["--log-level", "WARNING", "oscillator", "--t-end", "0.05", "-H", "1e-3"]
    args += ["--scheme", "jacobi", "--coupling", "x-x", "--order", "2", "--no-progress"]
    args += ["--upper", upper, "--lower", lower, "-o", str(path), *extra]
    r = CliRunner().invoke(cli.main, args)
    assert r.exit_code == 0, r.output
    return r.output


COMPARED = ("time", "outputs", "inputs", "monitor")  # everything but wall-clock statistics


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and name.split("/")[0] in COMPARED:
                out[name] = obj[()]

        f.visititems(visit)
    return out


def test_cosimulation_with_curve_is_bit_identical_to_plain(servers, keyring, tmp_path):
    plain = tmp_path / "plain.h5"
    _run_demo(plain, servers["plain-upper"][0], servers["plain-lower"][0])
    curve = tmp_path / "curve.h5"
    _run_demo(
        curve,
        servers["curve-upper"][0],
        servers["curve-lower"][0],
        [
            "--curve-secret-key",
            str(keyring.master_secret()),
            "--curve-server-key",
            f"upper={keyring.public('upper')}",
            "--curve-server-key",
            f"lower={keyring.public('lower')}",
        ],
    )
    a, b = _datasets(plain), _datasets(curve)
    assert {"time", "outputs/upper/sleeper_motion", "outputs/lower/ground_motion"} <= set(a)
    assert set(a) == set(b)
    for name in a:
        assert a[name].tobytes() == b[name].tobytes(), name  # bit for bit
    assert a["time"].shape == (51,)
