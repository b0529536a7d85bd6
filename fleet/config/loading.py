"""Reading a config: TOML to a validated :class:`~fleet.config.model.FleetConfig`, with errors that name the field."""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any, get_args

from pydantic import BaseModel, ValidationError

from fleet.config.model import FaultConfig, FleetConfig
from fleet.core.graph import GraphError


class ConfigError(ValueError):
    """An unusable configuration; the message names the field (``reference.radius``, ``edges[2].leader``)."""


def _format_location(loc: tuple[Any, ...]) -> str:
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        elif part in ("circle", "sine", "line", "waypoints") and text == "reference":
            continue  # the discriminator's branch is not a TOML field
        else:
            text += f".{part}" if text else str(part)
    return text


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation holds (through Optional, list, Annotated and unions)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [model for argument in get_args(annotation) for model in _models_in(argument)]


def _known_fields(loc: tuple[Any, ...]) -> list[str]:
    """The field names of the table at `loc` (an unknown key's location, the key last)."""
    models: list[type[BaseModel]] = [FleetConfig]
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        inner = [m for model in models if part in model.model_fields for m in _models_in(model.model_fields[part].annotation)]
        if inner:
            models = inner
        # else: a union's branch name (reference.circle): the same models
    return sorted({name for model in models for name in model.model_fields})


def _did_you_mean(loc: tuple[Any, ...]) -> str:
    close = difflib.get_close_matches(str(loc[-1]), _known_fields(loc), n=1, cutoff=0.6)
    return f"unknown key; did you mean '{close[0]}'?" if close else "unknown key (known: " + ", ".join(_known_fields(loc)) + ")"


def parse_config(data: dict[str, Any]) -> FleetConfig:
    """Validate a TOML-shaped dict; raise :class:`ConfigError` naming the field."""
    try:
        return FleetConfig.model_validate(data)
    except ValidationError as error:
        problems = []
        for item in error.errors():
            where = _format_location(tuple(item["loc"]))
            message = item["msg"]
            context = item.get("ctx", {}).get("error")
            if isinstance(context, GraphError):
                where, message = context.where, context.message
            elif item["type"] == "extra_forbidden":
                message = _did_you_mean(tuple(item["loc"]))
            elif message.startswith("Value error, "):
                message = message[len("Value error, "):]
            problems.append(f"{where}: {message}" if where else message)
        raise ConfigError("; ".join(problems)) from None
    except GraphError as error:
        raise ConfigError(str(error)) from None


def read_toml(path: Path, kind: str, error: type[ValueError], not_text_hint: str = "") -> dict[str, Any]:
    """The data of the TOML file at `path`; a file that is missing, a folder, binary or not TOML raises `error`,
    one line naming `path` (`kind`: what the file should be, "config file"; `not_text_hint`: what a binary file may be)."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except IsADirectoryError:
        raise error(f"{path}: a directory, not a {kind}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a TOML {kind} (not UTF-8 text{'; ' + not_text_hint if not_text_hint else ''})") from None
    except tomllib.TOMLDecodeError as failure:
        raise error(f"{path}: not valid TOML: {failure}") from None


def load_config(path: str | Path) -> FleetConfig:
    """Read and validate a TOML config file."""
    path = Path(path)
    # a log or another binary file given where a config belongs
    data = read_toml(path, "config file", ConfigError, "a log goes to fleet report, replay or export")
    try:
        return parse_config(data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def with_faults(config: FleetConfig, faults: list[FaultConfig]) -> FleetConfig:
    """A copy with `faults` added after the config's own (validated)."""
    if not faults:
        return config
    data = config.model_dump(mode="json", exclude_unset=True)  # what the TOML set stays what was set (bus.hub: given or not)
    data["faults"] = data.get("faults", []) + [f.model_dump(mode="json") for f in faults]
    return parse_config(data)


def with_duration(config: FleetConfig, duration: float | None) -> FleetConfig:
    """A copy with another ``run.duration`` (validated)."""
    if duration is None:
        return config
    data = config.model_dump(mode="json", exclude_unset=True)  # what the TOML set stays what was set (bus.hub: given or not)
    data.setdefault("run", {})["duration"] = duration
    return parse_config(data)
