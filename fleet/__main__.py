"""``python -m fleet``: the same CLI as the ``fleet`` command."""

from fleet.cli import app

app(prog_name="fleet")
