"""Errors of the service layer; :mod:`app.main` turns each into its HTTP status.

========================== ====== ======================================================
error                      status body
========================== ====== ======================================================
:class:`FieldError`        422    ``{"detail": [{"loc": ["body", field], "msg", "type"}]}``
``InputError``             422    the same, ``loc`` ``["body"]`` (no single field at fault)
:class:`NotFoundError`     404    ``{"detail": msg}``
:class:`ConflictError`     409    ``{"detail": msg}``
========================== ====== ======================================================

:class:`FieldError` is an :class:`~simulator.errors.InputError`, so the command line
reports it like every other bad input: one line on stderr and exit status
:data:`EXIT_INPUT`; a failed simulation (:class:`~simulator.errors.HydraulicError`) ends a
command with :data:`EXIT_SIMULATION`.
"""

from __future__ import annotations

from simulator.errors import InputError

__all__ = ["EXIT_INPUT", "EXIT_SIMULATION", "ConflictError", "FieldError", "NotFoundError"]

#: Exit status of a command stopped by bad input (``InputError``), as argparse's own.
EXIT_INPUT = 2
#: Exit status of a command whose simulation failed (``HydraulicError``).
EXIT_SIMULATION = 1


class FieldError(InputError):
    """Bad input that one request field is to blame for (``options.k``: a nested one)."""

    def __init__(self, field: str, message: str, kind: str = "value_error") -> None:
        super().__init__(message)
        self.field = field
        self.kind = kind


class NotFoundError(LookupError):
    """The resource of the path does not exist."""


class ConflictError(RuntimeError):
    """The request does not fit the resource's state (cancel a finished run …)."""
