"""The data commands end to end: import (fail clean, repair), transitions next to the set."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from simulator.dataset import read_dataset
from simulator.transitions import Transitions


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, check=False
    )


@pytest.fixture(scope="module")
def scada_csv(generated, tmp_path_factory):
    frame = generated.frame.iloc[: 2 * 1440][["timestamp", "tank_level_m", "demand_m3h", "pump"]]
    path = tmp_path_factory.mktemp("scada") / "log.csv"
    frame.to_csv(path, index=False, date_format="%Y-%m-%dT%H:%M:%S")
    return path


def test_a_bad_log_fails_cleanly_and_repair_says_what_it_did(scada_csv, tmp_path):
    lines = scada_csv.read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split(",")[-1], "NP9")  # line 6: unknown pump
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    failed = run_cli("data", "import", str(bad), "--out", str(tmp_path / "set"))
    assert failed.returncode == 2
    assert "line 6: unknown pump 'NP9'" in failed.stderr
    assert not (tmp_path / "set").exists()
    repaired = run_cli(
        "data", "import", str(bad), "--out", str(tmp_path / "set"), "--repair", "--json"
    )
    assert repaired.returncode == 0, repaired.stderr
    report = json.loads(repaired.stdout)
    assert report["rows_read"] == 2880 and report["rows_dropped"] == 1
    dataset = read_dataset(tmp_path / "set")
    assert len(dataset.frame) == 2880  # the dropped minute is filled from its neighbours


def test_transitions_are_saved_next_to_the_set(generated, tmp_path):
    out = tmp_path / "set"
    assert (
        run_cli("data", "generate", "--days", "2", "--seed", "3", "--out", str(out)).returncode == 0
    )
    done = run_cli("data", "transitions", str(out), "--json")
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert [r["reward"] for r in rows] == ["pi1", "pi2"]
    assert rows[0]["transitions"] == 2880 and rows[0]["episodes"] == 2
    loaded = Transitions.load(out, "pi2")
    assert loaded.obs(np.array([0, 1])).shape == (2, 4, 10)
    assert loaded.dataset_sha256 == read_dataset(out).sha256
    assert pd.Series(loaded.done).sum() == 2
