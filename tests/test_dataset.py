"""The data-set layout: validation with named errors, atomic writes, the hash check."""

import json

import numpy as np
import pandas as pd
import pytest

from simulator.dataset import (
    DATA_FILE,
    MANIFEST_FILE,
    read_dataset,
    split_by_year,
    validate_frame,
    write_dataset,
)
from simulator.errors import InputError

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")


def small_frame(n=6):
    return pd.DataFrame(
        {
            "timestamp": pd.date_range("2020-03-01", periods=n, freq="60s"),
            "tank_level_m": np.linspace(5.0, 5.5, n),
            "demand_m3h": np.full(n, 800.0),
            "flow_m3h": np.full(n, 1277.0),
            "pump": ["NP2"] * n,
            "power_kw": np.full(n, 229.0),
            "energy_kwh": np.full(n, 229.0 / 60),
            "split": ["train"] * n,
        }
    )


def write(path, frame, **kw):
    return write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0, **kw)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: f.drop(columns="flow_m3h"), "expected timestamp"),
        (lambda f: f.drop(index=3), "rows 2 and 3"),
        (lambda f: f.assign(tank_level_m=[5, 5, np.nan, 5, 5, 5]), "tank_level_m is nan at row 2"),
        (
            lambda f: f.assign(tank_level_m=[5, 5, 5, 10.5, 5, 5]),
            r"10.5 at row 3: outside \[0, 10\]",
        ),
        (lambda f: f.assign(pump=["NP2"] * 5 + ["NP7"]), "row 5: unknown pump 'NP7'"),
        (lambda f: f.assign(demand_m3h=-1.0), "demand_m3h is -1 at row 0: it must be >= 0"),
        (lambda f: f.iloc[::-1].reset_index(drop=True), "not 60 s apart"),
    ],
)
def test_bad_frames_are_named_and_nothing_is_written(tmp_path, change, message):
    with pytest.raises(InputError, match=message):
        write(tmp_path / "set", change(small_frame()))
    assert not (tmp_path / "set").exists()
    assert list(tmp_path.iterdir()) == []  # no staging directory left behind


def test_round_trip_and_tamper_detection(tmp_path):
    written = write(tmp_path / "set", small_frame())
    manifest = json.loads((tmp_path / "set" / MANIFEST_FILE).read_text())
    assert manifest["rows"] == 6 and manifest["rows_per_split"]["train"] == 6
    assert manifest["action_shares"] == {"NP2": 1.0}
    back = read_dataset(tmp_path / "set", ACTIONS, 10.0)
    pd.testing.assert_frame_equal(back.frame, written.frame)
    # a changed data file no longer matches its manifest
    frame = small_frame().assign(tank_level_m=7.0)
    frame.to_parquet(tmp_path / "set" / DATA_FILE, index=False)
    with pytest.raises(InputError, match="does not match its manifest's hash"):
        read_dataset(tmp_path / "set")
    manifest["version"] = 99
    (tmp_path / "set" / MANIFEST_FILE).write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="layout version 99"):
        read_dataset(tmp_path / "set")


def test_an_existing_set_is_replaced_only_when_asked(tmp_path):
    first = write(tmp_path / "set", small_frame())
    with pytest.raises(InputError, match="not empty"):
        write(tmp_path / "set", small_frame(8))
    assert read_dataset(tmp_path / "set").sha256 == first.sha256
    second = write(tmp_path / "set", small_frame(8), overwrite=True)
    assert read_dataset(tmp_path / "set").manifest["rows"] == 8 != first.manifest["rows"]
    assert second.sha256 != first.sha256
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"x")
    with pytest.raises(InputError, match="not a data set"):
        write(other, small_frame(), overwrite=True)
    assert (other / "cat.jpg").exists()


def test_splits_by_year():
    times = pd.DatetimeIndex(
        ["2019-01-01", "2019-12-31 23:59", "2020-01-01", "2021-06-01", "2024-01-01"]
    )
    labels = split_by_year(times, pd.Timestamp("2019-01-01"))
    assert labels.tolist() == ["train", "train", "eval", "test", "test"]


def test_validate_accepts_a_good_frame():
    validate_frame(small_frame(), ACTIONS, 10.0)
