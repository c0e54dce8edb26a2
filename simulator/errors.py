"""Errors the simulator raises for input it cannot use.

Every message names the file, line or value at fault and what would be accepted, so that
the command line can print it as it is, on one line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

__all__ = ["HydraulicError", "InputError", "NetworkError", "known_fields"]


class InputError(ValueError):
    """A schedule, demand series, level or option that cannot be used as given."""


class NetworkError(InputError):
    """An EPANET network that pumpsched cannot drive (no tank, no pumps, unreadable …)."""


class HydraulicError(RuntimeError):
    """EPANET itself failed while solving (an error code ≥ 100 from the toolkit)."""


def known_fields(cls: type, data: Mapping[str, Any], what: str) -> dict[str, Any]:
    """``data`` as a new dict if every key is a field of the dataclass ``cls``.

    Otherwise :class:`InputError` naming ``what``, the unknown keys and the known ones:
    the check of every configuration's ``from_dict``.
    """
    known = {f.name for f in fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise InputError(
            f"{what}: unknown keys {', '.join(sorted(unknown))}; known: {', '.join(sorted(known))}"
        )
    return dict(data)
