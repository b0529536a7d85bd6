"""Agents over the in-memory bus double (unit level; end-to-end tests use Zenoh)."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from conftest import config_dict
from e2e import wait_for

from agents.common import Inbox
from agents.vehicle import VehicleAgent
from agents.world import WorldAgent
from bus import keys
from bus.clock import ManualClock
from bus.codec import decode, encode_fields
from bus.memory import MemoryBus
from bus.messages import Header, Pose, RefVel, WorldPose
from fleet.config import parse_config
from fleet.core.plant import UnicyclePlant
from fleet.sim.controller import VehicleController
from fleet.sim.simulator import Simulation


def _header(sysid: int, seq: int, t: float) -> Header:
    return Header(sysid=sysid, compid=1, seq=seq, stamp=0, t=t)


@pytest.mark.parametrize("name", ["paper_example1", "paper_example2_fixed", "triangle"])
def test_controller_reproduces_the_simulator_exactly(name: str) -> None:
    """Fed the simulator's own states, each vehicle's controller makes the simulator's decisions."""
    data = config_dict(name)
    data["run"].update(duration=3.0, log_rate=1.0 / data["run"]["dt"])
    data["controller"]["estimator"] = "feedforward" if name != "paper_example1" else data["controller"].get("estimator", "feedforward")
    config = parse_config(data)
    sim = Simulation(config)
    graph = config.graph
    controllers = {v: VehicleController(config, v) for v in graph.vehicles}
    every = config.run.control_every
    for k in range(sim.steps):
        snap = sim.step()
        if k % every:
            continue
        t = snap.t
        ref = snap.reference
        state = {graph.reference: (ref[:3], np.zeros(3), ref[3:5], ref[5:7])}
        for i, v in enumerate(graph.vehicles):
            state[v] = (snap.pose[i], snap.error[i], snap.refvel_hat[i], snap.refvel_rate[i])
        for i, v in enumerate(graph.vehicles):
            ctrl = controllers[v]
            for lead in ctrl.leaders:
                pose, err, refvel, rate = state[lead]
                ctrl.on_leader_pose(lead, Pose(header=_header(1, k, t), x=pose[0], y=pose[1], theta=pose[2], xe=err[0], ye=err[1], thetae=err[2]))
                ctrl.on_leader_refvel(lead, RefVel(header=_header(1, k, t), v_hat=refvel[0], omega_hat=refvel[1], v_hat_rate=rate[0], omega_hat_rate=rate[1]))
            decision = ctrl.on_world_pose(WorldPose(header=_header(0, k, t), x=snap.pose[i, 0], y=snap.pose[i, 1], theta=snap.pose[i, 2]))
            assert decision is not None
            np.testing.assert_allclose(decision.command, snap.command[i], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(decision.error, snap.error[i], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(decision.refvel_hat, snap.refvel_hat[i], rtol=1e-10, atol=1e-12)


def _triangle():
    data = config_dict("triangle")
    return parse_config(data)


def test_vehicle_subscribes_to_exactly_its_leaders_its_own_world_pose_and_the_worlds_heartbeat() -> None:
    config = _triangle()
    bus = MemoryBus()
    agent = VehicleAgent(config, "v3", bus, ManualClock())
    assert sorted(bus.subscriptions) == sorted(
        [keys.world_pose("triangle", "v3"), keys.pose("triangle", "v1"), keys.refvel("triangle", "v1"), keys.heartbeat("triangle", "v1"),
         keys.pose("triangle", "v2"), keys.refvel("triangle", "v2"), keys.heartbeat("triangle", "v2"),
         keys.heartbeat("triangle", keys.WORLD)]  # the end of the run
    )
    assert all("*" not in key for key in bus.subscriptions)
    assert agent.controller.leaders == ("v1", "v2")


def _feed_leaders(bus: MemoryBus, config, leaders: dict[str, tuple[float, float, float]], seq: int, t: float) -> None:
    run = config.run.name
    for name, (x, y, theta) in leaders.items():
        sysid = config.sysids[name]
        bus.publish(keys.pose(run, name), encode_fields("pose", sysid, 1, seq, 0, t, [x, y, theta, 0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0]))
        bus.publish(keys.refvel(run, name), encode_fields("refvel", sysid, 1, seq, 0, t, [2.4, 0.4, 0.0, 0.0]))


def _v1_commands(noise: bool, ticks: int = 5) -> list[tuple[float, float]]:
    """v1's commands over a few measurements, with or without traffic from non-leaders."""
    config = _triangle()
    network = MemoryBus()
    world, others = network.sibling(), network.sibling()
    agent = VehicleAgent(config, "v1", network.sibling(), ManualClock())  # v1 follows r only
    commands: list[tuple[float, float]] = []
    world.subscribe(keys.cmd("triangle", "v1"), lambda key, payload: commands.append((decode("cmd", payload).v, decode("cmd", payload).omega)))
    for seq in range(ticks):
        t = 0.05 * seq
        _feed_leaders(others, config, {"r": (0.1 * seq, -6.0, 0.02 * seq)}, seq, t)
        if noise:  # v2, v3 and an impostor on v1's own pose key: none of them is v1's leader
            for name in ("v2", "v3"):
                sysid = config.sysids[name]
                others.publish(keys.pose("triangle", name), encode_fields("pose", sysid, 1, seq, 0, t, [50.0, 50.0, 1.0, 9.0, 9.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
                others.publish(keys.refvel("triangle", name), encode_fields("refvel", sysid, 1, seq, 0, t, [9.0, 3.0, 1.0, 1.0]))
            others.publish(keys.pose("triangle", "v1"), encode_fields("pose", 1, 1, seq, 0, t, [99.0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0]))
            others.publish(keys.cmd("triangle", "v2"), encode_fields("cmd", 2, 1, seq, 0, t, [7.0, 1.0]))
        world.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, seq, 0, t, [-2.0 + 0.1 * seq, -4.0, 0.1, []]))
    del agent  # (the memory bus delivered every message synchronously)
    return commands


def test_messages_from_non_leaders_change_nothing() -> None:
    quiet = _v1_commands(noise=False)
    assert len(quiet) == 5 and quiet[-1] != quiet[0]
    assert _v1_commands(noise=True) == quiet


def test_foreign_keys_handed_to_a_vehicle_are_ignored() -> None:
    config = _triangle()
    agent = VehicleAgent(config, "v1", MemoryBus(), ManualClock())
    before = dict(agent.controller.leader_pose)
    assert agent.handle(keys.pose("triangle", "v2"), encode_fields("pose", 2, 1, 0, 0, 0.0, [1, 2, 3, 0, 0, 0, 0.0, 0.0, 0.0, 0.0])) is None
    assert agent.controller.leader_pose == before


def test_bad_payloads_are_counted_and_the_vehicle_keeps_running() -> None:
    config = _triangle()
    bus = MemoryBus()
    agent = VehicleAgent(config, "v1", bus, ManualClock())
    key = keys.pose("triangle", "r")
    for payload in (b"junk", b"{}", encode_fields("pose", 99, 1, 0, 0, 0.0, [0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0])):
        agent.handle(key, payload)
    receiver = agent.receivers[key][0]
    assert receiver.dropped == {"malformed": 1, "schema": 1, "sysid": 1}
    assert not agent.controller.leader_pose


def test_vehicle_waits_for_leaders_then_decides_on_fresh_samples() -> None:
    config = _triangle()
    network = MemoryBus()
    clock = ManualClock()
    agent = VehicleAgent(config, "v1", network.sibling(), clock)
    feeder = network.sibling()
    feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 0, 0, 0.0, [-2.0, -4.0, 0.1, []]))
    assert agent.pending is not None  # waits for its leader
    assert agent.decide() is None  # the wait ran out with no leader heard: stand still
    assert (agent.stats.decisions, agent.stats.waits) == (0, 1)
    assert decode("cmd", [p for k, p in agent.bus.published if k.endswith("/cmd")][-1]).v == 0.0
    # a measurement at t = 0.05 with the leader's sample still at t = 0: wait, then decide when it arrives
    _feed_leaders(feeder, config, {"r": (0.0, -6.0, 0.0)}, 0, 0.0)
    feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 1, 0, 0.05, [-2.0, -4.0, 0.1, []]))
    assert agent.pending is not None and agent.stats.decisions == 0  # its leader's sample is from t = 0: wait
    _feed_leaders(feeder, config, {"r": (0.12, -6.0, 0.02)}, 1, 0.05)
    assert agent.pending is None and (agent.stats.decisions, agent.stats.waits) == (1, 1)
    made = agent.stats.last
    assert made is not None and made.t == 0.05 and made.leader_age == (0.0,)
    assert made.used == (("r", 1, 1, 0),)
    # the decision records, encoded without the model, are exactly what the model makes of them
    records = [p for k, p in agent.bus.published if k.endswith("/decision")]
    decoded = [decode("decision", p) for p in records]
    assert [r.model_dump_json().encode() for r in decoded] == records
    wait, track = decoded[0], decoded[-1]
    assert (wait.mode, wait.used, wait.v, wait.estimate_t) == ("wait", [], 0.0, -1.0)
    assert track.mode == "track" and track.world_seq == 1 and track.header.t == 0.05
    assert [(u.leader, u.pose_seq, u.refvel_seq, u.boot) for u in track.used] == [("r", 1, 1, 0)]
    assert (track.v, track.omega) == made.command
    assert track.estimate == tuple(config.controller.refvel0) and track.estimate_rate == (0.0, 0.0)


def test_a_vehicles_heartbeat_carries_its_latest_pose_and_command_for_the_live_table() -> None:
    config = _triangle()
    network = MemoryBus()
    agent = VehicleAgent(config, "v1", network.sibling(), ManualClock())
    feeder = network.sibling()

    def last_beat():
        return decode("heartbeat", [p for k, p in agent.bus.published if k == keys.heartbeat("triangle", "v1")][-1])

    agent.beat()
    assert (last_beat().pose_t, last_beat().pose, last_beat().command) == (None, None, None)  # nothing measured yet
    feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 0, 0, 0.0, [-2.0, -4.0, 0.1, []]))
    agent.decide()  # no leader heard: stands still
    agent.beat()
    assert (last_beat().pose_t, last_beat().pose, last_beat().command) == (0.0, (-2.0, -4.0, 0.1), (0.0, 0.0))
    _feed_leaders(feeder, config, {"r": (0.12, -6.0, 0.02)}, 1, 0.05)
    feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 1, 0, 0.05, [-2.1, -4.0, 0.1, []]))
    made = agent.stats.last
    assert made is not None and made.t == 0.05 and made.command != (0.0, 0.0)
    agent.beat()
    beat = last_beat()
    assert (beat.header.t, beat.pose_t, beat.pose, beat.command) == (0.05, 0.05, (-2.1, -4.0, 0.1), made.command)


def _running_vehicle(config, name: str):
    """A vehicle on the in-memory bus and the wall clock, its main loop on a thread (stopped by the caller)."""
    from agents.common import StopFlag
    from bus.clock import SystemClock

    network = MemoryBus()
    agent = VehicleAgent(config, name, network.sibling(), SystemClock())
    stop = StopFlag()
    thread = threading.Thread(target=agent.run, args=(stop,), daemon=True)
    thread.start()
    return agent, network.sibling(), stop, thread


def _seconds_until(condition, limit: float = 2.0) -> float:
    started = time.monotonic()
    while not condition() and time.monotonic() - started < limit:
        time.sleep(0.0005)
    return time.monotonic() - started


def test_a_vehicle_whose_leaders_are_late_decides_at_its_leader_wait_while_its_main_thread_sleeps() -> None:
    """The deadline is set on the transport's thread after the main thread went to sleep: its alarm wakes it
    (before, it slept on for up to 0.2 s, or until the next measurement: 26-193 ms for a 25 ms wait)."""
    config = _triangle()
    wait = config.run.leader_wait_s
    agent, feeder, stop, thread = _running_vehicle(config, "v1")
    try:
        _feed_leaders(feeder, config, {"r": (0.0, -6.0, 0.0)}, 0, 0.0)
        feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 0, 0, 0.0, [-2.0, -4.0, 0.1, []]))
        assert agent.stats.decisions == 1
        delays = []
        for k in range(1, 6):
            time.sleep(0.05 + 0.037 * k)  # at another phase of the main loop's sleep each time
            feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, k, 0, 0.05 * k, [-2.0, -4.0, 0.1, []]))
            delays.append(_seconds_until(lambda k=k: agent.stats.decisions == k + 1))  # no sample of r at 0.05 k
            _feed_leaders(feeder, config, {"r": (0.1 * k, -6.0, 0.0)}, k, 0.05 * k)
        assert agent.stats.decisions == 6
        assert min(delays) >= 0.9 * wait  # it waited for its leader
        assert max(delays) < wait + 0.095, delays
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive()


def test_a_delayed_message_is_released_on_time_while_the_main_thread_sleeps() -> None:
    data = config_dict("triangle")
    data["faults"] = [{"link": "r->v1", "delay_ms": 30}]
    config = parse_config(data)
    agent, feeder, stop, thread = _running_vehicle(config, "v1")
    try:
        delays = []
        for k in range(5):
            time.sleep(0.05 + 0.037 * k)
            before = agent.links["r"].receivers["pose"].accepted
            feeder.publish(keys.pose("triangle", "r"), encode_fields("pose", config.sysids["r"], 1, k, 0, 0.05 * k,
                                                                    [0, -6, 0, 0, 0, 0, 2.4, 0.4, 0.0, 0.0]))
            assert agent.links["r"].receivers["pose"].accepted == before  # held back
            delays.append(_seconds_until(lambda before=before: agent.links["r"].receivers["pose"].accepted == before + 1))
        assert min(delays) >= 0.027
        assert max(delays) < 0.03 + 0.06, delays
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive()


def test_world_stops_a_vehicle_whose_commands_answer_old_measurements_and_resumes_it() -> None:
    """A vehicle fallen behind (deciding on poses long queued) keeps sending, but each command is as old as the
    measurement it answers: the world stops it once, as it would a silent one, and lets it go when it catches up."""
    data = config_dict("triangle")
    data["run"].update(duration=2.0, command_timeout=0.5)
    config = parse_config(data)
    network = MemoryBus()
    world = WorldAgent(config, network.sibling(), ManualClock(), UnicyclePlant(config.actuator_limits), speed=1.0)
    talker = network.sibling()
    events: list[dict] = []
    talker.subscribe(keys.world_event("triangle"), lambda k, p: events.append(json.loads(p)))
    poses: list[bytes] = []
    seq = {"n": 0}

    def command_v1(key: str, payload: bytes) -> None:  # answers every measurement; from 0.5 to 1.2 s on ones 0.8 s old
        poses.append(payload)
        t = decode("world_pose", payload).header.t
        answered = t - 0.8 if 0.5 <= t < 1.2 else t
        talker.publish(keys.cmd("triangle", "v1"), encode_fields("cmd", 1, 1, seq["n"], 0, answered, [1.0, 0.0]))
        seq["n"] += 1

    talker.subscribe(keys.world_pose("triangle", "v1"), command_v1)
    world.alive = set(world.expected)
    stats = world.run(threading.Event())
    mine = [(e["what"], e["header"]["t"]) for e in events if e.get("vehicle") == "v1"]
    assert [what for what, _t in mine] == ["command_timeout", "command_resumed"], mine
    assert 0.5 <= mine[0][1] <= 0.56 and 1.2 <= mine[1][1] <= 1.26, mine
    assert stats.stopped_events == 1 and stats.commands["v1"] == 40  # the answer to the last pose comes after the end
    first, last = decode("world_pose", poses[0]), decode("world_pose", poses[-1])
    # 1 m/s for the first 0.5 s and the last 0.8 s: stood still while its commands were stale
    assert 1.2 < np.hypot(last.x - first.x, last.y - first.y) < 1.4


def test_world_holds_commands_and_stops_silent_vehicles() -> None:
    data = config_dict("triangle")
    data["run"].update(duration=2.0, command_timeout=0.5)
    config = parse_config(data)
    network = MemoryBus()
    clock = ManualClock()
    world = WorldAgent(config, network.sibling(), clock, UnicyclePlant(config.actuator_limits), speed=1.0)
    talker = network.sibling()
    events: list[dict] = []
    talker.subscribe(keys.world_event("triangle"), lambda k, p: events.append(json.loads(p)))
    poses: list[bytes] = []
    talker.subscribe(keys.world_pose("triangle", "v1"), lambda k, p: poses.append(p))
    seq = {"n": 0}

    def command_v1(key: str, payload: bytes) -> None:  # v1 answers each measurement until t = 1
        t = decode("world_pose", payload).header.t
        if t < 1.0:
            talker.publish(keys.cmd("triangle", "v1"), encode_fields("cmd", 1, 1, seq["n"], 0, t, [1.0, 0.0]))
            seq["n"] += 1

    talker.subscribe(keys.world_pose("triangle", "v1"), command_v1)
    world.alive = set(world.expected)  # everyone "sent a heartbeat"
    stats = world.run(threading.Event())
    assert stats.ticks == 41 and stats.stopped_events == 1
    timeouts = [e for e in events if e["what"] == "command_timeout"]
    assert [e["vehicle"] for e in timeouts] == ["v1"]
    assert 1.45 <= timeouts[0]["header"]["t"] <= 1.56
    first = decode("world_pose", poses[0])
    last = decode("world_pose", poses[-1])
    # v1 drove at 1 m/s until its last command (t < 1) went stale (0.5 s later), then stood still
    travelled = np.hypot(last.x - first.x, last.y - first.y)
    assert 1.4 < travelled < 1.56
    # v2 and v3 never commanded: did not move
    assert np.allclose(world.pose[1:], [v.pose for v in config.vehicles[1:]])


def test_an_inbox_hands_items_over_in_order_and_wakes_a_taker_that_waits() -> None:
    """The world's and the reference's inbox: callbacks append without a lock; a taker waiting in get is
    woken by the next callback (without the wake-up it would wait its whole 60 s)."""
    clock = ManualClock()
    inbox = Inbox(clock)
    assert inbox.get(timeout=0.0) is None and inbox.drain() == []
    for index in range(3):
        inbox.callback(f"k{index}", bytes([index]))
        clock.advance(0.5)
    assert [(key, payload) for key, payload, _ in inbox.drain()] == [("k0", b"\0"), ("k1", b"\1"), ("k2", b"\2")]
    inbox.callback("k3", b"3")
    assert inbox.get(timeout=0.0) == ("k3", b"3", clock.wall_ns())
    got: list[tuple[str, bytes, int] | None] = []
    taker = threading.Thread(target=lambda: got.append(inbox.get(timeout=60.0)), daemon=True)
    taker.start()
    try:
        assert wait_for(lambda: inbox._waiting == 1, timeout=20, poll=0.01)  # it waits in get
        inbox.callback("k4", b"4")
        taker.join(timeout=20)
        assert not taker.is_alive() and [item[0] if item else None for item in got] == ["k4"]
    finally:
        inbox.callback("end", b"")  # never leave the thread waiting
    assert inbox.get(timeout=0.01) == ("end", b"", clock.wall_ns()) and inbox.get(timeout=0.01) is None


def test_the_world_hears_every_cmd_on_one_subscription_and_drops_keys_of_no_vehicle() -> None:
    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    bus = network.sibling()
    world = WorldAgent(config, bus, ManualClock(), UnicyclePlant(config.actuator_limits))
    assert bus.subscriptions == ("fleet/triangle/*/cmd", keys.heartbeats("triangle"))
    talker = network.sibling()
    talker.publish(keys.cmd("triangle", "v2"), encode_fields("cmd", config.sysids["v2"], 1, 0, 0, 0.0, [1.5, 0.25]))
    talker.publish("fleet/triangle/ghost/cmd", encode_fields("cmd", 99, 1, 0, 0, 0.0, [9.0, 9.0]))
    world.take_commands()
    assert world.stats.unknown_commands == 1
    assert world.stats.commands == {"v1": 0, "v2": 1, "v3": 0}
    assert world.command.tolist() == [[0.0, 0.0], [1.5, 0.25], [0.0, 0.0]]


def test_a_vehicle_measures_its_leaders_clock_offset_over_the_bus() -> None:
    from bus import clock_sync

    config = _triangle()
    bus = MemoryBus()
    leader_clock = ManualClock(start_ns=1_700_000_000_000_000_000 - 2_500_000_000)  # r's clock 2.5 s behind
    bus.sibling().serve(keys.time("triangle", "r"), lambda payload: clock_sync.serve(leader_clock, payload))
    agent = VehicleAgent(config, "v1", bus, ManualClock())
    agent.beat()  # the heartbeat also runs one exchange with each leader
    estimate = agent.clocks["r"].estimate()
    assert estimate is not None and estimate.offset == -2_500_000_000
    assert all(r.clock_offset_ns == -2_500_000_000 for r in agent.links["r"].receivers.values())
    agent.beat()  # the next link report carries it (the first went out before any exchange)
    first, second = (decode("link", p) for k, p in bus.published if k == keys.link("triangle", "v1"))
    assert {e.clock_offset_ms for e in first.links} == {0.0} and {e.clock_offset_ms for e in second.links} == {-2500.0}


def test_a_reference_that_hears_only_the_worlds_last_clock_message_ends_without_failing() -> None:
    """Started just before the end (no world heartbeat yet): the run ended before it started, which is no failure."""
    from agents.process import _failed
    from agents.reference import ReferenceAgent
    from bus.link import LinkPublisher, Sender
    from bus.messages import COMPID_WORLD, WORLD_SYSID

    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    clock = ManualClock()
    reference = ReferenceAgent(config, network.sibling(), clock, instance=3)
    world_clock = LinkPublisher(network.sibling(), keys.world_clock("triangle"), "clock", Sender(WORLD_SYSID, COMPID_WORLD, 1, 3), clock)
    world_clock.send_message({"speed": 1.0, "running": False}, 0.0)
    assert reference.run(threading.Event()) == 0
    assert reference.ended == "the world finished the run"
    assert not _failed(reference.watch)


def test_a_leader_silent_before_the_run_starts_is_not_declared_lost_and_one_silent_after_it_is() -> None:
    """The wait before the start (heartbeats only, some dropped by a link's faults) is no silence of the run."""
    config = _triangle()
    network = MemoryBus()
    clock = ManualClock()
    agent = VehicleAgent(config, "v1", network.sibling(), clock)
    events: list[dict] = []
    network.sibling().subscribe(keys.event("triangle", "v1"), lambda key, payload: events.append(json.loads(payload)))
    others, world = network.sibling(), network.sibling()
    _feed_leaders(others, config, {"r": (0.0, -6.0, 0.0)}, 0, 0.0)  # r heard once, then silent
    clock.advance(10 * config.links.link_timeout)  # a long start: the world waits for everyone's heartbeat
    agent.check_links()
    assert not [e for e in events if e["what"] == "link_lost"]
    world.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 0, 0, 0.0, [-2.0, -4.0, 0.1, []]))
    clock.advance(0.5 * config.links.link_timeout)
    agent.check_links()
    assert not [e for e in events if e["what"] == "link_lost"]  # the run has run half a timeout: not yet
    clock.advance(0.6 * config.links.link_timeout)
    agent.check_links()
    assert [e["leader"] for e in events if e["what"] == "link_lost"] == ["r"]  # silent a whole timeout of the run
