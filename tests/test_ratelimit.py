"""Rate limits per API key: the token bucket by hand, the settings, and a 429 with
Retry-After from the service."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from service_support import api_for, migrated_settings

from app.ratelimit import DEFAULT_RATE_LIMITS, RateLimit, RateLimiter, parse_rate_limits
from app.security import ROLES
from app.settings import Settings


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_bucket_lets_a_burst_through_then_refills_at_the_rate():
    clock = Clock()
    limiter = RateLimiter({"operate": RateLimit(rate=2.0, burst=3.0)}, clock=clock)
    assert [limiter.take(1, "operate") for _ in range(3)] == [None, None, None]
    # empty: one token comes back in 1 / rate = 0.5 s
    assert limiter.take(1, "operate") == pytest.approx(0.5)
    clock.now += 0.25  # half a token: 0.25 s more to wait
    assert limiter.take(1, "operate") == pytest.approx(0.25)
    clock.now += 0.25
    assert limiter.take(1, "operate") is None
    assert limiter.take(2, "operate") is None  # another key has its own bucket
    clock.now += 60.0  # refills to the burst, not beyond
    assert [limiter.take(1, "operate") for _ in range(4)][-1] == pytest.approx(0.5)


def test_a_rate_of_zero_or_an_unlisted_role_is_unlimited():
    limiter = RateLimiter({"read": RateLimit(0.0, 1.0)})
    assert all(limiter.take(1, "read") is None for _ in range(1000))
    assert limiter.take(1, "admin") is None


def test_the_setting_parses_role_rate_and_burst_and_refuses_bad_items(tmp_path):
    limits = parse_rate_limits("operate:1/4, read:0", ROLES)
    assert limits["operate"] == RateLimit(1.0, 4.0) and limits["read"].rate == 0.0
    assert limits["admin"] == DEFAULT_RATE_LIMITS["admin"]
    assert parse_rate_limits("admin:3", ROLES)["admin"] == RateLimit(3.0, 3.0)
    for bad, message in (
        ("boss:1/2", "a role among read, operate, admin"),
        ("read:fast", "rate and burst must be numbers"),
        ("read:-1/5", "give a number >= 0"),
        ("read:1/0", "burst 0.0: give a number >= 1"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_rate_limits(bad, ROLES)
    with pytest.raises(ValidationError, match="rate limit 'boss:1'"):
        Settings(data_dir=tmp_path, rate_limits="boss:1")


def test_a_key_over_its_rate_gets_429_with_retry_after(tmp_path):
    settings = migrated_settings(tmp_path, rate_limits="read:0.01/2")
    with api_for(settings) as api:
        assert api.get("/v1/policies").status_code == 200
        assert api.get("/v1/policies").status_code == 200
        refused = api.get("/v1/policies")
        assert refused.status_code == 429
        assert refused.headers["retry-after"] == "100"  # 1 token at 0.01/s
        assert "rate limit of the read role reached (0.01 requests/s" in refused.json()["detail"]
        # another key (another role here) is not held back; no key at all is a 401 first
        assert api.get("/v1/policies", role="admin").status_code == 200
        assert api.get("/v1/policies", role=None).status_code == 401
