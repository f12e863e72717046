"""The master against solver servers on other hosts: Linux network namespaces as hosts.

::

    ns rc-m-<sfx>: railcosim oscillator --upper tcp://10.231.X.6:5601 --lower tcp://10.231.X.10:5601
        | veth 10.231.X.5/30 <-> .6/30        | veth 10.231.X.9/30 <-> .10/30
    ns rc-1-<sfx>: oscillator server      ns rc-2-<sfx>: oscillator server (3 ms per step)
                   vehicle server :5611                  soil server :5612

Skipped with the reason when namespaces cannot be made (not root, no ``ip``,
no CAP_SYS_ADMIN). Every address is inside namespaces the test created, and
the topology is removed at the end (finalizer and atexit), leaving no
namespace or interface behind (checked).

* The co-simulation across the links gives results bit-identical to the same
  run on one host over loopback: the transport does not touch a number.
* A link taken down inside the solver's namespace (``ip link set ... down``:
  no FIN, no RST, packets just vanish) is detected by the ZMTP heartbeat in
  2-3 s, and the master's error names the server, endpoint, op and step.

* The railway CI-size scenario (scenarios/ci.toml: vehicle/track and FE
  soil servers, ``railcosim run``) across the links equals the same scenario
  run on one host (in-process solvers, same runtime and codec), bit for bit.
"""

from __future__ import annotations

import contextlib
import subprocess
import time

import h5py
import pytest
from click.testing import CliRunner
from deploy_netns import Topology, netns_unavailable_reason
from deploy_support import (
    HERE,
    OSC_ARGV,
    PY,
    ROOT,
    Master,
    check_failure,
    check_results,
    log_time,
    new_tag,
    railcosim_argv,
    tagged_env,
    wait_no_tagged_processes,
)
from railcosim.protocol.local import LocalEndpoint
from railcosim.railway import cli
from railcosim.railway.runs import execute_run
from railcosim.railway.scenario import load_scenario
from railcosim.soil_server.solver import SoilSolver
from railcosim.vehicle_server.solver import VehicleSolver

pytestmark = pytest.mark.netns

PORT = 5601
RUN = ["oscillator", "--t-end", "0.2", "-H", "1e-3", "--scheme", "jacobi", "--coupling", "x-x"]
RUN += ["--order", "2", "--no-progress"]
COMPARED = ("time", "outputs", "inputs", "monitor")  # all but wall-clock statistics
RAILWAY_COMPARED = (*COMPARED, "receivers")  # + the soil's receiver histories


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
            cmd = [*argv, "--bind", ep, "--insecure", "--idle-timeout", "1"]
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


def _datasets(path, compared=COMPARED):
    out = {}
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
        f.visititems(
            lambda name, obj: (
                out.__setitem__(name, obj[()])
                if isinstance(obj, h5py.Dataset) and name.split("/")[0] in compared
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
    detected = log_time(master.stderr, "WARNING railcosim.protocol.client: mass2 at") - t_down
    assert 1.5 <= detected <= 3.0, detected
    check_results(master.results, n)
    assert wait_no_tagged_processes(tag) == []


def test_railway_ci_scenario_across_hosts_is_bit_identical_to_the_local_run(topo, tmp_path):
    scenario = str(ROOT / "scenarios" / "ci.toml")
    tag = new_tag()
    eps = {
        "vehicle": f"tcp://{topo.hosts['upper'].address}:5611",
        "soil": f"tcp://{topo.hosts['lower'].address}:5612",
    }
    procs = []
    try:
        for (name, ep), host in zip(eps.items(), ("upper", "lower"), strict=True):
            cmd = [*railcosim_argv(), "serve", name, "--bind", ep, "--insecure",
                   "--exit-after-session"]
            with open(tmp_path / f"{name}.log", "wb") as err:
                procs.append(
                    subprocess.Popen(
                        topo.exec_argv(topo.hosts[host].ns, cmd),
                        stdin=subprocess.DEVNULL,
                        stdout=subprocess.DEVNULL,
                        stderr=err,
                        env=tagged_env(tag),
                    )
                )
        remote = tmp_path / "remote.h5"
        argv = [*railcosim_argv(), "--log-level", "WARNING", "run", scenario, "-o", str(remote)]
        argv += ["--vehicle", eps["vehicle"], "--soil", eps["soil"], "--no-progress"]
        argv += ["--wait-for-servers", "120"]  # the servers are still importing
        r = subprocess.run(
            topo.exec_argv(topo.master_ns, argv),
            capture_output=True,
            text=True,
            timeout=300,
            env=tagged_env(tag),
        )
        assert r.returncode == 0, (r.stdout, r.stderr)
        # Both servers served their one session and exited cleanly.
        assert [p.wait(timeout=30) for p in procs] == [0, 0]
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=10)
    # The same scenario on this one host, through the same production path
    # (execute_run: Cosimulation, results file, alarm) with the solvers in this process
    # (LocalEndpoint: the servers' runtime and codec, without sockets or process starts).
    local = tmp_path / "local.h5"
    endpoints = {
        "upper": LocalEndpoint(VehicleSolver(), "vehicle"),
        "lower": LocalEndpoint(SoilSolver(), "soil"),
    }
    execute_run(load_scenario(scenario), local, progress=False, endpoints=endpoints)
    a, a_addr = _datasets(remote, RAILWAY_COMPARED)
    b, _ = _datasets(local, RAILWAY_COMPARED)
    assert a_addr == {"upper": eps["vehicle"], "lower": eps["soil"]}
    assert set(a) == set(b) and "outputs/lower/ground_motion" in a
    for name in a:
        assert a[name].tobytes() == b[name].tobytes(), name
    assert wait_no_tagged_processes(tag) == []
