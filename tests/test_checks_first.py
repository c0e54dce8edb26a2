"""Checks before work: every bad input of the commands a new user runs first is refused
before any generating, training or evaluating, with a message that says what is missing
and which flag changes it. Each test makes the work itself fail loudly if it is reached."""

from __future__ import annotations

from dataclasses import replace

import pandas as pd
import pytest

import app.cli as cli
import policies.catalog
import simulator.generate
from policies.training import TrainConfig, train
from simulator.env import DayEpisodes, missing_days_message, split_day_counts
from simulator.errors import InputError
from simulator.problem import ProblemConfig


def _never(*args, **kwargs):
    raise AssertionError("the work started although the input was bad")


def test_long_options_are_not_matched_by_prefix(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["data", "generate", "--year", "1", "--seed", "0", "--out", "x"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --year 1" in capsys.readouterr().err


def test_generate_refuses_a_non_empty_folder_before_generating(tmp_path, monkeypatch, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    monkeypatch.setattr(simulator.generate, "generate_operation", _never)
    code = cli.main(["data", "generate", "--days", "2", "--out", str(tmp_path)])
    assert code == cli.EXIT_INPUT
    assert f"output directory {tmp_path} is not empty (use --overwrite)" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine"  # nothing lost


def test_evaluate_refuses_days_beyond_the_period_before_any_policy(generated, monkeypatch, capsys):
    monkeypatch.setattr(policies.catalog, "evaluate_spec", _never)
    code = cli.main(
        ["evaluate", "--policies", "recorded", "--data", str(generated.path), "--period",
         "train", "--days", "29"]
    )  # fmt: skip
    assert code == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert f"--days 29: the train period of {generated.path} has 28 complete days" in err


def test_evaluate_on_a_missing_year_says_how_many_years_it_needs(generated, monkeypatch, capsys):
    monkeypatch.setattr(policies.catalog, "evaluate_spec", _never)
    code = cli.main(["evaluate", "--policies", "recorded", "--data", str(generated.path)])
    assert code == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert "no complete operating day of 1440 steps in split 'eval'" in err
    assert "complete days train 28 · eval 0 · test 0: it needs 2 years or more" in err


def test_a_two_year_set_has_no_test_year_and_says_so(generated):
    frame = _two_years(generated).frame
    problem = ProblemConfig()
    assert split_day_counts(frame, problem) == {"train": 14, "eval": 14, "test": 0}
    with pytest.raises(InputError, match=r"test 0: it needs 3 years or more"):
        DayEpisodes(frame, "test", problem)
    assert "train 14 · eval 14" in missing_days_message(frame, "test", problem)


def _two_years(generated):
    frame = generated.frame.copy()
    frame.loc[frame.index[14 * 1440 :], "split"] = "eval"  # 14 days of each of two years
    return generated.__class__(frame=frame, manifest={}, path=None)


def test_train_without_an_eval_year_is_refused_before_anything_is_written(
    generated, tmp_path, monkeypatch
):
    import policies.training

    monkeypatch.setattr(policies.training, "_transitions", _never)
    monkeypatch.setattr(policies.training, "_decision_transitions", _never)
    out = tmp_path / "run"
    config = TrainConfig(algo="rem", reward="pi2", steps=10)
    with pytest.raises(InputError, match=r"train on it with --eval-days 0"):
        train(generated.path, out, config)
    assert not out.exists()
    longer = TrainConfig(algo="rem", reward="pi2", steps=10, eval_days=30)
    with pytest.raises(InputError, match=r"--eval-days 30: the eval split has 14 complete days"):
        policies.training._check_days(_two_years(generated), longer)
    policies.training._check_days(_two_years(generated), replace(longer, eval_days=14))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("01/06/2019", "is not an ISO 8601 timestamp (YYYY-MM-DD or YYYY-MM-DDTHH:MM"),
        ("2026-02-30T00:00", "2026-02-30 is not a date of the calendar"),
        ("2026-13-01", "2026-13-01 is not a date of the calendar"),
    ],
)
def test_timestamps_are_iso_8601_only_and_an_impossible_date_is_named(
    text, message, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(simulator.generate, "generate_operation", _never)
    code = cli.main(["data", "generate", "--start", text, "--days", "1", "--out", str(tmp_path)])
    assert code == cli.EXIT_INPUT
    assert message in capsys.readouterr().err


def test_iso_timestamps_parse_to_plant_time():
    from simulator.schedule import parse_timestamp

    assert parse_timestamp("2019-06-01") == pd.Timestamp("2019-06-01 00:00")
    assert parse_timestamp("2019-06-01T06:30") == pd.Timestamp("2019-06-01 06:30")
    assert parse_timestamp("2019-06-01 06:30:10") == pd.Timestamp("2019-06-01 06:30:10")


def test_a_timestamp_with_an_offset_is_converted_to_plant_time():
    from simulator.schedule import parse_timestamp

    assert parse_timestamp("2020-07-01T06:00:00Z", utc_offset_hours=1.0) == pd.Timestamp(
        "2020-07-01 07:00"
    )
    assert parse_timestamp("2020-07-01T08:00+02:00", utc_offset_hours=1.0) == pd.Timestamp(
        "2020-07-01 07:00"
    )
    with pytest.raises(InputError, match="has a UTC offset"):
        parse_timestamp("2020-07-01T06:00:00Z")


def test_generate_takes_an_offset_start_in_plant_time(tmp_path):
    import json

    out = tmp_path / "set"
    assert cli.main(["data", "generate", "--start", "2019-01-01T00:00Z", "--days", "1",
                     "--out", str(out)]) == 0  # fmt: skip
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["start"] == "2019-01-01T01:00:00"  # UTC+01:00
