"""Generated data sets: layout, reproducibility, mass balance, sensor noise, the command."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from simulator.dataset import COLUMNS, read_dataset
from simulator.errors import InputError
from simulator.generate import GenerateConfig, SensorNoiseConfig, generate_operation

AREA = math.pi * 45.135**2 / 4
QUIET = SensorNoiseConfig(level_std_m=0.0, flow_relative_std=0.0, demand_relative_std=0.0)


def test_the_fixture_has_the_layout_and_its_manifest(generated):
    frame = generated.frame
    assert tuple(frame.columns) == COLUMNS
    assert len(frame) == 28 * 1440
    assert frame["timestamp"].iloc[0] == pd.Timestamp("2019-04-01")
    assert set(frame["split"]) == {"train"}
    manifest = generated.manifest
    assert manifest["source"] == "generated" and manifest["seed"] == 0
    assert manifest["rows"] == 28 * 1440
    again = read_dataset(generated.path)  # the hash is checked on reading
    pd.testing.assert_frame_equal(again.frame, frame)
    assert frame["energy_kwh"].to_numpy() == pytest.approx(frame["power_kw"] / 60, rel=1e-12)


def test_years_make_the_splits():
    frame = generate_operation(GenerateConfig(start="2019-12-31", days=3, seed=1))
    # 2019-12-31 is year 1 (train); the set's second year starts 2020-12-31
    assert frame["split"].tolist() == ["train"] * (3 * 1440)
    config = GenerateConfig(years=3)
    assert config.n_days() == 365 + 366 + 365  # 2019, 2020 (leap), 2021
    with pytest.raises(InputError, match="--years 0"):
        GenerateConfig(years=0).n_days()


def test_same_seed_same_data_other_seed_other_data():
    a = generate_operation(GenerateConfig(start="2019-06-01", days=2, seed=4))
    b = generate_operation(GenerateConfig(start="2019-06-01", days=2, seed=4))
    c = generate_operation(GenerateConfig(start="2019-06-01", days=2, seed=5))
    pd.testing.assert_frame_equal(a, b)
    assert not a["tank_level_m"].equals(c["tank_level_m"])


def test_noise_free_log_balances_the_tank():
    frame = generate_operation(GenerateConfig(start="2019-07-01", days=3, seed=2, noise=QUIET))
    level = frame["tank_level_m"].to_numpy()
    net = ((frame["flow_m3h"] - frame["demand_m3h"]) / 60).to_numpy()
    # each logged level is the previous one plus the net inflow of the step
    assert (level[-1] - level[0]) * AREA == pytest.approx(net[:-1].sum(), rel=1e-3)
    stepwise = level[0] + np.concatenate(([0.0], np.cumsum(net[:-1]))) / AREA
    assert np.abs(stepwise - level).max() < 0.01


def test_sensor_noise_is_on_the_log_only():
    quiet = generate_operation(GenerateConfig(start="2019-07-01", days=2, seed=3, noise=QUIET))
    noisy = generate_operation(GenerateConfig(start="2019-07-01", days=2, seed=3))
    # the demand itself is the same; its log carries 1 % noise
    ratio = noisy["demand_m3h"] / quiet["demand_m3h"] - 1.0
    assert ratio.std() == pytest.approx(0.01, rel=0.1)

    # level noise: second differences of a smooth level are ~0; of σ-noise √6·σ
    def jitter(frame):
        level = frame["tank_level_m"].to_numpy()
        steady = (frame["pump"] == frame["pump"].shift()).to_numpy()
        second = level[2:] - 2 * level[1:-1] + level[:-2]
        return second[steady[1:-1] & steady[2:]].std()

    assert jitter(quiet) < 1e-3
    assert jitter(noisy) == pytest.approx(np.sqrt(6) * 0.01, rel=0.15)
    # flow noise alone leaves the operation as it was and puts 0.5 % on the flow log
    flow_only = SensorNoiseConfig(level_std_m=0.0, flow_relative_std=0.005, demand_relative_std=0.0)
    metered = generate_operation(
        GenerateConfig(start="2019-07-01", days=2, seed=3, noise=flow_only)
    )
    assert metered["pump"].equals(quiet["pump"])
    running = quiet["flow_m3h"] > 0
    error = metered["flow_m3h"][running] / quiet["flow_m3h"][running] - 1.0
    assert error.std() == pytest.approx(0.005, rel=0.1)


def test_bad_configurations_are_refused():
    with pytest.raises(InputError, match="start '2019-13-01'"):
        GenerateConfig(start="2019-13-01")
    with pytest.raises(InputError, match="seed -1"):
        GenerateConfig(seed=-1)
    with pytest.raises(InputError, match=r"initial tank level 12 m is impossible"):
        GenerateConfig(initial_level_m=12)


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, check=False
    )


def test_data_generate_and_info_commands(tmp_path):
    out = tmp_path / "two-days"
    done = run_cli("data", "generate", "--days", "2", "--seed", "7", "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout)
    assert figures["rows"] == 2880 and figures["days"] == 2
    assert sum(figures["action_shares_pct"].values()) == pytest.approx(100.0, abs=0.05)
    info = json.loads(run_cli("data", "info", str(out), "--json").stdout)
    assert info["sha256"] == figures["sha256"]
    # a second run into the same directory is refused and leaves the set alone
    again = run_cli("data", "generate", "--days", "1", "--out", str(out))
    assert again.returncode == 2
    assert "not empty (use --overwrite)" in again.stderr
    assert read_dataset(out).manifest["sha256"] == figures["sha256"]
    bad = run_cli("data", "generate", "--days", "0", "--out", str(tmp_path / "none"))
    assert bad.returncode == 2 and "--days 0" in bad.stderr
    assert not (tmp_path / "none").exists()
