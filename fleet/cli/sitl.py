"""``fleet sitl``: ArduPilot SITL autopilots for a config's MAVLink vehicles, and the run over them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Optional

import typer

from fleet.cli.common import fail, positive, read_config_file

app = typer.Typer()


@app.command()
def sitl(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML) with MAVLink vehicles (plant kind \"mavlink\")."),
    ardurover: Path = typer.Option(..., "--ardurover", help="ArduPilot's Rover SITL binary (it is not part of fleet)."),
    defaults: list[Path] = typer.Option([], "--defaults", help="SITL's parameter defaults, repeatable, later ones win (default: rover.parm beside --ardurover)."),
    speedup: float = typer.Option(1.0, "--speedup", parser=positive, help="SITL and the run go this many times faster than the wall clock."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="The run's MCAP log (as fleet up's; each bridge's .tlog beside it)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (default: run.duration)."),
    force: bool = typer.Option(False, "--force", help="Replace the --out log if it exists."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table."),
    json_status: bool = typer.Option(False, "--json-status", help="A JSON line of the run's status every few seconds."),
    sitl_dir: Optional[Path] = typer.Option(None, "--sitl-dir", help="Where each autopilot keeps its eeprom.bin, logs and sitl.log (default: sitl/ beside the log)."),
) -> None:
    """Start one ArduPilot Rover SITL per MAVLink vehicle, homed at its start pose, then fleet up over them."""
    from agents import sitl as sitl_processes

    config = read_config_file(config_path)
    defaults = defaults or [ardurover.parent / "rover.parm"]
    folder = sitl_dir if sitl_dir is not None else (out.parent if out is not None else Path("runs")) / "sitl"
    try:
        plans = sitl_processes.plan(config, ardurover, defaults, speedup, folder.absolute())
        autopilots = sitl_processes.start(plans)
    except sitl_processes.SitlError as error:
        raise fail(str(error)) from None
    for p in plans:
        typer.echo(f"SITL {p.vehicle}: instance {p.instance}, sysid {p.sysid}, tcp:127.0.0.1:{p.port}, home "
                   f"{p.home[0]:.7f},{p.home[1]:.7f},{p.home[2]:.1f},{p.home[3]:.1f} ({p.directory}/sitl.log)")
    argv = [sys.executable, "-m", "fleet", "up", str(config_path), "--speed", repr(speedup)]
    for flag, value in (("--out", out), ("--duration", duration)):
        if value is not None:
            argv += [flag, str(value)]
    argv += [flag for flag, on in (("--force", force), ("--quiet", quiet), ("--json-status", json_status)) if on]
    try:
        code = subprocess.call(argv)
    except KeyboardInterrupt:
        code = 130
    finally:
        sitl_processes.stop(autopilots)
    if code != 0:
        raise typer.Exit(code)
