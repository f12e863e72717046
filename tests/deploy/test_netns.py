"""The master against solver servers on other hosts: Linux network namespaces as hosts.

::

    ns rc-m-<sfx>: railcosim oscillator --upper tcp://10.231.X.6:5601 --lower tcp://10.231.X.10:5601
        | veth 10.231.X.5/30 <-> .6/30        | veth 10.231.X.9/30 <-> .10/30
    ns rc-1-<sfx>: oscillator server      ns rc-2-<sfx>: oscillator server (3 ms per step)

Skipped with the reason when namespaces cannot be made (not root, no ``ip``,
no CAP_SYS_ADMIN). Every address is inside namespaces the test created, and
the topology is removed at the end (finalizer and atexit), leaving no
namespace or interface behind (checked).

* The co-simulation across the links gives results bit-identical to the same
  run on one host over loopback: the transport does not touch a number.
* A link taken down inside the solver's namespace (``ip link set ... down``:
  no FIN, no RST, packets just vanish) is detected by the ZMTP heartbeat in
  2-3 s, and the master's error names the server, endpoint, op and step.

The railway CI-size scenario over the same topology needs ``railcosim run``
(issue 5); it is not here yet.
"""

from __future__ import annotations

import contextlib
import subprocess
import time

import h5py
import pytest
from click.testing import CliRunner
from conftest import (
    HERE,
    OSC_ARGV,
    PY,
    new_tag,
    railcosim_argv,
    tagged_env,
    wait_no_tagged_processes,
)
from helpers import Master, check_failure, check_results, log_time
from netns import Topology, netns_unavailable_reason

from master import cli

pytestmark = pytest.mark.netns

PORT = 5601
RUN = ["oscillator", "--t-end", "0.2", "-H", "1e-3", "--scheme", "jacobi", "--coupling", "x-x"]
RUN += ["--order", "2", "--no-progress"]
COMPARED = ("time", "outputs", "inputs", "monitor")  # all but wall-clock statistics


@pytest.fixture(scope="module")
def topo():
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(f"multi-host test with network namespaces: {reason}")
    t = Topology(("upper", "lower")).create()
    try:
        yield t
    finally:
        t.destroy()
    assert t.leftovers() == [], "namespaces or veths left behind"


@pytest.fixture(scope="module")
def servers(topo, tmp_path_factory):
    """One server per solver namespace, accepting sessions; role -> (endpoint, log file)."""
    tmp = tmp_path_factory.mktemp("netns-servers")
    tag = new_tag()
    argvs = {
        "upper": OSC_ARGV,
        "lower": [
            PY,
            str(HERE / "fault_server.py"),
            "--log-level",
            "INFO",
            "--step-delay",
            "0.003",
        ],
    }
    procs, out = [], {}
    try:
        for role, argv in argvs.items():
            host = topo.hosts[role]
            ep = f"tcp://{host.address}:{PORT}"
            log = tmp / f"{role}.log"
            cmd = [*argv, "--bind", ep, "--idle-timeout", "1"]
            with open(log, "wb") as err:
                procs.append(
                    subprocess.Popen(
                        topo.exec_argv(host.ns, cmd),
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        stderr=err,
                        env=tagged_env(tag),
                    )
                )
            out[role] = (ep, log)
        # Ready when they answer hello from the master's namespace, across the links.
        wait = [*railcosim_argv(), "wait", *(f"{r}={ep}" for r, (ep, _) in out.items())]
        r = subprocess.run(
            topo.exec_argv(topo.master_ns, [*wait, "--timeout", "60"]),
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert r.returncode == 0, (r.stdout, r.stderr, [log.read_text() for _, log in out.values()])
        assert "all 2 server(s) ready" in r.stdout
        yield out
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=10)
    assert wait_no_tagged_processes(tag) == []


def _rx_bytes(topo, host):
    h = topo.hosts[host]
    text = topo.exec_check(
        topo.master_ns, "cat", f"/sys/class/net/{h.master_if}/statistics/rx_bytes"
    )
    return int(text.stdout)


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
        f.visititems(
            lambda name, obj: (
                out.__setitem__(name, obj[()])
                if isinstance(obj, h5py.Dataset) and name.split("/")[0] in COMPARED
                else None
            )
        )
        addresses = {
            role: str(f[f"solvers/{role}"].attrs["address"]) for role in ("upper", "lower")
        }
    return out, addresses


def test_oscillator_across_hosts_is_bit_identical_to_the_local_run(topo, servers, tmp_path):
    # The links' addresses exist only inside the namespaces, not on this host.
    here = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    for h in topo.hosts.values():
        assert f" {h.address}/" not in here and f" {h.master_address}/" not in here
    remote = tmp_path / "remote.h5"
    before = {h: _rx_bytes(topo, h) for h in ("upper", "lower")}
    argv = [*railcosim_argv(), "--log-level", "WARNING", *RUN, "-o", str(remote)]
    argv += ["--upper", servers["upper"][0], "--lower", servers["lower"][0]]
    r = subprocess.run(
        topo.exec_argv(topo.master_ns, argv), capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    # The data went over the veths (200 steps of replies: tens of kB each way).
    for h in ("upper", "lower"):
        assert _rx_bytes(topo, h) - before[h] > 20_000
    local = tmp_path / "local.h5"
    res = CliRunner().invoke(cli.main, ["--log-level", "WARNING", *RUN, "-o", str(local)])
    assert res.exit_code == 0, res.output
    a, a_addr = _datasets(remote)
    b, b_addr = _datasets(local)
    assert a_addr == {role: ep for role, (ep, _) in servers.items()}
    assert all(addr.startswith("tcp://127.0.0.1:") for addr in b_addr.values())
    assert set(a) == set(b) and "outputs/lower/ground_motion" in a
    for name in a:
        assert a[name].tobytes() == b[name].tobytes(), name


def test_link_down_is_detected_by_heartbeat_and_named(topo, servers, tmp_path):
    lower, lower_log = servers["lower"]
    tag = new_tag()
    started = lower_log.read_text().count("first step of the session")
    prefix = tuple(topo.exec_argv(topo.master_ns, []))
    master = Master(tmp_path, tag, servers["upper"][0], lower, "--step-timeout", "30",
                    prefix=prefix)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while lower_log.read_text().count("first step of the session") == started:
            assert master.proc.poll() is None, master.stderr
            assert time.monotonic() < deadline, "the run did not start"
            time.sleep(0.05)
        time.sleep(0.3)  # mid-run
        topo.link("lower", up=False)
        t_down = time.time()
        rc, _ = master.wait()
    finally:
        with contextlib.suppress(subprocess.CalledProcessError):
            topo.link("lower", up=True)
        master.kill()
    assert rc == 1, master.stderr
    n = check_failure(master, "mass2", lower)
    # No FIN or RST crosses a dead link: only the heartbeat (PING every 0.5 s, dropped 2 s
    # after the last traffic) can tell; the step deadline is 30 s.
    detected = log_time(master.stderr, "WARNING protocol.client: mass2 at") - t_down
    assert 1.5 <= detected <= 3.0, detected
    check_results(master.results, n)
    assert wait_no_tagged_processes(tag) == []
