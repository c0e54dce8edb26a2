"""The ``pumpsched`` command line.

Every command has ``--help``. Bad input ends the command with one line on stderr,
``pumpsched: error: …``, exit status 2, and no output file written.

One module per command group, each a thin layer over :mod:`simulator`, :mod:`policies`
and :mod:`app`: :mod:`~app.cli.service` (serve, worker, db, apikey),
:mod:`~app.cli.studies` (study, experiment), :mod:`~app.cli.network`,
:mod:`~app.cli.simulate`, :mod:`~app.cli.data`, :mod:`~app.cli.train`,
:mod:`~app.cli.evaluate` (evaluate, report) and :mod:`~app.cli.forecast`; what they share
is :mod:`~app.cli.common`.

The command line starts fast: importing this package and building the whole parser
imports no WNTR, pandas, torch, Ray, scikit-learn, matplotlib, Gymnasium, FastAPI nor
SQLAlchemy (``tests/test_cli_imports.py``); a command's handler imports what it needs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from app.cli import data, evaluate, forecast, network, service, simulate, studies, train
from app.cli.common import StrictParser
from app.errors import EXIT_INPUT, EXIT_SIMULATION
from simulator.errors import HydraulicError, InputError

__all__ = ["EXIT_INPUT", "EXIT_SIMULATION", "build_parser", "main"]

#: The command groups in the order ``pumpsched --help`` lists their commands.
GROUPS = (service, studies, network, simulate, data, train, evaluate, forecast)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (also used to test ``--help``)."""
    parser: argparse.ArgumentParser = StrictParser(
        prog="pumpsched",
        description="Pump scheduling for a water works: simulate, learn, recommend.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    handler: Callable[[argparse.Namespace], None] = args.handler
    try:
        handler(args)
    except InputError as exc:
        print(f"pumpsched: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except HydraulicError as exc:
        print(f"pumpsched: simulation failed: {exc}", file=sys.stderr)
        return EXIT_SIMULATION
    return 0


if __name__ == "__main__":
    sys.exit(main())
