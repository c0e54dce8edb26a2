"""Shared fixtures: one reference engine per test module, a tankless network, and a small
generated data set made once per session."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import wntr

from simulator.dataset import Dataset
from simulator.generate import GenerateConfig, generate_dataset
from simulator.hydraulics import HydraulicEngine
from simulator.network import build_network


@pytest.fixture
def tankless_inp(tmp_path: Path) -> Path:
    """An EPANET file of the reference with its tank removed (pumps feed the city directly)."""
    wn = build_network()
    wn.remove_link("TC")
    wn.remove_link("DT")
    wn.remove_node("T")
    wn.add_pipe("DC", "D", "C", length=100, diameter=0.8, roughness=120)
    path = tmp_path / "notank.inp"
    wntr.network.write_inpfile(wn, str(path), units="CMH")
    return path


@pytest.fixture(scope="module")
def engine() -> Iterator[HydraulicEngine]:
    with HydraulicEngine(build_network()) as e:
        yield e


@pytest.fixture(scope="session")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """Four weeks of generated operation (spring 2019, seed 0), made once per session."""
    config = GenerateConfig(start="2019-04-01", days=28, seed=0)
    return generate_dataset(tmp_path_factory.mktemp("data") / "spring", config)
