"""Checks before work: every bad input of the commands a new user runs first is refused
before any generating, training or evaluating, with a message that says what is missing
and which flag changes it. Each test makes the work itself fail loudly if it is reached."""

from __future__ import annotations

from dataclasses import replace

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
