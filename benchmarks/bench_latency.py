"""Latency: world pose published -> that vehicle's command received by the world.

Beside it, in the same process and at the same message rate, a raw
zenoh-python ping-pong between two processes (the floor any Zenoh-based
design pays), in interleaved rounds: the ratio is the median of the rounds'.
The vehicle is a real `fleet agent vehicle` process; this process plays the
world and the reference. A third run in each round puts a null vehicle
(`null_vehicle.py`: a vehicle's subscriptions and sends on raw zenoh-python,
no control) in its place: what the same traffic costs without fleet's Python.
Prints a table, then one JSON line.

With ``--foxglove``, rounds of three runs each, in turn: without the live
view; with it and a client (its own process) taking what Foxglove takes with
the shipped layout open (``layout``: frames, scene, poses, link reports); and
with a client taking every channel (``all``). The order turns from round to
round, so that drift of the machine's load falls on each alike; the ratios
are the medians over the rounds of each round's ratio to its own run without.

    python benchmarks/bench_latency.py [--rate 100] [--seconds 10] [--rounds 3] [--foxglove]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import null_vehicle  # beside this file (the script's folder is on sys.path)
import numpy as np
import zenoh  # the raw baseline only; fleet itself talks through bus/

from bus import keys
from bus.clock import SystemClock
from bus.link import LinkPublisher, Sender
from bus.messages import COMPID_CONTROLLER, COMPID_WORLD, WORLD_SYSID
from bus.settings import BusSettings, free_loopback_port
from bus.zenoh_bus import ZenohBus, use_fleet_runtime, zenoh_config
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.foxglove.layout import layout_topics

PONGER = """
import json, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
with zenoh.open(conf) as session:
    pong = session.declare_publisher("bench/pong")
    sub = session.declare_subscriber("bench/ping", lambda sample: pong.put(sample.payload))
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
"""


def percentiles(samples: list[float]) -> dict[str, float]:
    values = np.array(samples) * 1e6
    return {"p50_us": float(np.percentile(values, 50)), "p99_us": float(np.percentile(values, 99)), "n": int(values.size)}


def raw_ping_pong(rate: float, seconds: float) -> list[float]:
    hub = f"tcp/127.0.0.1:{free_loopback_port()}"
    settings = BusSettings("peer", (hub,), ())
    arrivals: dict[int, float] = {}
    done = threading.Event()
    with zenoh.open(zenoh_config(settings)) as session:
        def on_pong(sample: zenoh.Sample) -> None:
            arrivals[int(sample.payload.to_bytes())] = time.perf_counter()

        sub = session.declare_subscriber("bench/pong", on_pong)
        ping = session.declare_publisher("bench/ping")
        child = subprocess.Popen([sys.executable, "-c", PONGER, hub], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        try:
            child.stdout.readline()  # ready
            for warm in range(50):  # until the route exists
                ping.put(str(-1 - warm).encode())
                time.sleep(0.02)
            sent: dict[int, float] = {}
            for k in range(int(rate * seconds)):
                sent[k] = time.perf_counter()
                ping.put(str(k).encode())
                time.sleep(max(0.0, sent[k] + 1.0 / rate - time.perf_counter()))
            time.sleep(0.2)
        finally:
            child.stdin.close()
            child.wait(timeout=10)
        del sub, done
    return [arrivals[k] - sent[k] for k in sent if k in arrivals]


VIEWER = """
import json, sys, time
from websockets.sync.client import connect
# as Foxglove would: subscribe to the channels named in argv[2] (a JSON list, or "all"); print the count when stdin closes
topics = None if sys.argv[2] == "all" else set(json.loads(sys.argv[2]))
deadline = time.monotonic() + 30
while True:
    try:
        ws = connect(sys.argv[1], subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=2.0, max_size=None)
        break
    except OSError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.2)
import threading
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
subscribed, received = set(), 0
with ws:
    while not done.is_set():
        try:
            frame = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        except Exception:
            break
        if isinstance(frame, str):
            message = json.loads(frame)
            if message.get("op") == "advertise":
                fresh = [c["id"] for c in message["channels"] if c["id"] not in subscribed and (topics is None or c["topic"] in topics)]
                subscribed.update(fresh)
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in fresh]}))
        else:
            received += 1
print(received, flush=True)
"""


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a live process (Linux /proc), s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fleet_round_trip(rate: float, seconds: float, foxglove: str | None = None,
                     null: bool = False, null_codec: bool = False) -> tuple[list[float], int, int, dict[str, float]]:
    """Pose -> cmd samples (s), commands missing, messages the client got, CPU seconds per process.

    `foxglove`: None (no live view), ``"layout"`` or ``"all"`` (what its client takes).
    `null`: the vehicle is a :mod:`null_vehicle` process (`null_codec`: with fleet's codec).
    """
    hub = f"tcp/127.0.0.1:{free_loopback_port()}"
    data = {
        "run": {"name": "latency", "duration": 3600.0, "dt": 0.01, "control_rate": 100.0},
        "reference": {"kind": "circle", "center": [0.0, 0.0], "radius": 10.0, "rate": 0.2},
        "controller": {"law": "consensus", "c1": 1.0, "c2": 1.0},
        "vehicles": [{"name": "v1", "pose": [10.0, 0.0, 1.57]}],
        "edges": [{"leader": "r", "follower": "v1"}],
    }
    config = parse_config(data)
    clock = SystemClock()
    arrivals: dict[float, float] = {}
    heard = threading.Event()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "latency.toml"
        path.write_text(dump_toml(data))
        with ZenohBus(BusSettings("peer", (hub,), ())) as bus:
            def on_cmd(key: str, payload: bytes) -> None:
                now = time.perf_counter()  # first, as the raw ponger's callback does
                arrivals.setdefault(json.loads(payload)["header"]["t"], now)

            bus.subscribe(keys.cmd("latency", "v1"), on_cmd)
            bus.subscribe(keys.heartbeat("latency", "v1"), lambda k, p: heard.set())
            if null:
                argv = null_vehicle.command(path, "v1", hub, instance=1, codec=null_codec)
            else:
                argv = [sys.executable, "-m", "fleet", "agent", "vehicle", str(path), "--vehicle", "v1", "--hub", hub, "--instance", "1"]
            vehicle = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            view = client = None
            received = 0
            if foxglove is not None:  # the live view of fleet up --foxglove, and a client (its own process)
                port = free_loopback_port()
                view = subprocess.Popen(
                    [sys.executable, "-m", "fleet", "agent", "foxglove", str(path), "--hub", hub, "--instance", "1",
                     "--foxglove", f"127.0.0.1:{port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                taken = "all" if foxglove == "all" else json.dumps(layout_topics(config))
                client = subprocess.Popen([sys.executable, "-c", VIEWER, f"ws://127.0.0.1:{port}", taken], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True)
            cpu: dict[str, float] = {}
            try:
                heard.wait(timeout=30)
                # the vehicle's run instance is given (--instance 1): it takes no world heartbeat to find it
                reference = Sender(config.sysids["r"], COMPID_CONTROLLER, clock.wall_ns(), instance=1)
                ref_pose = LinkPublisher(bus, keys.pose("latency", "r"), "pose", reference, clock)
                ref_vel = LinkPublisher(bus, keys.refvel("latency", "r"), "refvel", reference, clock)
                world = LinkPublisher(bus, keys.world_pose("latency", "v1"), "world_pose",
                                      Sender(WORLD_SYSID, COMPID_WORLD, clock.wall_ns(), instance=1), clock)
                model = config.reference_model
                sent: dict[float, float] = {}
                warmup = 50
                cpu_before = 0.0
                for k in range(warmup + int(rate * seconds)):
                    if k == warmup:  # the vehicle's CPU over the measured ticks only (not its start-up)
                        cpu_before = cpu_seconds(vehicle.pid)
                    t = k * 0.01
                    s = model.state(t)
                    ref_pose.send(t, (float(s.x[0]), float(s.y[0]), float(s.theta[0]), 0.0, 0.0, 0.0, float(s.v[0]), float(s.omega[0]), float(s.v_dot[0]), float(s.omega_dot[0])))
                    ref_vel.send(t, (float(s.v[0]), float(s.omega[0]), 0.0, 0.0))
                    start = time.perf_counter()
                    world.send(t, (float(s.x[0]) - 1.0, float(s.y[0]), float(s.theta[0]), []))
                    if k >= warmup:
                        sent[t] = start
                    time.sleep(max(0.0, start + 1.0 / rate - time.perf_counter()))
                cpu["vehicle_per_tick"] = (cpu_seconds(vehicle.pid) - cpu_before) / int(rate * seconds)
                time.sleep(0.3)
                cpu["vehicle"] = cpu_seconds(vehicle.pid)
                if view is not None and client is not None:
                    cpu["view"], cpu["client"] = cpu_seconds(view.pid), cpu_seconds(client.pid)
            finally:
                vehicle.terminate()
                vehicle.wait(timeout=10)
                if client is not None:
                    output, _ = client.communicate(input="", timeout=20)  # closing its stdin ends it
                    received = int(output.split()[-1]) if output.split() else 0
                if view is not None:
                    view.terminate()
                    view.wait(timeout=10)
    samples = [arrivals[t] - sent[t] for t in sent if t in arrivals]
    return samples, len(sent) - len(samples), received, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=100.0, help="messages per second, both measurements")
    parser.add_argument("--seconds", type=float, default=10.0, help="per run")
    parser.add_argument("--foxglove", action="store_true", help="also measure with the live view (fleet up --foxglove) serving a client")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of (raw, fleet); with --foxglove also of (without, layout, all)")
    parser.add_argument("--zenoh-defaults", action="store_true",
                        help="every process on Zenoh's default runtime (ZENOH_RUNTIME='()') instead of fleet's")
    parser.add_argument("--null-codec", action="store_true", help="the null vehicle decodes and encodes with fleet's codec")
    args = parser.parse_args()
    if args.zenoh_defaults:
        os.environ["ZENOH_RUNTIME"] = "()"
    # one runtime for both sides: this process (pinger and world), the ponger and the vehicle inherit it
    runtime = use_fleet_runtime()
    # raw, null and fleet in interleaved rounds (the order turning each round): this VM's noise drifts over minutes
    raw_rounds, null_rounds, fleet_rounds, missing = [], [], [], 0
    kinds = ["raw", "null", "fleet"]
    for k in range(args.rounds):
        for which in kinds[k % 3:] + kinds[:k % 3]:
            if which == "raw":
                raw_rounds.append(percentiles(raw_ping_pong(args.rate, args.seconds)))
            else:
                samples, lost, _, cpu = fleet_round_trip(args.rate, args.seconds, null=which == "null", null_codec=args.null_codec)
                stats = percentiles(samples) | {"vehicle_cpu_per_tick_us": cpu["vehicle_per_tick"] * 1e6}
                (null_rounds if which == "null" else fleet_rounds).append(stats)
                missing += lost if which == "fleet" else 0
    ratios = [f["p50_us"] / r["p50_us"] for f, r in zip(fleet_rounds, raw_rounds)]
    null_ratios = [n["p50_us"] / r["p50_us"] for n, r in zip(null_rounds, raw_rounds)]
    fleet_to_null = [f["p50_us"] / n["p50_us"] for f, n in zip(fleet_rounds, null_rounds)]
    p99_ratios = [f["p99_us"] / r["p99_us"] for f, r in zip(fleet_rounds, raw_rounds)]
    raw = {key: float(np.median([r[key] for r in raw_rounds])) for key in ("p50_us", "p99_us")}
    fleet = {key: float(np.median([f[key] for f in fleet_rounds])) for key in ("p50_us", "p99_us")}
    figures: dict[str, object] = {
        "rate_hz": args.rate, "rounds": args.rounds, "seconds_per_run": args.seconds,
        "raw_ping_pong_p50_us": raw["p50_us"], "raw_ping_pong_p99_us": raw["p99_us"],
        "fleet_pose_to_cmd_p50_us": fleet["p50_us"], "fleet_pose_to_cmd_p99_us": fleet["p99_us"],
        "fleet_missing_commands": missing,
        "vehicle_cpu_per_tick_us": float(np.median([f["vehicle_cpu_per_tick_us"] for f in fleet_rounds])),
        "vehicle_cpu_per_tick_us_rounds": [f["vehicle_cpu_per_tick_us"] for f in fleet_rounds],
        "zenoh_runtime": runtime, "null_vehicle_codec": "fleet" if args.null_codec else "none",
        "null_vehicle_pose_to_cmd_p50_us": float(np.median([n["p50_us"] for n in null_rounds])),
        "null_vehicle_cpu_per_tick_us": float(np.median([n["vehicle_cpu_per_tick_us"] for n in null_rounds])),
        "null_vehicle_cpu_per_tick_us_rounds": [n["vehicle_cpu_per_tick_us"] for n in null_rounds],
        "p50_ratio_null_to_raw": float(np.median(null_ratios)), "p50_ratio_fleet_to_null": float(np.median(fleet_to_null)),
        "p50_ratio_fleet_to_raw": float(np.median(ratios)), "p50_ratios_fleet_to_raw": ratios,
        "p99_ratio_fleet_to_raw": float(np.median(p99_ratios)),
        "cpu_count": os.cpu_count(),
    }
    for k, (r, n, f) in enumerate(zip(raw_rounds, null_rounds, fleet_rounds)):
        print(f"round {k + 1}: raw zenoh ping-pong p50 {r['p50_us']:6.0f} us  null vehicle {n['p50_us']:6.0f} us  "
              f"fleet world pose -> cmd p50 {f['p50_us']:6.0f} us  ratio {ratios[k]:.2f}  "
              f"vehicle CPU {f['vehicle_cpu_per_tick_us']:5.0f} us a tick (null {n['vehicle_cpu_per_tick_us']:5.0f})")
    print(f"median ratio p50 {figures['p50_ratio_fleet_to_raw']:.2f} (target <= 1.5); {missing} commands missing")
    if args.foxglove:
        modes: list[str | None] = [None, "layout", "all"]
        rounds: list[dict[str, dict[str, float]]] = []
        for k in range(args.rounds):
            result: dict[str, dict[str, float]] = {}
            for mode in modes[k % 3:] + modes[:k % 3]:  # the order turns each round
                samples, lost, served, cpu = fleet_round_trip(args.rate, args.seconds, foxglove=mode)
                stats = percentiles(samples)
                result[mode or "without"] = {"p50_us": stats["p50_us"], "p99_us": stats["p99_us"], "missing": lost,
                                             "to_client": served, "view_cpu_s": cpu.get("view", 0.0), "client_cpu_s": cpu.get("client", 0.0),
                                             "vehicle_cpu_s": cpu.get("vehicle", 0.0)}
            rounds.append(result)
            line = "  ".join(f"{name} p50 {r['p50_us']:5.0f} us" for name, r in result.items())
            print(f"round {k + 1}: {line}")
        for mode in ("layout", "all"):
            ratios = [r[mode]["p50_us"] / r["without"]["p50_us"] for r in rounds]
            p99_ratios = [r[mode]["p99_us"] / r["without"]["p99_us"] for r in rounds]
            figures.update({
                f"foxglove_{mode}_p50_ratio_to_without": float(np.median(ratios)),
                f"foxglove_{mode}_p50_ratios": ratios,
                f"foxglove_{mode}_p99_ratio_to_without": float(np.median(p99_ratios)),
                f"foxglove_{mode}_missing_commands": sum(int(r[mode]["missing"]) for r in rounds),
                f"foxglove_{mode}_messages_to_client": [int(r[mode]["to_client"]) for r in rounds],
                f"foxglove_{mode}_view_cpu_s": [r[mode]["view_cpu_s"] for r in rounds],
                f"foxglove_{mode}_client_cpu_s": [r[mode]["client_cpu_s"] for r in rounds],
            })
            print(f"with the view, client taking {mode:6s}: p50 {np.median(ratios):.2f}x without (rounds: "
                  + ", ".join(f"{x:.2f}" for x in ratios) + ")")
        figures["foxglove_without_p50_us"] = [r["without"]["p50_us"] for r in rounds]
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
