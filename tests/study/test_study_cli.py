"""``railcosim run / ppv / plot / study`` as a user runs them, and their bad-input behaviour.

* ``run`` end to end over real sockets (both servers spawned as subprocesses) on the
  CI scenario: exit 0, the summary, one self-describing HDF5 file, the same numbers
  as the in-process run of the same scenario;
* ``ppv`` on that file against an independent computation from the raw histories
  (numpy maxima, scipy.signal.lsim for the DIN 4150-2 filters, scipy.signal.periodogram
  for the one-third-octave bands);
* ``plot`` writes every figure of the paper (PNG + PDF) from that one file;
* bad input: a malformed scenario or flag is a usage error naming key and line,
  before any process starts; an unreachable endpoint fails within seconds naming
  it; Ctrl-C stops the servers and leaves a readable file marked "interrupted";
* ``study`` on a short variant: the runs in parallel, the study table.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from railcosim.protocol.codec import PROTOCOL_VERSION
from railcosim.railway.cli import main
from railcosim.railway.ppv import KB_F0, KB_TAU, V_REF, read_bands_csv, read_ppv_csv
from railcosim.railway.results_reader import read_results
from scipy import signal as sps
from study_cases import CI, ci_run

CLI = [sys.executable, "-c",
        "from railcosim.railway.cli import main; main()", "--log-level", "WARNING"]


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(x) for x in (task / "children").read_text().split()}
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _variant(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = CI.read_text()
    assert text.count(old) == 1, old
    p = tmp_path / f"{name}.toml"
    p.write_text(text.replace(old, new))
    return p


# ---- run, end to end over sockets -------------------------------------------------------


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """One ``railcosim run`` of the CI scenario (GS X-T, H = 1e-3, soft) in a subprocess."""
    d = tmp_path_factory.mktemp("e2e")
    path = d / "run.h5"
    proc = subprocess.run([*CLI, "run", str(CI), "-o", str(path), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    return proc, path


def test_run_end_to_end(e2e):
    proc, path = e2e
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    for needle in ("ci: completed (240/240 macro steps)", "stability: stable", "PPV vs distance",
                   "contact force: max", "peak dynamic ballast force", "energy residual",
                   "wall time", "vehicle", "soil", "communication", f"results: {path}"):
        assert needle in out, (needle, out)
    res = read_results(path)
    assert res.status == "completed" and res.kind == "cosimulation"
    # The CI track is short: the wheel nears the rail's free end and leaves it; the
    # summary says so, with the count the vehicle's per-step flag gives.
    lost = res.output("upper", "loss_of_contact")[1:, 0] > 0.5
    first = res.time[1:][lost][0]
    assert (f"CONTACT LOST: the wheel left the rail in {int(lost.sum())} macro step(s)" in out
            and f"the first ending at t = {first:.6g} s" in out), out
    assert res.statistics["contact_lost_steps"] == lost.sum()
    with h5py.File(path) as f:  # the scenario as the user wrote it, comments and all
        assert f.attrs["scenario_source"] == CI.read_text(encoding="utf-8")
    assert res.versions["railcosim"] and res.versions["protocol"] == list(PROTOCOL_VERSION)
    assert res.scenario["name"] == "ci" and res.scenario["run"]["macro_step"] == 1e-3
    assert res.config["coupling"] == "x-t" and res.config["scheme"] == "gauss-seidel"
    assert res.iteration == "none"
    with h5py.File(path) as f:  # every dataset says its unit
        missing = []
        f.visititems(lambda n, o: missing.append(n)
                     if isinstance(o, h5py.Dataset) and "units" not in o.attrs else None)
        assert not missing
        for g in ("outputs/upper/contact_force", "outputs/lower/ground_motion",
                  "stats/lower/wall_time", "monitor/residual", "receivers/velocity",
                  "statistics/ppv_z", "statistics/contact_force_max"):
            assert g in f, g
        assert json.loads(f["solvers/lower"].attrs["hello"])["capabilities"]["name"]
    # Same numbers as the in-process run (same solvers, same codec; sockets carry bytes).
    local = ci_run("x-t", "gauss-seidel", 1e-3)
    for role, var in (("lower", "ground_motion"), ("upper", "ballast_force"),
                      ("upper", "wheel_displacement")):
        np.testing.assert_allclose(res.output(role, var), local.output(role, var),
                                   rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.receivers.velocity, local.receivers.velocity, rtol=1e-12,
                               atol=1e-15)
    # The summary's wall split adds up (Gauss-Seidel: the solvers' times are sequential).
    from railcosim.railway.run_report import WallSplit

    w = WallSplit.of(res)
    assert w.setup + w.vehicle + w.soil + w.communication == pytest.approx(w.total, rel=1e-9)
    assert min(w.setup, w.vehicle, w.soil, w.communication) > 0.0


# ---- ppv against an independent computation ------------------------------------------------


def _third_octave_edges(f_lo: float, f_hi: float) -> np.ndarray:
    """IEC 61260-1 base-10 bands written out again: f_m = 1000 * 10^(x/10)."""
    xs = [x for x in range(-40, 20) if f_lo <= 1000 * 10 ** (x / 10) * (1 + 1e-12)
          and 1000 * 10 ** (x / 10) <= f_hi * (1 + 1e-12)]
    fm = np.array([1000 * 10 ** (x / 10) for x in xs])
    return np.stack([fm * 10 ** -0.05, fm * 10 ** 0.05], axis=1)


def test_ppv_matches_an_independent_computation(e2e, tmp_path):
    _, path = e2e
    csv_path, bands_path = tmp_path / "ppv.csv", tmp_path / "bands.csv"
    r = CliRunner().invoke(main, ["ppv", str(path), "-o", str(csv_path),
                                  "--bands-csv", str(bands_path)])
    assert r.exit_code == 0, r.output
    assert "PPV max|v_z|" in r.output and "KB_Fmax" in r.output
    assert ": GS 1e-3 X-T, soft soil, status completed" in r.output, r.output
    table = read_ppv_csv(csv_path)
    with h5py.File(path) as f:  # the raw histories, read without master's reader
        v = f["receivers/velocity"][:]
        t = f["receivers/time"][:]
        names = json.loads(f["receivers"].attrs["names"])
        y = f["receivers/positions"][:, 1]
    line = [i for i, n in enumerate(names) if n != "mid_sleeper"]
    np.testing.assert_array_equal(table.distance, y[line])
    np.testing.assert_array_equal(table.ppv_z, np.abs(v[:, line, 2]).max(axis=0))
    np.testing.assert_allclose(table.ppv_tot, np.linalg.norm(v[:, line, :], axis=2).max(axis=0),
                               rtol=1e-15)
    # KB_F: high-pass s/(s + 2 pi f0), then the "Fast" mean square 1/(1 + s tau), both from
    # rest with linear interpolation between samples (lsim's first-order hold).
    w0 = 2 * math.pi * KB_F0
    kb_fmax = []
    for i in line:
        _, kb, _ = sps.lsim(([1.0, 0.0], [1.0, w0]), v[:, i, 2], t - t[0])
        _, ms, _ = sps.lsim(([1.0], [KB_TAU, 1.0]), kb * kb, t - t[0])
        kb_fmax.append(np.sqrt(np.maximum(ms, 0.0)).max())
    # 1e-9: two exact discretisations of the same ODEs, rounding only.
    np.testing.assert_allclose(table.kb_fmax, kb_fmax, rtol=1e-9)
    # One-third-octave levels: scipy's one-sided power spectrum summed over each band.
    _, centre, cols, levels = read_bands_csv(bands_path)
    assert len(cols) == len(line)
    dt = float(np.mean(np.diff(t)))
    freqs, pxx = sps.periodogram(v[:, line, 2], fs=1 / dt, window="boxcar", detrend=False,
                                 scaling="spectrum", axis=0)
    edges = _third_octave_edges(1.0, 0.5 / dt * 10 ** -0.05)
    np.testing.assert_allclose(centre, np.sqrt(edges[:, 0] * edges[:, 1]), rtol=1e-12)
    ms = np.array([pxx[(freqs >= lo) & (freqs < hi)].sum(axis=0) for lo, hi in edges])
    with np.errstate(divide="ignore"):
        expected = 20 * np.log10(np.sqrt(ms) / V_REF)
    np.testing.assert_allclose(levels, expected, rtol=1e-9, atol=1e-9)
    assert np.isfinite(levels).sum() > levels.size // 2


def test_plot_draws_every_figure_from_one_file(e2e, tmp_path):
    _, path = e2e
    r = CliRunner().invoke(main, ["plot", str(path), "-d", str(tmp_path)])
    assert r.exit_code == 0, r.output
    from railcosim.railway.figures import FIGURES

    # One run: fig11 would only repeat fig10, so it is not drawn.
    drawn = [n for n in FIGURES if n != "fig11_ppv"]
    for name in drawn:
        png, pdf = tmp_path / f"{name}.png", tmp_path / f"{name}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert pdf.read_bytes()[:5] == b"%PDF-", name
        assert png.stat().st_size > 10_000  # drawn curves, not an empty canvas
    assert len(list(tmp_path.iterdir())) == 2 * len(drawn)


def test_run_with_iterative_coupling_on_the_railway_model(tmp_path):
    # The vehicle (Newton on the Hertz contact) and the soil both roll back exactly,
    # so the macro step can be iterated. Reference: the interface energy balance.
    # With order 1 the converged coupling agrees at both ends of every step; inside the
    # steps the input polynomials still differ from the other side's motion, so the
    # coupling creates little energy: measured max |R| 1.5 J against 3.5e3 J of work
    # (4.2e-4), where the explicit ZOH run of the same case creates 611 J (0.14).
    sc = _variant(tmp_path, "ci_iter", "order = 0 ", "order = 1 ")
    sc.write_text(sc.read_text() + '\n[iteration]\nacceleration = "iqn-ils"\ntolerance = 1e-6\n')
    path = tmp_path / "iter.h5"
    proc = subprocess.run([*CLI, "run", str(sc), "-o", str(path), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "completed (240/240 macro steps)" in proc.stdout
    assert "coupling iteration: " in proc.stdout and "0 step(s) not converged" in proc.stdout
    with h5py.File(path) as f:
        passes = f["steps/passes"][:]
        assert passes.min() >= 2 and passes.max() <= 20
        assert np.nanmax(f["steps/coupling_residual"][:]) <= 1e-6
        work = np.max(np.abs(f["monitor/work_lower"][:]))
        residual = np.max(np.abs(f["monitor/residual"][:]))
        assert work > 1e3 and residual < 1e-3 * work, (residual, work)
        assert json.loads(f.attrs["scenario"])["iteration"]["acceleration"] == "iqn-ils"
        gs = {v: f[v][:] for v in ("outputs/lower/ground_motion", "outputs/upper/contact_force")}
    # Jacobi iterates to the same solution (measured 1.8e-7 of the peak apart, tolerance 1e-6;
    # the first Jacobi step, where the soil is exactly at rest at pass 0, once failed).
    jpath = tmp_path / "iter-jacobi.h5"
    proc = subprocess.run([*CLI, "run", str(sc), "-o", str(jpath), "--scheme", "jacobi",
                           "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with h5py.File(jpath) as f:
        for v, a in gs.items():
            assert np.max(np.abs(f[v][:] - a)) < 1e-5 * np.max(np.abs(a)), v
    assert read_results(path).iteration == read_results(jpath).iteration == "iqn-ils"


def test_run_drives_remote_servers_and_leaves_them_running(tmp_path):
    from railcosim.protocol.client import SolverClient
    from railcosim.protocol.testing import spawn_server

    short = _variant(tmp_path, "short", "t_end = 0.24", "t_end = 0.03")
    path = tmp_path / "remote.h5"
    serve = [sys.executable, "-m"]
    quiet = ("--log-level", "WARNING")
    with spawn_server([*serve, "railcosim.vehicle_server", *quiet], 60) as (veh, pv), \
            spawn_server([*serve, "railcosim.soil_server", *quiet], 60) as (soil, ps):
        r = subprocess.run([*CLI, "run", str(short), "--vehicle", veh, "--soil", soil,
                            "--wait-for-servers", "30", "--scheme", "jacobi", "-o", str(path)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        assert pv.poll() is None and ps.poll() is None  # not ours to stop
        for ep in (veh, soil):
            with SolverClient(ep, "check") as c:  # the session was ended, not left running
                assert c.ping().result["state"] == "FINALIZED"
    res = read_results(path)
    assert res.status == "completed" and res.time.size == 31 and res.scheme == "jacobi"
    assert res.solvers["upper"]["address"] == veh and res.solvers["lower"]["address"] == soil
    assert not list(tmp_path.glob("*.log"))  # no local server was spawned


def test_remote_servers_check_their_own_sections_and_the_error_names_the_line(tmp_path):
    """A typo in a section of a remote solver is refused by that solver's ``validate``
    before any session starts; the master names the scenario key and its line, exit 2."""
    from railcosim.protocol.client import SolverClient
    from railcosim.protocol.testing import spawn_server

    bad = _variant(tmp_path, "typo", "depth = 5.0", "depht = 5.0")
    line = next(i for i, s in enumerate(bad.read_text().splitlines(), 1) if "depht" in s)
    bad_vehicle = _variant(tmp_path, "typo2", "n_coupling = 21", "n_coupling = 21\nmas = 1.0")
    vline = next(i for i, s in enumerate(bad_vehicle.read_text().splitlines(), 1)
                 if s.startswith("mas ="))
    serve = [sys.executable, "-m"]
    quiet = ("--log-level", "WARNING")
    with spawn_server([*serve, "railcosim.vehicle_server", *quiet], 60) as (veh, _), \
            spawn_server([*serve, "railcosim.soil_server", *quiet], 60) as (soil, _):
        for scenario, key, at in ((bad, "soil.mesh.depht", line),
                                  (bad_vehicle, "vehicle.sleeper.mas", vline)):
            out = tmp_path / f"{scenario.stem}.h5"
            r = subprocess.run([*CLI, "run", str(scenario), "--vehicle", veh, "--soil", soil,
                                "--wait-for-servers", "30", "-o", str(out)],
                               capture_output=True, text=True, timeout=120)
            assert r.returncode == 2, r.stderr[-2000:]
            assert f"{scenario.name}:{at}: {key}: unknown" in r.stderr, r.stderr[-2000:]
            for ep in (veh, soil):  # refused before any session: both servers still free
                with SolverClient(ep, "check") as c:
                    assert c.ping().result["state"] == "GREETED"


# ---- bad input -------------------------------------------------------------------------


@pytest.fixture
def no_servers(monkeypatch):
    """Fail the test if anything tries to start or reach a server."""
    import railcosim.master.servers

    def refuse(*a, **k):
        raise AssertionError("a server was started or contacted")

    monkeypatch.setattr(railcosim.master.servers, "solver_endpoints", refuse)


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ('scheme = "gauss-seidel"', 'scheme = "gauss-seidel"\nspeed = 3',
         ":10: run.speed: unknown key"),
        ("macro_step = 1e-3", 'macro_step = "1 ms"', ":11: run.macro_step: must be a number in s"),
        ("[outputs]", "[outputz]", ":31: outputz: unknown section"),
        ("element_size = 0.6", "element_size = -0.6", ":23: soil.mesh.element_size"),
    ],
)
def test_malformed_scenario_names_key_and_line(tmp_path, no_servers, old, new, needle):
    bad = _variant(tmp_path, "bad", old, new)
    r = CliRunner().invoke(main, ["run", str(bad), "-o", str(tmp_path / "x.h5")])
    assert r.exit_code == 2, r.output
    assert f"{bad}{needle}" in r.output, r.output
    assert not (tmp_path / "x.h5").exists()


def test_bad_override_is_a_usage_error(tmp_path, no_servers):
    r = CliRunner().invoke(main, ["run", str(CI), "-H", "-1e-3", "-o", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and "run.macro_step: must be > 0 s" in r.output, r.output
    r = CliRunner().invoke(main, ["run", str(CI), "--vehicle", "localhost:5601"])
    assert r.exit_code == 2 and "endpoints.vehicle: must be 'tcp://host:port'" in r.output
    r = CliRunner().invoke(main, ["run", str(CI), "--heartbeat-timeout", "0"])
    assert r.exit_code == 2 and "endpoints.heartbeat_timeout: must be > 0 s" in r.output
    r = CliRunner().invoke(main, ["run", str(CI), "--spin-wait", "inf"])
    assert r.exit_code == 2 and "endpoints.spin_wait: must be in 0..0.1 s" in r.output
    from railcosim.railway.scenario import ScenarioError, load_scenario

    assert load_scenario(CI).with_overrides(heartbeat_timeout=9.0).endpoints.heartbeat_timeout \
        == 9.0
    assert load_scenario(CI).endpoints.spin_wait == 2e-3  # the protocol's default
    it = load_scenario(CI).with_overrides(iteration="aitken").iteration
    assert it is not None and it.acceleration == "aitken"
    assert load_scenario(CI).with_overrides(iteration="none").iteration is None
    r = CliRunner().invoke(main, ["run", str(CI), "--iteration", "newton"])
    assert r.exit_code == 2 and "'newton' is not one of" in r.output
    assert load_scenario(CI).with_overrides(spin_wait=0.0).endpoints.spin_wait == 0.0

    with pytest.raises(ScenarioError, match=r"soil\.integrator\.kind"):
        load_scenario(CI).with_overrides(soil_integrator="rk4")
    hht = load_scenario(CI).with_overrides(soil_integrator="hht")
    assert hht.soil.integrator.kind == "hht" and hht.soil_section["material"] == "soft"


def test_soil_solver_flag_is_checked_before_any_process_starts(tmp_path, no_servers,
                                                              monkeypatch):
    import railcosim.railway.runs as rc

    out = str(tmp_path / "x.h5")
    r = CliRunner().invoke(main, ["run", str(CI), "--soil-solver", "opensees", "--soil",
                                  "tcp://127.0.0.1:5602", "-o", out])
    assert r.exit_code == 2 and "drop one" in r.output and "127.0.0.1:5602" in r.output
    r = CliRunner().invoke(main, ["run", str(CI), "--soil-solver", "abaqus", "-o", out])
    assert r.exit_code == 2 and "'abaqus' is not one of" in r.output, r.output
    # An engine that is not installed: the error says what is missing and how to get it.
    monkeypatch.setitem(rc.SOIL_SOLVERS, "opensees",
                        ("examples.opensees_soil", "no_such_package_here", "pip install it"))
    r = CliRunner().invoke(main, ["run", str(CI), "--soil-solver", "opensees", "-o", out])
    assert r.exit_code == 2, r.output
    assert "needs the Python package 'no_such_package_here': pip install it" in r.output
    # A master installed without the checkout has no examples/ to serve.
    monkeypatch.setattr(rc, "CHECKOUT", tmp_path)
    assert "served from a checkout" in rc.soil_solver_unavailable("opensees")
    assert rc.soil_solver_unavailable("builtin") is None
    assert not (tmp_path / "x.h5").exists()


def test_study_passes_the_soil_solver_to_every_run_and_checks_it_first(tmp_path, no_servers):
    from railcosim.railway.scenario import load_scenario
    from railcosim.railway.study import _spec, plan_jobs

    sc = load_scenario(CI)
    cases = _spec(sc, ("x-t",), ("gauss-seidel",), (1e-3,), ("soft",))
    plan = plan_jobs(CI, cases, tmp_path, soil_solver="opensees",
                     monolithic_soils=("soft",))
    runs = [j for j in plan if "monolithic" not in j.name]
    assert runs and all(j.argv[-2:] == ("--soil-solver", "opensees") for j in runs)
    assert all("--soil-solver" not in j.argv for j in plan if "monolithic" in j.name)
    assert all("--soil-solver" not in j.argv for j in plan_jobs(CI, cases, tmp_path))
    sc_remote = tmp_path / "remote.toml"
    sc_remote.write_text(CI.read_text() + '\n[endpoints]\nsoil = "tcp://127.0.0.1:5602"\n')
    r = CliRunner().invoke(main, ["study", str(sc_remote), "--soil-solver", "opensees",
                                  "-d", str(tmp_path / "s")])
    assert r.exit_code == 2 and "drop one" in r.output, r.output
    assert not (tmp_path / "s").exists()


def test_study_passes_the_iteration_to_every_run_and_resumes_only_matching_files(
        tmp_path, no_servers, monkeypatch):
    from railcosim.railway import results_reader
    from railcosim.railway.scenario import load_scenario
    from railcosim.railway.study import _finished, _spec, plan_jobs

    sc = load_scenario(CI)
    cases = _spec(sc, ("x-t",), ("jacobi",), (1e-3,), ("soft",))
    plan = plan_jobs(CI, cases, tmp_path, iteration="iqn-ils", monolithic_soils=("soft",))
    runs = [j for j in plan if "monolithic" not in j.name]
    assert len(runs) == 2  # the case and the paper's reference it lacked
    assert all(j.argv[-2:] == ("--iteration", "iqn-ils") for j in runs)
    assert all("--iteration" not in j.argv for j in plan if "monolithic" in j.name)
    assert all("--iteration" not in j.argv for j in plan_jobs(CI, cases, tmp_path))

    # --resume keeps a finished file only if it was run with the study's iteration.
    case = cases[0]

    class Done:
        status, kind = "completed", "cosimulation"
        coupling, scheme, macro_step, soil = (case.coupling, case.scheme, case.macro_step,
                                              case.soil)

        def __init__(self, iteration):
            self.iteration = iteration

    path = tmp_path / f"{case.name}.h5"
    path.write_bytes(b"")
    for found, wanted, kept in [("none", "none", True), ("iqn-ils", "iqn-ils", True),
                                ("none", "iqn-ils", False), ("aitken", "iqn-ils", False)]:
        monkeypatch.setattr(results_reader, "read_results", lambda p, f=found: Done(f))
        assert _finished(path, cases, wanted) is kept, (found, wanted)

    r = CliRunner().invoke(main, ["study", str(CI), "--iteration", "newton"])
    assert r.exit_code == 2 and "--iteration" in r.output, r.output


def test_unreachable_endpoint_fails_within_seconds_naming_it(tmp_path):
    sc = _variant(tmp_path, "remote", "[outputs]",
                  "[endpoints]\nconnect_timeout = 2.0\n\n[outputs]")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    t0 = time.monotonic()
    r = CliRunner().invoke(main, ["run", str(sc), "--vehicle", address, "--soil",
                                  f"tcp://127.0.0.1:{_free_port()}", "-o",
                                  str(tmp_path / "x.h5")])
    elapsed = time.monotonic() - t0
    assert r.exit_code == 1, r.output
    assert "vehicle" in r.output and address in r.output and "unreachable" in r.output
    # The 2 s handshake deadline of [endpoints] plus the file set-up; nothing waits longer.
    assert elapsed < 2.0 + 3.0, elapsed
    assert read_results(tmp_path / "x.h5").status.startswith("failed: ")
    # --wait-for-servers bounds the wait for a server that never comes.
    t0 = time.monotonic()
    r = CliRunner().invoke(main, ["run", str(sc), "--vehicle", address, "--soil", address,
                                  "--wait-for-servers", "1", "-o", str(tmp_path / "y.h5")])
    assert r.exit_code == 1 and address in r.output, r.output
    assert time.monotonic() - t0 < 1.0 + 3.0


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_servers_and_leaves_a_readable_file(tmp_path, sig, status):
    """Ctrl-C and SIGTERM (docker stop, timeout) alike: the file closed "interrupted",
    both sessions finalized, the spawned servers stopped, exit 128 + signum."""
    path = tmp_path / "run.h5"
    proc = subprocess.Popen([*CLI, "run", str(CI), "-H", "1e-4", "-o", str(path),
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        kids: set[int] = set()
        rows = 0
        while time.monotonic() < deadline:  # running: both servers up, steps in the file
            kids = _children(proc.pid)
            if len(kids) >= 2 and path.exists():
                try:
                    with h5py.File(path, "r", locking=False) as f:
                        rows = f["time"].shape[0] if "time" in f else 0
                except OSError:  # mid-write
                    rows = 0
                if rows > 1:
                    break
            if proc.poll() is not None:
                break
            time.sleep(0.2)
        assert rows > 1, proc.stderr.read() if proc.poll() is not None else (kids, rows)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == status, err
    assert f"interrupted by {signal.Signals(sig).name} after " in err, err
    assert "vehicle (tcp://" in err and "soil (tcp://" in err and err.count(") finalized") == 2
    assert "the servers this run spawned (vehicle, soil) stopped" in err
    for pid in kids:
        assert not _alive(pid), f"server {pid} still running after {signal.Signals(sig).name}"
    res = read_results(path)
    assert res.status == "interrupted" and res.time.size >= rows
    assert res.summary["interrupted_by"] == signal.Signals(sig).name
    assert res.summary["steps"] == res.time.size - 1


def test_a_step_count_no_one_means_is_refused_at_once(tmp_path, no_servers):
    for args, match in ((["-H", "1e-12"], "2.4e+11 macro steps, over run.max_steps"),
                        (["-H", "1e-320"], "inf macro steps"),
                        (["--max-steps", "100"], "240 macro steps, over run.max_steps = 100")):
        t0 = time.monotonic()
        r = CliRunner().invoke(main, ["run", str(CI), *args, "-o", str(tmp_path / "x.h5")])
        assert r.exit_code == 2 and match in r.output, r.output
        assert "Traceback" not in r.output and time.monotonic() - t0 < 5.0
    assert not (tmp_path / "x.h5").exists()
    r = CliRunner().invoke(main, ["run", str(CI), "--max-steps", "0"])
    assert r.exit_code == 2 and "--max-steps" in r.output, r.output


def test_a_results_path_the_system_refuses_is_an_io_error(tmp_path, no_servers):
    (tmp_path / "file").write_text("a file, not a directory\n")
    r = CliRunner().invoke(main, ["run", str(CI), "-o", str(tmp_path / "file" / "x.h5")])
    assert r.exit_code == 1, r.output
    assert f"cannot write results file {tmp_path / 'file' / 'x.h5'}" in r.output
    assert (tmp_path / "file").read_text() == "a file, not a directory\n"


def test_run_refuses_an_existing_file_before_any_server_starts(tmp_path, no_servers):
    out = tmp_path / "x.h5"
    out.write_text("not a results file\n")
    r = CliRunner().invoke(main, ["run", str(CI), "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert f"{out} already exists: not overwritten" in r.output and "--overwrite" in r.output
    assert out.read_text() == "not a results file\n"
    from railcosim.railway.reference import monolithic_unavailable

    if monolithic_unavailable() is None:  # the reference beside it is a results file too
        (tmp_path / "y-monolithic.h5").write_text("kept\n")
        r = CliRunner().invoke(main, ["run", str(CI), "-o", str(tmp_path / "y.h5"),
                                      "--monolithic"])
        assert r.exit_code == 2 and "y-monolithic.h5 already exists" in r.output, r.output
        assert not (tmp_path / "y.h5").exists()  # nothing claimed is left behind


# ---- study -------------------------------------------------------------------------------


def _results_file(path: Path, case, status: str = "completed") -> None:
    """A results file that says it is ``case``'s run, with ``status``."""
    from railcosim.master.results import write_reference

    write_reference(path, kind="cosimulation", time=np.zeros(1), outputs={},
                    config={"coupling": case.coupling, "scheme": case.scheme,
                            "H": case.macro_step}, scenario={"soil": {"material": case.soil}})
    with h5py.File(path, "a") as f:
        f.attrs["status"] = status


def test_study_files_are_not_overwritten_unasked_and_resume_reruns_only_its_own(
        tmp_path, no_servers, monkeypatch):
    from railcosim.railway import study

    planned: list[list] = []
    monkeypatch.setattr(study, "_execute",
                        lambda plan, parallel, retries, steps=None: planned.append(plan) or {})
    monkeypatch.setattr(study, "_report", lambda *a, **k: None)
    args = ["study", str(CI), "--coupling", "x-t", "--scheme", "jacobi", "--scheme",
            "gauss-seidel", "-H", "1e-3", "--soil-preset", "soft", "--no-monolithic",
            "-d", str(tmp_path)]
    from railcosim.railway.scenario import load_scenario

    cases = {c.name: c for c in study._spec(load_scenario(CI), ("x-t",), ("jacobi",
             "gauss-seidel"), (1e-3,), ("soft",))}
    # The paper's reference (GS 1e-4) finished, GS 1e-3 interrupted, J 1e-3 no results file.
    done, cut, notes = (tmp_path / f"{n}.h5" for n in sorted(cases))
    _results_file(done, cases[done.stem])
    _results_file(cut, cases[cut.stem], status="interrupted")
    notes.write_text("somebody's notes\n")

    r = CliRunner().invoke(main, args)  # every file there is refused, before any run
    assert r.exit_code == 2 and not planned, r.output
    assert all(str(p) in r.output for p in (done, cut, notes)) and "--resume" in r.output
    r = CliRunner().invoke(main, [*args, "--resume"])  # not the notes, not even so
    assert r.exit_code == 2 and not planned, r.output
    assert str(notes) in r.output and str(cut) not in r.output

    notes.unlink()
    r = CliRunner().invoke(main, [*args, "--resume"])
    assert r.exit_code == 0, r.output
    assert f"kept 1 finished run(s): {done.stem}" in r.output
    todo = {j.name: j.argv for j in planned.pop()}
    assert set(todo) == {cut.stem, notes.stem}
    assert todo[cut.stem][-1] == "--overwrite"  # the interrupted run, run over its file
    assert "--overwrite" not in todo[notes.stem]  # a new file: created exclusively
    assert done.exists() and cut.exists()

    r = CliRunner().invoke(main, [*args, "--overwrite"])
    assert r.exit_code == 0, r.output
    todo = {j.name: j.argv for j in planned.pop()}
    assert set(todo) == set(cases)
    assert ["--overwrite" in todo[n] for n in sorted(cases)] == [True, True, False]


def test_sigterm_stops_the_study_and_every_run_closes_its_file(tmp_path):
    out = tmp_path / "study"
    tag = f"study-{os.getpid()}-{time.monotonic_ns()}"
    proc = subprocess.Popen([*CLI, "study", str(CI), "--coupling", "x-t", "--scheme",
                             "gauss-seidel", "-H", "1e-4", "--soil-preset", "soft",
                             "--no-monolithic", "--no-plot", "-j", "1", "-d", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RAILCOSIM_TEST_TAG": tag})
    path = out / "soft-x-t-gauss-seidel-H0.0001.h5"
    try:
        deadline = time.monotonic() + 120
        rows = 0
        while time.monotonic() < deadline and proc.poll() is None:
            if path.exists():
                try:
                    with h5py.File(path, "r", locking=False) as f:
                        rows = f["time"].shape[0] if "time" in f else 0
                except OSError:
                    rows = 0
                if rows > 1:
                    break
            time.sleep(0.2)
        assert rows > 1, proc.communicate()[1][-3000:] if proc.poll() is not None else rows
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM: every run stopped" in err
    log = (out / "soft-x-t-gauss-seidel-H0.0001.log").read_text()
    assert "interrupted by SIGTERM after " in log and log.count(") finalized") == 2, log
    res = read_results(path)
    assert res.status == "interrupted" and res.time.size >= rows
    needle = f"RAILCOSIM_TEST_TAG={tag}".encode()
    left = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and needle in (entry / "environ").read_bytes():
                left.append(entry.name)
        except OSError:
            continue
    assert not left, f"processes of the study left behind: {left}"


def test_study_runs_the_matrix_and_writes_the_table(tmp_path):
    short = _variant(tmp_path, "short", "t_end = 0.24", "t_end = 0.05")
    out = tmp_path / "study"
    from railcosim.railway.reference import monolithic_unavailable

    mono = monolithic_unavailable() is None
    r = CliRunner().invoke(main, ["study", str(short), "--coupling", "x-t", "--scheme",
                                  "gauss-seidel", "-H", "1e-3", "--soil-preset", "soft",
                                  "--monolithic" if mono else "--no-monolithic", "-d", str(out),
                                  "-j", "2"])
    assert r.exit_code == 0, r.output
    # The matrix (one run) plus the paper's reference GS X-T H = 1e-4 it lacked.
    with open(out / "study.csv") as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    byname = {row["name"]: row for row in rows}
    assert set(byname) == {"soft-x-t-gauss-seidel-H0.001", "soft-x-t-gauss-seidel-H0.0001"}
    ref, run = byname["soft-x-t-gauss-seidel-H0.0001"], byname["soft-x-t-gauss-seidel-H0.001"]
    assert float(ref["ppv_error_paper"]) == 0.0 and float(ref["vehicle_error_paper"]) == 0.0
    assert 0.0 < float(run["mid_velocity_error_paper"]) < 1.0
    assert run["stable"] == ref["stable"] == "yes"
    if mono:  # the soil's monolithic reference, on the study's finest grid (1e-4 s)
        m = read_results(out / "soft-monolithic.h5")
        assert m.kind == "monolithic" and m.soil == "soft" and m.macro_step == 1e-4
        assert m.receivers is not None and m.receivers.time.size > 0
        # First-order coupling error: the 1e-4 run is closer to it than the 1e-3 run.
        assert 0.0 < float(ref["mid_velocity_error_monolithic"]) < float(
            run["mid_velocity_error_monolithic"])
        assert 0.0 < float(ref["ppv_error_monolithic"]) < 0.05
    assert "soft-x-t-gauss-seidel-H0.001" in r.output and "study table" in r.output
    assert (out / "figures" / "fig10_ppv.png").exists()
    for name in byname:
        assert read_results(out / f"{name}.h5").status == "completed"


# ---- one meaning per option name ------------------------------------------------------------


def _visible_options() -> dict[str, list[tuple[str, object]]]:
    """Option name -> [(command, click.Option)] over every ``railcosim`` command."""
    import click
    from railcosim.railway.cli import COMMANDS, _load

    found: dict[str, list[tuple[str, object]]] = {}
    for name, target in COMMANDS.items():
        cmd = _load(name, target)
        for sub in cmd.commands.values() if isinstance(cmd, click.Group) else [cmd]:
            for p in sub.params:
                if isinstance(p, click.Option) and not p.hidden:
                    for opt in p.opts:
                        found.setdefault(opt, []).append((f"{name} {sub.name}", p))
    return found


def test_option_names_mean_one_thing_on_every_command():
    """``-o/--out`` is the file a command writes, ``-d/--out-dir`` the directory it writes
    into, ``--soil`` a soil server's endpoint, ``--soil-preset`` a soil material preset;
    an option shared by several commands takes the same choices on each."""
    import click

    found = _visible_options()
    for opt, uses in found.items():
        choices = {tuple(sorted(p.type.choices)) for _, p in uses
                   if isinstance(p.type, click.Choice)}
        assert len(choices) <= 1, (opt, [c for c, _ in uses], choices)
    for _, p in found["-o"]:
        assert "--out" in p.opts and isinstance(p.type, click.Path) and not p.type.dir_okay
    for _, p in found["--out"]:
        assert "-o" in p.opts
    for _, p in found["-d"] + found["--out-dir"]:
        assert {"-d", "--out-dir"} <= set(p.opts)
        assert isinstance(p.type, click.Path) and not p.type.file_okay
    for _, p in found["--soil"]:
        assert p.metavar == "ENDPOINT", p.opts
    presets = {tuple(sorted(p.type.choices)) for _, p in found["--soil-preset"]}
    assert presets == {("hard", "medium", "soft")}
    # the commands that write one file or a directory of them (others may join them)
    assert {"run", "oscillator", "monolithic", "ppv"} <= {c.split()[0] for c, _ in found["-o"]}
    assert {"study", "plot"} <= {c.split()[0] for c, _ in found["-d"]}
    assert {"run", "study", "monolithic"} <= {c.split()[0] for c, _ in found["--soil-preset"]}
    ppv_out = next(p for c, p in found["-o"] if c.startswith("ppv "))
    assert "--csv" in ppv_out.opts  # the older name of the same option


def test_a_planted_second_meaning_is_found(monkeypatch):
    """The check above fails when a command gives ``--soil`` another meaning again."""
    import click
    from railcosim.railway import monolithic_command as mc

    planted = click.Option(["--soil"], type=click.Choice(["soft", "medium", "hard"]))
    monkeypatch.setattr(mc.monolithic_command, "params",
                        [*mc.monolithic_command.params, planted])
    with pytest.raises(AssertionError):
        test_option_names_mean_one_thing_on_every_command()
