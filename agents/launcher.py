"""``fleet up``: start the fleet as separate OS processes and watch over them.

Order: the recorder (so that nothing is missed), then the reference and the
vehicles, then the world, which starts its clock once everyone sent a
heartbeat. Each process is ``python -m fleet agent ROLE CONFIG ...`` so that
``ps`` shows which is which. All share one run ``--instance``, so that another
run of the same name on the same network never mixes with this one.

Each child dies with the launcher: it inherits the read end of a pipe whose
write end only the launcher holds (EOF at the launcher's death, however it
dies), and sets its own parent-death signal (no ``preexec_fn``: forking a
multi-threaded launcher with one can deadlock the child).

The run ends when the world reaches the duration and says so; every process
then ends by itself (the launcher SIGTERMs what is left after
:data:`END_GRACE`). If any process dies first, everything is stopped and the
launcher says which process failed and why; so it does when a process ends
saying it never heard its leaders or the world.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agents.common import PARENT_FD_ENV, PARENT_PID_ENV
from fleet.config import FleetConfig
from fleet.core.names import bridge_name

STOP_GRACE = 10.0  # s a process gets to exit after SIGTERM before SIGKILL
END_GRACE = 5.0  # s the processes get to end by themselves once the run is over
RESTART_DELAY = 2.0  # s before a crashed vehicle is started again (no restart storms)
ROUTER_RESTART_DELAY = 0.5  # s before a crashed router is started again: the whole fleet waits on it
ROLE_ORDER = ("router", "recorder", "foxglove", "bridge", "reference", "vehicle", "world")


class LaunchRefused(RuntimeError):
    """This run cannot start without harming another (its log or port is taken): one line, nothing started."""


class RunDirLock:
    """An exclusive lock on a run's process-log folder for the launcher's lifetime.

    Two launchers writing the same log (and so the same ``run.logs/``) are
    refused at once; the kernel drops the lock when the launcher dies.
    """

    def __init__(self, log_dir: Path) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(log_dir, os.O_RDONLY)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise LaunchRefused(f"another fleet up is using {log_dir}/ (the same --out): choose another --out") from None

    def release(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class ParentPipe:
    """The pipe whose read end every child inherits; EOF there means the launcher is gone."""

    def __init__(self) -> None:
        self.read_fd, self._write_fd = os.pipe()  # both close-on-exec: children get the read end explicitly

    def env(self) -> dict[str, str]:
        return {**os.environ, PARENT_FD_ENV: str(self.read_fd), PARENT_PID_ENV: str(os.getpid())}

    def close(self) -> None:
        for fd in (self.read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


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


RESOLVED_CONFIG = "config.toml"  # the run's resolved config, in its process logs' folder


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
    only: set[str] | None,
    connect: tuple[str, ...] = (),
    instance: int | None = None,
    start_timeout: float | None = None,
    secrets: Path | None = None,
    foxglove: str | None = None,
) -> list[Child]:
    """The processes to start, in start order. `only` holds roles and/or vehicle names.

    `config_path` is the run's resolved config (:func:`write_resolved`):
    every process reads the config that runs, the command line's flags
    (duration, faults, hub) applied once, by the launcher.

    With `foxglove` (``HOST:PORT``) a ``foxglove`` process serves the run live
    to Foxglove (:mod:`agents.foxglove_view`).

    `instance` is the run instance every process gets (None: the world makes
    one and the others take it, for a subset of a run started elsewhere).
    With `secrets` (a ``fleet secrets`` folder) every process, the router
    included, connects with its own file from it.
    """
    base = [sys.executable, "-m", "fleet", "agent"]
    common = ["--speed", repr(speed)]
    if instance is not None:
        common += ["--instance", str(instance)]
    for endpoint in connect:
        common += ["--connect", endpoint]
    if secrets is not None:
        common += ["--secrets", str(secrets)]
    children: list[Child] = []

    def add(name: str, role: str, extra: list[str]) -> None:
        if only is None or role in only or name in only:
            children.append(Child(name, role, base + [role, str(config_path)] + extra + common, log_dir / f"{name}.log"))

    if config.bus.mode == "client":
        router = [sys.executable, "-m", "fleet", "router", str(config_path)]
        if instance is not None:
            router += ["--instance", str(instance)]
        if secrets is not None:
            router += ["--secrets", str(secrets)]
        # the router runs where the hub is: with the world (a host running the world side starts it)
        if only is None or "router" in only or "world" in only:
            children.append(Child("router", "router", router, log_dir / "router.log"))
    add("recorder", "recorder", ["--out", str(out)])
    if foxglove is not None:
        add("foxglove", "foxglove", ["--foxglove", foxglove])
    recording = any(c.role == "recorder" for c in children)
    # bridges first: an autopilot takes longest to be ready (its EKF must fuse GPS); each touches its autopilot once
    # the recorder hears it, so that the arming is in the log
    for name in config.mavlink_vehicles:
        add(bridge_name(name), "bridge", ["--vehicle", name, "--out", str(out)] + (["--wait-for-recorder"] if recording else []))
    add(config.reference.name, "reference", [])
    for name in config.graph.vehicles:
        add(name, "vehicle", ["--vehicle", name])
    # the world waits for everyone's heartbeat; dozens of processes take a while to import on 2 cores; and for every
    # autopilot to be armed in GUIDED (within [mavlink].ready_timeout of its own time)
    default_timeout = 30.0 + 2.0 * len(config.vehicles)
    if config.mavlink is not None and config.mavlink_vehicles:
        default_timeout += config.mavlink.ready_timeout / speed
    start_timeout_arg = ["--start-timeout", repr(default_timeout if start_timeout is None else start_timeout)]
    for child in children:
        if child.role != "router":
            child.argv += start_timeout_arg
    add("world", "world", start_timeout_arg + (["--wait-for-recorder"] if recording else []))
    return children


def write_resolved(config: FleetConfig, log_dir: Path) -> Path:
    """Write the run's resolved config (every flag applied) as TOML into `log_dir`, for the run's processes; its path.

    It reads back as `config` itself (every field, defaults included: a child needs nothing else).
    """
    import tomli_w

    log_dir.mkdir(parents=True, exist_ok=True)
    path = log_dir / RESOLVED_CONFIG
    path.write_text("# the run's config as the launcher resolved it (fleet up's flags applied): what its processes run\n"
                    + tomli_w.dumps(config.model_dump(mode="json", exclude_none=True)))
    return path


def start(child: Child, parent: ParentPipe | None = None) -> None:
    child.log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(child.log_path, "wb") as log:  # the child holds its own descriptor
        child.process = subprocess.Popen(
            child.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            pass_fds=(parent.read_fd,) if parent is not None else (), env=parent.env() if parent is not None else None,
        )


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


def _last_words(tail: str) -> str:
    """': what it printed last', or nothing where it printed nothing (no dangling colon)."""
    return f": {tail.strip()}" if tail.strip() else ""


def _how(code: int) -> str:
    return f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"


def _ending(children: list[Child], grace: float = END_GRACE) -> UpResult:
    """The run is over: let every process end by itself, stop the rest, and judge how they ended."""
    deadline = time.monotonic() + grace
    for child in children:
        if child.process is None:
            continue
        try:
            child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    lingering = [c.name for c in children if c.process is not None and c.process.poll() is None and c.role != "router"]
    stop_all(children)
    failed = [c for c in children if c.process is not None and c.process.returncode not in (0, None) and c.name not in lingering
              and c.role != "router"]
    if failed:
        lines = [f"process '{c.name}' ({c.role}) {_how(c.process.returncode)}" + _last_words(c.tail(1)) for c in failed]  # type: ignore[union-attr]
        return UpResult(1, "\n".join(lines), children)
    note = f" ({', '.join(lingering)} did not end by themselves within {grace:g} s: stopped)" if lingering else ""
    return UpResult(0, "finished" + note, children)


def supervise(
    children: list[Child],
    has_world: bool,
    tick: Callable[[], None] | None = None,
    world_done: Callable[[], bool] | None = None,
    poll: float = 0.2,
    restarts: int = 0,
    say: Callable[[str], None] | None = None,
    parent: ParentPipe | None = None,
) -> UpResult:
    """Wait for the run to end; stop everything on any failure.

    A vehicle killed before the end is restarted up to `restarts` times,
    :data:`RESTART_DELAY` s later; it rejoins from the pose the world still
    holds. So is a router this launcher started (after
    :data:`ROUTER_RESTART_DELAY`); its clients reconnect by themselves. Any other death, or one restart too many, stops everything. The run
    is over when the world ends (here) or says so (`world_done`, when it runs
    elsewhere), or when every process here has ended by itself; then
    :func:`_ending` judges it. Ctrl-C ends the run in any case.
    """
    restarted: dict[str, int] = {}
    due: dict[str, float] = {}  # vehicles waiting to be restarted, and when
    try:
        while True:
            for child in children:
                if child.name in due and time.monotonic() >= due[child.name]:
                    del due[child.name]
                    start(child, parent)
            if not has_world and world_done is not None and world_done():
                return _ending(children)
            ended = 0
            for child in children:
                code = child.process.poll() if child.process is not None else None
                if child.name in due:
                    continue
                if code is None:
                    continue
                ended += 1
                if code == 0 or (child.role == "world"):
                    if child.role == "world":
                        return _ending(children)
                    continue  # ended by itself: the run is over for it
                if child.role in ("vehicle", "router") and code < 0 and restarted.get(child.name, 0) < restarts:
                    delay = ROUTER_RESTART_DELAY if child.role == "router" else RESTART_DELAY
                    restarted[child.name] = restarted.get(child.name, 0) + 1
                    child.log_path = child.log_path.with_name(f"{child.name}.restart{restarted[child.name]}.log")
                    due[child.name] = time.monotonic() + delay
                    if say is not None:
                        say(f"process '{child.name}' {_how(code)}: restarting in {delay:g} s "
                            f"({restarted[child.name]} of {restarts}), log {child.log_path}")
                    continue
                stop_all(children)
                tail = child.tail()
                return UpResult(1, f"process '{child.name}' ({child.role}) {_how(code)} before the end of the run"
                                + (f":\n{tail}" if tail.strip() else " (it printed nothing)"), children)
            if ended == len(children) and not due:
                return _ending(children)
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
    parent = ParentPipe()
    try:
        routers = [c for c in children if c.role == "router"]
        for child in routers:
            start(child, parent)
            time.sleep(3 * settle)  # clients cannot connect before it listens
        if after_router is not None:
            after_router()
        for child in children:
            if child.role == "router":
                continue
            start(child, parent)
            if child.role == "recorder":
                time.sleep(settle)  # let it subscribe before the traffic starts
        return supervise(children, any(c.role == "world" for c in children), tick, world_done, restarts=restarts, say=say,
                         parent=parent)
    finally:
        stop_all(children, grace=2.0)
        parent.close()


def default_log_dir(out: Path) -> Path:
    return out.with_name(out.stem + ".logs")

