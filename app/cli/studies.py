"""``pumpsched study sampling`` and ``pumpsched experiment paper|objective``: the sweeps.

A thin layer: the commands, their tables and reports are :mod:`app.experiments`'s (which
imports no torch, Ray nor matplotlib until a command runs), over :mod:`app.sweeps`.
"""

from __future__ import annotations

from app.cli.common import Commands
from app.experiments import add_experiment_commands

__all__ = ["register"]


def register(commands: Commands) -> None:
    """Add ``study`` and ``experiment``."""
    add_experiment_commands(commands)
