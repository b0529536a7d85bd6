"""A study file: the base config, the replicates and the points to run, as TOML.

::

    [study]
    base = "triangle.toml"            # relative to the study file (or: tree = { vehicles = 10 })
    seeds = 20                        # replicates 0..19 (or a list of seeds)
    [study.fixed]                     # set in every point
    "faults.0.link" = "*->v3"
    [study.grid]                      # the full product of these values
    "faults.0.delay_ms" = [0, 50, 100, 200]
    "links.delay_compensation" = [false, true]
    [study.random]                    # `samples` points drawn from ranges, lists, or log ranges
    samples = 20
    "controller.c1" = { low = 0.3, high = 1.5 }

A parameter is a config field by its dotted path (list items by index), or
one of the study's own: ``base`` (a list of configs) and ``tree.vehicles``,
``tree.depth``, ``tree.branching``, ``tree.spacing`` (a generated tree).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fleet.config.loading import read_toml
from fleet.study.paths import PathError, split_path

TREE_FIELDS = ("vehicles", "depth", "branching", "spacing")
STUDY_PARAMETERS = ("base",) + tuple(f"tree.{name}" for name in TREE_FIELDS)


class StudyError(ValueError):
    """An unusable study file or point; the message names the field, the path or the point."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TreeSpec(_Strict):
    """A generated tree (:func:`fleet.deploy.generate.tree_config_data`) as the base: by its size or its depth."""

    vehicles: Annotated[int, Field(ge=1)] | None = None
    depth: Annotated[int, Field(ge=1, le=12)] | None = None
    branching: Annotated[int, Field(ge=1)] = 3
    spacing: Annotated[float, Field(gt=0)] = 2.0


class Range(_Strict):
    """Values drawn uniformly between `low` and `high` (inclusive integers when both are integers; `log`: log-uniform)."""

    low: float | int
    high: float | int
    log: bool = False

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) must be above low ({self.low})")
        if self.log and not self.low > 0:
            raise ValueError(f"a log range needs low > 0, got {self.low}")
        return self

    @property
    def integer(self) -> bool:
        return isinstance(self.low, int) and isinstance(self.high, int) and not self.log


class StudySpec(_Strict):
    """The ``[study]`` table, validated (paths are checked for shape here, values by the config per point)."""

    base: str | None = None
    tree: TreeSpec | None = None
    seeds: Annotated[int, Field(ge=1)] | list[Annotated[int, Field(ge=0)]] = 1
    runner: Literal["sim", "up"] = "sim"
    fixed: dict[str, Any] = {}
    grid: dict[str, list[Any]] = {}
    random_samples: Annotated[int, Field(ge=1)] | None = None
    random_seed: Annotated[int, Field(ge=0)] = 0
    random: dict[str, Range | list[Any]] = {}

    @model_validator(mode="after")
    def _consistent(self) -> StudySpec:
        varied_base = "base" in self.grid or "base" in self.random
        if self.tree is None and self.base is None and not varied_base:
            raise ValueError("needs a base config: base = \"FILE.toml\", a grid of bases, or tree = { vehicles = N }")
        if self.tree is not None and (self.base is not None or varied_base):
            raise ValueError("base and tree are two bases: give one")
        uses_tree = any(p.startswith("tree.") for p in (*self.grid, *self.random))
        if uses_tree and self.tree is None:
            raise ValueError("tree.* parameters need a generated tree: tree = { vehicles = N } (or depth)")
        if self.tree is not None and self.tree.vehicles is None and self.tree.depth is None \
                and not any(p in (*self.grid, *self.random) for p in ("tree.vehicles", "tree.depth")):
            raise ValueError("tree: give vehicles or depth")
        for table, paths in (("grid", self.grid), ("random", self.random), ("fixed", self.fixed)):
            for path in paths:
                try:
                    split_path(path)
                except PathError as error:
                    raise ValueError(f"{table}: {error}") from None
                if path.startswith("tree.") and path[5:] not in TREE_FIELDS:
                    raise ValueError(f"{table}: {path!r}: a tree has {', '.join(TREE_FIELDS)}")
                if table == "fixed" and path in STUDY_PARAMETERS:
                    raise ValueError(f"fixed: {path!r} is the study's own: set it in [study]")
        for path, values in self.grid.items():
            if not values:
                raise ValueError(f"grid: {path!r} has no values")
        for path, choices in self.random.items():
            if isinstance(choices, list) and not choices:
                raise ValueError(f"random: {path!r} has no values")
        both = set(self.grid) & set(self.random) | (set(self.fixed) & (set(self.grid) | set(self.random)))
        if both:
            raise ValueError(f"{', '.join(sorted(both))}: varied twice (grid, random, fixed)")
        if self.random and self.random_samples is None:
            raise ValueError("random: give samples = N, the points to draw")
        return self

    @property
    def seed_list(self) -> list[int]:
        """The replicates' seeds."""
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

    @property
    def parameters(self) -> list[str]:
        """The varied parameters, in the order of the file: the grid's, then the random table's."""
        return list(self.grid) + list(self.random)


_UNION_TAGS = ("int", "float", "str", "bool", "list", "Range", "constrained-int")


def _location(loc: tuple[Any, ...]) -> str:
    """A pydantic location as the study file spells it: union members' tags left out, dotted paths quoted."""
    names = {"random_samples": "random.samples", "random_seed": "random.seed"}
    parts = []
    for part in map(str, loc):
        if part in _UNION_TAGS or "[" in part or part.startswith("function-"):
            continue
        parts.append(names.get(part, f"'{part}'" if "." in part else part))
    return ".".join(parts)


def parse_study(data: dict[str, Any]) -> StudySpec:
    """Validate a study file's TOML data; raise :class:`StudyError` naming the field."""
    if set(data) != {"study"}:
        extra = sorted(set(data) - {"study"})
        raise StudyError(f"a study file has one table, [study]{': unknown ' + ', '.join(extra) if extra else ''}")
    table = dict(data["study"])
    random = dict(table.pop("random", {}))
    if not isinstance(random, dict):
        raise StudyError("study.random: a table")
    if "samples" in random:
        table["random_samples"] = random.pop("samples")
    if "seed" in random:
        table["random_seed"] = random.pop("seed")
    table["random"] = random
    try:
        return StudySpec.model_validate(table)
    except ValidationError as error:
        first = error.errors()[0]
        where = _location(tuple(first["loc"]))
        message = first["msg"].removeprefix("Value error, ")
        if first["type"] == "extra_forbidden":
            message = "unknown field (the study has base, tree, seeds, runner, fixed, grid, random)"
        raise StudyError(f"study{'.' + where if where else ''}: {message}") from None


def load_study(path: str | Path) -> StudySpec:
    """Read and validate a study file."""
    path = Path(path)
    data = read_toml(path, "study file", StudyError)
    try:
        return parse_study(data)
    except StudyError as error:
        raise StudyError(f"{path}: {error}") from None
