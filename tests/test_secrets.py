"""`fleet secrets`: credentials and a default-deny access-control list from the graph, against a real router.

The router is a real `fleet router --secrets` process; the clients are real Zenoh sessions with the
generated files. A session's own puts reach its own subscribers without the router, so every check of
what crosses the router uses separate sessions.
"""

from __future__ import annotations

import json
import stat
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import CONFIGS, ROOT
from e2e import fleet_argv, free_port, launched, run_marker, wait_for
from typer.testing import CliRunner

from bus.base import BusError
from bus.settings import from_secrets
from fleet.analysis import load_run, report
from fleet.cli import app
from fleet.config import load_config, with_duration
from fleet.deploy.secrets import Rights, denials, load, processes, rights
from fleet.sim.simulator import Simulation

TRIANGLE = CONFIGS / "triangle.toml"


def _secrets(tmp_path: Path, scheme: str = "tcp") -> tuple[Path, str]:
    hub = f"{scheme}/127.0.0.1:{free_port()}"
    folder = tmp_path / "secrets"
    result = CliRunner().invoke(app, ["secrets", str(TRIANGLE), "--hub", hub, "--out", str(folder)])
    assert result.exit_code == 0, result.output
    return folder, hub


def test_secrets_are_private_random_and_never_printed(tmp_path: Path) -> None:
    folder, hub = _secrets(tmp_path, "tls")
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(p.name for p in folder.iterdir())
    names = processes(load_config(TRIANGLE))
    assert files == sorted([f"{n}.json5" for n in names] + ["router.json5", "users.txt", "ca.pem", "router-key.pem", "router-cert.pem"])
    assert all(stat.S_IMODE((folder / f).stat().st_mode) == 0o600 for f in files)
    users = dict(line.split(":", 1) for line in (folder / "users.txt").read_text().splitlines())
    assert set(users) == set(names) and len(set(users.values())) == len(names)  # one random password each
    assert all(len(p) >= 24 for p in users.values())
    again = CliRunner().invoke(app, ["secrets", str(TRIANGLE), "--hub", hub, "--out", str(tmp_path / "other")])
    assert not any(password in again.output for password in users.values())  # never printed
    other = dict(line.split(":", 1) for line in (tmp_path / "other" / "users.txt").read_text().splitlines())
    assert set(other.values()).isdisjoint(users.values())
    client = load(folder, "v2")
    assert client["mode"] == "client" and client["connect"]["endpoints"] == [hub]
    assert client["transport"]["auth"]["usrpwd"] == {"user": "v2", "password": users["v2"]}
    assert Path(client["transport"]["link"]["tls"]["root_ca_certificate"]).is_absolute()


def test_secrets_are_never_replaced_without_force_and_stay_out_of_git(tmp_path: Path) -> None:
    folder, hub = _secrets(tmp_path)
    before = (folder / "users.txt").read_bytes()
    refused = CliRunner().invoke(app, ["secrets", str(TRIANGLE), "--hub", hub, "--out", str(folder)])
    assert refused.exit_code == 2 and "refusing to replace them (--force" in " ".join(refused.output.split())
    assert (folder / "users.txt").read_bytes() == before
    forced = CliRunner().invoke(app, ["secrets", str(TRIANGLE), "--hub", hub, "--out", str(folder), "--force"])
    assert forced.exit_code == 0 and (folder / "users.txt").read_bytes() != before
    ignored = subprocess.run(["git", "check-ignore", "-q", "secrets/users.txt"], cwd=Path(__file__).parent.parent)
    assert ignored.returncode == 0  # git add . does not commit a checkout's secrets/


def test_the_list_is_default_deny_and_follows_the_graph() -> None:
    config = load_config(TRIANGLE)
    router_rights = rights(config)
    v3 = router_rights["v3"]
    assert v3.put == ("fleet/triangle/v3/**",)
    assert set(v3.hear) == {"fleet/triangle/world/v3/pose", "fleet/triangle/world/heartbeat"} | {
        f"fleet/triangle/{lead}/{kind}" for lead in ("v1", "v2") for kind in ("pose", "refvel", "heartbeat")}
    assert router_rights["v2"].hear == ("fleet/triangle/world/v2/pose", "fleet/triangle/world/heartbeat", "fleet/triangle/r/pose",
                                        "fleet/triangle/r/refvel", "fleet/triangle/r/heartbeat")
    assert router_rights["recorder"].put == ("fleet/triangle/recorder/heartbeat",)
    assert router_rights["foxglove"] == Rights(hear=("fleet/triangle/**",))  # the live view: hears, never puts


def test_denials_are_read_from_the_routers_log_and_evaluations_are_not_counted() -> None:
    lines = (ROOT / "tests" / "data" / "acl_trace.log").read_text().splitlines()
    # a real trace: v2 subscribed to v1's cmd (the router evaluated every kind of message for the cache), then
    # put three forged poses as v1: only those three are denied messages
    assert denials(lines) == {("v2", "Put", "fleet/triangle/v1/pose"): 3}


@pytest.fixture(params=["tcp", "tls"])
def secured_router(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Path, str, subprocess.Popen[bytes]]]:
    folder, hub = _secrets(tmp_path, request.param)
    with launched(fleet_argv("router", "--secrets", str(folder)), hub) as router:
        assert router.stdout is not None
        seen = []
        for _ in range(500):  # it says where it listens once it does, after the access control's own lines
            line = router.stdout.readline().decode(errors="replace")
            seen.append(line)
            if "zenoh router listening on" in line or not line:
                break
        assert "zenoh router listening on" in seen[-1], seen[-5:]
        captured: list[bytes] = [line.encode() for line in seen]

        def drain() -> None:  # keep its pipe drained, and what it logs for the test to read
            for line in iter(router.stdout.readline, b""):  # type: ignore[union-attr]
                captured.append(line)

        threading.Thread(target=drain, daemon=True).start()
        yield folder, hub, router, captured


def _session(folder: Path, name: str):  # -> ZenohBus
    from bus.zenoh_bus import ZenohBus

    return ZenohBus(from_secrets(load(folder, name)))


@pytest.mark.slow
def test_a_router_with_the_list_enforces_the_graph(secured_router) -> None:
    from bus.zenoh_bus import ZenohBus

    folder, hub, router, router_log = secured_router
    anonymous = json.loads(json.dumps(load(folder, "v2")))
    anonymous["transport"]["auth"] = {}
    wrong = json.loads(json.dumps(load(folder, "v2")))
    wrong["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    for refused in (anonymous, wrong):
        refused["connect"]["timeout_ms"] = 2000
        with pytest.raises(BusError, match="cannot reach"):
            ZenohBus(from_secrets(refused))
    sessions = {name: _session(folder, name) for name in ("r", "v1", "v2", "v3", "world", "recorder")}
    heard: dict[str, list[tuple[str, bytes]]] = {}
    lock = threading.Lock()

    def listen(who: str, key: str) -> None:
        def on(k: str, p: bytes) -> None:
            with lock:
                heard.setdefault(who, []).append((k, p))
        sessions[who].subscribe(key, on)

    try:
        listen("v2", "fleet/triangle/r/pose")  # its leader: allowed
        listen("v2", "fleet/triangle/v1/cmd")  # not for it
        listen("v2", "fleet/triangle/v1/pose")  # a non-leader's pose
        listen("v3", "fleet/triangle/v1/pose")  # v1 leads v3: the control
        listen("world", "fleet/triangle/*/cmd")  # the control for cmd, as the world subscribes
        listen("recorder", "fleet/triangle/**")

        def sent_all() -> bool:
            sessions["r"].publish("fleet/triangle/r/pose", b"r")
            sessions["v1"].publish("fleet/triangle/v1/cmd", b"v1-cmd")
            sessions["v1"].publish("fleet/triangle/v1/pose", b"v1")
            sessions["v2"].publish("fleet/triangle/v1/pose", b"forged")  # v2 posing as v1
            with lock:
                got = {who: {p for _k, p in items} for who, items in heard.items()}
            return {b"r"} <= got.get("v2", set()) and b"v1" in got.get("v3", set()) and b"v1-cmd" in got.get("world", set()) \
                and sum(p == b"v1" for _k, p in heard.get("recorder", [])) >= 20
        assert wait_for(sent_all, timeout=30, poll=0.05)
        with lock:
            got = {who: [p for _k, p in items] for who, items in heard.items()}
        assert set(got["v2"]) <= {b"r", b"forged"}  # its leader, and its own puts (delivered locally): never v1's
        assert b"forged" not in got["v3"] and b"forged" not in got["recorder"]  # nothing of the forger crossed
        assert b"v1-cmd" in got["recorder"]  # the recorder records everything legitimate
        # the router's log: plain text, the forger's puts among its denials, none of the allowed decisions
        assert wait_for(lambda: any(b"is unauthorized to Put (ingress) on fleet/triangle/v1/pose" in line for line in list(router_log)),
                        timeout=10)
        text = b"".join(router_log).decode(errors="replace")
        assert "\x1b[" not in text and " is authorized to " not in text
        assert denials(text.splitlines()).get(("v2", "Put", "fleet/triangle/v1/pose"), 0) >= 1
    finally:
        for session in sessions.values():
            session.close()


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["tcp", "tls"])
def test_a_secured_fleet_runs_as_the_unsecured_one_and_says_so(tmp_path: Path, scheme: str) -> None:
    folder, hub = _secrets(tmp_path, scheme)
    out = tmp_path / "run.mcap"
    argv = fleet_argv("up", str(TRIANGLE), "--secrets", str(folder), "--duration", "20", "--speed", "2", "--out", str(out), "-q")
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=180)
    text = output.decode(errors="replace")
    assert process.returncode == 0, text
    assert "secured: every process heard (6) authenticated" in " ".join(text.split())
    assert "access control: 0 messages denied" in " ".join(text.split())
    users = dict(line.split(":", 1) for line in (folder / "users.txt").read_text().splitlines())
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "run.logs").glob("*.log"))
    assert not any(password in text or password in logs for password in users.values())  # never printed or logged
    rows = {r.name: r.final_formation_error for r in report(load_run(out))}
    config = with_duration(load_config(TRIANGLE), 20.0)
    final = Simulation(config).run()
    import numpy as np

    sim = np.hypot(*(final.reference[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)
    for name, error in zip(config.graph.vehicles, sim.tolist()):
        assert abs(rows[name] - error) < 0.1, (rows, sim)


def test_missing_or_unreadable_credentials_name_the_process(tmp_path: Path) -> None:
    folder, _hub = _secrets(tmp_path)
    (folder / "foxglove.json5").unlink()  # a folder from before the live view had credentials: fine without --foxglove
    result = CliRunner().invoke(app, ["up", str(TRIANGLE), "--secrets", str(folder), "--foxglove", str(free_port()), "-q"])
    assert result.exit_code == 2 and "no credentials for process 'foxglove'" in " ".join(result.output.split())
    result = CliRunner().invoke(app, ["up", str(TRIANGLE), "--secrets", str(folder), "--speed", "0", "-q"])
    assert result.exit_code == 2 and "'--speed': must be > 0" in result.output
    (folder / "v3.json5").unlink()
    result = CliRunner().invoke(app, ["up", str(TRIANGLE), "--secrets", str(folder), "-q"])
    assert result.exit_code == 2 and "no credentials for process 'v3'" in " ".join(result.output.split())
    (folder / "v2.json5").write_text("garbage")
    result = CliRunner().invoke(app, ["agent", "vehicle", str(TRIANGLE), "--vehicle", "v2", "--secrets", str(folder)])
    assert result.exit_code == 2 and "credentials of process 'v2'" in " ".join(result.output.split())
    result = CliRunner().invoke(app, ["secrets", str(TRIANGLE), "--hub", "udp/1.2.3.4:1", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and "use a tcp/ or tls/ endpoint" in result.output
