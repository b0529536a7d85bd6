"""What every command shares: the consoles, one-line failures with their exit codes, and reading the inputs once."""

from __future__ import annotations

import re
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import Optional, TypeVar

import typer
from rich.console import Console

from bus.settings import BusSettings
from fleet.config import (
    ConfigError,
    FleetConfig,
    load_config,
    with_faults,
)
from fleet.log.format import LogError
from fleet.wiring import bus_settings

console = Console()
if not console.is_terminal:  # files and pipes: wide tables instead of 80 columns
    console = Console(width=200)
errors = Console(stderr=True)

INVALID = 2
NEGATIVE = 1
SUMMARY_ABOVE = 20  # vehicles; bigger fleets get the worst ten and aggregates unless --all
WORST = 10
T = TypeVar("T")


def fail(message: str, code: int = INVALID) -> typer.Exit:
    from rich.markup import escape

    # the message is text, not markup: a table name ("[ros2]") or a path with brackets must print as it is
    errors.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def check_endpoint(flag: str, text: Optional[str]) -> Optional[str]:
    """`text` if it is a Zenoh endpoint (``tcp/HOST:PORT``), else exit 2 naming `flag`."""
    from fleet.config import ENDPOINT_PATTERN

    if text is not None and re.match(ENDPOINT_PATTERN, text) is None:
        hint = f" (tcp/{text}?)" if re.match(r"^[^/]+:\d+$", text) else ""
        raise fail(f"{flag} {text!r}: expected an endpoint PROTOCOL/ADDRESS such as tcp/127.0.0.1:7447{hint}")
    return text


RUNS = "runs"  # where a run's log goes when --out is not given
STATUS_EVERY = 5.0  # s between fleet up's status lines without a terminal


def every(seconds: float, action: Callable[[], None]) -> Callable[[], None]:
    """A tick that runs `action` at once, then at most once every `seconds`."""
    import time

    last = [-float("inf")]

    def tick() -> None:
        now = time.monotonic()
        if now - last[0] >= seconds:
            last[0] = now
            action()

    return tick


def new_log(out: Optional[Path], config: FleetConfig, force: bool) -> Path:
    """The log a run writes: `out`, refused (exit 2) if it exists without `force` or its folder does not; without
    `out` a new name that says what and when, under :data:`RUNS`."""
    if out is None:
        from datetime import datetime

        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        folder = Path(RUNS)
        folder.mkdir(exist_ok=True)
        out, k = folder / f"{config.run.name}-{stamp}.mcap", 2
        while out.exists():
            out, k = folder / f"{config.run.name}-{stamp}-{k}.mcap", k + 1
        return out
    check_writable("--out", out)
    from fleet.log.format import check_not_locked

    try:
        check_not_locked(out)  # a run writing it now: that, not --force, is the answer
    except LogError as error:
        raise fail(str(error)) from None
    if out.exists() and not force:
        raise fail(f"--out {out}: exists; refusing to overwrite it (--force replaces it, or give another --out)")
    return out


def check_writable(flag: str, path: Path) -> None:
    """Exit 2 naming `flag` unless `path` can be a file written here: its folder exists, and it is no folder itself."""
    if path.is_dir():
        raise fail(f"{flag} {path}: a folder, not a file")
    if not path.parent.is_dir():
        raise fail(f"{flag} {path}: no folder {path.parent} (make it first)")


def read_config_file(path: Path) -> FleetConfig:
    try:
        return load_config(path)
    except ConfigError as error:
        raise fail(str(error)) from None


def reading(path: Path, read: Callable[[], T]) -> T:
    """`read()` of the log at `path`, its failures as one clear line (exit 2)."""
    try:
        return read()
    except FileNotFoundError:
        raise fail(f"{path}: no such file") from None
    except IsADirectoryError:
        raise fail(f"{path}: a directory, not a log (an .mcap file)") from None
    except (LogError, ConfigError) as error:
        text = str(error)
        raise fail(text if text.startswith(str(path)) else f"{path}: {text}") from None


def foxglove_address(text: str) -> tuple[str, int]:
    from agents.foxglove_view import parse_address

    try:
        return parse_address(text)
    except ValueError as error:
        raise fail(str(error)) from None


def check_port_free(host: str, port: int) -> None:
    """Refuse, naming it, an address something already listens on (else its process would fail later)."""
    import socket

    if port == 0:
        return
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            raise fail(f"--foxglove {host}:{port}: cannot listen there ({error.strerror})") from None


def with_fault_flags(config: FleetConfig, delay: list[str], jitter: list[str], drop: list[str], blackout: list[str]) -> FleetConfig:
    from fleet.config.faults import parse_fault_flags

    try:
        return with_faults(config, parse_fault_flags(delay, jitter, drop, blackout))
    except (ValueError, ConfigError) as error:
        raise fail(str(error)) from None


DELAY_HELP = "Inject a delay on a link, e.g. 'v2->v1=200ms' (simulated time; repeatable; '*' allowed)."
JITTER_HELP = "Uniform jitter on a link's delay, e.g. 'v2->v1=20ms'."
DROP_HELP = "Drop probability on a link, e.g. 'v2->v1=0.3'."
BLACKOUT_HELP = "A link down from T1 to T2 (simulated s), e.g. 'v2->v1=10:15'."


def bus_options(config: FleetConfig, role: str, hub: Optional[str], connect: list[str], listen: list[str],
                mode: Optional[str] = None) -> BusSettings:
    """The bus settings of a process of `role`, the command line's endpoints checked (one line, exit 2, for a bad one)."""
    check_endpoint("--hub", hub)
    for flag, endpoints in (("--connect", connect), ("--listen", listen)):
        for endpoint in endpoints:
            check_endpoint(flag, endpoint)
    bus = config.bus if mode is None else config.bus.model_copy(update={"mode": mode})
    return bus_settings(bus, role, connect=connect, listen=listen, hub=hub)


class Mode(str, Enum):
    """A Zenoh session's mode, as ``--mode`` takes it."""

    PEER = "peer"
    CLIENT = "client"


def positive(text: str) -> float:
    """A typer parser: a number > 0 (``--speed``, ``--start-timeout``)."""
    try:
        value = float(text)
    except ValueError:
        raise typer.BadParameter(f"expected a number, got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise typer.BadParameter(f"must be > 0, got {text}")
    return value
