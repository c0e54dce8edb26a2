"""``pumpsched serve``, ``worker``, ``db upgrade``, ``apikey create|list|revoke``: the service.

A thin layer: the commands are :mod:`app.service_cli`'s (``python -m app.service_cli``
runs them alone), which imports neither the service nor SQLAlchemy until a command runs
and never imports :mod:`app.cli`.
"""

from __future__ import annotations

from app.cli.common import Commands
from app.service_cli import add_service_commands

__all__ = ["register"]


def register(commands: Commands) -> None:
    """Add ``serve``, ``worker``, ``db`` and ``apikey``."""
    add_service_commands(commands)
