"""Every validation rule: `fleet check` exits 2 and the message names the field."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import config_dict
from typer.testing import CliRunner

from fleet.cli import app
from fleet.config import ConfigError, load_config, parse_config
from fleet.deploy.generate import dump_toml

runner = CliRunner()


def write_toml(data: dict[str, Any], path: Path) -> Path:
    path.write_text(dump_toml(data))
    return path


def _edit(fn: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    data = config_dict("paper_example2")
    fn(data)
    return data


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def apply(data: dict[str, Any]) -> None:
        node: Any = data
        keys = [int(k) if k.isdigit() else k for k in path.split(".")]
        for key in keys[:-1]:
            node = node[key]
        node[keys[-1]] = value

    return apply


CASES = [
    ("unknown leader", _set("edges.0.leader", "ghost"), "edges[0].leader: unknown vehicle 'ghost'"),
    ("unknown follower", _set("edges.3.follower", "v9"), "edges[3].follower: unknown vehicle 'v9'"),
    ("self-loop", _set("edges.3.leader", "v1"), "edges[3]: self-loop v1->v1"),
    ("cycle", lambda d: d["edges"].append({"leader": "v1", "follower": "v3", "share": {"x": 0, "y": 0, "theta": 0}}),
     "edges: the graph has a cycle v1 -> v3 -> v2 -> v1; formation graphs must be acyclic"),
    ("no spanning tree", lambda d: d["vehicles"].append({"name": "v4", "pose": [0, 0, 0]}),
     "no spanning tree: v4 cannot be reached from the reference 'r'"),
    ("shares", _set("edges.2.share", {"x": 0, "y": 0.5, "theta": 0}), "vehicle 'v2': shares of y over its incoming edges (r->v2, v3->v2) sum to 0.5, must sum to 1"),
    ("share out of range", _set("edges.2.share", {"x": 0, "y": 1.5, "theta": 0}), "edges[2].share.y: Input should be less than or equal to 1"),
    ("zero gain", _set("controller.c1", 0.0), "controller.c1: Input should be greater than 0"),
    ("negative gain", _set("controller.c2", -0.5), "controller.c2: Input should be greater than 0"),
    ("zero gamma", _set("controller.gamma", 0.0), "controller.gamma: Input should be greater than 0"),
    ("zero weight", _set("edges.1.weight", 0.0), "edges[1].weight: Input should be greater than 0"),
    ("negative weight", _set("edges.1.weight", -2.0), "edges[1].weight: Input should be greater than 0"),
    ("basic law without reference edges", _set("controller.law", "basic"),
     "controller.law: basic FTC (13) needs an edge from the reference 'r' to every vehicle; missing for v1"),
    ("unknown law", _set("controller.law", "magic"), "controller.law: Input should be 'basic' or 'consensus'"),
    ("unknown coupling", _set("controller.coupling", "other"), "controller.coupling: Input should be 'paper' or 'diffusive'"),
    ("unknown estimator", _set("controller.estimator", "kalman"), "controller.estimator: Input should be 'first-order' or 'feedforward'"),
    ("v_r = 0 (sine)", _set("reference.speed", 0.0), "reference.speed: must be non-zero"),
    ("unknown reference kind", _set("reference.kind", "spiral"), "reference: Input tag 'spiral' found using 'kind' does not match"),
    ("unknown field", _set("run.speeed", 2.0), "run.speeed: unknown key"),
    ("missing field", lambda d: d["vehicles"][0].pop("pose"), "vehicles[0].pose: Field required"),
    ("pose of two numbers", _set("vehicles.0.pose", [1.0, 2.0]), "vehicles[0].pose[2]: Field required"),
    ("wrong type", _set("run.dt", "fast"), "run.dt: Input should be a valid number"),
    ("non-positive dt", _set("run.dt", 0.0), "run.dt: Input should be greater than 0"),
    ("log rate above step rate", _set("run.log_rate", 1000.0), "log_rate = 1000.0 Hz is faster than one sample per step"),
    ("name not usable in a key", _set("vehicles.0.name", "v/1"), "vehicles[0].name: String should match pattern"),
    ("duplicate vehicle", _set("vehicles.1.name", "v1"), "vehicles[1].name: duplicate vehicle name 'v1'"),
    ("vehicle named like the reference", _set("vehicles.0.name", "r"), "vehicles[0].name: 'r' is the reference vehicle's name"),
    ("duplicate sysid", lambda d: (d["vehicles"][0].update(sysid=7), d["vehicles"][1].update(sysid=7)), "sysids must be unique"),
    ("no vehicles", _set("vehicles", []), "vehicles: List should have at least 1 item"),
    ("reserved name", _set("vehicles.0.name", "world"), "vehicles[0].name: 'world' is reserved for the world process"),
    ("vehicle named like the launcher", _set("vehicles.1.name", "launcher"), "vehicles[1].name: 'launcher' is reserved for the launcher process"),
    ("vehicle named like the router", _set("vehicles.2.name", "router"), "vehicles[2].name: 'router' is reserved for the router process"),
    ("fault on no edge", lambda d: d.update(faults=[{"link": "v1->v3", "delay_ms": 10}]), "faults[0].link: 'v1->v3' matches no edge of the graph"),
    ("bad fault pattern", lambda d: d.update(faults=[{"link": "v1 to v3"}]), "faults[0].link: String should match pattern"),
]


@pytest.mark.parametrize("label, edit, message", CASES, ids=[c[0] for c in CASES])
def test_invalid_config_exits_2_naming_the_field(tmp_path: Path, label: str, edit, message: str) -> None:
    path = write_toml(_edit(edit), tmp_path / "bad.toml")
    result = runner.invoke(app, ["check", str(path)])
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split()), result.output
    assert len(result.output.strip().splitlines()) == 1, result.output  # one line, as every bad input


@pytest.mark.parametrize(
    "reference, message",
    [
        ({"kind": "circle", "radius": 5.0, "rate": 0.0}, "reference.rate: must be non-zero"),
        ({"kind": "circle", "radius": 0.0, "rate": 0.1}, "reference.radius: Input should be greater than 0"),
        ({"kind": "line", "speed": 0.0}, "reference.speed: Input should be greater than 0"),
        ({"kind": "waypoints", "points": [[0, 0], [0, 0]], "speed": 1.0}, "reference.points: points 0 and 1 coincide"),
        ({"kind": "waypoints", "points": [[0, 0]], "speed": 1.0}, "reference.points: List should have at least 2 items"),
        ({"kind": "waypoints", "points": [[0, 0], [1, 0]], "speed": 1.0, "closed": True}, "reference.points: a closed waypoint path needs at least 3 points"),
    ],
)
def test_reference_rules(tmp_path: Path, reference: dict[str, Any], message: str) -> None:
    data = config_dict("paper_example1")
    data["reference"] = reference
    path = write_toml(data, tmp_path / "bad.toml")
    result = runner.invoke(app, ["sim", str(path), "--out", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split())
    assert not (tmp_path / "x.mcap").exists()  # nothing written for an invalid config


def test_missing_file_and_bad_toml_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["check", str(tmp_path / "nope.toml")])
    assert result.exit_code == 2 and "no such file" in result.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nname = 1")
    result = runner.invoke(app, ["check", str(bad)])
    assert result.exit_code == 2 and "not valid TOML" in result.output
    log = tmp_path / "run.mcap"  # a log where the config belongs: named, not a traceback
    log.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)))
    result = runner.invoke(app, ["check", str(log)])
    assert result.exit_code == 2 and "not a TOML config" in " ".join(result.output.split()), result.output
    result = runner.invoke(app, ["check", str(tmp_path)])
    assert result.exit_code == 2 and "a directory" in result.output


def test_round_trip_of_shipped_configs_through_the_writer(tmp_path: Path) -> None:
    for name in ("paper_example1", "paper_example2", "paper_example2_fixed", "triangle"):
        original = load_config(Path(__file__).parents[1] / "configs" / f"{name}.toml")
        again = load_config(write_toml(config_dict(name), tmp_path / f"{name}.toml"))
        assert again == original


def test_parse_config_raises_config_error() -> None:
    data = copy.deepcopy(config_dict("triangle"))
    data["controller"]["c1"] = -1
    with pytest.raises(ConfigError, match="controller.c1"):
        parse_config(data)


@pytest.mark.parametrize("argv, message", [
    (["up", "--vehicle-nice", "20"], "'--vehicle-nice': Input should be less than or equal to 19"),
    (["up", "--vehicle-nice", "-1"], "'--vehicle-nice': Input should be greater than or equal to 0"),
    (["agent", "vehicle", "--vehicle", "v1", "--nice", "25"], "'--nice': Input should be less than or equal to 19"),
    (["up", "--world-rt-priority", "100"], "'--world-rt-priority': Input should be less than or equal to 99"),
    (["up", "--world-rt-priority", "-3"], "'--world-rt-priority': Input should be greater than or equal to 0"),
    (["up", "--only", "v1,v2", "--world-rt-priority", "5"], "--world-rt-priority: the world does not run here (--only v1,v2)"),
    (["agent", "world", "--rt-priority", "120"], "'--rt-priority': Input should be less than or equal to 99"),
    (["agent", "world", "--nice", "3", "--rt-priority", "5"], "--nice and --rt-priority exclude each other"),
])
def test_a_nice_increment_or_real_time_priority_out_of_range_exits_2(tmp_path: Path, argv: list[str], message: str) -> None:
    path = write_toml(config_dict("triangle"), tmp_path / "triangle.toml")
    command = argv[:2] + [str(path)] + argv[2:] if argv[0] == "agent" else argv[:1] + [str(path)] + argv[1:]
    result = runner.invoke(app, command)
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split()), result.output
    assert len(result.output.strip().splitlines()) == 1, result.output  # one line, as every bad input
