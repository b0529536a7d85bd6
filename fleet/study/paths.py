"""Dotted paths into a config's TOML data: ``"controller.c1"``, ``"faults.0.delay_ms"`` (list items by index)."""

from __future__ import annotations

import copy
from typing import Any


class PathError(ValueError):
    """A path that does not lead into the config; the message names the path and where it stops."""


def split_path(path: str) -> list[str | int]:
    """The steps of `path`: table keys as str, list indices as int.

    Raises :class:`PathError` for an empty path or an empty step (``"run..dt"``).
    """
    if not isinstance(path, str) or not path:
        raise PathError(f"{path!r}: a path is a dotted name such as 'controller.c1'")
    steps: list[str | int] = []
    for part in path.split("."):
        if not part:
            raise PathError(f"{path!r}: an empty step")
        steps.append(int(part) if part.isdigit() else part)
    return steps


def set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set `value` at `path` in `data`, in place.

    Missing tables are created (``links.delay_compensation`` in a config
    without ``[links]``); a list item is reached by its index, and the index
    one past the end appends a new table (``faults.0.link`` in a config with
    no faults). Whether the key is a field of the config is the config's
    validation to say, which names it.
    """
    steps = split_path(path)
    node: Any = data
    for depth, step in enumerate(steps):
        last = depth == len(steps) - 1
        where = ".".join(str(s) for s in steps[:depth]) or "the config"
        if isinstance(node, dict):
            if isinstance(step, int):
                raise PathError(f"{path!r}: {where} is a table, not a list (step {step})")
            if last:
                node[step] = copy.deepcopy(value)
                return
            node = node.setdefault(step, [] if isinstance(steps[depth + 1], int) else {})
        elif isinstance(node, list):
            if not isinstance(step, int):
                raise PathError(f"{path!r}: {where} is a list: the next step is an index, not {step!r}")
            if step > len(node):
                raise PathError(f"{path!r}: {where} has {len(node)} item(s): index {step} is beyond the next one")
            if step == len(node):
                node.append([] if not last and isinstance(steps[depth + 1], int) else {})
            if last:
                node[step] = copy.deepcopy(value)
                return
            node = node[step]
        else:
            raise PathError(f"{path!r}: {where} is a value ({node!r}), not a table or list")

