"""Independent continuous-time model of the closed loop, for checking the simulator.

Written from the paper's equations with scipy's ``solve_ivp`` and none of
fleet's core, so that agreement means something.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


def _ref(kind: str, t: float, p: dict) -> tuple[float, ...]:
    """(x, y, theta, v, omega, v_dot, omega_dot) of circle, line or sine references."""
    if kind == "line":
        x0, y0 = p.get("start", (0.0, 0.0))
        h, s = p.get("heading", 0.0), p["speed"]
        return x0 + s * t * math.cos(h), y0 + s * t * math.sin(h), h, s, 0.0, 0.0, 0.0
    if kind == "circle":
        cx, cy = p["center"]
        R, w, ph = p["radius"], p["rate"], p.get("phase", 0.0)
        a = w * t + ph
        x, y = cx + R * math.cos(a), cy + R * math.sin(a)
        return x, y, math.atan2(R * w * math.cos(a), -R * w * math.sin(a)), R * abs(w), w, 0.0, 0.0
    x0, y0 = p.get("origin", (0.0, 0.0))
    s, A, f = p["speed"], p["amplitude"], p["frequency"]
    dx, dy = s, A * f * math.cos(f * t)
    ddy, dddy = -A * f * f * math.sin(f * t), -A * f**3 * math.cos(f * t)
    v2 = dx * dx + dy * dy
    v = math.sqrt(v2)
    om = dx * ddy / v2
    vdot = dy * ddy / v
    omdot = dx * dddy / v2 - 2 * dx * ddy * dy * ddy / v2**2
    return x0 + s * t, y0 + A * math.sin(f * t), math.atan2(dy, dx), v, om, vdot, omdot


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _settings(config: dict) -> tuple[list[str], str, str, dict, tuple[float, float, float], bool]:
    """Vehicle names, reference name and kind, the controller table, (c1, c2, c3), whether Kanayama's law."""
    ctrl = config["controller"]
    return ([v["name"] for v in config["vehicles"]], config["reference"].get("name", "r"), config["reference"]["kind"], ctrl,
            (ctrl["c1"], ctrl["c2"], ctrl.get("c3", 1.0)), ctrl.get("tracking", "paper") == "kanayama")


def simulate(config: dict, t_eval: np.ndarray) -> np.ndarray:
    """Integrate the closed loop of a TOML-shaped config dict.

    Returns vehicle postures at `t_eval`, shape (len(t_eval), N, 3).
    """
    names, ref_name, kind, ctrl, (c1, c2, c3), kanayama = _settings(config)
    law = ctrl.get("law", "consensus")
    sign = 1.0 if ctrl.get("coupling", "diffusive") == "paper" else -1.0
    estimator = ctrl.get("estimator", "feedforward")
    gamma = ctrl.get("gamma", 1.0)
    edges = []
    for e in config["edges"]:
        share = e.get("share", {})
        edges.append((e["leader"], names.index(e["follower"]), e.get("d", (0.0, 0.0)), e.get("weight", 1.0),
                      (share.get("x", 1.0), share.get("y", 1.0), share.get("theta", 1.0))))
    n = len(names)
    # order vehicles so leaders come first (for the feedforward rates)
    order: list[int] = []
    while len(order) < n:
        for i in range(n):
            if i not in order and all(l == ref_name or names.index(l) in order for l, f, *_ in edges if f == i):
                order.append(i)

    def rhs(t: float, state: np.ndarray) -> np.ndarray:
        pose = state[: 3 * n].reshape(n, 3)
        est = state[3 * n:].reshape(n, 2)
        r = _ref(kind, t, config["reference"])

        def leader_pose(name: str) -> tuple[float, float, float]:
            return r[:3] if name == ref_name else tuple(pose[names.index(name)])

        err = np.zeros((n, 3))
        for i in range(n):
            xs = ys = sn = cs = 0.0
            for l, f, d, a, s in edges:
                if f == i:
                    lp = leader_pose(l)
                    xs += s[0] * (lp[0] - d[0])
                    ys += s[1] * (lp[1] - d[1])
                    sn += s[2] * math.sin(lp[2])
                    cs += s[2] * math.cos(lp[2])
            th = pose[i, 2]
            dx, dy = xs - pose[i, 0], ys - pose[i, 1]
            err[i] = (math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy,
                      _wrap(math.atan2(sn, cs) - th))
        out = np.zeros_like(state)
        est_rate = np.zeros((n, 2))
        for i in order:
            if law == "basic":
                if kanayama:  # Kanayama et al. (1990)
                    v = r[3] * math.cos(err[i, 2]) + c2 * err[i, 0]
                    w = r[4] + r[3] * (c3 * err[i, 1] + c1 * math.sin(err[i, 2]))
                else:
                    v, w = r[3] + c2 * err[i, 0], r[4] + c1 * err[i, 2]
            else:
                cx = ct = 0.0
                num = np.zeros(2)
                den = 0.0
                for l, f, d, a, s in edges:
                    if f != i:
                        continue
                    le = np.zeros(3) if l == ref_name else err[names.index(l)]
                    lest = np.array(r[3:5]) if l == ref_name else est[names.index(l)]
                    lrate = np.array(r[5:7]) if l == ref_name else est_rate[names.index(l)]
                    cx += a * (le[0] - err[i, 0])
                    ct += a * (le[2] - err[i, 2])
                    if estimator == "first-order":
                        num += a * (lest - est[i])
                        den = 1.0
                    else:
                        num += a * (lrate - gamma * (est[i] - lest))
                        den += a
                est_rate[i] = num / den
                if kanayama:
                    v = est[i, 0] * math.cos(err[i, 2]) + c2 * err[i, 0] + sign * cx
                    w = est[i, 1] + est[i, 0] * (c3 * err[i, 1] + c1 * math.sin(err[i, 2])) + sign * ct
                else:
                    v = est[i, 0] + c2 * err[i, 0] + sign * cx
                    w = est[i, 1] + c1 * err[i, 2] + sign * ct
            out[3 * i: 3 * i + 3] = (v * math.cos(pose[i, 2]), v * math.sin(pose[i, 2]), w)
        out[3 * n:] = est_rate.ravel()
        return out

    state0 = np.concatenate([np.array([v["pose"] for v in config["vehicles"]], float).ravel(),
                             np.tile(ctrl.get("refvel0", (0.0, 0.0)), n)])
    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), state0, t_eval=t_eval, method="DOP853", rtol=1e-10, atol=1e-10)
    return sol.y[: 3 * n].T.reshape(len(t_eval), n, 3)


def simulate_moving(config: dict, t_eval: np.ndarray, h: float = 1e-4, start: tuple[float, np.ndarray] | None = None) -> np.ndarray:
    """The closed loop of a config with the setpoint feedforward (body-frame edges).

    Each setpoint is its leaders' poses less their offsets (turned by the
    leader's heading on ``frame = "body"`` edges); it heads along its own
    velocity, and that velocity's speed and turn rate are the feedforward.
    The leaders' accelerations it needs are the time derivatives of their
    commands along the flow, by central differences (nested down the graph),
    not the backward differences of the simulator. Coupling terms as in (15).

    `start` = ``(t0, postures (N, 3))`` starts the integration at ``t0`` from
    those postures (the law has no memory in this form) instead of at 0 from
    the config's.

    Returns vehicle postures at `t_eval`, shape (len(t_eval), N, 3).
    """
    names, ref_name, kind, ctrl, (c1, c2, c3), kanayama = _settings(config)
    consensus = ctrl.get("law", "consensus") == "consensus"
    sign = 1.0 if ctrl.get("coupling", "diffusive") == "paper" else -1.0
    n = len(names)
    edges = []
    for e in config["edges"]:
        share = e.get("share", {})
        edges.append((e["leader"], names.index(e["follower"]), e.get("d", (0.0, 0.0)), e.get("weight", 1.0),
                      (share.get("x", 1.0), share.get("y", 1.0), share.get("theta", 1.0)), e.get("frame", "world") == "body"))
    depth = [0] * n
    for _ in range(n):
        for l, f, *_ in edges:
            depth[f] = max(depth[f], 1 if l == ref_name else depth[names.index(l)] + 1)
    levels = max(depth)

    def flow(pose: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.stack([u[:, 0] * np.cos(pose[:, 2]), u[:, 0] * np.sin(pose[:, 2]), u[:, 1]], axis=1)

    def commands(pose: np.ndarray, t: float, level: int) -> np.ndarray:
        """Commands of the vehicles of depth <= level (NaN for the others), shape (n, 2)."""
        r = _ref(kind, t, config["reference"])
        u = np.full((n, 2), np.nan)
        err = np.zeros((n, 3))
        accel = np.zeros((n, 2))
        if level > 1:  # the leaders' accelerations: d/dt of their commands along the flow
            inner = commands(pose, t, level - 1)
            step = flow(pose, np.nan_to_num(inner))
            accel = (commands(pose + h * step, t + h, level - 1) - commands(pose - h * step, t - h, level - 1)) / (2 * h)
        for i in sorted(range(n), key=lambda k: depth[k]):
            if depth[i] > level:
                continue
            px = py = hx = hy = 0.0
            ux = uy = ax = ay = 0.0
            om_mean = 0.0
            for l, f, d, a, s, body in edges:
                if f != i:
                    continue
                if l == ref_name:
                    lp, (lv, lw), (lvd, lwd) = r[:3], r[3:5], r[5:7]
                else:
                    k = names.index(l)
                    lp, (lv, lw), (lvd, lwd) = pose[k], u[k], accel[k]
                c, sn = math.cos(lp[2]), math.sin(lp[2])
                rx, ry = (c * d[0] - sn * d[1], sn * d[0] + c * d[1]) if body else (d[0], d[1])
                b = 1.0 if body else 0.0
                px += s[0] * (lp[0] - rx)
                py += s[1] * (lp[1] - ry)
                ux += s[0] * (lv * c + b * lw * ry)
                uy += s[1] * (lv * sn - b * lw * rx)
                ax += s[0] * (lvd * c - lv * lw * sn + b * (lwd * ry + lw * lw * rx))
                ay += s[1] * (lvd * sn + lv * lw * c + b * (lw * lw * ry - lwd * rx))
                hx += s[2] * c
                hy += s[2] * sn
                om_mean += s[2] * lw
            speed = math.hypot(ux, uy)
            flip = -1.0 if ux * hx + uy * hy < 0 else 1.0
            heading, v_ff, w_ff = math.atan2(flip * uy, flip * ux), flip * speed, (ux * ay - uy * ax) / speed**2
            th = pose[i, 2]
            dx, dy = px - pose[i, 0], py - pose[i, 1]
            err[i] = (math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy, _wrap(heading - th))
            cx = ct = 0.0
            if consensus:
                for l, f, d, a, *_ in edges:
                    if f == i:
                        le = np.zeros(3) if l == ref_name else err[names.index(l)]
                        cx += a * (le[0] - err[i, 0])
                        ct += a * (le[2] - err[i, 2])
            if kanayama:
                u[i] = (v_ff * math.cos(err[i, 2]) + c2 * err[i, 0] + sign * cx,
                        w_ff + v_ff * (c3 * err[i, 1] + c1 * math.sin(err[i, 2])) + sign * ct)
            else:
                u[i] = (v_ff + c2 * err[i, 0] + sign * cx, w_ff + c1 * err[i, 2] + sign * ct)
        return u

    def rhs(t: float, state: np.ndarray) -> np.ndarray:
        pose = state.reshape(n, 3)
        return flow(pose, commands(pose, t, levels)).ravel()

    t0, state0 = (0.0, np.array([v["pose"] for v in config["vehicles"]], float).ravel()) if start is None else (
        float(start[0]), np.asarray(start[1], float).ravel())
    sol = solve_ivp(rhs, (t0, float(t_eval[-1])), state0, t_eval=t_eval, method="DOP853", rtol=1e-9, atol=1e-9)
    return sol.y.T.reshape(len(t_eval), n, 3)
