"""``fleet up``: start the fleet as separate OS processes and watch over them.

Order: the recorder (so that nothing is missed), then the reference and the
vehicles, then the world, which starts its clock once everyone sent a
heartbeat. Each process is ``python -m fleet agent ROLE CONFIG ...`` so that
``ps`` shows which is which; each dies with the launcher (PR_SET_PDEATHSIG).
The run ends when the world reaches the duration: the others get SIGTERM and
the recorder finalizes the log. If any process dies first, everything is
stopped and the launcher says which process failed and why.
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fleet.config import FleetConfig

STOP_GRACE = 10.0  # s a process gets to exit after SIGTERM before SIGKILL
RESTART_DELAY = 2.0  # s before a crashed vehicle is started again (no restart storms)
ROLE_ORDER = ("router", "recorder", "reference", "vehicle", "world")


@dataclass
class Child:
    """One process of the fleet."""

    name: str
    role: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen[bytes] | None = None

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


@dataclass
class UpResult:
    """How ``fleet up`` ended."""

    code: int
    message: str
    children: list[Child] = field(default_factory=list)


def plan(
    config: FleetConfig,
    config_path: Path,
    out: Path,
    log_dir: Path,
    speed: float,
    duration: float | None,
    hub: str | None,
    only: set[str] | None,
    connect: tuple[str, ...] = (),
    extra: tuple[str, ...] = (),
) -> list[Child]:
    """The processes to start, in start order. `only` holds roles and/or vehicle names."""
    base = [sys.executable, "-m", "fleet", "agent"]
    common = ["--speed", repr(speed)] + (["--duration", repr(duration)] if duration is not None else [])
    if hub:
        common += ["--hub", hub]
    for endpoint in connect:
        common += ["--connect", endpoint]
    common += list(extra)  # e.g. fault flags, which every process must know (the recorder logs them)
    children: list[Child] = []

    def add(name: str, role: str, extra: list[str]) -> None:
        if only is None or role in only or name in only:
            children.append(Child(name, role, base + [role, str(config_path)] + extra + common, log_dir / f"{name}.log"))

    if config.bus.mode == "client":
        router = [sys.executable, "-m", "fleet", "router", str(config_path)] + (["--hub", hub] if hub else [])
        if only is None or "router" in only:
            children.append(Child("router", "router", router, log_dir / "router.log"))
    add("recorder", "recorder", ["--out", str(out)])
    add(config.reference.name, "reference", [])
    for name in config.graph.vehicles:
        add(name, "vehicle", ["--vehicle", name])
    # the world waits for everyone's heartbeat; dozens of processes take a while to import on 2 cores
    recording = any(c.role == "recorder" for c in children)
    add("world", "world", ["--start-timeout", repr(30.0 + 2.0 * len(config.vehicles))] + (["--wait-for-recorder"] if recording else []))
    return children


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def start(child: Child) -> None:
    child.log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(child.log_path, "wb")
    child.process = subprocess.Popen(
        child.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent
    )
    log.close()  # the child holds its own descriptor


def stop_all(children: list[Child], grace: float = STOP_GRACE) -> None:
    """SIGTERM every live child (recorder last), then SIGKILL whatever is left after `grace`."""
    live = [c for c in children if c.process is not None and c.process.poll() is None]
    for child in sorted(live, key=lambda c: c.role == "recorder"):
        child.process.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
    deadline = time.monotonic() + grace
    for child in live:
        try:
            child.process.wait(timeout=max(0.1, deadline - time.monotonic()))  # type: ignore[union-attr]
        except subprocess.TimeoutExpired:
            child.process.kill()  # type: ignore[union-attr]
            child.process.wait()  # type: ignore[union-attr]


def supervise(
    children: list[Child],
    has_world: bool,
    tick: Callable[[], None] | None = None,
    world_done: Callable[[], bool] | None = None,
    poll: float = 0.2,
    restarts: int = 0,
    say: Callable[[str], None] | None = None,
) -> UpResult:
    """Wait for the world to finish; stop everything on any failure.

    A vehicle that dies is restarted (``restart = "on-failure"``) up to
    `restarts` times; it rejoins from the pose the world still holds. Any
    other death, or one restart too many, stops everything. Without a world
    among `children` (it runs elsewhere), `world_done` tells when the remote
    world has finished; Ctrl-C ends the run in any case.
    """
    finished: set[str] = set()
    restarted: dict[str, int] = {}
    due: dict[str, float] = {}  # vehicles waiting to be restarted, and when
    try:
        while True:
            for child in children:
                if child.name in due and time.monotonic() >= due[child.name]:
                    del due[child.name]
                    start(child)
            if not has_world and world_done is not None and world_done():
                stop_all(children)
                return UpResult(0, "the world finished", children)
            for child in children:
                code = child.process.poll() if child.process is not None else None
                if code is None or child.name in finished or child.name in due:
                    continue
                if code == 0 and not has_world:  # a subset run here: the world runs elsewhere
                    finished.add(child.name)
                    if len(finished) == len(children):
                        return UpResult(0, "every process here finished", children)
                    continue
                if child.role == "world" and code == 0:
                    stop_all(children)
                    recorder = next((c for c in children if c.role == "recorder"), None)
                    if recorder is not None and recorder.process is not None and recorder.process.returncode not in (0, None):
                        return UpResult(1, f"the recorder exited with {recorder.process.returncode}:\n{recorder.tail()}", children)
                    return UpResult(0, "finished", children)
                how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
                if child.role == "vehicle" and restarted.get(child.name, 0) < restarts:
                    restarted[child.name] = restarted.get(child.name, 0) + 1
                    child.log_path = child.log_path.with_name(f"{child.name}.restart{restarted[child.name]}.log")
                    due[child.name] = time.monotonic() + RESTART_DELAY
                    if say is not None:
                        say(f"process '{child.name}' {how}: restarting in {RESTART_DELAY:g} s "
                            f"({restarted[child.name]} of {restarts}), log {child.log_path}")
                    continue
                stop_all(children)
                return UpResult(1, f"process '{child.name}' ({child.role}) {how} before the end of the run:\n{child.tail()}", children)
            if tick is not None:
                tick()
            time.sleep(poll)
    except KeyboardInterrupt:
        stop_all(children)
        return UpResult(130, "stopped by Ctrl-C", children)


def up(
    children: list[Child],
    tick: Callable[[], None] | None = None,
    world_done: Callable[[], bool] | None = None,
    after_router: Callable[[], None] | None = None,
    settle: float = 0.3,
    restarts: int = 0,
    say: Callable[[str], None] | None = None,
) -> UpResult:
    """Start `children` in order and supervise them; every child is stopped on the way out.

    `after_router` runs once the router (if any) is up, before the agents
    start: the place to open the launcher's own session.
    """
    try:
        routers = [c for c in children if c.role == "router"]
        for child in routers:
            start(child)
            time.sleep(3 * settle)  # clients cannot connect before it listens
        if after_router is not None:
            after_router()
        for child in children:
            if child.role == "router":
                continue
            start(child)
            if child.role == "recorder":
                time.sleep(settle)  # let it subscribe before the traffic starts
        return supervise(children, any(c.role == "world" for c in children), tick, world_done, restarts=restarts, say=say)
    finally:
        stop_all(children, grace=2.0)


def default_log_dir(out: Path) -> Path:
    return out.with_name(out.stem + ".logs")

