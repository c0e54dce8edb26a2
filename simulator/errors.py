"""Errors the simulator raises for input it cannot use.

Every message names the file, line or value at fault and what would be accepted, so that
the command line can print it as it is, on one line.
"""

from __future__ import annotations

__all__ = ["HydraulicError", "InputError", "NetworkError"]


class InputError(ValueError):
    """A schedule, demand series, level or option that cannot be used as given."""


class NetworkError(InputError):
    """An EPANET network that pumpsched cannot drive (no tank, no pumps, unreadable …)."""


class HydraulicError(RuntimeError):
    """EPANET itself failed while solving (an error code ≥ 100 from the toolkit)."""
