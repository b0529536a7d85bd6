"""What a compiled step would give ``fleet sim``: the fused loop of ``fused_step.py``, compiled by numba.

Not product code, and numba is not one of fleet's dependencies: ``pip install numba`` to run it.
It answers the question the 5x target of ``fleet sim`` leaves to the team (``bench_sim.py``'s bound
shows numpy alone cannot meet it): would compiling the step meet it, and at what cost at start-up?

The loop is :func:`fused_step.fused_run`'s closed loop written vehicle by vehicle (the same fleets
covered, the same moves; a test runs it uncompiled against ``fused_run``), compiled by
``numba.njit``. Measured in one process beside the floor of ``bench_sim.py``: the loop's time, the
numpy fused loop's, and what a process would pay before its first step: numba's import, the first
call's compiling, and loading the compiled code from numba's cache (each in a new process).

    python benchmarks/compiled_bound.py [--n 1000] [--duration 100] [--dt 0.01]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from bench_sim import (
    bare_unicycle_loop,  # beside this file (the script's folder is on sys.path)
)
from fused_step import fused_inputs, fused_run
from numpy.typing import NDArray

from fleet.config import FleetConfig, parse_config
from fleet.core.error_coordinates import wrap_angle
from fleet.deploy.generate import tree_config_data

HERE = Path(__file__).resolve().parent
Loop = Callable[..., None]


def vehicle_loop(
    leader: NDArray[np.intp], offset_x: NDArray[np.float64], offset_y: NDArray[np.float64], weight: NDArray[np.float64],
    c1: float, c2: float, gamma: float, dt: float, steps: int,
    ref_pose: NDArray[np.float64], ref_refvel: NDArray[np.float64], ref_rate: NDArray[np.float64],
    x: NDArray[np.float64], y: NDArray[np.float64], theta: NDArray[np.float64], refvel: NDArray[np.float64], rate: NDArray[np.float64],
) -> None:
    """:func:`fused_step.fused_run`'s loop, vehicle by vehicle, advancing `x`, `y`, `theta` (shape (N,), m, m,
    rad), `refvel` and `rate` (shape (N, 2)) in place over `steps` steps; ``ref_*`` are the reference's rows
    (shape (steps + 1, 3), (steps + 1, 2), (steps + 1, 2)). Vehicles are numbered after their leaders
    (N: the reference), so one pass in their order has every leader's rate of the instant."""
    n = x.size
    along, heading_error = np.zeros(n + 1), np.zeros(n + 1)  # the reference's errors stay 0
    cos_all, sin_all = np.empty(n + 1), np.empty(n + 1)
    vertex_x, vertex_y = np.empty(n + 1), np.empty(n + 1)
    v, omega = np.empty(n), np.empty(n)
    two_pi = 2.0 * np.pi
    for k in range(steps):
        for i in range(n):
            vertex_x[i], vertex_y[i] = x[i], y[i]
            cos_all[i], sin_all[i] = np.cos(theta[i]), np.sin(theta[i])
        vertex_x[n], vertex_y[n] = ref_pose[k, 0], ref_pose[k, 1]
        cos_all[n], sin_all[n] = np.cos(ref_pose[k, 2]), np.sin(ref_pose[k, 2])
        for i in range(n):
            lead = leader[i]
            dx = vertex_x[lead] - offset_x[i] - x[i]
            dy = vertex_y[lead] - offset_y[i] - y[i]
            along[i] = cos_all[i] * dx + sin_all[i] * dy
            heading_error[i] = np.arctan2(sin_all[lead] * cos_all[i] - cos_all[lead] * sin_all[i],
                                          cos_all[lead] * cos_all[i] + sin_all[lead] * sin_all[i])
        for i in range(n):
            lead = leader[i]
            refvel[i, 0] += dt * rate[i, 0]  # the estimate advanced to now at its rate
            refvel[i, 1] += dt * rate[i, 1]
            # (15), diffusive
            v[i] = refvel[i, 0] + c2 * along[i] + weight[i] * (along[i] - along[lead])
            omega[i] = refvel[i, 1] + c1 * heading_error[i] + weight[i] * (heading_error[i] - heading_error[lead])
        for i in range(n):  # the feedforward rates, leaders first
            lead = leader[i]
            for j in range(2):
                if lead == n:
                    rate[i, j] = ref_rate[k, j] - gamma * (refvel[i, j] - ref_refvel[k, j])
                else:
                    rate[i, j] = rate[lead, j] - gamma * (refvel[i, j] - refvel[lead, j])
        for i in range(n):  # the exact arc
            half = 0.5 * dt * omega[i]
            chord = v[i] * dt if half == 0.0 else v[i] * dt * (np.sin(half) / half)
            mid_heading = theta[i] + half
            x[i] += chord * np.cos(mid_heading)
            y[i] += chord * np.sin(mid_heading)
            turned = theta[i] + 2.0 * half
            theta[i] = turned - two_pi * np.ceil((turned - np.pi) / two_pi)


def compiled_run(config: FleetConfig, loop: Loop = vehicle_loop) -> tuple[float, NDArray[np.float64]]:
    """Run `config` to its end with `loop` (:func:`vehicle_loop`, compiled or not).

    Returns
    -------
    seconds : float
        Wall time of the loop alone, s (a compiled loop's first call includes its compiling).
    pose : ndarray, shape (N, 3)
        The final postures, m, m, rad.

    Raises
    ------
    ValueError
        A fleet :func:`fused_step.fused_inputs` does not cover.
    """
    inputs = fused_inputs(config)
    n = inputs.leader.size
    x, y, theta = (inputs.pose[:, j].copy() for j in range(3))
    refvel, rate = np.tile(inputs.refvel0, (n, 1)), np.zeros((n, 2))
    reference = inputs.reference
    arguments = (inputs.leader.astype(np.int64), inputs.offset_x, inputs.offset_y, inputs.weight, inputs.c1, inputs.c2, inputs.gamma,
                 inputs.dt, inputs.steps, np.ascontiguousarray(reference.pose), np.ascontiguousarray(reference.refvel),
                 np.ascontiguousarray(reference.refvel_rate), x, y, theta, refvel, rate)
    start = time.perf_counter()
    loop(*arguments)
    return time.perf_counter() - start, np.stack([x, y, theta], axis=1)


def compiled_loop() -> Loop:
    """:func:`vehicle_loop` compiled by numba, cached in ``NUMBA_CACHE_DIR`` (raises ImportError without numba)."""
    import numba

    return numba.njit(cache=True)(vehicle_loop)


def small_config() -> FleetConfig:
    """A fleet of three for two steps: a first call that costs what compiling or loading costs."""
    return parse_config(tree_config_data(3, duration=0.02, dt=0.01))


# run in new processes: what a process pays before its first step
_IMPORT_NUMBA = "import time; start = time.perf_counter(); import numba; print(time.perf_counter() - start)"
_FIRST_CALL = ("import sys, time; sys.path.insert(0, sys.argv[1]); import numba, compiled_bound; "
               "config = compiled_bound.small_config(); start = time.perf_counter(); "
               "compiled_bound.compiled_run(config, compiled_bound.compiled_loop()); print(time.perf_counter() - start)")


def in_new_process(code: str, cache: str) -> float:
    """Seconds `code` prints, run by a new interpreter with numba's cache in `cache`."""
    done = subprocess.run([sys.executable, "-c", code, str(HERE)], check=True, capture_output=True, text=True,
                          env={**os.environ, "NUMBA_CACHE_DIR": cache})
    return float(done.stdout.split()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--dt", type=float, default=0.01)
    args = parser.parse_args()
    try:
        import numba
    except ImportError:
        print("compiled_bound.py needs numba, which fleet does not depend on: pip install numba", file=sys.stderr)
        return 2
    config = parse_config(tree_config_data(args.n, duration=args.duration, dt=args.dt))
    steps = config.run.steps
    figures: dict[str, float | int | str] = {"n": args.n, "steps": steps, "dt": args.dt, "numba": numba.__version__}
    with tempfile.TemporaryDirectory() as cache:
        figures["numba_import_s"] = in_new_process(_IMPORT_NUMBA, cache)
        figures["first_call_compiling_s"] = in_new_process(_FIRST_CALL, cache)  # the cache is empty: it compiles
        figures["first_call_from_cache_s"] = in_new_process(_FIRST_CALL, cache)
        os.environ["NUMBA_CACHE_DIR"] = cache  # for this process's own loop: loaded, not compiled again
        loop = compiled_loop()
        compiled_run(small_config(), loop)
        floor = bare_unicycle_loop(args.n, steps, args.dt)
        compiled, compiled_pose = compiled_run(config, loop)
    fused, fused_pose = fused_run(config)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fleet", "--version"], check=True, stdout=subprocess.DEVNULL)
    startup = time.perf_counter() - start
    difference = compiled_pose - fused_pose
    difference[:, 2] = wrap_angle(difference[:, 2])
    before_first_step = startup + float(figures["numba_import_s"]) + float(figures["first_call_from_cache_s"])
    figures.update({
        "floor_s": floor, "compiled_s": compiled, "compiled_ratio_to_floor": compiled / floor,
        "fused_numpy_s": fused, "fused_numpy_ratio_to_floor": fused / floor,
        "max_pose_difference_to_fused": float(np.abs(difference).max()),
        "fleet_startup_s": startup, "startup_with_cached_loop_s": before_first_step,
        "startup_and_compiled_loop_ratio_to_floor": (before_first_step + compiled) / floor,
    })
    print(f"floor (bare numpy unicycle loop) {floor:.2f} s; the fused loop in numpy {fused:.2f} s ({fused / floor:.1f}x), "
          f"compiled by numba {compiled:.2f} s ({compiled / floor:.1f}x); the two agree to {figures['max_pose_difference_to_fused']:.1e}")
    print(f"before the first step: fleet --version {startup:.2f} s, numba's import {figures['numba_import_s']:.2f} s, the loop "
          f"compiled {figures['first_call_compiling_s']:.2f} s or loaded from numba's cache {figures['first_call_from_cache_s']:.2f} s; "
          f"start-up with the cached loop and the loop itself: {(before_first_step + compiled) / floor:.1f}x the floor "
          f"(without the config's parsing and the log, which bench_sim.py times)")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
