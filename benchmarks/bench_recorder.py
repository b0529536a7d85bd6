"""Recorder throughput: messages per second written to MCAP without loss.

A real `fleet agent recorder` process records while this process publishes
pre-encoded pose messages over Zenoh at fixed rates; the log is then read
back and every sequence number accounted for. Prints a table, then one JSON
line.

With ``--kill-after S`` the recorder is SIGKILLed S seconds into each rate's
publishing instead (the publishing stops there): what its cut log lacks of
what was sent by then, in messages and in seconds at that rate, is what a
crash loses (the target: about half a second, its chunk flush period).

    python benchmarks/bench_recorder.py [--rates 20000,50000,80000] [--seconds 5] [--kill-after 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench_latency import (
    cpu_seconds,  # beside this file (the script's folder is on sys.path)
)

from bus.codec import encode_fields
from bus.settings import BusSettings, free_loopback_port
from bus.zenoh_bus import ZenohBus, use_fleet_runtime
from fleet.deploy.generate import dump_toml, tree_config_data
from fleet.log.reader import LogReader

TOPICS = 20


def one_rate(rate: int, seconds: float, tmp: Path, kill_after: float | None = None) -> dict[str, float]:
    data = tree_config_data(TOPICS, name="bench")
    config_path = tmp / "bench.toml"
    config_path.write_text(dump_toml(data))
    out = tmp / f"rec{rate}.mcap"
    hub = f"tcp/127.0.0.1:{free_loopback_port()}"
    heard = threading.Event()
    with ZenohBus(BusSettings("peer", (hub,), ())) as bus:
        bus.subscribe("fleet/bench/recorder/heartbeat", lambda k, p: heard.set())
        recorder = subprocess.Popen(
            # its run instance given: it records this process's messages of instance 1 without a world to find it
            [sys.executable, "-m", "fleet", "agent", "recorder", str(config_path), "--out", str(out), "--hub", hub, "--instance", "1"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )
        try:
            if not heard.wait(30):
                raise RuntimeError("the recorder did not come up")
            time.sleep(0.5)
            count = int(rate * seconds)
            keys_ = [f"fleet/bench/v{k + 1}/pose" for k in range(TOPICS)]
            payloads = [
                (keys_[i % TOPICS], encode_fields("pose", i % TOPICS + 1, 1, i // TOPICS, 0, 0.0, [1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                                                   instance=1))
                for i in range(count)
            ]
            batch = max(1, rate // 1000)  # publish in 1 ms bursts
            cpu_before = cpu_seconds(recorder.pid)
            start = time.perf_counter()
            for first in range(0, count, batch):
                for key, payload in payloads[first:first + batch]:
                    bus.publish(key, payload)
                if kill_after is not None and time.perf_counter() - start >= kill_after:
                    recorder.kill()  # a crash: what was sent so far is what the log should hold
                    count = min(count, first + batch)
                    break
                ahead = start + (first + batch) / rate - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)
            publish_s = time.perf_counter() - start
            if kill_after is not None:
                recorder.wait(timeout=30)
                written = sum(1 for r in LogReader(out).records() if r.kind == "pose")  # the cut file, up to its last chunk
                return {"rate_target": rate, "published_per_s": count / publish_s, "written": written, "sent": count,
                        "lost": count - written, "lost_s": (count - written) / rate, "killed_after_s": publish_s}
            time.sleep(1.0)
            cpu = cpu_seconds(recorder.pid) - cpu_before  # the messages' share, and 1 s of idling
            drain_start = time.perf_counter()
            recorder.send_signal(signal.SIGTERM)
            recorder.wait(timeout=120)
            drain_s = time.perf_counter() - drain_start
        finally:
            if recorder.poll() is None:
                recorder.kill()
    written = sum(1 for r in LogReader(out).records() if r.kind == "pose")
    return {
        "rate_target": rate,
        "published_per_s": count / publish_s,
        "written": written,
        "sent": count,
        "lost": count - written,
        "drain_after_stop_s": drain_s,
        "recorder_cpu_us_per_message": cpu / count * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="20000,50000,65000,80000")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--kill-after", type=float, default=None, help="SIGKILL the recorder this many seconds in: what a crash loses")
    args = parser.parse_args()
    runtime = use_fleet_runtime()  # what every process of the run will use (they inherit it): recorded with the figures
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (int(x) for x in args.rates.split(",")):
            row = one_rate(rate, args.seconds, Path(tmp), args.kill_after)
            rows.append(row)
            if args.kill_after is not None:
                print(f"target {rate:6d} msg/s: SIGKILL after {row['killed_after_s']:.2f} s; the cut log holds {row['written']} of the "
                      f"{row['sent']} sent (lost {row['lost']}: {row['lost_s']:.2f} s of messages)", flush=True)
                continue
            print(f"target {rate:6d} msg/s: published {row['published_per_s']:8.0f}/s, written {row['written']} of {row['sent']} "
                  f"(lost {row['lost']}), recorder CPU {row['recorder_cpu_us_per_message']:.2f} us a message, drained {row['drain_after_stop_s']:.1f} s after stop", flush=True)
    lossless = [r["published_per_s"] for r in rows if r["lost"] == 0 and args.kill_after is None]
    figures = {f"rate{r['rate_target']}_{k}": v for r in rows for k, v in r.items() if k != "rate_target"}
    figures["max_lossless_msgs_per_s"] = max(lossless) if lossless else 0.0
    figures["cpu_count"] = os.cpu_count()
    figures["zenoh_runtime"] = runtime
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
