"""The paper's figures from a log: trajectories with formation shapes
(Figs. 4 and 7), control signals (Figs. 5 and 8) and formation errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on servers and CI

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from fleet.analysis import RunLog, link_lost_intervals

MARKERS = ("*", "s", "D", "o", "^", "v", "P", "X")
SHAPE_INSTANTS = 5


def _shape_instants(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """The start and instants spread evenly over the whole run, so that the shapes show the transient and the end
    alike; on a path that turns a whole number of times between two of them, each is moved on by a tenth of the
    spacing, so that no two shapes stand on the same place of a circle."""
    instants = np.linspace(t[0], t[-1], SHAPE_INSTANTS + 1)
    turned = np.concatenate([[0.0], np.cumsum(np.abs(np.nan_to_num(omega[1:])) * np.diff(t))])
    angle = np.interp(instants, t, turned)
    step = (t[-1] - t[0]) / SHAPE_INSTANTS
    if turned[-1] < 2 * np.pi:  # less than a lap: no two instants can share a place
        return instants
    for k in range(1, len(instants) - 1):
        for _ in range(9):  # at most nine tenths of the way to the next
            others = np.delete(angle, k)
            if np.abs((angle[k] - others + np.pi) % (2 * np.pi) - np.pi).min() >= 0.3:
                break
            instants[k] = min(instants[k] + 0.1 * step, t[-1])
            angle[k] = np.interp(instants[k], t, turned)
    return instants


def plot_run(run: RunLog, out: str | Path, max_vehicles_drawn: int = 50) -> Path:
    """Write a 2 x 2 figure for `run` to `out` (PNG, SVG or PDF by suffix)."""
    out = Path(out)
    config = run.config
    vehicles = run.vehicles[:max_vehicles_drawn]
    ref = run.series[run.reference]
    safety = config.safety
    # constrained: the figure's title and the panels' never overlap (tight_layout leaves the suptitle out)
    fig, axes = plt.subplots(3 if safety is not None else 2, 2, figsize=(13, 14 if safety is not None else 9.5), layout="constrained")
    ax_traj, ax_err, ax_v, ax_w = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    if safety is not None:
        _plot_distances(run, axes[2, 0], safety.min_distance)
        axes[2, 1].axis("off")
    ax_traj.plot(ref.pose[:, 0], ref.pose[:, 1], "k-", lw=1.5, label=f"reference {run.reference}")
    for name in vehicles:
        s = run.series[name]
        ax_traj.plot(s.pose[:, 0], s.pose[:, 1], ls="--", lw=0.9, label=name if len(vehicles) <= 10 else None)
    # formation shapes: the graph's edges drawn between the vehicles at a few instants
    graph = config.graph
    instants = _shape_instants(ref.t, ref.command[:, 1])
    for t in instants:
        where = {}
        for name in (run.reference,) + vehicles:
            s = run.series[name]
            k = min(int(np.searchsorted(s.t, t)), s.t.size - 1)
            where[name] = s.pose[k, :2]
        for edge in graph.edges:
            if edge.leader in where and edge.follower in where:
                a, b = where[edge.leader], where[edge.follower]
                ax_traj.plot([a[0], b[0]], [a[1], b[1]], color="0.55", lw=0.7)
        for i, name in enumerate((run.reference,) + vehicles):
            marker = "o" if name == run.reference else MARKERS[(i - 1) % len(MARKERS)]
            ax_traj.plot(*where[name], marker=marker, ms=6, color="k" if name == run.reference else f"C{(i - 1) % 10}")
    ax_traj.set_aspect("equal", adjustable="datalim")
    ax_traj.set_xlabel("x [m]")
    ax_traj.set_ylabel("y [m]")
    ax_traj.set_title("trajectories and formation at %s s" % ", ".join(f"{t:.0f}" for t in instants))
    if len(vehicles) <= 10:  # each vehicle's line and the marker its shapes use
        handles = [Line2D([], [], color="k", lw=1.5, marker="o", label=f"reference {run.reference}")]
        handles += [Line2D([], [], color=f"C{i % 10}", ls="--", lw=0.9, marker=MARKERS[i % len(MARKERS)], label=name)
                    for i, name in enumerate(vehicles)]
        ax_traj.legend(handles=handles, loc="best", fontsize=8)
    for name in vehicles:
        t, err = run.formation_error(name)
        ax_err.semilogy(t, np.maximum(err, 1e-12), lw=1, label=name if len(vehicles) <= 10 else None)
    for k, fault in enumerate(config.faults):  # injected blackouts
        for start, end in fault.blackout:
            ax_err.axvspan(start, end, color="tab:red", alpha=0.12, label=f"blackout {fault.link}" if k == 0 else None)
    delayed = [f.link for f in config.faults if f.delay_ms or f.drop]
    if delayed:
        ax_err.text(0.01, 0.02, "faults all run: " + ", ".join(delayed), transform=ax_err.transAxes, fontsize=8, color="tab:red")
    for k, (link, start, end) in enumerate(link_lost_intervals(run)):
        ax_err.axvspan(start, end, color="0.3", alpha=0.15, hatch="//", label="link lost" if k == 0 else None)
        ax_err.text(start, 1.0, f" {link} lost", transform=ax_err.get_xaxis_transform(), fontsize=7, va="top")
    ax_err.set_xlabel("t [s]")
    ax_err.set_ylabel("formation error [m]")
    ax_err.set_title("distance from the formation's place around the reference")
    ax_err.grid(True, which="both", alpha=0.3)
    if len(vehicles) <= 10 or config.faults:
        ax_err.legend(fontsize=8)
    for ax, column, label in ((ax_v, 0, "v [m/s]"), (ax_w, 1, "ω [rad/s]")):
        ax.plot(ref.t, ref.command[:, column], "k-", lw=1.5, label=run.reference)
        for name in vehicles:
            s = run.series[name]
            ax.plot(s.t, s.command[:, column], lw=0.9, ls="--", label=name if len(vehicles) <= 10 else None)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        values = np.concatenate([run.series[n].command[:, column] for n in (run.reference,) + vehicles])
        if np.nanmax(np.abs(values), initial=0.0) > 1e3:  # a diverging run: keep small and huge values readable
            ax.set_yscale("symlog", linthresh=1.0)
        if len(vehicles) <= 10:
            ax.legend(fontsize=8)
    ax_v.set_title("forward speed")
    ax_w.set_title("turn rate")
    law = config.law.tracking.label(config.law)
    gains = config.law.tracking.gains(config.law)
    fig.suptitle(f"{config.run.name}: {law}, {gains}")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plot_distances(run: RunLog, ax: plt.Axes, min_distance: float, pairs: int = 10) -> None:
    """The closest pairs' distances over the run, against the safety filter's R."""
    from fleet.analysis import closest_approaches

    for approach in closest_approaches(run)[:pairs]:
        a, b = run.series[approach.a], run.series[approach.b]
        xb, yb = np.interp(a.t, b.t, b.pose[:, 0]), np.interp(a.t, b.t, b.pose[:, 1])
        ax.plot(a.t, np.hypot(a.pose[:, 0] - xb, a.pose[:, 1] - yb), lw=1, label=f"{approach.a}-{approach.b}: min {approach.distance:.3g} m")
    ax.axhline(min_distance, color="tab:red", ls="--", lw=1.2, label=f"R = {min_distance:g} m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title("closest pairs' distances against min_distance R")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def plot_scene(run: RunLog, out: str | Path, at: float | None = None) -> Path:
    """What Foxglove's 3D panel shows of `run` at time `at` (default: the end), seen from above.

    Drawn from the same :class:`fleet.foxglove.scene.SceneBuilder` state that
    the log's ``foxglove.SceneUpdate`` messages are made of: bodies in their
    frames, setpoint ghosts, trails, and the graph's edges.
    """
    from matplotlib.patches import Polygon

    from fleet.foxglove.scene import BODY_SIZE, SceneBuilder, setpoint_of

    out = Path(out)
    builder = SceneBuilder(run.config)
    names = (run.reference,) + run.vehicles
    end = max(run.series[name].t[-1] for name in names) if at is None else at
    for name in names:  # the trail up to `end`, then the pose at `end`
        s = run.series[name]
        for k in np.flatnonzero(s.t <= end + 1e-9).tolist():
            builder.update(name, tuple(s.pose[k]), tuple(s.error[k]))
    fig, ax = plt.subplots(figsize=(9, 8))
    ax.set_facecolor("#15171a")
    palette = {name: f"C{k % 10}" for k, name in enumerate(run.vehicles)}
    palette[run.reference] = "0.85"
    for leader, follower in builder.edges:
        if leader in builder.pose and follower in builder.pose:
            (lx, ly, _), (fx, fy, _) = builder.pose[leader], builder.pose[follower]
            ax.plot([lx, fx], [ly, fy], color="0.55", lw=1, alpha=0.8, zorder=1)
    length, width, _ = BODY_SIZE
    labels: list[tuple[float, float]] = []
    for name, (x, y, theta) in builder.pose.items():
        color = palette[name]
        trail = np.array(builder.trails[name])
        if len(trail) >= 2:
            ax.plot(trail[:, 0], trail[:, 1], color=color, lw=1.2, alpha=0.35, zorder=2)
        c, s = np.cos(theta), np.sin(theta)
        corners = np.array([[length / 2, width / 2], [-length / 2, width / 2], [-length / 2, -width / 2], [length / 2, -width / 2]])
        ax.add_patch(Polygon(np.array([x, y]) + corners @ np.array([[c, s], [-s, c]]), closed=True, color=color, zorder=4))
        ax.annotate("", xy=(x + 0.9 * c, y + 0.9 * s), xytext=(x, y), arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.5}, zorder=5)
        ax.text(x, y + 0.9, name, color=color, ha="center", fontsize=9, zorder=6)
        labels.append((x, y + 1.6))  # the label's top, inside the view (a text does not widen the axes' limits)
        if name != run.reference:
            sx, sy, stheta = setpoint_of((x, y, theta), builder.error[name])
            ax.annotate("", xy=(sx + 0.9 * np.cos(stheta), sy + 0.9 * np.sin(stheta)), xytext=(sx, sy),
                        arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.5, "alpha": 0.35}, zorder=3)
    ax.update_datalim(labels)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="0.3", lw=0.5)
    ax.set_xlabel("x [m] (world frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{run.config.run.name} at t = {end:.1f} s: bodies, setpoint ghosts, trails and the graph's edges "
                 f"({builder.scene_topic})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_formats() -> tuple[str, ...]:
    """File formats a figure can be written in (file suffixes without the dot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    return tuple(sorted(FigureCanvasAgg(Figure()).get_supported_filetypes()))
