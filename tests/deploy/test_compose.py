"""docker-compose.yml: valid for docker-compose v1, and every command it runs is real.

There is no Docker engine here. ``docker-compose config`` (when the binary
exists) proves the file is what compose v1 accepts and resolves the
``${VAR:-default}`` settings; then every command the services run — the
plain ones and the commented-out CURVE variants (``# CURVE command: [...]``)
— is invoked with the same arguments, only endpoints, key and results paths
replaced by local ones:

* ``serve vehicle`` / ``serve soil``: started for real (bound to an
  ephemeral loopback port instead of ``tcp://*:PORT``) and greeted;
* the master's ``railcosim wait ...``: run against those servers;
* the master's ``railcosim run ...``: parsed and validated by click without
  running the scenario (a real run of quick.toml takes minutes);
* the image's HEALTHCHECK command, with each server's ``RAILCOSIM_HEALTHCHECK``:
  run against those servers, and against a port where none listens;
* the master's entrypoint ``scripts/as_results_owner.sh``: run as root on
  directories made to look like the engine's fresh ``./results`` and others.

tests/deploy/test_image.py builds the image and runs the file for real.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from deploy_support import PY, new_tag, run_cli, spawn_all, tagged_env, wait_no_tagged_processes
from railcosim.protocol.client import SolverClient
from railcosim.protocol.security import CurveClient, generate_keys
from railcosim.protocol.testing import spawn_server
from railcosim.railway import cli

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
IMAGE_ENTRYPOINT = ["railcosim"]  # Dockerfile ENTRYPOINT
RESULTS_OWNER = "/opt/railcosim/scripts/as_results_owner.sh"  # the master's entrypoint
SERVERS = ("vehicle", "soil")


def interpolate(text: str, env: dict[str, str]) -> str:
    """compose's ``${VAR:-default}`` / ``${VAR}`` substitution (all this file uses)."""
    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}", lambda m: env.get(m[1]) or (m[2] or ""), text)


def compose_services(env: dict[str, str]) -> dict:
    return yaml.safe_load(interpolate(COMPOSE.read_text(), env))["services"]


def curve_lines(env: dict[str, str], key: str) -> dict[str, object]:
    """service -> the value of its ``# CURVE KEY: ...`` comment line."""
    out, service = {}, None
    for line in interpolate(COMPOSE.read_text(), env).splitlines():
        m = re.match(r"^  (\w+):\s*$", line)
        if m:
            service = m[1]
        m = re.match(rf"^\s*# CURVE ({key}: .*)$", line)
        if m:
            out[service] = yaml.safe_load(m[1])[key]
    return out


def curve_commands(env: dict[str, str]) -> dict[str, list[str]]:
    """service -> the command of its ``# CURVE command: [...]`` comment line."""
    return curve_lines(env, "command")  # type: ignore[return-value]


def railcosim_commands(entrypoint: list[str] | None, command: list[str]) -> list[list[str]]:
    """The railcosim argument lists a service runs (its shell script split on ``&&``)."""
    entrypoint = entrypoint or IMAGE_ENTRYPOINT
    if entrypoint == IMAGE_ENTRYPOINT:
        return [list(command)]
    if entrypoint[0] == RESULTS_OWNER:  # as_results_owner.sh UID COMMAND...
        entrypoint = entrypoint[2:]
    assert entrypoint == ["/bin/sh", "-c"], entrypoint
    out = []
    for part in " ".join(command).split("&&"):
        words = shlex.split(part)
        if words[0] == "exec":
            words = words[1:]
        assert words[0] == "railcosim", f"not a railcosim command: {part!r}"
        out.append(words[1:])
    return out


def commands(variant: str, env: dict[str, str] | None = None) -> dict[str, list[list[str]]]:
    env = {} if env is None else env
    services = compose_services(env)
    curve = curve_commands(env)
    assert set(services) == {"vehicle", "soil", "master"} and set(curve) == set(services)
    return {
        name: railcosim_commands(
            svc.get("entrypoint"), svc["command"] if variant == "plain" else curve[name]
        )
        for name, svc in services.items()
    }


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose not installed")
def test_docker_compose_v1_accepts_the_file_and_resolves_the_settings():
    env = {**os.environ, "VEHICLE_PORT": "7001", "SOIL_PORT": "7002", "SCENARIO": "s.toml",
           "HEARTBEAT_TIMEOUT": "7.5"}
    for e in (
        {k: v for k, v in os.environ.items()
         if k not in ("VEHICLE_PORT", "SOIL_PORT", "HEARTBEAT_TIMEOUT")},
        env,
    ):
        r = subprocess.run(
            ["docker-compose", "-f", str(COMPOSE), "config"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env=e,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        resolved = yaml.safe_load(r.stdout)["services"]
        ours = compose_services(e)
        for name in ("vehicle", "soil", "master"):  # our substitution is compose's
            assert resolved[name]["command"] == ours[name]["command"], name
    assert resolved["vehicle"]["command"][3] == "tcp://*:7001"
    assert "tcp://soil:7002" in resolved["master"]["command"][0]
    assert "run s.toml" in resolved["master"]["command"][0]
    assert "--heartbeat-timeout 7.5" in resolved["master"]["command"][0]
    assert resolved["soil"]["command"][-2:] == ["--heartbeat-timeout", "7.5"]
    assert resolved["master"]["volumes"][0].endswith(":/results:rw")


def test_defaults_master_waits_for_both_servers_then_runs_on_the_volume():
    for variant in ("plain", "curve"):
        cmds = commands(variant)
        assert cmds["vehicle"][0][:4] == ["serve", "vehicle", "--bind", "tcp://*:5601"]
        assert cmds["soil"][0][:4] == ["serve", "soil", "--bind", "tcp://*:5602"]
        (wait, run) = cmds["master"]
        assert wait[:3] == ["wait", "vehicle=tcp://vehicle:5601", "soil=tcp://soil:5602"]
        assert run[:2] == ["run", "scenarios/quick.toml"]
        assert run[run.index("--out") + 1].startswith("/results/")
        # One heartbeat timeout on all three ends (the link's is set by both).
        for args in (cmds["vehicle"][0], cmds["soil"][0], run):
            assert args[args.index("--heartbeat-timeout") + 1] == "2.0"
        assert (ROOT / run[1]).is_file()  # the default scenario exists in the image's tree


def test_only_the_plain_servers_take_the_risk_of_an_exposed_bind_and_say_so():
    # A server bound beyond loopback without CURVE must be told that this is meant
    # (--insecure); the CURVE commands need no such flag.
    for variant, flagged in (("plain", True), ("curve", False)):
        for name in SERVERS:
            (args,) = commands(variant)[name]
            assert args[3].startswith("tcp://*:")
            assert ("--insecure" in args) is flagged, (variant, name, args)
            assert ("--curve-secret-key" in args) is not flagged
    (args,) = commands("plain")["vehicle"]
    refused = [a for a in args if a != "--insecure"]
    r = CliRunner().invoke(cli.main, refused)
    assert r.exit_code == 2 and "without CURVE" in r.output, r.output


# ---- invoking the commands, endpoints and paths made local ------------------------------


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    """The ./keys layout the compose comments describe."""
    root = tmp_path_factory.mktemp("keys")
    for name in ("vehicle", "soil", "master"):
        generate_keys(name, root / name)
    (root / "clients").mkdir()
    shutil.copy(root / "master" / "master.key", root / "clients")
    return root


def localize(args: list[str], keys: Path, endpoints: dict[str, str], out: Path) -> list[str]:
    """Container paths and endpoints -> this machine's (nothing else changes)."""
    res = []
    for a in args:
        a = a.replace("/keys/", f"{keys}/").replace("/results/", f"{out}/")
        for name, ep in endpoints.items():
            a = re.sub(rf"tcp://{name}:\d+", ep, a)
        res.append(a)
    if res[:1] == ["run"]:
        res[1] = str(ROOT / res[1])
    return res


def _without_bind(args: list[str]) -> list[str]:
    i = args.index("--bind")
    assert args[i + 1].startswith("tcp://*:")  # all interfaces, inside the container
    return args[:i] + args[i + 2 :]


@pytest.fixture(scope="module")
def compose_servers(keys, tmp_path_factory):
    """Both server commands of both variants, started for real: (variant, name) -> endpoint."""
    tag = new_tag()
    starts, names = [], []
    for variant in ("plain", "curve"):
        for name in SERVERS:
            (args,) = commands(variant)[name]
            args = localize(_without_bind(args), keys, {}, tmp_path_factory.mktemp("out"))
            sec = None
            if variant == "curve":
                sec = CurveClient(keys / "master/master.key_secret", keys / f"{name}/{name}.key")
            argv = [PY, "-c",
                    "import sys; from railcosim.railway.cli import main; sys.exit(main())",
                    *args]
            starts.append(spawn_server(argv, timeout=120, env=tagged_env(tag), security=sec))
            names.append((variant, name))
    with contextlib.ExitStack() as stack:
        started = spawn_all(stack, starts)
        yield {key: ep for key, (ep, _) in zip(names, started, strict=True)}
    assert wait_no_tagged_processes(tag) == []


@pytest.mark.parametrize("variant", ["plain", "curve"])
@pytest.mark.parametrize("name", SERVERS)
def test_server_command_starts_and_serves(compose_servers, keys, variant, name):
    ep = compose_servers[(variant, name)]
    sec = None
    if variant == "curve":
        sec = CurveClient(keys / "master/master.key_secret", keys / f"{name}/{name}.key")
    with SolverClient(ep, name, security=sec) as c:
        assert c.hello().result["capabilities"]["name"] == name


@pytest.mark.parametrize("variant", ["plain", "curve"])
def test_master_wait_command_sees_both_servers(compose_servers, keys, tmp_path, variant):
    wait, _ = commands(variant)["master"]
    eps = {name: compose_servers[(variant, name)] for name in SERVERS}
    tag = new_tag()
    r = run_cli(localize(wait, keys, eps, tmp_path), tag=tag, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "all 2 server(s) ready" in r.stdout
    assert wait_no_tagged_processes(tag) == []


@pytest.mark.parametrize("variant", ["plain", "curve"])
@pytest.mark.parametrize("flags", ["", "--overwrite"])
def test_master_run_command_is_valid(keys, tmp_path, variant, flags):
    _, run = commands(variant, {"RUN_FLAGS": flags})["master"]
    assert ("--overwrite" in run) == bool(flags)  # RUN_FLAGS reaches the run
    args = localize(run, keys, {n: f"tcp://127.0.0.1:{5601 + i}" for i, n in enumerate(SERVERS)},
                    tmp_path)  # fmt: skip
    ctx = cli.main.make_context("railcosim", list(args))
    cmd = cli.main.get_command(ctx, "run")
    assert cmd is not None and "unavailable" not in (cmd.help or ""), "no 'railcosim run'"
    # Parse and validate every argument and option (types, files), without running.
    cmd.make_context("run", args[1:], parent=ctx)


def test_the_master_alone_ends_the_run():
    # `up --exit-code-from master` stops every container when the first one exits: a server
    # that left at the end of its session cut the master's summary short. The servers
    # serve until stopped, and nothing on the network may stop them.
    for variant in ("plain", "curve"):
        for name in SERVERS:
            (args,) = commands(variant)[name]
            assert "--exit-after-session" not in args, (variant, name)
            assert "--allow-remote-shutdown" not in args, (variant, name)
    master = compose_services({})["master"]
    assert master["entrypoint"][:2] == [RESULTS_OWNER, "1000"]  # RAILCOSIM_UID's default
    assert master["healthcheck"] == {"disable": True}
    assert (ROOT / "scripts" / Path(RESULTS_OWNER).name).stat().st_mode & 0o111


# ---- the image's HEALTHCHECK -------------------------------------------------------------


def healthcheck_script() -> str:
    """The shell command of the Dockerfile's ``HEALTHCHECK ... CMD <command>``."""
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    (line,) = [ln for ln in text.splitlines() if ln.startswith("HEALTHCHECK ")]
    return line.split(" CMD ", 1)[1].strip()


def healthcheck_values(variant: str, env: dict[str, str] | None = None) -> dict[str, str]:
    env = {} if env is None else env
    if variant == "curve":
        return curve_lines(env, "RAILCOSIM_HEALTHCHECK")  # type: ignore[return-value]
    services = compose_services(env)
    return {name: services[name]["environment"]["RAILCOSIM_HEALTHCHECK"] for name in SERVERS}


def run_healthcheck(value: str, keys: Path, endpoint: str, tag: str) -> subprocess.CompletedProcess:
    value = re.sub(r"tcp://127\.0\.0\.1:\d+", endpoint, value.replace("/keys/", f"{keys}/"))
    env = {**tagged_env(tag), "RAILCOSIM_HEALTHCHECK": value,
           "PATH": f"{Path(PY).parent}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run(["/bin/sh", "-c", healthcheck_script()], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_each_server_health_check_greets_its_own_port():
    env = {"VEHICLE_PORT": "7001", "SOIL_PORT": "7002"}
    for variant in ("plain", "curve"):
        values, cmds = healthcheck_values(variant, env), commands(variant, env)
        for name in SERVERS:
            (args,) = cmds[name]
            port = args[args.index("--bind") + 1].rsplit(":", 1)[1]
            assert values[name].split()[0] == f"{name}=tcp://127.0.0.1:{port}", (variant, name)
            assert ("--curve-secret-key" in values[name]) is (variant == "curve")
    assert "railcosim wait $RAILCOSIM_HEALTHCHECK" in healthcheck_script()


@pytest.mark.parametrize("variant", ["plain", "curve"])
@pytest.mark.parametrize("name", SERVERS)
def test_health_check_passes_on_a_live_server(compose_servers, keys, variant, name):
    tag = new_tag()
    r = run_healthcheck(healthcheck_values(variant)[name], keys, compose_servers[(variant, name)],
                        tag)
    assert r.returncode == 0, r.stderr
    assert wait_no_tagged_processes(tag) == []


def test_health_check_fails_where_no_server_answers(keys):
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        free = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    script = healthcheck_script().replace("--timeout 15", "--timeout 1")
    assert script != healthcheck_script()  # the check's own deadline, shortened here only
    env = {**os.environ, "RAILCOSIM_HEALTHCHECK": f"vehicle={free}",
           "PATH": f"{Path(PY).parent}{os.pathsep}{os.environ['PATH']}"}
    r = subprocess.run(["/bin/sh", "-c", script], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "vehicle" in r.stderr and "not ready" in r.stderr


# ---- the master's entrypoint: ./results ready for RAILCOSIM_UID --------------------------

UID = 1000  # RAILCOSIM_UID's default


def results_owner(directory: Path, *command: str, uid: str = str(UID)):
    return subprocess.run(
        [str(ROOT / "scripts" / Path(RESULTS_OWNER).name), uid, *command],
        env={**os.environ, "AS_RESULTS_OWNER_DIR": str(directory)},
        capture_output=True, text=True, timeout=60,
    )


@pytest.fixture
def results_root():
    """A directory every uid may traverse (pytest's tmp_path is root's, mode 700)."""
    root = Path(tempfile.mkdtemp(prefix="railcosim-results-"))
    root.chmod(0o755)
    yield root
    shutil.rmtree(root)


needs_root = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                                reason="needs root and setpriv (util-linux)")


@needs_root
def test_a_results_directory_the_engine_just_made_is_given_to_the_uid(results_root):
    fresh = results_root / "results"
    fresh.mkdir()  # what the engine does for a missing ./results: root's, empty
    r = results_owner(fresh, "sh", "-c", 'id -u; id -g; id -G; touch "$AS_RESULTS_OWNER_DIR/x.h5"')
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(UID)] * 3  # uid, gid, and no other group (root's dropped)
    assert fresh.stat().st_uid == UID and (fresh / "x.h5").stat().st_uid == UID


@needs_root
def test_a_results_directory_the_uid_cannot_write_is_refused_and_kept(results_root):
    used = results_root / "results"
    used.mkdir()
    (used / "old.h5").write_text("someone's")  # root's, not empty: not the engine's fresh one
    r = results_owner(used, "sh", "-c", "echo ran")
    assert r.returncode == 2 and "ran" not in r.stdout
    assert f"{used} (./results on the host) is not writable by uid {UID}" in r.stderr
    assert used.stat().st_uid == 0  # left as it was


@needs_root
def test_a_results_directory_the_uid_owns_is_used_as_it_is(results_root):
    own = results_root / "results"
    own.mkdir()
    (own / "earlier.h5").write_text("")
    os.chown(own, UID, UID)
    r = results_owner(own, "sh", "-c", 'id -u; touch "$AS_RESULTS_OWNER_DIR/new.h5"')
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(UID)]


def test_results_owner_refuses_bad_arguments(results_root):
    r = results_owner(results_root, "true", uid="me")
    assert r.returncode == 2 and "UID must be a number, got 'me' (RAILCOSIM_UID)" in r.stderr
    r = results_owner(results_root / "absent", "true")
    assert r.returncode == 2 and f"{results_root / 'absent'} is not a directory" in r.stderr
    r = subprocess.run([str(ROOT / "scripts" / Path(RESULTS_OWNER).name), "1000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "usage: as_results_owner.sh UID COMMAND" in r.stderr
