"""docker-compose.yml runs for real, one container per process, under podman-compose.

The image is built from a base image made offline (deploy/podman/base-image.sh: Debian's packages, no
registry) and the wheels of fleet and its dependencies (no package index inside the build). Needs root,
podman, runc, debootstrap and podman-compose (`.ci/run` installs them); elsewhere it skips with the reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.sim.replay import check
from fleet.sim.simulator import Simulation

pytestmark = pytest.mark.slow
BASE_IMAGE = "localhost/fleet-base:bookworm"
CONTAINERS_CONF = ROOT / "deploy" / "podman" / "containers.conf"
CONTEXT = ("pyproject.toml", "README.md", "Dockerfile", "docker-compose.yml", "fleet", "agents", "bus", "configs", "wheels")


def _missing() -> str:
    if os.geteuid() != 0:
        return "podman containers need root here (CI runs as root)"
    for tool in ("podman", "runc", "debootstrap"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (Debian packages podman, runc, debootstrap; .ci/run installs them)"
    if subprocess.run([sys.executable, "-m", "podman_compose", "--version"], capture_output=True).returncode != 0:
        return "podman-compose is not installed (pip install podman-compose)"
    return ""


@pytest.mark.parametrize("secured", [False, True], ids=["plain", "secured-tls"])
def test_docker_compose_runs_one_container_per_process_and_returns_by_itself(tmp_path: Path, secured: bool) -> None:
    missing = _missing()
    if missing:
        pytest.skip(missing)
    env = dict(os.environ, CONTAINERS_CONF=str(CONTAINERS_CONF), FLEET_BASE_IMAGE=BASE_IMAGE)
    base = subprocess.run([str(ROOT / "deploy" / "podman" / "base-image.sh"), BASE_IMAGE], capture_output=True, env=env, timeout=600)
    if base.returncode != 0:
        pytest.skip(f"no base image could be made here: {base.stderr.decode()[-500:]}")
    context = tmp_path / "fleetctx"
    context.mkdir()
    for name in CONTEXT:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, context / name, ignore=shutil.ignore_patterns("__pycache__", "*.whl"))
        else:
            shutil.copy2(source, context / name)
    # a shorter run of the same config (the compose file names the config, not its duration)
    config_path = context / "configs" / "triangle.toml"
    data = tomllib.loads(config_path.read_text())
    data["run"]["duration"] = 20.0
    config_path.write_text(dump_toml(data))
    wheels = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", str(context), "-w", str(context / "wheels")],
                            capture_output=True, timeout=600)
    assert wheels.returncode == 0, wheels.stderr.decode()[-2000:]
    if secured:  # fleet secrets for the router's service name over tls/, and a compose file mounting each its own
        for argv in (["secrets", str(context / "configs" / "triangle.toml"), "--hub", "tls/router:7447", "--out", str(context / "secrets")],
                     ["compose", "configs/triangle.toml", "--secrets", "secrets", "--out", "docker-compose.yml"]):
            made = subprocess.run([sys.executable, "-m", "fleet", *argv], cwd=context, capture_output=True, timeout=120)
            assert made.returncode == 0, made.stderr.decode()
    compose = [sys.executable, "-m", "podman_compose"]
    try:
        up = subprocess.run(compose + ["up", "--build"], cwd=context, capture_output=True, env=env, timeout=900)
        output = up.stdout.decode(errors="replace") + up.stderr.decode(errors="replace")
        assert up.returncode == 0, output[-4000:]
        # every container ended by itself, with 0: `up` returned because the run ended
        states = subprocess.run(["podman", "ps", "-a", "--filter", f"label=io.podman.compose.project={context.name}",
                                 "--format", "{{.Names}} {{.ExitCode}}"], capture_output=True, env=env, timeout=60)
        exits = dict(line.rsplit(" ", 1) for line in states.stdout.decode().split("\n") if line.strip())
        assert len(exits) == 7 and set(exits.values()) == {"0"}, exits
    finally:
        subprocess.run(compose + ["down"], cwd=context, capture_output=True, env=env, timeout=300)
    log = context / "data" / "run.mcap"
    run = load_run(log)
    assert (bool(run.secured) and all(run.secured.values())) == secured, run.secured
    rows = {r.name: r.final_formation_error for r in report(run)}
    config = parse_config(data)
    final = Simulation(config).run()
    sim = np.hypot(*(final.reference[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)
    for name, error in zip(config.graph.vehicles, sim.tolist()):
        assert abs(rows[name] - error) < 0.1, (name, rows, sim)
    assert all(r.max_deviation == 0.0 and r.checked > 100 for r in check(log))  # the log is complete and exact
