"""The code's shape holds: no import cycles, small modules, and seams a new law or plant plugs into."""

from __future__ import annotations

from pathlib import Path

import grimp
import numpy as np
import pytest
from conftest import CONFIGS, config_dict

from agents.launcher import write_resolved
from fleet.config import load_config, parse_config, with_duration, with_faults
from fleet.config.faults import parse_fault_flags
from fleet.core.laws import LAWS, Law, LawParams
from fleet.core.plant import Plant, PlantState
from fleet.sim.simulator import Simulation

ROOT = Path(__file__).parents[1]
MAX_LINES = 500


def _cycles() -> list[list[str]]:
    """The strongly connected components (of more than one module) of the project's import graph."""
    graph = grimp.build_graph("fleet", "bus", "agents")
    ours = {m for m in graph.modules if m.split(".")[0] in ("fleet", "bus", "agents")}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(module: str) -> None:  # Tarjan's algorithm
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for other in graph.find_modules_directly_imported_by(module) & ours:
            if other not in index:
                visit(other)
                low[module] = min(low[module], low[other])
            elif other in on_stack:
                low[module] = min(low[module], index[other])
        if low[module] == index[module]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == module:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for module in sorted(ours):
        if module not in index:
            visit(module)
    return found


def test_no_import_cycles() -> None:
    assert _cycles() == []


def test_no_module_is_over_500_lines() -> None:
    sizes = {str(path.relative_to(ROOT)): len(path.read_text().splitlines())
             for folder in ("fleet", "bus", "agents") for path in (ROOT / folder).rglob("*.py")}
    assert len(sizes) > 60
    assert {name: lines for name, lines in sizes.items() if lines > MAX_LINES} == {}


def test_the_architecture_page_names_every_module() -> None:
    """docs/architecture.md's tree stays true to the tree: a new module is placed there too."""
    page = (ROOT / "docs" / "architecture.md").read_text()
    modules = [path for folder in ("fleet", "bus", "agents") for path in (ROOT / folder).rglob("*.py")
               if path.name not in ("__init__.py", "__main__.py")]
    assert len(modules) > 60
    assert [str(path.relative_to(ROOT)) for path in modules if path.name not in page] == []


def test_the_readme_is_short_and_its_links_resolve() -> None:
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 300
    import re

    targets = re.findall(r"\]\(([^)#]+)\)", readme)
    assert len(targets) > 10
    assert [target for target in targets if not target.startswith("http") and not (ROOT / target).exists()] == []
    for page in [*(ROOT / "docs").glob("*.md"), ROOT / "benchmarks" / "RESULTS.md"]:  # the pages' own links and figures
        broken = [t for t in re.findall(r"\]\(([^)#\s]+)\)", page.read_text()) if not t.startswith("http") and not (page.parent / t).exists()]
        assert broken == [], page.name


class Proportional(Law):
    """A law written by a user of fleet: the feedforward plus a proportional term on each error coordinate."""

    name = "proportional"
    needs_excitation = True
    certificate_name = "none"

    def inputs(self, v_ff, omega_ff, x_e, y_e, theta_e, cos_e, sin_e, c1, c2, c3):  # type: ignore[no-untyped-def]
        return v_ff + c2 * x_e, omega_ff + c1 * theta_e + c3 * y_e

    def certify(self, graph, params, v_min):  # type: ignore[no-untyped-def]
        raise NotImplementedError

    def conditions(self, params, certificate, body_frame):  # type: ignore[no-untyped-def]
        return []

    def label(self, params: LawParams) -> str:
        return "proportional"

    def gains(self, params: LawParams) -> str:
        return ""


def test_a_new_law_runs_through_both_kernels_to_the_bit() -> None:
    """A law is one class: a vehicle's floats and the vector pipeline decide with it, and agree exactly."""
    from dataclasses import replace

    from test_one_follower import (
        _feed,  # random messages to a controller on floats and to one on the pipeline
    )

    for name in ("triangle", "paper_example1"):
        config = parse_config(config_dict(name))
        # the law a user's registration would give: here straight into the config's parameters, not the registry
        config.__dict__["law"] = replace(config.law, tracking=Proportional(), c3=0.3)
        for vehicle in config.graph.vehicles:
            decisions, on_floats = _feed(config, vehicle, seed=len(vehicle) + len(name))  # asserts the bits agree
            assert on_floats > 5 and any(d is not None for d in decisions)
    assert set(LAWS) == {"paper", "kanayama"}  # nothing global changed


class Drifting(Plant):
    """A plant that is not fleet's unicycle: every vehicle also drifts east at 0.1 m/s."""

    def step(self, state: PlantState, command: np.ndarray, dt: float) -> PlantState:
        pose = state.pose.copy()
        pose[:, 0] += (command[:, 0] * np.cos(pose[:, 2]) + 0.1) * dt
        pose[:, 1] += command[:, 0] * np.sin(pose[:, 2]) * dt
        pose[:, 2] += command[:, 1] * dt
        return PlantState(pose, command)


def test_the_simulator_moves_its_vehicles_with_the_plant_it_is_given() -> None:
    config = parse_config(config_dict("triangle"))
    plain = Simulation(config).run()
    drifting = Simulation(config, plant=Drifting()).run()
    assert not np.allclose(plain.pose, drifting.pose)
    def errors(final) -> np.ndarray:  # type: ignore[no-untyped-def]
        places = config.graph.formation_positions(final.reference[None, :3], final.reference[None, 3:5])[0]
        return np.hypot(*(places - final.pose[:, :2]).T)

    # the loop holds the drifting vehicles near their places, with the steady offset a proportional law leaves
    assert errors(plain).max() < 0.05
    assert errors(drifting).min() > 0.1 and errors(drifting).max() < 1.0


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_the_resolved_config_a_launcher_writes_reads_back_as_the_config(tmp_path: Path, path: Path) -> None:
    config = with_duration(load_config(path), 7.5)
    if config.graph.vehicles:
        leader, follower = next((e.leader, e.follower) for e in config.edges)
        config = with_faults(config, parse_fault_flags([f"{leader}->{follower}=50ms"], [], [f"{leader}->{follower}=0.1"], []))
    resolved = load_config(write_resolved(config, tmp_path))
    assert resolved == config
    assert resolved.model_dump_json() == config.model_dump_json()  # the recorder logs the same bytes
