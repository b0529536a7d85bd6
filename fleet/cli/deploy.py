"""Deployment commands: ``secrets``, ``compose`` and ``foxglove-layout``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fleet.cli.common import (
    check_endpoint,
    check_writable,
    console,
    fail,
    read_config_file,
)

app = typer.Typer()


@app.command("foxglove-layout")
def foxglove_layout(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    out: Path = typer.Option(Path("foxglove-layout.json"), "--out", "-o", help="Layout file to write."),
) -> None:
    """A Foxglove layout for this config's runs: the 3D panel, error, latency and loss plots (import it in Foxglove)."""
    from fleet.foxglove.layout import layout_json

    check_writable("--out", out)
    out.write_text(layout_json(read_config_file(config_path)))
    console.print(f"wrote {out} (Foxglove: Layouts, Import from file)")


@app.command("secrets")
def secrets_command(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    hub: str = typer.Option(..., "--hub", help="The endpoint clients reach the router at: tcp/HOST:PORT or tls/HOST:PORT."),
    out: Path = typer.Option(..., "--out", help="Folder to write (0700; every file 0600)."),
    force: bool = typer.Option(False, "--force", help="Replace the credentials already in --out (every process then needs the new ones)."),
) -> None:
    """Credentials and a default-deny access-control list generated from the formation graph."""
    from fleet.deploy.secrets import SecretsError, processes, write_secrets

    config = read_config_file(config_path)
    check_endpoint("--hub", hub)
    if out.is_dir() and any(out.iterdir()) and not force:
        raise fail(f"--out {out}: already holds credentials; refusing to replace them (--force does, and every process then needs the "
                    "new files)")
    try:
        written = write_secrets(config, hub, out)
    except SecretsError as error:
        raise fail(str(error)) from None
    console.print(f"wrote {len(written)} files to {out}/: router.json5 and users.txt for the router, a client config for each of "
                  f"{', '.join(processes(config))}{'; a CA and the router certificate' if hub.startswith('tls/') else ''}")


@app.command()
def compose(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write here instead of standard output."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder made for --hub tcp/router:7447 (or tls/): each service gets its own files as compose secrets."),
) -> None:
    """A docker-compose file running CONFIG as one service per process plus a Zenoh router."""
    from fleet.deploy.compose import compose_yaml

    config = read_config_file(config_path)
    if secrets_dir is not None and not (secrets_dir / "router.json5").exists():
        raise fail(f"--secrets {secrets_dir}: no router.json5 (make it with fleet secrets CONFIG --hub tcp/router:7447 --out DIR)")
    try:
        text = compose_yaml(config, config_path, secrets_dir.resolve() if secrets_dir is not None else None)
    except ValueError as error:
        raise fail(f"--secrets {secrets_dir}: {error}") from None
    if out is None:
        typer.echo(text, nl=False)
    else:
        out.write_text(text)
        console.print(f"wrote {out}")
