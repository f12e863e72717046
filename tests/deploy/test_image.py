"""The container image built and docker-compose.yml run for real, on podman.

``docker-compose`` (v1) talks to ``podman system service`` through
``DOCKER_HOST``, as it would to a Docker engine: the fixture starts the service
on a socket of its own and stops it afterwards. The image is built from the
local base that ``scripts/build_base_image.sh`` makes from Debian packages
(no registry needed), or from ``RAILCOSIM_IMAGE_BASE``, another base present
locally (``python:3.11-slim``, pulled where a registry is reachable); the tests
skip, saying why, without podman, docker-compose or that base.

Then ``docker-compose up --exit-code-from master`` runs the CI scenario, with
the results directory not yet on the host, and the test checks what a user
sees: exit status 0, the master's summary, a complete results file (status
"completed", 240 macro steps), servers that were stopped after the master
exited (not before) and exited 0, health checks that pass on both servers,
numba kernels that no container compiled (they came compiled with the image), and
the image alone running the scenario, HHT soil on PARDISO, with servers of its own.

Everything the test makes is removed: its compose project (containers,
network), the image tag it built (never the base), the results directory and
the podman service. ``.ci/run`` installs podman and builds the base where it can.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import pytest
from deploy_support import check_results

ROOT = Path(__file__).resolve().parents[2]
BASE = os.environ.get("RAILCOSIM_IMAGE_BASE", "localhost/railcosim-base:bookworm")
NUMBA_CACHE_DIR = "/var/cache/railcosim/numba"  # Dockerfile ENV
BUILD_TIMEOUT = 1200  # s: a first build downloads the dependencies (MKL: hundreds of MB)
RUN_TIMEOUT = 600  # s: the CI scenario runs in about a minute on two cores

pytestmark = pytest.mark.container


def _missing() -> str | None:
    for tool in ("podman", "docker-compose"):
        if shutil.which(tool) is None:
            return f"{tool} not installed"
    info = subprocess.run(["podman", "info"], capture_output=True, text=True, timeout=120)
    if info.returncode != 0:
        return f"podman does not work here: {info.stderr.strip()[-300:]}"
    exists = subprocess.run(["podman", "image", "exists", BASE], timeout=60)
    if exists.returncode != 0:
        return f"base image {BASE} not present (scripts/build_base_image.sh makes it)"
    return None


@pytest.fixture(scope="module")
def docker_host(tmp_path_factory):
    """``podman system service`` on a socket of its own: the DOCKER_HOST compose talks to."""
    why = _missing()
    if why is not None:
        pytest.skip(why)
    sock = tmp_path_factory.mktemp("podman") / "podman.sock"
    service = subprocess.Popen(
        ["podman", "system", "service", "--time=0", f"unix://{sock}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while not sock.exists():
            assert service.poll() is None, service.stderr.read().decode()
            assert time.monotonic() < deadline, "podman system service did not create its socket"
            time.sleep(0.1)
        yield f"unix://{sock}"
    finally:
        service.terminate()
        try:
            service.wait(timeout=30)
        except subprocess.TimeoutExpired:
            service.kill()
            service.wait()


def podman(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(["podman", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def deployment(docker_host, tmp_path_factory):
    """The project built and run: (compose's output, its exit status, environment, project)."""
    name = f"railcosim-test-{uuid.uuid4().hex[:10]}"
    results = tmp_path_factory.mktemp("host") / "results"  # does not exist: the engine makes it
    env = {
        **os.environ,
        "DOCKER_HOST": docker_host,
        "COMPOSE_PROJECT_NAME": name,
        "BASE_IMAGE": BASE,
        "IMAGE": f"localhost/{name}:latest",
        "SCENARIO": "scenarios/ci.toml",
        "RESULTS": "ci.h5",
        "RESULTS_DIR": str(results),
        "HEARTBEAT_TIMEOUT": "10",  # two cores shared with whatever else runs
    }
    compose = ["docker-compose", "-f", str(ROOT / "docker-compose.yml")]

    def run(*args: str, timeout: float) -> subprocess.CompletedProcess:
        return subprocess.run([*compose, *args], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=timeout)

    before = leftovers()
    try:
        t0 = time.monotonic()
        # One build: the three services share the image (built three times, the second and
        # third from the first's layers, by a plain `docker-compose build`).
        built = run("build", "vehicle", timeout=BUILD_TIMEOUT)
        assert built.returncode == 0, built.stdout[-6000:] + built.stderr[-2000:]
        t1 = time.monotonic()
        # Both servers first, to see them healthy; `up` then attaches to them.
        started = run("up", "-d", "vehicle", "soil", timeout=RUN_TIMEOUT)
        assert started.returncode == 0, started.stderr[-4000:]
        health = {svc: healthcheck(f"{name}_{svc}_1") for svc in ("vehicle", "soil")}
        t2 = time.monotonic()
        up = run("up", "--no-color", "--exit-code-from", "master", timeout=RUN_TIMEOUT)
        t3 = time.monotonic()
        print(f"docker-compose build {t1 - t0:.1f} s, up {t3 - t2:.1f} s")
        yield {"up": up, "env": env, "name": name, "results": results, "health": health}
    finally:
        run("down", "--rmi", "all", "--volumes", "--timeout", "5", timeout=RUN_TIMEOUT)
        remove_leftovers(before)
        shutil.rmtree(results, ignore_errors=True)


def leftovers() -> dict[str, set[str]]:
    """What a build and a run leave besides the project: working containers of failed build
    steps (podman keeps them), images no tag names any more, and the anonymous volumes of
    the image's VOLUME, which `down --volumes` leaves on podman."""
    ctrs = podman("ps", "--all", "--external", "--quiet", "--no-trunc")
    imgs = podman("images", "--quiet", "--no-trunc", "--filter", "dangling=true")
    vols = podman("volume", "ls", "--quiet")
    return {"containers": set(ctrs.stdout.split()), "images": set(imgs.stdout.split()),
            "volumes": set(vols.stdout.split())}


def remove_leftovers(before: dict[str, set[str]]) -> None:
    """Remove those that appeared while the test ran (never what was there before it)."""
    made = leftovers()["containers"] - before["containers"]
    if made:
        podman("rm", "--force", *made)
    now = leftovers()  # after the containers: the images and volumes they held
    for kind, remove in (("images", ("rmi",)), ("volumes", ("volume", "rm"))):
        made = now[kind] - before[kind]
        if made:
            podman(*remove, *made)


def healthcheck(container: str, timeout: float = 120) -> str:
    """Run the image's HEALTHCHECK in ``container`` until it passes; what it last said."""
    deadline = time.monotonic() + timeout
    while True:
        r = podman("healthcheck", "run", container, timeout=timeout)
        said = (r.stdout + r.stderr).strip()
        if r.returncode == 0 or time.monotonic() > deadline:
            return said if r.returncode != 0 else "healthy"
        time.sleep(1)


def test_up_ends_with_the_master_exit_status_and_its_summary(deployment):
    up = deployment["up"]
    assert up.returncode == 0, up.stdout[-4000:] + up.stderr[-4000:]
    master = [ln.split("|", 1)[1] for ln in up.stdout.splitlines()
              if ln.split("|", 1)[0].strip().startswith("master")]
    text = "\n".join(master)
    assert "all 2 server(s) ready" in text, up.stdout[-4000:]
    assert "ci: completed (240/240 macro steps)" in text, up.stdout[-4000:]
    # The summary's last lines too: the master was not stopped while it printed them.
    assert "PPV vs distance" in text and "results: /results/ci.h5" in text, up.stdout[-4000:]


def test_results_file_is_complete(deployment):
    path = deployment["results"] / "ci.h5"
    check_results(path, 240, status="completed")
    assert path.stat().st_uid == 1000  # RAILCOSIM_UID's default, not root


def test_servers_were_stopped_after_the_master_exited_and_exited_cleanly(deployment):
    name = deployment["name"]
    states = {}
    for svc in ("vehicle", "soil", "master"):
        r = podman("inspect", "--format",
                   "{{.State.Status}} {{.State.ExitCode}} {{.State.FinishedAt.UnixNano}}",
                   f"{name}_{svc}_1")
        assert r.returncode == 0, r.stderr
        status, code, finished = r.stdout.split()
        states[svc] = (status, int(code), int(finished))
    assert all(s[:2] == ("exited", 0) for s in states.values()), states
    for svc in ("vehicle", "soil"):
        log = podman("logs", f"{name}_{svc}_1")
        said = log.stdout + log.stderr
        assert "signal 15: stopping" in said, (svc, said[-2000:])  # compose's SIGTERM
        assert "exiting (on_session_end='exit')" not in said, svc  # no exit of its own
        assert states[svc][2] > states["master"][2], states


def test_both_servers_were_healthy(deployment):
    assert deployment["health"] == {"vehicle": "healthy", "soil": "healthy"}


def test_no_container_compiled_the_numba_kernels(deployment):
    # A kernel compiled at run time is written to NUMBA_CACHE_DIR, in the container's own
    # layer: the build's warm-up left every kernel the CI scenario uses in the image.
    name = deployment["name"]
    listed = podman("run", "--rm", "--entrypoint", "ls", deployment["env"]["IMAGE"],
                    "-R", NUMBA_CACHE_DIR)
    assert listed.stdout.count(".nbc") >= 10, listed.stdout + listed.stderr  # in the image
    for svc in ("vehicle", "soil"):
        diff = podman("diff", f"{name}_{svc}_1")
        assert diff.returncode == 0, diff.stderr
        assert [ln for ln in diff.stdout.splitlines() if NUMBA_CACHE_DIR in ln] == [], svc


def test_the_image_alone_runs_the_hht_soil_on_pardiso_with_servers_it_spawns(deployment):
    # No --vehicle/--soil: the master spawns both servers in its own container
    # (python -m railcosim.<server>, from the image's working directory). The HHT soil
    # factorises with PARDISO (the soil extra), and its kernels came with the image too.
    image, ctr = deployment["env"]["IMAGE"], f"{deployment['name']}-alone"
    extras = podman("run", "--rm", "--entrypoint", "python", image, "-c",
                    "from railcosim.soil_server.linear_solver import pardiso_available; "
                    "import matplotlib, meshio; print(pardiso_available())")
    assert extras.stdout.split() == ["True"], extras.stderr[-3000:]
    try:
        r = podman("run", "--name", ctr, image, "run", "scenarios/ci.toml",
                   "--soil-integrator", "hht", "--out", "/tmp/ci.h5", "--no-progress",
                   timeout=RUN_TIMEOUT)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert "ci: completed (240/240 macro steps)" in r.stdout, r.stdout[-3000:]
        diff = podman("diff", ctr)
        assert [ln for ln in diff.stdout.splitlines() if NUMBA_CACHE_DIR in ln] == []
    finally:
        podman("rm", "--force", "--volumes", ctr)
