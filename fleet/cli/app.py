"""The ``fleet`` command: one typer app, a sub-app per command group.

Exit codes: 0 success; 1 a valid input whose result is negative (not
certified, diverged); 2 invalid input, in one line naming what is wrong;
130 stopped by Ctrl-C.
"""

from __future__ import annotations

from typing import Any

import typer
import typer.core
from rich.markup import escape

from fleet.cli import deploy, logs, runtime, simulate, sitl, study
from fleet.cli.common import INVALID, errors


class FleetGroup(typer.core.TyperGroup):
    """The command group: commands listed in the order they are added, and usage errors in one line."""

    def list_commands(self, ctx: Any) -> list[str]:
        return list(self.commands)

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except (typer.Exit, typer.Abort):
            raise
        except typer.TyperException as error:
            # click's usage errors (typer's own copy of click: no public class) are the ones that exit 2
            if getattr(error, "exit_code", None) != INVALID or not hasattr(error, "format_message"):
                raise
            command = getattr(getattr(error, "ctx", None), "command_path", "")
            where = f"{command.split(' ', 1)[1]}: " if " " in command else ""
            errors.print(f"[bold red]error:[/] {where}{escape(error.format_message())}", highlight=False, soft_wrap=True)
            raise typer.Exit(INVALID) from None


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"fleet {version('fleet')}")
        raise typer.Exit()


# plain click help: typer's rich panels label every flag "<bool>", as if it took a value
app = typer.Typer(cls=FleetGroup, add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Decentralized formation tracking of unicycle fleets (Fang & Antsaklis). Exit codes: 0 success; "
                       "1 a valid input whose result is negative (not certified, diverged, a process failed); "
                       "2 invalid input (the message names what); 130 stopped by Ctrl-C.")


@app.callback()
def _main(
    show_version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Options of every command."""


for group in (simulate, runtime, sitl, logs, study, deploy):
    app.add_typer(group.app)
