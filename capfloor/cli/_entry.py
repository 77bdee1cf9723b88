"""``main``: run the app with the one-line error contract (see :mod:`capfloor.cli`)."""

from __future__ import annotations

import signal
import sys

import typer

from capfloor.cli._app import _DEBUG, app
from capfloor.common.errors import CapfloorError
from capfloor.common.threads import TRAINING_COMMANDS, sleep_waiting_threads

# isort: split
# Importing a command module adds its commands, and `capfloor --help` lists them in the order they were
# added: the pipeline's stages, the search, deployment (hence the splits, which keep isort from sorting).
from capfloor.cli import _pipeline  # noqa: F401

# isort: split
from capfloor.cli import _search  # noqa: F401

# isort: split
from capfloor.cli import _deploy  # noqa: F401

__all__ = ["app", "main"]


def _user_error_types() -> tuple[type[BaseException], ...]:
    from minerva_models import MinervaError

    return (CapfloorError, MinervaError)


_INTERRUPTED = 130  # the shell's status for SIGINT
_TERMINATED = 143  # ... and for SIGTERM
_SIGTERM = {"received": False}


def _on_sigterm(signum, frame) -> None:
    """SIGTERM as Ctrl-C: a KeyboardInterrupt in the main thread unwinds through every ``finally`` and
    context manager (Python's default for SIGTERM is to die on the spot, leaving them undone)."""
    _SIGTERM["received"] = True
    raise KeyboardInterrupt


def main() -> None:
    """Console entry point with the one-line error contract."""
    _SIGTERM["received"] = False
    signal.signal(signal.SIGTERM, _on_sigterm)
    if _command(sys.argv[1:]) in TRAINING_COMMANDS:
        sleep_waiting_threads()  # before torch loads: a busy neighbour then costs only its core
    code = _run_app()
    if code == _INTERRUPTED:
        print("interrupted (the run directory is kept; rerun the same command to resume)", file=sys.stderr)
        sys.exit(_TERMINATED if _SIGTERM["received"] else _INTERRUPTED)
    if isinstance(code, int) and code:
        sys.exit(code)


def _command(args: list[str]) -> str | None:
    """The subcommand's name: the first argument that is not a (global) option."""
    return next((a for a in args if not a.startswith("-")), None)


def _click_exceptions() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """(aborts, exits) as typer raises them: typer >= 0.2x ships its own copy of click, whose
    exception classes are not click's (``typer.Abort``/``typer.Exit`` are public, its usage errors
    are not); older typer raises click's own."""
    aborts: list[type[BaseException]] = [typer.Abort]
    exits: list[type[BaseException]] = [typer.Exit]
    try:
        import click
    except ImportError:  # typer with its own click needs no click installed
        pass
    else:
        aborts.append(click.exceptions.Abort)
        exits.append(click.exceptions.Exit)
    return tuple(aborts), tuple(exits)


def _is_usage_error(exc: BaseException) -> bool:
    """A command-line usage error (unknown option, missing argument, bad value) from either click:
    both copies' ``ClickException`` know how to print themselves (``show``) and their exit status."""
    return callable(getattr(exc, "show", None)) and isinstance(getattr(exc, "exit_code", None), int)


def _run_app() -> int | None:
    """Run the app; returns an exit code. A Ctrl-C comes back as 130 whichever way typer reports it:
    typer 0.2x raises ``Exit(130)``, which non-standalone mode *returns*; click raises ``Abort``."""
    aborts, exits = _click_exceptions()
    try:
        return app(standalone_mode=False)
    except (KeyboardInterrupt, *aborts):
        return _INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the CLI boundary
        if isinstance(exc, exits):
            return exc.exit_code
        if _is_usage_error(exc):
            exc.show()
            return exc.exit_code
        if _DEBUG["on"] or not isinstance(exc, _user_error_types()):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
