"""The typer app the command modules add their commands to, its ``--debug`` flag, and their shared
helpers. Each command imports its stage lazily, so that ``capfloor --help`` stays fast."""

from __future__ import annotations

import os
import sys

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Find the smallest MINERVA policy that still solves a fixed robot task set.",
)

_DEBUG = {"on": False}


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one-line errors.")):
    _DEBUG["on"] = debug or os.environ.get("CAPFLOOR_DEBUG") == "1"


def _console():
    """A rich console; off a terminal (a log file, a pipe) wide enough that report tables keep their
    columns instead of wrapping every cell at rich's default 80."""
    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=240)
