"""The railcosim command line: the group, lazy serve commands, the oscillator demo."""

from __future__ import annotations

import subprocess
import sys

import h5py
from click.testing import CliRunner
from railcosim.railway import cli


def test_group_lists_commands_and_serve_subcommands():
    r = CliRunner().invoke(cli.main, ["--help"])
    assert r.exit_code == 0, r.output
    for name in ("serve", "check", "oscillator"):
        assert name in r.output
    r = CliRunner().invoke(cli.main, ["serve", "--help"])
    assert r.exit_code == 0 and "oscillator" in r.output
    r = CliRunner().invoke(cli.main, ["serve", "oscillator", "--help"])
    assert r.exit_code == 0 and "--bind" in r.output and "--ready-file" in r.output


def test_broken_solver_package_does_not_break_the_cli(monkeypatch):
    monkeypatch.setitem(cli.SERVE_COMMANDS, "broken", "no_such_package.cli:serve_command")
    r = CliRunner().invoke(cli.main, ["serve", "--help"])
    assert r.exit_code == 0 and "broken" in r.output and "unavailable" in r.output
    r = CliRunner().invoke(cli.main, ["serve", "broken", "--bind", "tcp://*:1"])
    assert r.exit_code != 0
    assert "no_such_package" in r.output
    r = CliRunner().invoke(cli.main, ["serve", "oscillator", "--help"])
    assert r.exit_code == 0


def test_python_m_oscillator_server_help():
    out = subprocess.run(
        [sys.executable, "-m", "railcosim.oscillator_server", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "--bind" in out.stdout


def test_oscillator_demo_end_to_end(tmp_path):
    # The oscillator demo (the first main job; the README's is now the quick scenario,
    # tests/study/test_study_main_job.py): spawns both servers, co-simulates, prints the
    # error vs exact, writes HDF5.
    path = tmp_path / "demo.h5"
    r = CliRunner().invoke(
        cli.main,
        [
            "--log-level",
            "WARNING",
            "oscillator",
            "--t-end",
            "0.05",
            "-H",
            "1e-3",
            "--scheme",
            "jacobi",
            "--order",
            "2",
            "--coupling",
            "x-x",
            "-o",
            str(path),
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "max error vs exact" in r.output and "50 macro steps" in r.output
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "completed"
        assert f["time"].shape == (51,)


def test_oscillator_demo_rejects_bad_step(tmp_path):
    r = CliRunner().invoke(
        cli.main, ["oscillator", "--t-end", "0.05", "-H", "0.03", "-o", str(tmp_path / "x.h5")]
    )
    assert r.exit_code != 0
    assert "integer multiple" in r.output


def test_oscillator_default_names_differ_for_every_option_that_changes_the_run(
        tmp_path, monkeypatch):
    from railcosim.master.config import CosimConfig
    from railcosim.oscillator_server.params import OscillatorParams
    from railcosim.railway.oscillator_demo import default_path

    def name(params: OscillatorParams | None = None, **kw) -> str:
        cfg = CosimConfig(**{"t_end": 10.0, "H": 1e-3, "startup": "iterate", **kw})
        return default_path(cfg, params or OscillatorParams()).name

    assert name() == "oscillator-x-t-gauss-seidel-k0.h5"  # the defaults: the name it had
    names = {name(), name(H=5e-4), name(t_end=20.0), name(first="lower"), name(order=2),
             name(order=2, startup="reduced"), name(OscillatorParams(d1=1.0)),
             name(scheme="jacobi"), name(coupling="x-x")}
    assert len(names) == 9, names
    assert name(scheme="jacobi", first="lower") == "oscillator-x-t-jacobi-k0.h5"  # no effect
    # The command writes there, and refuses to write there again unasked.
    monkeypatch.chdir(tmp_path)
    args = ["--log-level", "WARNING", "oscillator", "--t-end", "0.05", "--no-progress"]
    assert CliRunner().invoke(cli.main, args).exit_code == 0
    path = tmp_path / "results" / "oscillator-x-t-gauss-seidel-k0-t0.05.h5"
    assert path.exists()
    r = CliRunner().invoke(cli.main, args)
    assert r.exit_code == 2 and f"{path.relative_to(tmp_path)} already exists" in r.output
    assert CliRunner().invoke(cli.main, [*args, "--overwrite"]).exit_code == 0
