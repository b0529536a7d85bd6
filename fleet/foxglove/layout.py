"""A Foxglove layout for a run, built with foxglove-sdk's own layout types.

``fleet foxglove-layout CONFIG`` writes it; ``docs/foxglove-layout.json`` is
the one of ``configs/triangle.toml``. Import it in Foxglove (Layouts, Import
from file) with a log or the live view open:

- left, the 3D panel in the ``world`` frame: the scene (bodies, setpoint
  ghosts, trails, the graph's edges) and every vehicle's frame;
- right, in tabs: each vehicle's tracking errors ``x_e`` and ``y_e`` (the
  formation error's components in its own frame, m) and ``theta_e`` (rad);
  each link's latency p50 (ms, from the link reports of ``fleet up``); and
  the poses lost on each link.
"""

from __future__ import annotations

import foxglove.layouts as fl

from bus import keys
from fleet.config import FleetConfig


def _path(topic: str, field: str) -> str:
    # topics are quoted: fleet's have no leading slash and may hold dots
    return f'"{topic}".{field}'


def layout_for(config: FleetConfig) -> fl.Layout:
    """The layout of `config`'s run."""
    run = config.run.name
    graph = config.graph
    three_d = fl.ThreeDeePanel(
        title=f"{run}: the fleet",
        config=fl.ThreeDeeConfig(
            fixed_frame="world",
            follow_tf="world",
            topics={keys.foxglove_scene(run): fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    errors = fl.PlotPanel(title="tracking errors x_e, y_e [m]", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=_path(keys.pose(run, name), field), label=f"{name} {field}")
        for name in graph.vehicles for field in ("xe", "ye")
    ], show_legend=True))
    heading = fl.PlotPanel(title="heading errors θ_e [rad]", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=_path(keys.pose(run, name), "thetae"), label=name) for name in graph.vehicles
    ], show_legend=True))
    latency = fl.PlotPanel(title="link latency p50 [ms] (fleet up)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=_path(keys.link(run, e.follower), f'links[:]{{leader=="{e.leader}"}}{{topic=="pose"}}.latency_p50_ms'),
                      label=e.label)
        for e in graph.edges
    ], show_legend=True))
    loss = fl.PlotPanel(title="poses lost per link (fleet up)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=_path(keys.link(run, e.follower), f'links[:]{{leader=="{e.leader}"}}{{topic=="pose"}}.lost'), label=e.label)
        for e in graph.edges
    ], show_legend=True))
    tabs = fl.TabContainer(tabs=[
        fl.TabItem(title="errors", content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1, content=errors), fl.SplitItem(proportion=1, content=heading)])),
        fl.TabItem(title="links", content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1, content=latency), fl.SplitItem(proportion=1, content=loss)])),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=tabs)]))


def layout_topics(config: FleetConfig) -> list[str]:
    """The topics Foxglove subscribes to with this layout open: the frames and scene, the vehicles' poses, the link reports."""
    run = config.run.name
    graph = config.graph
    followers = sorted({e.follower for e in graph.edges})
    return ([keys.foxglove_transforms(run), keys.foxglove_scene(run)] + [keys.pose(run, name) for name in graph.vehicles]
            + [keys.link(run, name) for name in followers])


def layout_json(config: FleetConfig) -> str:
    """The layout as the JSON Foxglove imports (indented, ending in a newline)."""
    import json

    return json.dumps(json.loads(layout_for(config).to_json()), indent=2) + "\n"
