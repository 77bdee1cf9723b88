"""The ``capfloor`` command line: one thin typer command per verb, each calling its pipeline stage.

Errors a user can fix (:class:`capfloor.errors.CapfloorError`, and the ``ValueError`` subclasses that
``minerva_models`` raises for bad configs and checkpoints) print as one line, ``error: ...``, and exit
with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import os
import sys

import typer

from capfloor.errors import CapfloorError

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


def _user_error_types() -> tuple[type[BaseException], ...]:
    from minerva_models import MinervaError

    return (CapfloorError, MinervaError)


def main() -> None:
    """Console entry point with the one-line error contract."""
    try:
        app(standalone_mode=False)
    except KeyboardInterrupt:
        print("interrupted (the run directory is kept; rerun the same command to resume)", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:  # noqa: BLE001 - the CLI boundary
        import click

        if isinstance(exc, click.exceptions.Exit):
            sys.exit(exc.exit_code)
        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        if isinstance(exc, click.exceptions.Abort):
            sys.exit(130)
        if _DEBUG["on"] or not isinstance(exc, _user_error_types()):
            raise
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


# Commands are added below, one section per verb, each importing its stage lazily so that
# `capfloor --help` stays fast.
