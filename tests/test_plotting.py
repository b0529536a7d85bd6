"""fleet plot's figures: formation shapes spread over the run, a legend with each vehicle's marker, titles apart."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from conftest import CONFIGS
from typer.testing import CliRunner

from fleet.analysis import load_run
from fleet.cli import app
from fleet.plotting import MARKERS, _shape_instants, plot_run

matplotlib.use("Agg")


def test_formation_shapes_are_spread_over_the_whole_run_and_never_on_one_place_of_a_circle() -> None:
    t = np.linspace(0.0, 90.0, 901)
    for omega in (0.3, 0.0, 2 * np.pi / 18.0):  # a circle, a line, and a lap exactly every step of the shapes
        instants = _shape_instants(t, np.full(t.size, omega))
        assert instants[0] == 0.0 and instants[-1] == 90.0 and len(instants) == 6
        assert np.diff(instants).min() > 0.5 * 90.0 / 5 and np.diff(instants).max() < 1.5 * 90.0 / 5  # not bunched at the end
        if omega > 0:  # each shape between the first and the last stands apart on the circle from every other
            angle = omega * instants
            gaps = np.abs((angle[:, None] - angle[None, :] + np.pi) % (2 * np.pi) - np.pi) + np.eye(len(angle)) * 10
            assert gaps[1:-1].min() >= 0.3 - 1e-9, (omega, instants)


def test_the_legend_shows_each_vehicles_marker_and_the_titles_do_not_overlap(tmp_path: Path) -> None:
    log = tmp_path / "swap.mcap"
    assert CliRunner().invoke(app, ["sim", str(CONFIGS / "swap_safety.toml"), "--out", str(log), "-q"]).exit_code == 0
    import matplotlib.pyplot as plt

    captured = {}
    original = plt.Figure.savefig

    def keep(fig, *args, **kwargs):  # the figure as written, to look at its artists
        captured["fig"] = fig
        return original(fig, *args, **kwargs)

    plt.Figure.savefig = keep  # type: ignore[method-assign]
    try:
        plot_run(load_run(log), tmp_path / "swap.png")
    finally:
        plt.Figure.savefig = original  # type: ignore[method-assign]
    fig = captured["fig"]
    trajectories = fig.axes[0]
    handles = trajectories.get_legend().legend_handles
    assert [h.get_marker() for h in handles] == ["o", *MARKERS[:4]]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    title = fig._suptitle.get_window_extent(renderer)
    for ax in fig.axes:
        assert not title.overlaps(ax.title.get_window_extent(renderer)), ax.get_title()
