"""What a vehicle does when its leaders are late, lost, or come back."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import config_dict

from agents.vehicle import VehicleAgent
from bus import keys
from bus.clock import ManualClock
from bus.codec import decode, encode_fields
from bus.memory import MemoryBus
from bus.messages import Header, Pose, RefVel, WorldPose
from fleet.config import parse_config
from fleet.core.kinematics import integrate_unicycle
from fleet.sim.controller import VehicleController


def _config(**links: object):
    data = config_dict("triangle")
    data["links"] = links
    return parse_config(data)


def _leader(ctrl: VehicleController, t: float, seq: int = 0) -> None:
    header = Header(sysid=4, compid=1, seq=seq, stamp=0, t=t)
    ctrl.on_leader_pose("r", Pose(header=header, x=0.0, y=-6.0, theta=0.0, xe=0, ye=0, thetae=0, v=2.4, omega=0.4))
    ctrl.on_leader_refvel("r", RefVel(header=header, v_hat=2.4, omega_hat=0.4, v_hat_rate=0.0, omega_hat_rate=0.0))


def _measure(ctrl: VehicleController, t: float, seq: int = 0):
    return ctrl.on_world_pose(WorldPose(header=Header(sysid=0, compid=2, seq=seq, stamp=0, t=t), x=-2.0, y=-4.0, theta=0.0))


def test_track_then_predict_then_stop_as_the_sample_ages() -> None:
    ctrl = VehicleController(_config(max_age=0.5, hold_s=2.0, on_leader_lost="predict"), "v1")
    _leader(ctrl, 0.0)
    assert _measure(ctrl, 0.1).mode == "track"
    predicted = _measure(ctrl, 1.0, 1)
    assert predicted.mode == "predict" and predicted.leader_age == (1.0,)
    assert _measure(ctrl, 2.5, 2).mode == "stop"
    stopped = _measure(ctrl, 3.0, 3)
    assert stopped.mode == "stop" and stopped.command == (0.0, 0.0)
    _leader(ctrl, 3.05, 1)  # the leader is back
    assert _measure(ctrl, 3.1, 4).mode == "track"


def test_stop_policy_stops_as_soon_as_the_sample_is_too_old() -> None:
    ctrl = VehicleController(_config(max_age=0.5, on_leader_lost="stop"), "v1")
    _leader(ctrl, 0.0)
    assert _measure(ctrl, 0.6).command == (0.0, 0.0)


def test_prediction_dead_reckons_the_leader_with_its_own_velocities() -> None:
    ctrl = VehicleController(_config(max_age=0.5, hold_s=5.0), "v1")
    fresh = VehicleController(_config(max_age=0.5, hold_s=5.0), "v1")
    _leader(ctrl, 0.0)
    predicted = _measure(ctrl, 1.0)
    moved = integrate_unicycle(np.array([[0.0, -6.0, 0.0]]), np.array([2.4]), np.array([0.4]), 1.0)[0]
    header = Header(sysid=4, compid=1, seq=0, stamp=0, t=1.0)
    fresh.on_leader_pose("r", Pose(header=header, x=moved[0], y=moved[1], theta=moved[2], xe=0, ye=0, thetae=0, v=2.4, omega=0.4))
    fresh.on_leader_refvel("r", RefVel(header=header, v_hat=2.4, omega_hat=0.4, v_hat_rate=0.0, omega_hat_rate=0.0))
    np.testing.assert_allclose(predicted.error, _measure(fresh, 1.0).error, atol=1e-12)


def test_delay_compensation_uses_the_sample_moved_to_now() -> None:
    plain = VehicleController(_config(), "v1")
    compensated = VehicleController(_config(delay_compensation=True), "v1")
    for ctrl in (plain, compensated):
        _leader(ctrl, 0.0)
    a, b = _measure(plain, 0.2), _measure(compensated, 0.2)
    assert a.mode == b.mode == "track"
    # the compensated setpoint is 0.2 s further along the reference's arc (about 0.48 m)
    shift = np.hypot(a.error[0] - b.error[0], a.error[1] - b.error[1])
    assert shift == pytest.approx(2.4 * 0.2, rel=0.02)


def test_vehicle_delays_injected_messages_and_declares_lost_links() -> None:
    data = config_dict("triangle")
    data["links"] = {"link_timeout": 1.0}
    data["faults"] = [{"link": "r->v1", "delay_ms": 300}]
    config = parse_config(data)
    network, clock = MemoryBus(), ManualClock()
    agent = VehicleAgent(config, "v1", network.sibling(), clock)
    feeder = network.sibling()
    events: list[dict] = []
    feeder.subscribe(keys.event("triangle", "v1"), lambda k, p: events.append(decode("event", p).model_dump()))
    feeder.publish(keys.pose("triangle", "r"), encode_fields("pose", 4, 1, 0, clock.wall_ns(), 0.0, [0, -6, 0, 0, 0, 0, 2.4, 0.4, 0.0, 0.0]))
    assert "r" not in agent.controller.leader_pose  # held back by the injected delay
    clock.advance(0.29)
    agent.release_delayed()
    assert "r" not in agent.controller.leader_pose
    clock.advance(0.02)
    agent.release_delayed()
    assert "r" in agent.controller.leader_pose
    latency = agent.links["r"].receivers["pose"].last_latency_ms
    assert latency == pytest.approx(310.0, abs=1.0)
    # the run starts (the world's first measurement): silence counts from here on
    feeder.publish(keys.world_pose("triangle", "v1"), encode_fields("world_pose", 0, 2, 0, 0, 0.0, [-2.0, -4.0, 0.1, []]))
    clock.advance(1.2)
    agent.check_links()
    assert [e["what"] for e in events] == ["link_lost"] and events[0]["leader"] == "r"
    feeder.publish(keys.heartbeat("triangle", "r"), encode_fields("heartbeat", 4, 1, 0, clock.wall_ns(), 0.0, ["reference", "ok", [], {}, 0.0, 0.0, {}, 0, "", False, [], None, None, None]))
    assert [e["what"] for e in events] == ["link_lost"]  # its heartbeat is delayed too
    clock.advance(0.31)
    agent.release_delayed()
    assert [e["what"] for e in events] == ["link_lost", "link_restored"]
