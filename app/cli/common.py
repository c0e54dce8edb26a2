"""What the command groups of :mod:`app.cli` share: the parser class, the help texts and
the checks of options that several commands take.

Light on purpose (argparse, :mod:`simulator.errors`, :mod:`simulator.choices`): the
parser is built from it on every start; what a command needs beyond it, its handler
imports.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from simulator.errors import InputError

if TYPE_CHECKING:
    from simulator.network import PlantLayout
    from simulator.tariff import Tariff

__all__ = [
    "NETWORK_HELP",
    "TARIFF_HELP",
    "Commands",
    "StrictParser",
    "output_path",
    "plant_layout",
    "plant_start",
    "tariff",
]

#: The sub-commands of a parser (what ``add_subparsers`` returns), where a group adds its own.
Commands: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"

NETWORK_HELP = "EPANET .inp of another network (one tank, its pumps); default: Worms reference"
TARIFF_HELP = (
    "the price of electricity: flat:0.25 (€/kWh), tou (the default day/night "
    "tariff), tou:P0,…,P23 (or 168 values, Monday first), series:FILE.csv (€/MWh per "
    "hour), or 24 prices per hour of day"
)


class StrictParser(argparse.ArgumentParser):
    """An argument parser without prefix matching of long options: ``--year 1`` is an
    unknown option, not ``--years 1``. Its sub-commands' parsers are of the same class
    (``add_subparsers`` makes them of the parent's type)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # noqa: ANN401 - argparse's own
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)


def names(spec: str) -> tuple[str, ...]:
    """The names of a comma-separated list (``operators,perturbed``), blanks dropped."""
    return tuple(name.strip() for name in spec.split(",") if name.strip())


def output_path(text: str) -> Path:
    """``--out FILE``: refused when it names a directory."""
    path = Path(text)
    if path.is_dir():
        raise InputError(f"--out {path} is a directory; give a file name")
    return path


def tariff(text: str | None) -> Tariff | None:
    """``--tariff SPEC``: a :class:`~simulator.tariff.Tariff` (:func:`parse_tariff`)."""
    if text is None:
        return None
    from simulator.tariff import parse_tariff

    try:
        return parse_tariff(text)
    except InputError as exc:
        raise InputError(f"--tariff: {exc}") from None


def plant_start(text: str) -> str:
    """``--start`` as the plant's time: as given when naive, converted from its offset
    otherwise (:func:`~simulator.schedule.parse_timestamp`)."""
    from simulator.scada import ImportConfig
    from simulator.schedule import parse_start

    plant = parse_start(text, ImportConfig().utc_offset_hours)
    try:
        parse_start(text)
    except InputError:  # it had an offset
        return plant.isoformat()
    return text


def plant_layout(network: str | None) -> PlantLayout:
    """The plant layout of ``--network`` (the Worms reference without it)."""
    from simulator.network import PlantLayout, resolve_network

    return PlantLayout.from_network(resolve_network(network))
