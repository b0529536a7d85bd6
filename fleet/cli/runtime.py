"""Commands that run the distributed runtime: ``up``, ``agent`` and ``router``."""

from __future__ import annotations

import json
from enum import Enum
from functools import partial
from pathlib import Path
from typing import Optional

import typer

from agents.process import ROLES
from fleet import wiring
from fleet.cli.common import (
    BLACKOUT_HELP,
    DELAY_HELP,
    DROP_HELP,
    JITTER_HELP,
    NEGATIVE,
    RUNS,
    STATUS_EVERY,
    Mode,
    bus_options,
    check_endpoint,
    check_port_free,
    console,
    errors,
    every,
    fail,
    foxglove_address,
    new_log,
    positive,
    read_config_file,
    with_fault_flags,
)
from fleet.cli.printing import load_log, print_report
from fleet.config import (
    ConfigError,
    FleetConfig,
    with_duration,
)
from fleet.core.names import bridge_name

app = typer.Typer()
Role = Enum("Role", [(role, role) for role in ROLES], type=str)  # type: ignore[misc]  # agents.process's roles, as choices


@app.command()
def agent(
    role: Role = typer.Argument(..., help="Which process."),
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML): `fleet up` gives its children the run's resolved one."),
    vehicle: Optional[str] = typer.Option(None, "--vehicle", help="Which vehicle (roles vehicle and bridge)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Endpoint of the world (peers) or router (clients); default bus.hub."),
    connect: list[str] = typer.Option([], "--connect", help="Extra Zenoh endpoint to connect to (repeatable)."),
    listen: list[str] = typer.Option([], "--listen", help="Zenoh endpoint to listen on (repeatable)."),
    mode: Optional[Mode] = typer.Option(None, "--mode", help="Zenoh mode (default bus.mode)."),
    out: Path = typer.Option(Path("run.mcap"), "--out", help="Log to write (role recorder); a bridge writes its .tlog beside it."),
    speed: float = typer.Option(1.0, "--speed", parser=positive, help="Simulated seconds per wall second (role world), > 0."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (every process: the recorder logs the config that ran)."),
    start_timeout: float = typer.Option(30.0, "--start-timeout", parser=positive, help="Seconds the world waits for the fleet's heartbeats."),
    wait_for_recorder: bool = typer.Option(False, "--wait-for-recorder", help="The world starts once a recorder has heard everyone."),
    instance: Optional[int] = typer.Option(None, "--instance", min=1, help="Run instance id shared by the run's processes (default: the world makes one, the others take the world's)."),
    clock_offset: float = typer.Option(0.0, "--clock-offset", hidden=True, help="Test only: shift this process's wall clock by S seconds."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: connect with this process's own credentials."),
    delay: list[str] = typer.Option([], "--delay", help=DELAY_HELP),
    jitter: list[str] = typer.Option([], "--jitter", help=JITTER_HELP),
    drop: list[str] = typer.Option([], "--drop", help=DROP_HELP),
    blackout: list[str] = typer.Option([], "--blackout", help=BLACKOUT_HELP),
    foxglove: Optional[str] = typer.Option(None, "--foxglove", metavar="[HOST:]PORT", help="Where to serve (role foxglove; default 127.0.0.1:8765)."),
    nice: int = typer.Option(0, "--nice", min=0, max=19, help="Lower this process's CPU priority by 0 to 19 (as nice(1))."),
    rt_priority: int = typer.Option(0, "--rt-priority", min=0, max=99, help="Run this process as SCHED_FIFO at priority 1 to 99 (as chrt -f; needs root, CAP_SYS_NICE or ulimit -r). Meant for the world."),
) -> None:
    """Run one process of the fleet by hand, on this or any host."""
    from agents.process import ProcessParts, run_role

    config = with_fault_flags(read_config_file(config_path), delay, jitter, drop, blackout)
    try:  # every process knows the run's duration: the recorder logs the config that ran
        config = with_duration(config, duration)
    except ConfigError as error:
        raise fail(f"--duration: {error}") from None
    refuse_ros2_with_secrets(config, secrets_dir)
    serve_at = foxglove_address(foxglove) if foxglove is not None else None
    from bus.base import BusError
    from fleet.log.format import LogLocked

    try:
        if secrets_dir is not None:
            from bus.settings import from_secrets
            from fleet.deploy.secrets import load

            settings = from_secrets(load(secrets_dir, str(vehicle) if role.value == "vehicle" and vehicle else
                                         (config.reference.name if role.value == "reference" else role.value)))
        else:
            from dataclasses import replace

            # a client gives up on its router within the start timeout, not Zenoh's own 15 s
            settings = replace(bus_options(config, role.value, hub, connect, listen, mode.value if mode else None),
                               connect_timeout=min(15.0, start_timeout))
        parts = ProcessParts(open_bus=partial(wiring.open_bus, settings), plant=partial(wiring.plant, config),
                             ros2_node=partial(wiring.ros2_node, config), open_log=wiring.log_writer,
                             autopilot=partial(wiring.autopilot, config))
        result = run_role(role.value, config, parts, vehicle, out, speed, start_timeout, wait_for_recorder, instance,
                          clock_offset, serve_at, nice, rt_priority)
    except (ValueError, BusError, LogLocked) as error:  # SecretsError is a ValueError
        raise fail(str(error)) from None
    errors.print(result.summary, highlight=False, soft_wrap=True, markup=False)  # one line, however long: logs are grepped
    if result.code != 0:
        raise typer.Exit(result.code)


@app.command()
def router(
    config_path: Optional[Path] = typer.Argument(None, metavar="[CONFIG]", help="Fleet config (for bus.hub)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Endpoint to listen on (default bus.hub or tcp/127.0.0.1:7447)."),
    listen: list[str] = typer.Option([], "--listen", help="More endpoints to listen on, e.g. tcp/0.0.0.0:7447."),
    until_end: bool = typer.Option(False, "--until-end", help="End once the world of CONFIG's run has finished (docker-compose)."),
    instance: Optional[int] = typer.Option(None, "--instance", help="With --until-end: the run instance to follow (default: the first world heard)."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: authentication and the access-control list."),
) -> None:
    """Run a Zenoh router, for clients and for agents spread over several hosts."""
    from agents.routing import run_router
    from bus.base import BusError
    from fleet.config import BusConfig

    if until_end and config_path is None:
        raise fail("--until-end needs CONFIG (whose run to follow)")
    check_endpoint("--hub", hub)
    for endpoint in listen:
        check_endpoint("--listen", endpoint)
    config = read_config_file(config_path) if config_path is not None else None
    settings = wiring.bus_settings(config.bus if config is not None else BusConfig(), "router", listen=listen, hub=hub)
    if secrets_dir is not None:
        from bus.settings import from_secrets
        from fleet.deploy.secrets import ROUTER_FILE, SecretsError, load

        try:
            settings = from_secrets(load(secrets_dir, ROUTER_FILE.removesuffix(".json5")))
        except SecretsError as error:
            raise fail(str(error)) from None
    try:
        run_router(partial(wiring.open_bus, settings), settings.listen, config if until_end else None, instance,
                   say=lambda text: errors.print(text, highlight=False))
    except BusError as error:
        raise fail(str(error)) from None


@app.command()
def up(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (default: run.duration)."),
    speed: float = typer.Option(1.0, "--speed", parser=positive, help="Simulated seconds per wall second, > 0."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help=f"MCAP log the recorder writes (default: {RUNS}/NAME-YYYYmmdd-HHMMSS.mcap)."),
    force: bool = typer.Option(False, "--force", help="Replace the --out log if it exists (else the run is refused)."),
    only: Optional[str] = typer.Option(None, "--only", help="Start only these roles or vehicles, comma-separated (the rest run elsewhere)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Override bus.hub."),
    connect: list[str] = typer.Option([], "--connect", help="Extra endpoint every process connects to (repeatable)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table."),
    json_status: bool = typer.Option(False, "--json-status", help=f"A JSON line of the run's status every few seconds ({'{'}run, t, processes_up, vehicles{'}'}), instead of the table."),
    delay: list[str] = typer.Option([], "--delay", help=DELAY_HELP),
    jitter: list[str] = typer.Option([], "--jitter", help=JITTER_HELP),
    drop: list[str] = typer.Option([], "--drop", help=DROP_HELP),
    blackout: list[str] = typer.Option([], "--blackout", help=BLACKOUT_HELP),
    restart: int = typer.Option(3, "--restarts", min=0, help="How often a killed vehicle, or a router started here, is restarted (0: never)."),
    start_timeout: Optional[float] = typer.Option(None, "--start-timeout", parser=positive, help="Seconds the processes wait for each other (default 30 + 2 per vehicle)."),
    vehicle_nice: int = typer.Option(0, "--vehicle-nice", min=0, max=19, help="Lower the vehicles' CPU priority by 0 to 19: on an overloaded machine the world, router and recorder keep up (see benchmarks/RESULTS.md)."),
    world_rt_priority: int = typer.Option(0, "--world-rt-priority", min=0, max=99, help="Run the world as SCHED_FIFO at priority 1 to 99, so that its ticks keep time on an overloaded machine (needs root, CAP_SYS_NICE or ulimit -r; see benchmarks/RESULTS.md)."),
    clock_offset: list[str] = typer.Option([], "--clock-offset", hidden=True, help="Test only: NAME=S shifts that process's wall clock by S seconds."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: a router with its access-control list, every process with its own credentials."),
    foxglove: Optional[str] = typer.Option(None, "--foxglove", metavar="[HOST:]PORT",
                                           help="Serve the run live to Foxglove (WebSocket) at [HOST:]PORT, e.g. 8765 (host 127.0.0.1)."),
) -> None:
    """Start the fleet as separate OS processes over Zenoh, with a live status table."""
    from rich.live import Live

    from agents.launcher import RESOLVED_CONFIG, default_log_dir, plan, write_resolved
    from agents.launcher import up as launch
    from agents.status import StatusBoard
    from bus import keys
    from bus.base import Bus

    config = with_fault_flags(read_config_file(config_path), delay, jitter, drop, blackout)
    check_endpoint("--hub", hub)
    for endpoint in connect:
        check_endpoint("--connect", endpoint)
    refuse_ros2_with_secrets(config, secrets_dir)
    check_signing_keys(config)
    if config.ros2_robots and speed != 1.0:
        raise fail(f"--speed {speed:g}: {', '.join(config.ros2_robots)} are ROS 2 robots (plant kind \"ros2\"), which move in "
                   "real time; run with --speed 1")
    if hub is not None and secrets_dir is not None:
        raise fail(f"--hub {hub}: a run with --secrets goes through the router its folder was made for; leave --hub out")
    foxglove_at = None
    if foxglove is not None:
        host, port = foxglove_address(foxglove)
        check_port_free(host, port)
        foxglove_at = f"{host}:{port}"
    watcher_settings = None
    if secrets_dir is not None:  # through the router of the secrets folder, each process with its own file
        from bus.settings import from_secrets
        from fleet.deploy.secrets import SecretsError, load, processes

        try:
            for name in processes(config):
                if name != keys.FOXGLOVE or foxglove_at is not None:
                    load(secrets_dir, name)  # every file is there and readable, before anything starts
            router_hub = load(secrets_dir, "router")["listen"]["endpoints"][0]
            watcher_settings = from_secrets(load(secrets_dir, keys.LAUNCHER))
        except SecretsError as error:
            raise fail(str(error)) from None
        except (KeyError, IndexError):
            raise fail(f"{secrets_dir}/router.json5: no listen endpoint (run fleet secrets)") from None
        config = config.model_copy(update={"bus": config.bus.model_copy(update={"mode": "client", "hub": router_hub})})
        hub = router_hub
    try:
        config = with_duration(config, duration)
    except ConfigError as error:
        raise fail(f"--duration: {error}") from None
    offsets: dict[str, float] = {}
    for text in clock_offset:
        name, _, seconds = text.partition("=")
        try:
            offsets[name.strip()] = float(seconds)
        except ValueError:
            raise fail(f"--clock-offset {text!r}: expected NAME=SECONDS") from None
    roles = None
    if only:
        roles = {part.strip() for part in only.split(",") if part.strip()}
        known = {"router", "recorder", "foxglove", "bridge", "reference", "vehicle", "world", config.reference.name, *config.graph.vehicles,
                 *(bridge_name(name) for name in config.mavlink_vehicles)}
        unknown = sorted(roles - known)
        if unknown:
            raise fail(f"--only: unknown role or vehicle {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    if world_rt_priority:
        if roles is not None and "world" not in roles:
            raise fail(f"--world-rt-priority: the world does not run here (--only {only})")
        from agents.scheduling import check_rt_priority

        try:
            check_rt_priority(world_rt_priority, "--world-rt-priority")  # the privilege, before anything starts
        except ValueError as error:
            raise fail(str(error)) from None
    if hub is None and roles is None and secrets_dir is None and "hub" not in config.bus.model_fields_set:
        # a whole run on this machine: its own free loopback port, so that two runs at once do not meet
        from bus.settings import free_loopback_endpoint

        hub = free_loopback_endpoint()
    if roles is None or "recorder" in roles:
        out = new_log(out, config, force)
    elif out is None:
        out = Path("run.mcap")  # written where the recorder runs; only the process logs' folder is named after it here
    log_dir = default_log_dir(out)
    if hub is not None and hub != config.bus.hub:
        config = config.model_copy(update={"bus": config.bus.model_copy(update={"hub": hub})})
    from agents.launcher import LaunchRefused
    from agents.process import new_instance

    # a subset of a run started elsewhere takes that run's instance from its world
    instance = new_instance() if roles is None or "world" in roles else None
    children = plan(config, (log_dir / RESOLVED_CONFIG).absolute(), out, log_dir, speed, roles, tuple(connect), instance, start_timeout,
                    secrets_dir, foxglove_at)
    for child in children:
        if child.name in offsets and child.role != "router":
            child.argv += ["--clock-offset", repr(offsets[child.name])]
        if child.role == "vehicle" and vehicle_nice:
            child.argv += ["--nice", str(vehicle_nice)]
        if child.role == "world" and world_rt_priority:
            child.argv += ["--rt-priority", str(world_rt_priority)]
    try:
        run_lock = refuse_conflicts(config, children, out, log_dir, hub)
    except LaunchRefused as error:
        raise fail(str(error)) from None
    try:
        write_resolved(config, log_dir)  # after the lock: the folder is this run's
    except OSError as error:
        run_lock.release()
        raise fail(f"{log_dir}: cannot write the run's config ({error.strerror})") from None
    board = StatusBoard(config, instance, tuple(c.name for c in children if c.role != "router"), speed)
    watchers: list[Bus] = []

    def watch() -> None:  # the launcher's own session, for the live table (after the router is up)
        watcher = wiring.open_bus(watcher_settings or bus_options(config, keys.LAUNCHER, hub, connect, []))
        watchers.append(watcher)
        for key in board.subscriptions():
            watcher.subscribe(key, board.on_message)

    console.print(f"starting {len(children)} processes ({', '.join(c.name for c in children)}); their output in {log_dir}/ "
                  f"(fleet logs {out} -f follows it, each line prefixed with its process)", highlight=False, soft_wrap=True)
    try:
        done = lambda: board.world_finished
        if quiet:
            result = launch(children, world_done=done, after_router=watch, restarts=restart, say=errors.print)
        elif json_status or not console.is_terminal:  # a log or a pipe: a status line every few seconds
            result = launch(children, tick=every(STATUS_EVERY, lambda: print(json.dumps(board.status()) if json_status else board.status_line(),
                                                                                flush=True)),
                            world_done=done, after_router=watch, restarts=restart, say=errors.print)
        else:
            with Live(board.table(console.width), console=console, refresh_per_second=4) as live:
                result = launch(children, tick=lambda: live.update(board.table(live.console.width)), world_done=done, after_router=watch,
                                restarts=restart, say=live.console.print)
    finally:
        for watcher in watchers:
            watcher.close()
        run_lock.release()
    if not json_status:
        console.print(board.table(console.width))
    if secrets_dir is not None:
        denied = access_denials(log_dir)
        what = "; ".join(f"{user} {message} on {key} ({count})" for (user, message, key), count in sorted(denied.items())[:5])
        console.print(f"access control: {sum(denied.values())} messages denied by the router"
                      + (f": {what} (all in {log_dir}/router*.log)" if denied else ""), highlight=False)
    if result.code != 0:
        raise fail(result.message, NEGATIVE if result.code == 1 else result.code)
    if "recorder" in {c.role for c in children}:
        console.print(f"{result.message}: log {out}")
        print_report(load_log(out, velocities=False), str(out))
    else:
        console.print(f"{result.message}: the log is written where the recorder runs")


def refuse_ros2_with_secrets(config: FleetConfig, secrets_dir: Optional[Path]) -> None:
    """``[ros2]`` under ``--secrets`` is refused: the access-control list covers fleet's keys, not ROS 2's, and ROS 2
    reaches fleet through rmw_zenohd, which a secured run's clients do not connect to. So are MAVLink vehicles: their
    bridges have no credentials yet."""
    if secrets_dir is not None and config.ros2 is not None:
        raise fail(f"--secrets {secrets_dir}: a run with [ros2] cannot be secured yet (the access-control list does not cover "
                   "ROS 2's keys); leave out --secrets or the [ros2] table")
    if secrets_dir is not None and config.mavlink_vehicles:
        raise fail(f"--secrets {secrets_dir}: a run with MAVLink vehicles ({', '.join(config.mavlink_vehicles)}) cannot be secured "
                   "yet (their bridges have no credentials in the access-control list); leave out --secrets")


def check_signing_keys(config: FleetConfig) -> None:
    """Every MAVLink vehicle's signing key is there and readable (``[mavlink].signing_keys``), before anything starts."""
    if config.mavlink is None or config.mavlink.signing_keys is None:
        return
    from fleet.deploy.secrets import SecretsError, signing_key

    for name in config.mavlink_vehicles:
        try:
            signing_key(Path(config.mavlink.signing_keys), name)
        except SecretsError as error:
            raise fail(f"mavlink.signing_keys: {error}") from None


def access_denials(log_dir: Path) -> dict[tuple[str, str, str], int]:
    """Messages the router's access control denied, from its logs (`fleet router --secrets` logs them)."""
    from fleet.deploy.secrets import denials

    counts: dict[tuple[str, str, str], int] = {}
    for path in sorted(log_dir.glob("router*.log")):
        for what, count in denials(path.read_text(errors="replace").splitlines()).items():
            counts[what] = counts.get(what, 0) + count
    return counts


def refuse_conflicts(config: FleetConfig, children, out: Path, log_dir: Path, hub: Optional[str]):  # -> RunDirLock
    """Refuse, before anything starts, a run that would harm another: its log, its folder or its port taken."""
    from agents.launcher import LaunchRefused, RunDirLock
    from bus.settings import listen_conflict
    from fleet.log.format import LogLocked, check_not_locked

    roles = {c.role for c in children}
    if "recorder" in roles:
        try:
            check_not_locked(out)
        except LogLocked as error:
            raise LaunchRefused(str(error)) from None
    listens = ("router" in roles) if config.bus.mode == "client" else ("world" in roles)
    if listens:
        conflict = listen_conflict(hub or config.bus.hub)
        if conflict:
            raise LaunchRefused(conflict)
    return RunDirLock(log_dir)
