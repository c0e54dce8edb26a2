"""Checks at submission (issue 19, item 7): what the worker would fail on is a 422 naming
the field, before any row is written.

Every refused request here was accepted (202) and then failed in the worker, or was
refused naming no field, before these checks; the accepted ones beside them are the
limits themselves, so that a check cannot refuse more than the worker would. The data
set is the session's four generated weeks (21 training days, 7 evaluation days); nothing
is trained or evaluated.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from service_support import (
    ACTIONS,
    Api,
    add_dataset,
    api_for,
    copy_dataset,
    migrated_settings,
    save_policy,
)

from app.artifacts import register_policy
from app.db import make_engine, make_sessionmaker
from simulator.dataset import Dataset, read_dataset, write_dataset
from simulator.decisions import DecisionConfig
from simulator.transitions import TRANSITIONS_FORMAT, TRANSITIONS_VERSION, transitions_path

pytest_plugins = ["service_fixtures"]

RUNS, REPORTS = "/v1/training-runs", "/v1/reports"
#: train_set's eval split: its last seven days.
EVAL_START = "2019-04-22"


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    with api_for(migrated_settings(tmp_path_factory.mktemp("checks"))) as client:
        yield client


@pytest.fixture(scope="module")
def dataset_id(api: Api, train_set: Dataset) -> str:
    return add_dataset(api.settings, copy_dataset(train_set, api.settings.data_dir / "spring"))


@pytest.fixture(scope="module")
def one_day_id(api: Api, train_set: Dataset) -> str:
    """A set of one training day (the 21st) and the seven evaluation days."""
    frame = train_set.frame.iloc[20 * 1440 :].reset_index(drop=True)
    path = api.settings.data_dir / "one-day"
    write_dataset(path, frame, {"source": "generated"}, ACTIONS, 10.0)
    return add_dataset(api.settings, read_dataset(path))


@pytest.fixture(scope="module")
def built_id(api: Api, train_set: Dataset) -> str:
    """A set with energy decision transitions saved beside it: every 15 min, the
    operators' set only. Only the file's header is written, as Transitions.save writes it:
    what the submission reads (building real sets takes minutes)."""
    dataset = copy_dataset(train_set, api.settings.data_dir / "built")
    assert dataset.path is not None
    meta = {
        "format": TRANSITIONS_FORMAT, "version": TRANSITIONS_VERSION, "kind": "energy",
        "dataset_sha256": dataset.sha256, "decision": True, "sources": ["operators"],
        "problem_config": DecisionConfig(decision_minutes=15).to_dict(),
    }  # fmt: skip
    with transitions_path(dataset.path, "energy").open("wb") as stream:
        np.savez(stream, meta=np.array(json.dumps(meta)))
    return add_dataset(api.settings, dataset)


def total(api: Api, url: str) -> int:
    count: int = api.get(url).json()["total"]
    return count


def refused(api: Api, url: str, body: dict[str, Any], field: str) -> str:
    """POST ``body``: a 422 on ``field`` alone, whose message names it, and no new row."""
    before = total(api, url)
    answer = api.post(url, json=body)
    assert answer.status_code == 422, answer.text
    errors = answer.json()["detail"]
    assert [e["loc"] for e in errors] == [["body", *field.split(".")]], errors
    message: str = errors[0]["msg"]
    assert field in message, message
    assert total(api, url) == before
    return message


def accepted(api: Api, url: str, body: dict[str, Any]) -> None:
    answer = api.post(url, json=body)
    assert answer.status_code == 202, answer.text


def run(dataset_id: str, algo: str = "rem", reward: str = "pi1", **options: object) -> dict:
    return {"dataset_id": dataset_id, "algo": algo, "reward": reward, "steps": 1,
            "options": options}  # fmt: skip


# --------------------------------------------------------------------------- SIMIL
def test_simil_k_is_at_most_the_demonstrations(api: Api, dataset_id: str) -> None:
    # one demonstration a day (subsample 1440) of 21 training days: the worker failed
    # with "SIMIL k is 22, but there are only 21 demonstrations"
    body = run(dataset_id, "simil-rem", k=22, subsample=1440)
    message = refused(api, RUNS, body, "options.k")
    assert "21 demonstrations" in message and "at most 21" in message
    accepted(api, RUNS, run(dataset_id, "simil-rem", k=21, subsample=1440))


def test_simil_k_candidates_are_at_most_the_demonstrations_left(api: Api, dataset_id: str) -> None:
    # k selection holds 20 of the 21 days out (k_days 28): one day of hourly
    # demonstrations is left, 24
    body = run(dataset_id, "simil-rem", k_candidates=[1, 25], subsample=60)
    message = refused(api, RUNS, body, "options.k_candidates")
    assert "24 demonstrations" in message and "holding out 20 training days" in message
    accepted(api, RUNS, run(dataset_id, "simil-rem", k_candidates=[1, 24], subsample=60))


def test_an_automatic_k_needs_two_training_days(api: Api, one_day_id: str) -> None:
    message = refused(api, RUNS, run(one_day_id, "simil-rem"), "options.k")
    assert "at least 2 training days" in message
    accepted(api, RUNS, run(one_day_id, "simil-rem", k=5))


# --------------------------------------------------------------------------- other options
def test_fbc_keeps_at_least_one_day(api: Api, dataset_id: str) -> None:
    # top_days keeps ⌈q/100 · 21 - 1e-9⌉ days: none below about 5e-9 %
    message = refused(api, RUNS, run(dataset_id, "fbc", fbc_quantile=1e-9), "options.fbc_quantile")
    assert "keeps 0 of the data set's 21" in message
    accepted(api, RUNS, run(dataset_id, "fbc", fbc_quantile=1.0))


@pytest.mark.parametrize("reward", ["pi1", "energy"])
def test_the_learner_configuration_is_checked(api: Api, dataset_id: str, reward: str) -> None:
    # TrainConfig takes a learning rate >= 0; the learner's configuration > 0
    body = run(dataset_id, reward=reward, learning_rate=0)
    assert "learning_rate is 0" in refused(api, RUNS, body, "options.learning_rate")


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"learning_rate": True}, "options.learning_rate"),  # trained at a rate of 1.0
        ({"target_tau": True}, "options.target_tau"),
        ({"sets": None}, "options.sets"),  # a TypeError on "options"
    ],
)
def test_an_option_of_the_wrong_type_names_itself(
    api: Api, dataset_id: str, options: dict[str, Any], field: str
) -> None:
    refused(api, RUNS, run(dataset_id, reward="energy", **options), field)


def test_fill_from_is_a_level_of_the_tank(api: Api, dataset_id: str) -> None:
    body = run(dataset_id, reward="energy", fill_from=1e9)
    assert "at most 10" in refused(api, RUNS, body, "options.fill_from")


# --------------------------------------------------------------------------- objective rewards
def test_cost_needs_cost_transitions_built_with_a_tariff(api: Api, dataset_id: str) -> None:
    # the worker builds the decision sets without a tariff: "the cost reward needs a tariff"
    message = refused(api, RUNS, run(dataset_id, reward="cost"), "reward")
    assert "needs a tariff" in message and "pumpsched data transitions" in message


def test_sets_are_among_those_the_worker_builds(api: Api, dataset_id: str) -> None:
    message = refused(api, RUNS, run(dataset_id, reward="energy", sets=["fill"]), "options.sets")
    assert "operators, perturbed, simil, not fill" in message
    accepted(api, RUNS, run(dataset_id, reward="energy", sets=["perturbed"]))


def test_saved_transitions_fix_the_interval_and_the_sets(api: Api, built_id: str) -> None:
    body = run(built_id, reward="energy", decision_minutes=30)
    assert "every 15 min" in refused(api, RUNS, body, "options.decision_minutes")
    body = run(built_id, reward="energy", sets=["perturbed"])
    assert "hold the sets operators, not perturbed" in refused(api, RUNS, body, "options.sets")
    assert "density bonus" in refused(api, RUNS, run(built_id, "simil-rem", "energy"), "algo")
    accepted(api, RUNS, run(built_id, reward="energy", decision_minutes=15, sets=["operators"]))


# --------------------------------------------------------------------------- reports
def series(start: str, hours: int) -> dict[str, Any]:
    """A price series tariff of ``hours`` hours from ``start``."""
    times = pd.date_range(start, periods=hours, freq="h")
    return {"kind": "series", "prices_eur_mwh": [[f"{t:%Y-%m-%dT%H:%M}", 80.0] for t in times]}


def report(dataset_id: str, *policies: str, **fields: object) -> dict:
    return {"dataset_id": dataset_id, "policies": list(policies), "days": 1,
            "optimum": False, **fields}  # fmt: skip


def test_a_price_series_covers_the_days_priced(api: Api, dataset_id: str) -> None:
    body = report(dataset_id, "recorded", optimum=True, tariff=series("2024-06-01", 48))
    message = refused(api, REPORTS, body, "tariff")
    assert "no price for 2019-04-22 00:00" in message
    accepted(api, REPORTS, report(dataset_id, "recorded", tariff=series(EVAL_START, 24)))


def test_a_price_series_covers_what_mpc_plans_ahead(api: Api, dataset_id: str) -> None:
    # a plan made on day d runs to the end of day d + 1
    body = report(dataset_id, "shield:mpc:perfect", tariff=series(EVAL_START, 24))
    message = refused(api, REPORTS, body, "tariff")
    assert "no price for 2019-04-23 00:00" in message and "mpc plans over" in message
    accepted(api, REPORTS, report(dataset_id, "mpc:perfect", tariff=series(EVAL_START, 48)))
    # mpc:flat minimises energy: the tariff prices the evaluated day only
    accepted(api, REPORTS, report(dataset_id, "mpc:perfect,flat", tariff=series(EVAL_START, 24)))


def test_a_missing_policy_file_is_named_without_the_servers_path(
    api: Api, dataset_id: str, train_set: Dataset
) -> None:
    path = save_policy(api.settings.data_dir / "gone.pt", train_set.sha256)
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        ident = register_policy(session, api.settings, path).id
    engine.dispose()
    Path(path).unlink()
    message = refused(api, REPORTS, report(dataset_id, "operator", ident), "policies.1")
    assert "no such file" in message and str(api.settings.data_dir.resolve()) not in message
