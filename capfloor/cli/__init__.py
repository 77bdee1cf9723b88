"""The ``capfloor`` command line: one thin typer command per verb, each calling its pipeline stage.

Errors a user can fix (:class:`capfloor.common.errors.CapfloorError`, and the ``ValueError`` subclasses that
``minerva_models`` raises for bad configs and checkpoints) print as one line, ``error: ...``, and exit
with status 2; ``--debug`` shows the traceback instead. A SIGTERM (``kill``, ``timeout``, a cluster
scheduler's preemption) stops a command as Ctrl-C does, so its clean-up runs (worker pools, temporary
ONNX exports, an interrupted trial marked for resumption); the status is then 143 instead of 130.
"""

from capfloor.cli._entry import app, main

__all__ = ["app", "main"]
