"""Shared fixtures: one reference engine per test module, and a scratch directory."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from simulator.hydraulics import HydraulicEngine
from simulator.network import build_network


@pytest.fixture(scope="module")
def engine() -> Iterator[HydraulicEngine]:
    with HydraulicEngine(build_network()) as e:
        yield e
