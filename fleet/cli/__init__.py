"""The typer CLI."""

from __future__ import annotations

from fleet.cli.commands import app

__all__ = ["app"]
