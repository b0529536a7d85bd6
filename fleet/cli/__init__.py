"""The typer CLI: :mod:`fleet.cli.app` assembles it from a module per command group."""

from __future__ import annotations

from fleet.cli.app import app

__all__ = ["app"]
