"""Checks at submission (issue 19, item 7): what the worker would fail on is a 422 naming
the field, before any row is written.

Every refused request here was accepted (202) and then failed in the worker, or was
refused naming no field, or was accepted and then partly ignored (an option the run does
not use, ``true`` read as 1, a title with a line break), before these checks; the accepted
ones beside them are the limits themselves, so that a check cannot refuse more than the
worker would. The data set is the session's four generated weeks (21 training days, 7
evaluation days); nothing is trained or evaluated.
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
    scada_csv,
)

from app.artifacts import register_policy
from app.db import make_engine, make_sessionmaker
from simulator.dataset import Dataset, read_dataset, write_dataset
from simulator.decisions import DecisionConfig
from simulator.transitions import TRANSITIONS_FORMAT, TRANSITIONS_VERSION, transitions_path

pytest_plugins = ["service_fixtures"]

RUNS, REPORTS, GENERATE = "/v1/training-runs", "/v1/reports", "/v1/datasets/generate"
#: Where each POST's rows are listed (``total``).
LISTING = {GENERATE: "/v1/dataset-jobs"}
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


def with_decisions(api: Api, train_set: Dataset, name: str, sources: list[str]) -> str:
    """A set with energy decision transitions of ``sources`` saved beside it, every 15
    min. Only the file's header is written, as Transitions.save writes it: what the
    submission reads (building real sets takes minutes)."""
    dataset = copy_dataset(train_set, api.settings.data_dir / name)
    assert dataset.path is not None
    meta = {
        "format": TRANSITIONS_FORMAT, "version": TRANSITIONS_VERSION, "kind": "energy",
        "dataset_sha256": dataset.sha256, "decision": True, "sources": sources,
        "problem_config": DecisionConfig(decision_minutes=15).to_dict(),
    }  # fmt: skip
    with transitions_path(dataset.path, "energy").open("wb") as stream:
        np.savez(stream, meta=np.array(json.dumps(meta)))
    return add_dataset(api.settings, dataset)


@pytest.fixture(scope="module")
def built_id(api: Api, train_set: Dataset) -> str:
    """A set with the operators' energy decision set only."""
    return with_decisions(api, train_set, "built", ["operators"])


@pytest.fixture(scope="module")
def fill_id(api: Api, train_set: Dataset) -> str:
    """A set with the operators' and the fill energy decision sets."""
    return with_decisions(api, train_set, "filled", ["operators", "fill"])


def total(api: Api, url: str) -> int:
    count: int = api.get(LISTING.get(url, url), "admin").json()["total"]
    return count


def refused(
    api: Api, url: str, body: dict[str, Any], field: str, model_message: str | None = None
) -> str:
    """POST ``body``: a 422 on ``field`` alone, whose message names it, and no new row.
    ``model_message``: the request model's own message (pydantic's, which the ``loc``
    names the field of), instead of one naming the field."""
    before = total(api, url)
    answer = api.post(url, json=body)
    assert answer.status_code == 422, answer.text
    errors = answer.json()["detail"]
    assert [e["loc"] for e in errors] == [["body", *field.split(".")]], errors
    message: str = errors[0]["msg"]
    if model_message is None:
        assert field in message, message
    else:
        assert message == model_message, message
    assert total(api, url) == before
    return message


def accepted(api: Api, url: str, body: dict[str, Any]) -> None:
    answer = api.post(url, json=body)
    assert answer.status_code == 202, answer.text


def run(dataset_id: str, algo: str = "rem", reward: str = "pi1", **options: object) -> dict:
    return {"dataset_id": dataset_id, "algo": algo, "reward": reward, "steps": 1,
            "options": options}  # fmt: skip


def test_periodic_evaluation_needs_evaluation_days(api: Api, dataset_id: str) -> None:
    body = {**run(dataset_id), "eval_every": 1, "eval_days": 0}
    # TrainConfig's own message, which names the command-line flags (the loc the field)
    refused(api, RUNS, body, "eval_every", "--eval-every 1: --eval-days 0 evaluates no day; "
            "give --eval-days D, or leave --eval-every out")  # fmt: skip
    accepted(api, RUNS, {**run(dataset_id), "eval_every": 1, "eval_days": 1})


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


# --------------------------------------------------------------------------- unused options
#: (algo, reward, options): an option the run would ignore, and who uses it (the message).
UNUSED = [
    ("rem", "pi1", {"k": 5}, "options.k", "only simil-rem with pi1 or pi2"),
    ("fbc", "pi1", {"rho": 0.0}, "options.rho", "only simil-rem (any reward)"),
    ("simil-rem", "energy", {"subsample": 30}, "options.subsample", "simil-rem with pi1 or"),
    ("rem", "pi1", {"fbc_quantile": 20.0}, "options.fbc_quantile", "only fbc with pi1"),
    ("bc", "pi1", {"behaviour_steps": 5}, "options.behaviour_steps", "only topr with pi1"),
    # simil-rem's REM, fbc and topr keep their learners' defaults on the paper's rewards
    ("simil-rem", "pi1", {"k": 5, "learning_rate": 1e-3}, "options.learning_rate",
     "only dqn, ddqn, rem, bcq, cql, bc with pi1 or pi2; dqn, ddqn, rem, bcq, cql, bc, "
     "simil-rem with energy or cost"),
    ("fbc", "pi1", {"batch_size": 64}, "options.batch_size", "simil-rem with energy"),
    ("topr", "pi1", {"encoder": "mlp"}, "options.encoder", "bc with pi1 or pi2"),
    # BC has no target network and no TD loss; BCQ's TD loss is squared under Π1/Π2
    ("bc", "energy", {"target_tau": 0.1}, "options.target_tau", "cql, simil-rem with energy"),
    ("bc", "pi1", {"cql_alpha": 0.0}, "options.cql_alpha", "only dqn, ddqn, rem, bcq, cql with"),
    ("bcq", "pi1", {"huber_delta": 2.0}, "options.huber_delta", "only dqn, ddqn, rem, cql with"),
    ("bc", "energy", {"n_step": 3}, "options.n_step", "bc imitates the actions"),
    ("rem", "pi1", {"select_every": 0}, "options.select_every", "with energy or cost"),
]  # fmt: skip
#: The same options, used: by another algorithm or reward.
USED = [
    ("simil-rem", "pi1", {"k": 5}),
    ("simil-rem", "energy", {"rho": 0.0}),
    ("simil-rem", "pi1", {"k": 5, "subsample": 30}),
    ("fbc", "pi1", {"fbc_quantile": 20.0}),
    ("topr", "pi1", {"behaviour_steps": 5}),
    ("simil-rem", "energy", {"learning_rate": 1e-3}),
    ("bc", "pi1", {"batch_size": 64}),
    ("bc", "pi1", {"encoder": "mlp"}),
    ("rem", "energy", {"target_tau": 0.1}),
    ("bcq", "pi1", {"cql_alpha": 0.0}),
    ("bcq", "energy", {"huber_delta": 2.0}),
    ("rem", "energy", {"n_step": 3}),
    ("rem", "energy", {"select_every": 0}),
]


@pytest.mark.parametrize(("unused", "used"), list(zip(UNUSED, USED, strict=True)))
def test_an_option_the_run_would_ignore_names_who_uses_it(
    api: Api, dataset_id: str, unused: tuple[Any, ...], used: tuple[Any, ...]
) -> None:
    algo, reward, options, field, users = unused
    message = refused(api, RUNS, run(dataset_id, algo, reward, **options), field)
    assert users in message, message
    assert "unused" in message or f"{algo} with {reward} does not use it" in message, message
    algo, reward, options = used
    accepted(api, RUNS, run(dataset_id, algo, reward, **options))


def test_an_option_another_turns_off_is_refused(api: Api, dataset_id: str) -> None:
    # a given k: no k is chosen, so neither candidates nor held-out days are used
    body = run(dataset_id, "simil-rem", k=5, k_candidates=[1, 5])
    assert "options.k 5 fixes k" in refused(api, RUNS, body, "options.k_candidates")
    accepted(api, RUNS, run(dataset_id, "simil-rem", k_candidates=[1, 5], subsample=60))
    # soft target updates: no hard copy every target_update_interval updates
    body = run(dataset_id, target_tau=0.5, target_update_interval=100)
    assert "no hard copy" in refused(api, RUNS, body, "options.target_update_interval")
    accepted(api, RUNS, run(dataset_id, target_tau=0.0, target_update_interval=100))
    # no candidate (select_every 0): no day played
    body = run(dataset_id, reward="energy", select_every=0, select_days=10)
    assert "makes no candidate" in refused(api, RUNS, body, "options.select_days")
    accepted(api, RUNS, run(dataset_id, reward="energy", select_every=0, select_days=0))
    # bc reads the n-step returns only through a replay that ranks them
    accepted(api, RUNS, {**run(dataset_id, "bc", "energy", n_step=3), "replay": "gsil"})


def test_fill_from_needs_the_fill_set(api: Api, dataset_id: str, fill_id: str) -> None:
    # the sets a run builds (operators, perturbed, simil) have no fill set
    body = run(dataset_id, reward="energy", fill_from=5.0)
    assert "(operators, perturbed, simil)" in refused(api, RUNS, body, "options.fill_from")
    body = run(fill_id, reward="energy", sets=["operators"], fill_from=5.0)
    assert "not among options.sets" in refused(api, RUNS, body, "options.fill_from")
    accepted(api, RUNS, run(fill_id, reward="energy", fill_from=5.0))
    accepted(api, RUNS, run(fill_id, reward="energy", sets=["fill"], fill_from=5.0))


# --------------------------------------------------------------------------- strict numbers
INTEGER, NUMBER = "Input should be a valid integer", "Input should be a valid number"


@pytest.mark.parametrize(
    ("url", "change", "field", "message"),
    [
        (GENERATE, {"days": True}, "days", INTEGER),  # generated one day
        (GENERATE, {"days": "5"}, "days", INTEGER),
        (GENERATE, {"seed": False}, "seed", INTEGER),
        (GENERATE, {"initial_level_m": True}, "initial_level_m", NUMBER),
        (GENERATE, {"initial_level_m": "5"}, "initial_level_m", NUMBER),
        (RUNS, {"steps": True}, "steps", INTEGER),  # trained one update
        (RUNS, {"eval_days": "0"}, "eval_days", INTEGER),
        (RUNS, {"seed": True}, "seed", INTEGER),
    ],
)
def test_a_number_is_a_json_number(
    api: Api, dataset_id: str, url: str, change: dict[str, Any], field: str, message: str
) -> None:
    body = {"days": 1} if url == GENERATE else run(dataset_id)
    refused(api, url, {**body, **change}, field, message)
    # an integer where a number is asked for
    good = {"days": 1, "initial_level_m": 5} if url == GENERATE else {**body, "eval_days": 0}
    accepted(api, url, good)


# ------------------------------------------------------- strict numbers: the planning bodies
RECOMMEND, SCHEDULES = "/v1/recommendations", "/v1/schedules"
BOOLEAN = "Input should be a valid boolean"
NOW = {"timestamp": "2024-07-15T18:00:00", "tank_level_m": 5.5, "demand_m3h": 900.5,
       "policy": "operator"}  # fmt: skip
PLAN = {"start": "2024-06-01T00:00:00", "initial_level_m": 5.5, "horizon_hours": 1.5,
        "policy": "operator"}  # fmt: skip
#: What each planning POST answers when it takes the request.
TAKEN = {RECOMMEND: 200, SCHEDULES: 201, REPORTS: 202}
TABLE = [0.125] * 24


def stored(api: Api, url: str) -> int | None:
    """The rows a planning POST writes (a recommendation writes none)."""
    return None if url == RECOMMEND else total(api, url)


def planning_body(url: str, dataset_id: str) -> dict[str, Any]:
    return {RECOMMEND: NOW, SCHEDULES: PLAN}.get(url) or report(dataset_id, "recorded")


@pytest.mark.parametrize(
    ("url", "change", "loc", "message"),
    [
        (REPORTS, {"days": True}, ("days",), INTEGER),  # evaluated one day
        (REPORTS, {"days": "1"}, ("days",), INTEGER),
        (REPORTS, {"optimum": 0}, ("optimum",), BOOLEAN),
        (REPORTS, {"tariff_eur_kwh": [*TABLE[:23], True]}, ("tariff_eur_kwh", 23), NUMBER),
        (REPORTS, {"tariff": {"kind": "tou", "table_eur_kwh": [True] * 24}}, ("tariff",),
         "tariff.table_eur_kwh[0] True: give a number"),  # 1 €/kWh an hour
        (SCHEDULES, {"horizon_hours": True}, ("horizon_hours",), NUMBER),  # planned 1 h
        (SCHEDULES, {"initial_level_m": "5"}, ("initial_level_m",), NUMBER),
        (SCHEDULES, {"terminal_level_m": False}, ("terminal_level_m",), NUMBER),
        (SCHEDULES, {"trajectory_minutes": "15"}, ("trajectory_minutes",), INTEGER),
        (SCHEDULES, {"shield": 1}, ("shield",), BOOLEAN),
        (SCHEDULES, {"start": 1717200000}, ("start",),  # seconds since 1970
         "1717200000: give an ISO 8601 time (2024-06-01T10:00), not a number or a boolean"),
        (SCHEDULES, {"tariff": {"kind": "flat", "eur_kwh": "0.25"}}, ("tariff",),
         "tariff.eur_kwh '0.25': give a number"),
        (SCHEDULES, {"tariff": {"kind": "series", "prices_eur_mwh": [["2024-06-01T00:00",
                                                                      "80"]]}},
         ("tariff",), "tariff.prices_eur_mwh[0][1] '80': give a number"),
        (RECOMMEND, {"tank_level_m": True}, ("tank_level_m",), NUMBER),
        (RECOMMEND, {"demand_m3h": "900"}, ("demand_m3h",), NUMBER),
        (RECOMMEND, {"nearest": True}, ("nearest",), INTEGER),
        (RECOMMEND, {"shield": "false"}, ("shield",), BOOLEAN),
        (RECOMMEND, {"timestamp": True}, ("timestamp",), "True: give an ISO 8601 time"),
        (RECOMMEND, {"demand_forecast_m3h": [900, "950"]}, ("demand_forecast_m3h", 1), NUMBER),
        (RECOMMEND, {"demand_step_minutes": True}, ("demand_step_minutes",), INTEGER),
        (RECOMMEND, {"history": {"pumps": ["NP2"], "tank_level_m": [True]}},
         ("history", "tank_level_m", 0), NUMBER),
    ],
)  # fmt: skip
def test_a_planning_number_is_a_json_number(
    api: Api,
    dataset_id: str,
    url: str,
    change: dict[str, Any],
    loc: tuple[str | int, ...],
    message: str,
) -> None:
    """The report, recommendation and schedule bodies as strict as the others: a 422 on
    the field (loc), nothing written."""
    before = stored(api, url)
    answer = api.post(url, json={**planning_body(url, dataset_id), **change})
    assert answer.status_code == 422, answer.text
    errors = answer.json()["detail"]
    assert [tuple(e["loc"]) for e in errors] == [("body", *loc)], errors
    assert message in errors[0]["msg"], errors
    assert stored(api, url) == before


@pytest.mark.parametrize("url", [RECOMMEND, SCHEDULES, REPORTS])
def test_a_planning_body_takes_integers_for_numbers_and_iso_times(
    api: Api, dataset_id: str, url: str
) -> None:
    body = planning_body(url, dataset_id)
    integers = {RECOMMEND: {"tank_level_m": 5, "demand_m3h": 900, "nearest": 3,
                            "demand_forecast_m3h": [900, 950.5]},
                SCHEDULES: {"initial_level_m": 5, "horizon_hours": 1, "shield": False,
                            "start": "2024-06-01T00:00:00+02:00",
                            "tariff": {"kind": "tou", "table_eur_kwh": [0, *TABLE[1:]]}},
                REPORTS: {"days": 1, "tariff_eur_kwh": [1] * 24}}[url]  # fmt: skip
    body = {**body, **integers}
    before = stored(api, url)
    answer = api.post(url, json=body)
    assert answer.status_code == TAKEN[url], answer.text
    assert stored(api, url) == (None if before is None else before + 1)


# --------------------------------------------------------------------------- labels
CONTROL = "String should match pattern '^[^\\x00-\\x1f\\x7f]*$'"


def test_a_label_has_no_control_character(api: Api, dataset_id: str) -> None:
    body = report(dataset_id, "recorded", title="spring\nreport")
    message = refused(api, REPORTS, body, "title")
    assert "without control characters (U+000A)" in message
    accepted(api, REPORTS, report(dataset_id, "recorded", title="Spring — €, ü, 🚰"))
    refused(api, RUNS, {**run(dataset_id), "name": "spring\x00"}, "name", CONTROL)
    accepted(api, RUNS, {**run(dataset_id), "name": "spring — ü"})


def test_an_uploaded_sets_name_has_no_control_character(api: Api, train_set: Dataset) -> None:
    """As a generated set's: a 422 on name (before the log is read), no set registered."""
    log = scada_csv(train_set, 1)
    before = total(api, "/v1/datasets")
    for name in ("spring\nlog", "spring\tlog", "spring\x7f"):
        answer = api.post("/v1/datasets", files={"file": ("spring.csv", log, "text/csv")},
                          data={"name": name})  # fmt: skip
        assert answer.status_code == 422, answer.text
        errors = answer.json()["detail"]
        assert [(e["loc"], e["msg"]) for e in errors] == [(["body", "name"], CONTROL)], errors
    assert total(api, "/v1/datasets") == before
    answer = api.post("/v1/datasets", files={"file": ("spring.csv", log, "text/csv")},
                      data={"name": "spring — ü, 🚰"})  # fmt: skip
    assert answer.status_code == 201, answer.text
    assert answer.json()["name"] == "spring — ü, 🚰"
    assert total(api, "/v1/datasets") == before + 1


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
