"""Foxglove sees the fleet: its own schemas in every log, a live view of fleet up, a log served again."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import tarfile
import threading
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import pytest
from conftest import CONFIGS, config_dict
from e2e import fleet_argv, free_port, launched, run_marker, thread_niceness, wait_for
from foxglove_client import Received, advertised_schema, collect
from mcap.reader import make_reader
from typer.testing import CliRunner

from agents.foxglove_view import parse_address, serve_log
from agents.launcher import default_log_dir
from agents.process import VIEW_NICENESS
from bus import keys
from fleet.cli import app
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.foxglove.schemas import SUPPORTED, json_schema, json_schema_bytes
from fleet.sim.to_log import simulate_to_log

OFFICIAL = {name: json_schema_bytes(name) for name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate")}
# Foxglove's published JSON Schemas: `npm pack @foxglove/schemas@2.1.0 --pack-destination ~/.cache/fleet` (.ci/run does)
FOXGLOVE_SCHEMAS_PACKAGE = Path(os.environ.get("FLEET_FOXGLOVE_SCHEMAS", Path.home() / ".cache" / "fleet" / "foxglove-schemas-2.1.0.tgz"))


def _strict(schema: object) -> object:
    """`schema` refusing, in every object, a field it does not define (Foxglove's files allow extra fields)."""
    if isinstance(schema, list):
        return [_strict(item) for item in schema]
    if not isinstance(schema, dict):
        return schema
    out = {key: _strict(value) for key, value in schema.items()}
    if "properties" in schema:
        out["additionalProperties"] = False
    return out


def _namespace(value: object) -> object:
    if isinstance(value, dict):
        return SimpleNamespace(**{key: _namespace(item) for key, item in value.items()})
    if isinstance(value, list):
        return [_namespace(item) for item in value]
    return value


def _valid(schema_name: str, schema: bytes, payload: bytes):
    """Decode a JSON `payload` and validate it against its JSON Schema, refusing any field the schema does not define."""
    assert schema == OFFICIAL[schema_name]  # Foxglove's JSON Schema of that type
    message = json.loads(payload)
    jsonschema.Draft202012Validator(_strict(json.loads(schema))).validate(message)
    return _namespace(message)


def _published_schemas(package: Path) -> dict[str, dict]:
    """The JSON Schemas of @foxglove/schemas' npm package (its jsonschema module: one JSON object per export)."""
    with tarfile.open(package) as archive:
        member = archive.extractfile("package/dist/jsonschema/index.js")
        if member is None:
            raise FileNotFoundError(f"{package}: no package/dist/jsonschema/index.js")
        text = member.read().decode()
    found = re.findall(r"^exports\.(\w+) = (\{.*?^\});$", text, flags=re.M | re.S)
    return {name: json.loads(body) for name, body in found}


def _without_descriptions(schema: object) -> object:
    if isinstance(schema, list):
        return [_without_descriptions(item) for item in schema]
    if isinstance(schema, dict):
        return {key: _without_descriptions(value) for key, value in schema.items() if key not in ("description", "$comment")}
    return schema


@pytest.mark.skipif(not FOXGLOVE_SCHEMAS_PACKAGE.is_file(),
                    reason=f"Foxglove's published JSON Schemas are not at hand ({FOXGLOVE_SCHEMAS_PACKAGE}): "
                           "npm pack @foxglove/schemas@2.1.0 --pack-destination ~/.cache/fleet (CI does)")
def test_the_json_schemas_made_from_the_sdk_are_foxgloves_published_ones() -> None:
    published = _published_schemas(FOXGLOVE_SCHEMAS_PACKAGE)
    assert len(published) >= 40 and published["SceneUpdate"]["title"] == "foxglove.SceneUpdate"
    for name in SUPPORTED:
        assert json_schema(name) == _without_descriptions(published[name.removeprefix("foxglove.")]), name


def test_json_schemas_are_only_made_for_the_types_they_are_exact_for() -> None:
    scene = json_schema("foxglove.SceneUpdate")
    line_type = scene["properties"]["entities"]["items"]["properties"]["lines"]["items"]["properties"]["type"]
    assert line_type == {"title": "foxglove.LineType",
                         "oneOf": [{"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1}, {"title": "LINE_LIST", "const": 2}]}
    with pytest.raises(ValueError, match="CameraCalibration"):  # its fixed array lengths are not in the SDK's descriptors
        json_schema("foxglove.CameraCalibration")


def _check_scene(transforms, scene, vertices: set[str], edges: int, poses: dict[str, tuple[float, float, float]] | None) -> None:
    frames = {t.child_frame_id: t for t in transforms.transforms}
    assert set(frames) == vertices and {t.parent_frame_id for t in transforms.transforms} == {"world"}
    for name, (x, y, theta) in (poses or {}).items():
        t = frames[name]
        assert (t.translation.x, t.translation.y) == pytest.approx((x, y))
        assert 2 * math.atan2(t.rotation.z, t.rotation.w) == pytest.approx(math.remainder(theta, 2 * math.pi) if abs(theta) > math.pi else theta)
    ids = {e.id for e in scene.entities}
    assert vertices <= ids and "graph" in ids
    assert {f"{v}/setpoint" for v in vertices - {"r"}} <= ids
    graph = next(e for e in scene.entities if e.id == "graph")
    assert len(graph.lines[0].points) == 2 * edges  # a line from each leader to its follower
    body = next(e for e in scene.entities if e.id == "v1")
    assert body.frame_id == "v1" and body.cubes and body.texts[0].text == "v1"


def test_every_foxglove_message_of_a_sim_log_validates_and_shows_the_fleet(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"].update(duration=5.0, log_rate=2.0)
    config = parse_config(data)
    out = tmp_path / "sim.mcap"
    simulate_to_log(config, out)
    poses: dict[int, dict[str, tuple[float, float, float]]] = {}
    foxglove: list[tuple[str, bytes, bytes, int]] = []
    with open(out, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if keys.is_foxglove(channel.topic):
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                foxglove.append((schema.name, schema.data, message.data, message.log_time))
            elif keys.parse(channel.topic).kind == "pose":
                body = json.loads(message.data)
                poses.setdefault(message.log_time, {})[keys.parse(channel.topic).vehicle] = (body["x"], body["y"], body["theta"])
    assert len(foxglove) == 2 * 11  # transforms and scene at each of the 11 logged instants
    by_time: dict[int, dict[str, object]] = {}
    for name, schema, payload, log_time in foxglove:
        by_time.setdefault(log_time, {})[name] = _valid(name, schema, payload)
    for log_time, pair in by_time.items():
        _check_scene(pair["foxglove.FrameTransforms"], pair["foxglove.SceneUpdate"], {"v1", "v2", "v3", "r"}, len(config.edges),
                     poses[log_time])


def test_parse_address_takes_a_port_or_host_and_port() -> None:
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "localhost", "x:y", "1:99999"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)


def test_a_bad_foxglove_address_exits_2_naming_the_option(tmp_path: Path) -> None:
    outcome = CliRunner().invoke(app, ["up", str(CONFIGS / "triangle.toml"), "--foxglove", "host:port", "-q"])
    assert outcome.exit_code == 2 and "--foxglove" in outcome.output


def test_fleet_replay_serves_a_log_to_a_foxglove_client(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"].update(duration=3.0, log_rate=5.0)
    out = tmp_path / "sim.mcap"
    simulate_to_log(parse_config(data), out)
    port = free_port()
    served: list[int] = []
    server = threading.Thread(target=lambda: served.append(serve_log(out, "127.0.0.1", port, speed=1.0)), daemon=True)
    server.start()
    wanted = {keys.foxglove_scene("triangle"), keys.foxglove_transforms("triangle"), keys.pose("triangle", "v1")}
    got = collect(f"ws://127.0.0.1:{port}", wanted, count=5, timeout=20.0)
    server.join(timeout=30)
    with open(out, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert set(got.topic_channels()) == {c.topic for c in summary.channels.values()}  # every channel of the log
    for topic in wanted:
        assert len(got.messages.get(topic, [])) >= 5, topic
    channels = got.topic_channels()
    scene_channel = channels[keys.foxglove_scene("triangle")]
    for _stamp, payload in got.messages[keys.foxglove_scene("triangle")]:
        _valid(scene_channel["schemaName"], advertised_schema(scene_channel), payload)
    pose = json.loads(got.messages[keys.pose("triangle", "v1")][0][1])
    assert {"x", "y", "theta", "header"} <= set(pose) and channels[keys.pose("triangle", "v1")]["encoding"] == "json"
    assert served == [summary.statistics.message_count]


def _collect_live(out: Path, url: str, wanted: set[str]) -> Received:
    """`collect` from the view of a ``fleet up`` writing `out`; if the view never listens, its own log goes on the
    error as a note (``launched`` adds what fleet up printed)."""
    try:
        return collect(url, wanted, count=5, timeout=60.0, connect_timeout=60.0)
    except OSError as error:
        view_log = default_log_dir(out) / "foxglove.log"
        error.add_note("the view's log:\n" + (view_log.read_text(errors="replace") if view_log.is_file() else "(no foxglove.log)"))
        raise


@pytest.mark.slow
def test_fleet_up_serves_the_run_live_to_a_foxglove_client_and_logs_foxgloves_channels(tmp_path: Path) -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    out = tmp_path / "run.mcap"
    argv = fleet_argv("up", str(CONFIGS / "triangle.toml"), "--duration", "40", "--speed", "2", "--out", str(out), "--hub", hub, "-q",
                      "--foxglove", f"127.0.0.1:{port}")
    wanted = {keys.foxglove_scene("triangle"), keys.foxglove_transforms("triangle"), keys.pose("triangle", "v3"),
              keys.link("triangle", "v3")}
    with launched(argv, run_marker(out)) as process:
        got = _collect_live(out, f"ws://127.0.0.1:{port}", wanted)
        output, _ = process.communicate(timeout=240)
    assert process.returncode == 0, output.decode(errors="replace")
    channels = got.topic_channels()
    # every channel is advertised at once on connecting (a late advertisement can be refused by the SDK's server)
    first = next(line for line in got.log if line.startswith("advertise"))
    assert keys.foxglove_scene("triangle") in first and keys.pose("triangle", "v3") in first
    assert not [line for line in got.log if '"op":"status"' in line.replace(" ", "")], got.log
    # the raw topics of every process, and Foxglove's own
    assert {keys.pose("triangle", v) for v in ("v1", "v2", "v3", "r")} <= set(channels)
    assert {keys.cmd("triangle", v) for v in ("v1", "v2", "v3")} <= set(channels)
    for topic in wanted:
        assert len(got.messages.get(topic, [])) >= 5, (topic, {t: len(m) for t, m in got.messages.items()}, got.log)
    for name in (keys.foxglove_scene("triangle"), keys.foxglove_transforms("triangle")):
        channel = channels[name]
        assert channel["encoding"] == "json" and advertised_schema(channel) == OFFICIAL[channel["schemaName"]]
    transforms_channel, scene_channel = channels[keys.foxglove_transforms("triangle")], channels[keys.foxglove_scene("triangle")]
    transforms = _valid("foxglove.FrameTransforms", advertised_schema(transforms_channel), got.messages[keys.foxglove_transforms("triangle")][-1][1])
    scene = _valid("foxglove.SceneUpdate", advertised_schema(scene_channel), got.messages[keys.foxglove_scene("triangle")][-1][1])
    _check_scene(transforms, scene, {"v1", "v2", "v3", "r"}, 4, None)
    # the recorder's log has the same channels, every message valid
    counts = {"foxglove.FrameTransforms": 0, "foxglove.SceneUpdate": 0}
    with open(out, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if keys.is_foxglove(channel.topic):
                _valid(schema.name, schema.data, message.data)
                counts[schema.name] += 1
    assert min(counts.values()) > 100  # 10 a second over a 20 s run


@pytest.mark.slow
def test_a_secured_run_is_served_live_through_the_routers_access_control(tmp_path: Path) -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    folder = tmp_path / "secrets"
    assert CliRunner().invoke(app, ["secrets", str(CONFIGS / "triangle.toml"), "--hub", hub, "--out", str(folder)]).exit_code == 0
    port = free_port()
    out = tmp_path / "run.mcap"
    argv = fleet_argv("up", str(CONFIGS / "triangle.toml"), "--secrets", str(folder), "--duration", "30", "--speed", "2",
                      "--out", str(out), "-q", "--foxglove", f"127.0.0.1:{port}")
    wanted = {keys.foxglove_scene("triangle"), keys.pose("triangle", "v3"), keys.link("triangle", "v3")}
    with launched(argv, run_marker(out)) as process:
        got = _collect_live(out, f"ws://127.0.0.1:{port}", wanted)
        output, _ = process.communicate(timeout=240)
    text = " ".join(output.decode(errors="replace").split())
    assert process.returncode == 0, text
    assert "access control: 0 messages denied" in text
    for topic in wanted:  # the view's subscriptions passed the router's list, with its own credentials
        assert len(got.messages.get(topic, [])) >= 5, (topic, {t: len(m) for t, m in got.messages.items()}, got.log)
    scene_channel = got.topic_channels()[keys.foxglove_scene("triangle")]
    scene = _valid("foxglove.SceneUpdate", advertised_schema(scene_channel), got.messages[keys.foxglove_scene("triangle")][-1][1])
    assert {"v1", "v2", "v3", "r", "graph"} <= {entity.id for entity in scene.entities}


def test_the_shipped_layout_is_the_triangles_and_names_only_real_topics(tmp_path: Path) -> None:
    import re

    from fleet.foxglove.layout import layout_json

    config = parse_config(config_dict("triangle"))
    shipped = (Path(__file__).parent.parent / "docs" / "foxglove-layout.json").read_text()
    assert shipped == layout_json(config)  # regenerate with: fleet foxglove-layout configs/triangle.toml -o docs/foxglove-layout.json
    layout = json.loads(shipped)
    three_d = layout["content"]["items"][0]["content"]
    assert three_d["panelType"] == "ThreeDee" and three_d["config"]["fixedFrame"] == "world"
    assert set(three_d["config"]["topics"]) == {keys.foxglove_scene("triangle")}
    paths = re.findall(r'"value": "\\"([^"\\]+)\\"\.([^"]+)"', shipped)
    assert len(paths) == 3 * 2 + 3 + 4 + 4  # x_e, y_e and theta_e per vehicle; latency and loss per edge
    for topic, field in paths:
        parsed = keys.parse(topic)
        assert parsed.run == "triangle" and parsed.vehicle in config.graph.vehicles and parsed.kind in ("pose", "link")
        assert field.split("[")[0].split(".")[0] in ("xe", "ye", "thetae", "links")
    out = tmp_path / "layout.json"
    assert CliRunner().invoke(app, ["foxglove-layout", str(CONFIGS / "triangle.toml"), "--out", str(out)]).exit_code == 0
    assert out.read_text() == shipped


def test_fleet_plot_scene_draws_what_the_3d_panel_shows(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"].update(duration=4.0, log_rate=5.0)
    out = tmp_path / "sim.mcap"
    simulate_to_log(parse_config(data), out)
    figure = tmp_path / "scene.png"
    outcome = CliRunner().invoke(app, ["plot", str(out), "--scene", "--at", "2", "--out", str(figure)])
    assert outcome.exit_code == 0, outcome.output
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 20_000


def test_the_scene_ignores_what_is_not_a_pose_and_caps_big_fleets() -> None:
    from fleet.deploy.generate import tree_config
    from fleet.foxglove.scene import SCENE_MAX_VEHICLES, SceneBuilder

    builder = SceneBuilder(parse_config(config_dict("triangle")))
    for junk in (b"junk", b"{}", b'{"x": 1, "y": 2, "theta": "a", "xe": 0, "ye": 0, "thetae": 0}',
                 b'{"x": NaN, "y": 2, "theta": 0, "xe": 0, "ye": 0, "thetae": 0}'):
        assert not builder.update_from_pose("v1", junk)
    assert builder.messages(0) == []  # nothing heard yet: nothing to show
    assert builder.update_from_pose("v1", b'{"x": 1, "y": 2, "theta": 0.5, "xe": 0.1, "ye": 0, "thetae": 0}')
    assert [topic for topic, _ in builder.messages(10)] == [keys.foxglove_transforms("triangle"), keys.foxglove_scene("triangle")]
    big = SceneBuilder(tree_config(SCENE_MAX_VEHICLES + 1))
    big.update("v1", (0.0, 0.0, 0.0))
    assert [topic for topic, _ in big.messages(0)] == [big.transforms_topic]  # only the frames above the cap


def test_the_live_view_passes_on_only_its_runs_instance_whatever_the_header_layout() -> None:
    from types import SimpleNamespace as Client

    from agents.foxglove_view import FoxgloveView
    from bus.clock import SystemClock
    from bus.codec import encode_fields
    from bus.memory import MemoryBus
    from bus.messages import COMPID_CONTROLLER

    config = parse_config(config_dict("triangle"))
    bus = MemoryBus()
    view = FoxgloveView(config, bus, SystemClock(), port=0, instance=5)
    try:
        pose_r = keys.pose("triangle", "r")
        view.on_subscribe(Client(id=1), Client(id=10, topic=pose_r))
        sender = bus.sibling()
        body = [0.0, -6.0, 0.0] + [0.0] * 7
        for instance in (5, 55, 0):  # ours, another run's, the simulator's
            sender.publish(pose_r, encode_fields("pose", config.sysids["r"], COMPID_CONTROLLER, 0, 1, 0.0, body, instance=instance))
        sender.publish(pose_r, b'{"header":{"instance":5,"sysid":4,"compid":1,"seq":3,"stamp":1,"t":0.0},"x":0}')  # ours, validated
        sender.publish(pose_r, b'{"header":{"instance":5,"sysid":-4}}')  # ours by its instance, but unreadable
        sender.publish(pose_r, b"not json")
        assert (view.stats.served, view.stats.foreign) == (2, 4)
    finally:
        view.close()


def test_the_live_view_hears_only_what_its_clients_take() -> None:
    from types import SimpleNamespace as Client

    from agents.foxglove_view import FoxgloveView
    from bus.clock import SystemClock
    from bus.codec import encode_fields
    from bus.memory import MemoryBus
    from bus.messages import COMPID_CONTROLLER

    config = parse_config(config_dict("triangle"))
    bus = MemoryBus()
    view = FoxgloveView(config, bus, SystemClock(), port=0)
    try:
        assert bus.subscriptions == ()  # no client: nothing more on the fleet's network
        pose_v1, scene = keys.pose("triangle", "v1"), keys.foxglove_scene("triangle")
        first, second = Client(id=1), Client(id=2)
        view.on_subscribe(first, Client(id=10, topic=pose_v1))
        view.on_subscribe(second, Client(id=10, topic=pose_v1))
        assert bus.subscriptions == (pose_v1,)  # once, however many clients take it
        view.on_subscribe(second, Client(id=11, topic=scene))
        every_pose = {keys.pose("triangle", name) for name in ("v1", "v2", "v3", "r")}
        assert set(bus.subscriptions) == every_pose and view.scene_taken  # the scene is made of every pose
        sender = bus.sibling()
        for name in ("v1", "v2"):
            sender.publish(keys.pose("triangle", name), encode_fields("pose", config.sysids[name], COMPID_CONTROLLER, 0, 1, 0.0,
                                                                      [1.0, 2.0, 0.0] + [0.0] * 7))
        assert view.stats.served == 1  # v1 raw (taken); v2 only for the scene
        view.send_scene()
        assert view.stats.scenes == 1
        view.on_unsubscribe(second, Client(id=11, topic=scene))
        view.on_unsubscribe(first, Client(id=10, topic=pose_v1))
        assert bus.subscriptions == (pose_v1,) and not view.scene_taken  # the second client still takes v1's pose
        view.on_unsubscribe(second, Client(id=10, topic=pose_v1))
        assert bus.subscriptions == ()
    finally:
        view.close()


@pytest.mark.slow
def test_the_view_process_listens_before_the_run_starts_then_gives_way(tmp_path: Path) -> None:
    """Before any world exists the view already serves (a client can connect at once, on any machine load), and
    once it listens every thread of it runs at the view's lower priority; SIGTERM ends it cleanly."""
    data = config_dict("triangle")
    data["bus"] = {"mode": "client", "hub": f"tcp/127.0.0.1:{free_port()}"}
    config = tmp_path / "client.toml"
    config.write_text(dump_toml(data))
    port = free_port()
    with launched(fleet_argv("router", str(config)), str(config)), \
            launched(fleet_argv("agent", "foxglove", str(config), "--foxglove", f"127.0.0.1:{port}", "--start-timeout", "120"),
                     str(config)) as view:
        got = collect(f"ws://127.0.0.1:{port}", set(), count=0, timeout=2.0, connect_timeout=60.0)
        assert got.server_info.get("name") == "fleet triangle", got.log
        assert {keys.pose("triangle", "v1"), keys.foxglove_scene("triangle")} <= set(got.topic_channels())
        assert wait_for(lambda: thread_niceness(view.pid) == {VIEW_NICENESS}, timeout=10), thread_niceness(view.pid)
        assert view.poll() is None  # still waiting for a world
        view.send_signal(signal.SIGTERM)
        output, _ = view.communicate(timeout=30)
    assert view.returncode == 0, output.decode(errors="replace")
