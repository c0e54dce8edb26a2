"""Rate limits per API key: a token bucket per key, its rate and size set per role.

A key of role *r* may send bursts of up to ``burst`` requests; its bucket refills at
``rate`` requests per second:

.. math::

    b(t) = \\min\\big(\\text{burst},\\; b(t_0) + \\text{rate}\\,(t - t_0)\\big),

and a request is let through when :math:`b(t) \\ge 1`, which then drops by 1. A refused
request is told to come back in :math:`(1 - b(t)) / \\text{rate}` seconds (the 429's
``Retry-After``, rounded up to a whole second). A rate of 0 leaves the role unlimited.

The buckets live in the process: with several server processes each counts its own
requests, so a deployment of N processes lets a key through up to N times as fast.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = ["DEFAULT_RATE_LIMITS", "RateLimit", "RateLimiter", "parse_rate_limits"]


@dataclass(frozen=True)
class RateLimit:
    """``rate`` requests per second on average (0: unlimited), bursts of ``burst``."""

    rate: float
    burst: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate >= 0):
            raise ValueError(f"rate limit {self.rate!r}/s: give a number >= 0 (0: unlimited)")
        if not (math.isfinite(self.burst) and self.burst >= 1):
            raise ValueError(f"rate limit burst {self.burst!r}: give a number >= 1")


#: Per role: ``read`` and ``admin`` 20 requests/s in bursts of 200; ``operate`` (the
#: recommendations and plans, up to 2 s of computing each for ``optimum`` and ``mpc``)
#: 5/s in bursts of 60.
DEFAULT_RATE_LIMITS: dict[str, RateLimit] = {
    "read": RateLimit(20.0, 200.0),
    "operate": RateLimit(5.0, 60.0),
    "admin": RateLimit(20.0, 200.0),
}


def parse_rate_limits(text: str, roles: tuple[str, ...]) -> dict[str, RateLimit]:
    """``"read:20/200,operate:5/60"`` (role:rate/burst; ``role:0`` unlimited) → limits;
    the roles left out keep :data:`DEFAULT_RATE_LIMITS`. :class:`ValueError` names the
    bad item."""
    limits = dict(DEFAULT_RATE_LIMITS)
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        role, sep, spec = item.partition(":")
        role = role.strip()
        if not sep or role not in roles:
            raise ValueError(
                f"rate limit {item!r}: expected role:rate/burst with a role among "
                f"{', '.join(roles)} (e.g. operate:5/60, or operate:0 for none)"
            )
        rate_text, _, burst_text = spec.partition("/")
        try:
            rate = float(rate_text)
            burst = float(burst_text) if burst_text.strip() else max(1.0, rate)
        except ValueError:
            raise ValueError(f"rate limit {item!r}: rate and burst must be numbers") from None
        limits[role] = RateLimit(rate, burst)
    return limits


class RateLimiter:
    """The token buckets of the keys (thread-safe)."""

    def __init__(
        self,
        limits: Mapping[str, RateLimit],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limits = dict(limits)
        self.clock = clock
        self._buckets: dict[int | str, tuple[float, float]] = {}  # key id → (tokens, time)
        self._lock = threading.Lock()

    def take(self, key_id: int | str, role: str) -> float | None:
        """Spend one token of ``key_id``'s bucket: None when the request may pass, else
        the seconds until a token is there."""
        limit = self.limits.get(role)
        if limit is None or limit.rate == 0:
            return None
        now = self.clock()
        with self._lock:
            tokens, then = self._buckets.get(key_id, (limit.burst, now))
            tokens = min(limit.burst, tokens + limit.rate * (now - then))
            if tokens >= 1.0:
                self._buckets[key_id] = (tokens - 1.0, now)
                return None
            self._buckets[key_id] = (tokens, now)
            return (1.0 - tokens) / limit.rate
