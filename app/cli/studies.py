"""``pumpsched study sampling`` and ``pumpsched experiment paper|objective``: the sweeps.

A thin layer: the commands, their tables and reports are :mod:`app.experiments`'s (which
imports no torch, Ray nor matplotlib until a command runs), over :mod:`app.sweeps`.

``experiment objective`` gives its training settings (``--n-step``, ``--target-tau`` …)
to every learner of ``--algos``; as ``pumpsched train`` does, it refuses one that a run
of the grid would not use (:func:`policies.training.unused_option`) before any work:
``--target-update-interval`` with ``--target-tau`` > 0, ``--target-tau`` with ``bc`` ….
``study sampling`` takes no such option, and ``experiment paper`` sets its SIMIL options
on the SIMIL runs only; but ``--k-days`` beside ``--k`` (no k is chosen, so the held-out
days are not used) is not refused there: :mod:`app.experiments` gives ``--k-days`` an
explicit default (28), so a value given cannot be told from it here.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from app.cli.common import Commands, names
from app.experiments import add_experiment_commands
from simulator.errors import InputError

__all__ = ["register"]

Handler = Callable[[argparse.Namespace], None]


def _subcommand(commands: Commands, *names: str) -> argparse.ArgumentParser:
    """The parser of the sub-command ``names`` (``experiment``, ``objective``)."""
    parser = commands.choices[names[0]]
    for name in names[1:]:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


def check_objective_settings(args: argparse.Namespace) -> None:
    """``experiment objective``: each run of the grid (the configurations
    :func:`app.experiments.objective_runs` makes) uses every setting given, else
    :class:`InputError` naming the flag and the learner. Input the grid refuses anyway
    (an unknown learner, a bad value) is left to the command's own checks."""
    from app.experiments import objective_runs
    from policies.training import OPTION_USERS, unused_option

    given = {
        name: value for name in OPTION_USERS if (value := getattr(args, name, None)) is not None
    }
    algos = list(names(args.algos))
    try:  # one seed and one update: the settings, not the run's length, decide
        runs = objective_runs(algos, 1, 1, args.reward, **given)
    except InputError:
        return
    refused = [(run, found) for run in runs if (found := unused_option(run.config, given))]
    if refused:
        run, (name, message) = refused[0]
        if any(unused_option(other.config, [name]) is None for other in runs):
            message += (
                f" (--algos {run.config.algo}: every learner of the grid gets the settings; "
                "train it in a grid of its own)"
            )
        raise InputError(message)


def _checked_first(check: Handler, handler: Handler) -> Handler:
    def run(args: argparse.Namespace) -> None:
        check(args)
        handler(args)

    return run


def register(commands: Commands) -> None:
    """Add ``study`` and ``experiment``."""
    add_experiment_commands(commands)
    objective = _subcommand(commands, "experiment", "objective")
    objective.set_defaults(
        handler=_checked_first(check_objective_settings, objective.get_default("handler"))
    )
