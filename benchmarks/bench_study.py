"""Delay-injection study: formation error vs delay and drop on one link, with and
without delay compensation, on configs/triangle.toml run by `fleet up`.

The faults sit on v1->v3 and v2->v3 (both of v3's leaders). For each setting
the run's formation error is reported as the max over the last 10 % (v3, the
affected vehicle, and the worst of all). Prints a table, saves a plot, and
ends with one JSON line.

    python benchmarks/bench_study.py [--duration 30] [--speed 3] [--out study.png]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fleet.analysis import load_run, report  # noqa: E402
from fleet.generate import dump_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DELAYS_MS = (0, 50, 100, 200, 500)
DROPS = (0.0, 0.1, 0.3, 0.5)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_run(tmp: Path, compensation: bool, delay_ms: float, drop: float, duration: float, speed: float) -> dict[str, float]:
    import tomllib

    data = tomllib.loads((ROOT / "configs" / "triangle.toml").read_text())
    data["links"] = {"delay_compensation": compensation}
    data["faults"] = [{"link": "*->v3", "delay_ms": delay_ms, "drop": drop, "seed": 1}] if (delay_ms or drop) else []
    name = f"study_{int(compensation)}_{int(delay_ms)}_{int(drop * 100)}"
    config = tmp / f"{name}.toml"
    config.write_text(dump_toml(data))
    out = tmp / f"{name}.mcap"
    argv = [sys.executable, "-m", "fleet", "up", str(config), "--duration", str(duration), "--speed", str(speed),
            "--out", str(out), "--hub", f"tcp/127.0.0.1:{free_port()}", "-q"]
    result = subprocess.run(argv, capture_output=True, timeout=600)
    if result.returncode != 0:
        raise RuntimeError(result.stdout.decode(errors="replace")[-2000:])
    rows = {r.name: r for r in report(load_run(out))}
    return {"v3": rows["v3"].max_formation_error_last_10pct, "worst": max(r.max_formation_error_last_10pct for r in rows.values())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--speed", type=float, default=3.0)
    parser.add_argument("--out", type=Path, default=Path("study.png"))
    args = parser.parse_args()
    results: dict[str, float] = {}
    table: dict[tuple[str, bool, float], float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for compensation in (False, True):
            for delay in DELAYS_MS:
                err = one_run(Path(tmp), compensation, delay, 0.0, args.duration, args.speed)
                table[("delay", compensation, delay)] = err["v3"]
                results[f"delay{delay}ms_comp{int(compensation)}_v3_m"] = err["v3"]
                print(f"delay {delay:4d} ms, compensation {'on ' if compensation else 'off'}: v3 {err['v3']:.4f} m, worst {err['worst']:.4f} m", flush=True)
            for drop in DROPS[1:]:
                err = one_run(Path(tmp), compensation, 0.0, drop, args.duration, args.speed)
                table[("drop", compensation, drop)] = err["v3"]
                results[f"drop{int(drop * 100)}pct_comp{int(compensation)}_v3_m"] = err["v3"]
                print(f"drop  {int(drop * 100):3d} %, compensation {'on ' if compensation else 'off'}: v3 {err['v3']:.4f} m, worst {err['worst']:.4f} m", flush=True)
    fig, (ax_delay, ax_drop) = plt.subplots(1, 2, figsize=(11, 4.2))
    for compensation, style in ((False, "o-"), (True, "s--")):
        label = "delay compensation" if compensation else "no compensation"
        ax_delay.plot(DELAYS_MS, [table[("delay", compensation, d)] for d in DELAYS_MS], style, label=label)
        drops = DROPS
        values = [table[("delay", compensation, 0)]] + [table[("drop", compensation, p)] for p in DROPS[1:]]
        ax_drop.plot([100 * p for p in drops], values, style, label=label)
    ax_delay.set_xlabel("delay on v3's leader links [ms, simulated]")
    ax_drop.set_xlabel("drop probability on v3's leader links [%]")
    for ax in (ax_delay, ax_drop):
        ax.set_ylabel("v3 formation error, max over last 10 % [m]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"triangle.toml under fleet up, {args.duration:g} s at speed {args.speed:g}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    results["plot"] = str(args.out)
    results["cpu_count"] = os.cpu_count()
    print(json.dumps(results))


if __name__ == "__main__":
    main()
