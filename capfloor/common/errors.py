"""The one exception type the CLI turns into a one-line message."""

from __future__ import annotations

__all__ = ["CapfloorError"]


class CapfloorError(Exception):
    """A problem the user can fix. The message reads ``<what> (<how to fix>)``, on one line.

    The CLI prints it as ``error: <message>`` and exits with status 2; the traceback is shown only
    with ``--debug``.
    """
