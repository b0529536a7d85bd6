"""A study's points: the grid's product and the random table's draws, each resolved into a config and validated.

A *point* assigns a value to every varied parameter; a *run* is a point and
a replicate seed. Every random draw of replicate ``k`` derives from ``k``:
each fault's ``seed`` (unless the study sets it) and a generated tree's
initial postures. The random table's draws come from ``random.seed``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import pickle
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.config import ConfigError, FleetConfig, parse_config
from fleet.deploy.generate import tree_config_data
from fleet.study.paths import PathError, set_path
from fleet.study.spec import Range, StudyError, StudySpec

Point = dict[str, Any]


@dataclass(frozen=True)
class Run:
    """One run of a study: a point, a replicate seed, and its resolved config's TOML data."""

    point: Point
    seed: int
    data: dict[str, Any]

    @property
    def config_hash(self) -> str:
        """SHA-256 of the resolved config (canonical JSON): the same for the same point and seed, wherever it runs."""
        return hashlib.sha256(json.dumps(self.data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def replicate_seed(seed: int, index: int) -> int:
    """The seed of fault `index` in replicate `seed` (31 bits, stable across machines and versions)."""
    digest = hashlib.blake2b(f"fleet-study|{seed}|{index}".encode(), digest_size=4).digest()
    return int.from_bytes(digest, "little") & 0x7FFFFFFF


def describe(point: Point) -> str:
    """A point in words: ``faults.0.delay_ms = 50, controller.c1 = 0.6``."""
    return ", ".join(f"{path} = {json.dumps(value)}" for path, value in point.items()) or "the base"


def _draw(rng: np.random.Generator, choices: Range | list[Any]) -> Any:
    if isinstance(choices, list):
        return copy.deepcopy(choices[int(rng.integers(len(choices)))])
    if choices.integer:
        return int(rng.integers(int(choices.low), int(choices.high) + 1))
    if choices.log:
        return float(math.exp(rng.uniform(math.log(choices.low), math.log(choices.high))))
    return float(rng.uniform(choices.low, choices.high))


class Study:
    """A validated study file and the configs its points resolve to.

    Parameters
    ----------
    spec : StudySpec
    folder : Path
        Where base configs are found (the study file's folder).
    """

    def __init__(self, spec: StudySpec, folder: Path) -> None:
        self.spec = spec
        self.folder = folder
        self._bases: dict[str, dict[str, Any]] = {}
        self._samples = self._random_samples()

    def _random_samples(self) -> list[Point]:
        if not self.spec.random:
            return [{}]
        rng = np.random.default_rng(self.spec.random_seed)
        return [{path: _draw(rng, choices) for path, choices in self.spec.random.items()}
                for _ in range(self.spec.random_samples or 0)]

    @property
    def n_points(self) -> int:
        return math.prod(len(values) for values in self.spec.grid.values()) * len(self._samples)

    @property
    def n_runs(self) -> int:
        return self.n_points * len(self.spec.seed_list)

    def points(self) -> Iterator[Point]:
        """Every point, the grid's product (the last parameter fastest) for each random draw."""
        grid = self.spec.grid
        for sample in self._samples:
            for values in itertools.product(*grid.values()):
                yield {**dict(zip(grid, values)), **sample}

    def runs(self) -> Iterator[Run]:
        """Every run: each point, then each seed (lazily: a study of 100 000 runs is never held)."""
        for point in self.points():
            for seed in self.spec.seed_list:
                yield self.run(point, seed)

    def _base(self, name: str) -> dict[str, Any]:
        if name not in self._bases:
            path = self.folder / name
            try:
                self._bases[name] = tomllib.loads(path.read_text())
            except (FileNotFoundError, IsADirectoryError):
                raise StudyError(f"base {name!r}: no such config ({path})") from None
            except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
                raise StudyError(f"base {name!r}: not valid TOML: {error}") from None
        # a copy per run: pickle's round trip is 16 times faster than copy.deepcopy on a config's TOML data
        return pickle.loads(pickle.dumps(self._bases[name], protocol=pickle.HIGHEST_PROTOCOL))

    def _tree(self, point: Point, seed: int) -> dict[str, Any]:
        tree = self.spec.tree
        if tree is None:
            raise StudyError("tree.* parameters need tree = { vehicles = N } in [study]")
        fields = {**tree.model_dump(), **{path[5:]: value for path, value in point.items() if path.startswith("tree.")}}
        branching = int(fields["branching"])
        if "tree.depth" in point or fields["vehicles"] is None:
            depth = int(fields["depth"])
            vehicles = depth if branching == 1 else sum(branching ** level for level in range(1, depth + 1))
        else:
            vehicles = int(fields["vehicles"])
        if vehicles < 1 or branching < 1 or not float(fields["spacing"]) > 0:
            raise StudyError("tree: vehicles, depth and branching must be >= 1, spacing > 0")
        return tree_config_data(vehicles, branching=branching, spacing=float(fields["spacing"]), seed=seed)

    def run(self, point: Point, seed: int) -> Run:
        """`point` with replicate `seed`: the base, then ``[study.fixed]``, then the point's values, then the seeds."""
        if self.spec.tree is not None:
            data = self._tree(point, seed)
        else:
            base = point.get("base", self.spec.base)
            if not isinstance(base, str):
                raise StudyError(f"base = {base!r}: a config file's name")
            data = self._base(base)
        config_paths = [(p, v) for p, v in {**self.spec.fixed, **point}.items() if p != "base" and not p.startswith("tree.")]
        for path, value in config_paths:
            try:
                set_path(data, path, value)
            except PathError as error:
                raise StudyError(str(error)) from None
        chosen = {path for path, _ in config_paths}
        for index, fault in enumerate(data.get("faults", [])):
            if isinstance(fault, dict) and f"faults.{index}.seed" not in chosen:
                fault["seed"] = replicate_seed(seed, index)
        return Run(point, seed, data)

    def config(self, run: Run) -> FleetConfig:
        """The run's config, validated (:class:`StudyError` naming the point and the field)."""
        try:
            return parse_config(run.data)
        except ConfigError as error:
            raise StudyError(f"point {describe(run.point)}: {error}") from None

    def validate(self) -> StudyShape:
        """Resolve and validate every point (with the first seed) before anything runs; what the results' columns are."""
        vehicles: dict[str, None] = {}
        links: dict[str, None] = {}
        safety = limits = False
        first = self.spec.seed_list[0]
        for point in self.points():
            config = self.config(self.run(point, first))
            vehicles.update(dict.fromkeys(config.graph.vehicles))
            links.update(dict.fromkeys(edge.label for edge in config.graph.edges))
            safety |= config.safety is not None
            limits |= config.actuator_limits is not None
        return StudyShape(tuple(vehicles), tuple(links), safety, limits)


@dataclass(frozen=True)
class StudyShape:
    """What the rows of a study hold beyond its parameters: the vehicles and links seen over its points."""

    vehicles: tuple[str, ...]
    links: tuple[str, ...]
    safety: bool  # some point has [safety]: a closest-approach column
    limits: bool  # some point has [limits]: saturated-time columns


def open_study(path: str | Path) -> Study:
    """Read a study file (:class:`StudyError` for a bad one)."""
    from fleet.study.spec import load_study

    path = Path(path)
    return Study(load_study(path), path.resolve().parent)
