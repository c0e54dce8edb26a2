"""The answers of ``POST /v1/recommendations`` (and of a few short schedules) stay what they
were: every field of each answer, bit for bit, against the answers recorded before the
recommendation path was made cheaper (caches of the decision state, one forward pass).

The policies are made here from fixed seeds (a decision-problem REM as the default policy,
behind the shield, and a minute-problem REM registered beside it), so the recorded answers
do not depend on the shipped default. ``compute_seconds`` (wall time) and the ids of the
rows are left out. The cases cover the day's first minute, minutes between decisions, the
last minute, a holiday, a Sunday, a leap day, histories (short, a whole day over midnight,
levels below the quality level), a forecast, the bare proposal, the shield stepping in,
the operator emulation and the optimum.

To record the answers of a version (only when a change is *meant* to change them):
``python tests/test_recommendation_answers.py --write tests/data/recommendation_answers.json``
(run against that version's tree).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from service_support import api_for, migrated_settings, save_policy

from app.artifacts import register_policy
from app.db import make_engine, make_sessionmaker
from policies.learners import make_learner
from simulator.decisions import DecisionConfig
from simulator.problem import ProblemConfig

RECORDED = Path(__file__).resolve().parent / "data" / "recommendation_answers.json"
#: A small network of the decision problem (16 features, a stack of 4).
NETWORK = {"n_features": 16, "stack": 4, "encoder": "mlp", "hidden": (16, 16)}
#: Fields that differ between two identical computations: wall time, row ids and times.
VOLATILE = {"compute_seconds", "solve_seconds", "id", "created_at"}

_MIXED = ["NP2"] * 300 + ["NOP"] * 400 + ["NP4"] * 200 + ["NOP"] * 300 + ["NP1"] * 240
RECOMMENDATIONS: list[tuple[str, dict[str, Any]]] = [
    ("midnight", {"timestamp": "2024-07-15T00:00", "tank_level_m": 5.0, "demand_m3h": 900.0,
                  "running_pump": "NOP"}),
    ("00:07 between decisions", {"timestamp": "2024-01-15T00:07:30", "tank_level_m": 6.2,
                                 "demand_m3h": 700.0, "running_pump": "NP2"}),
    ("06:15 a decision minute", {"timestamp": "2024-03-15T06:15", "tank_level_m": 4.4,
                                 "demand_m3h": 1300.0, "running_pump": "NP1"}),
    ("18:00 low, the shield steps in", {"timestamp": "2024-07-15T18:00", "tank_level_m": 3.1,
                                        "demand_m3h": 1800.0, "running_pump": "NOP"}),
    ("23:59 nearly full", {"timestamp": "2024-12-31T23:59", "tank_level_m": 9.8,
                           "demand_m3h": 300.0, "running_pump": "NP3"}),
    ("Christmas Day", {"timestamp": "2024-12-25T12:00", "tank_level_m": 6.0,
                       "demand_m3h": 800.0, "running_pump": "NP4"}),
    ("a Sunday", {"timestamp": "2024-06-02T08:30", "tank_level_m": 5.5, "demand_m3h": 1000.0}),
    ("leap day", {"timestamp": "2024-02-29T13:45", "tank_level_m": 7.0, "demand_m3h": 1000.0,
                  "running_pump": "NOP"}),
    ("20 minutes of history", {
        "timestamp": "2024-05-10T09:10", "tank_level_m": 5.2, "demand_m3h": 1200.0,
        "history": {"pumps": ["NP2"] * 20,
                    "tank_level_m": [5.0 + 0.01 * k for k in range(20)],
                    "demand_m3h": [1100.0 + 5.0 * k for k in range(20)]}}),
    ("a whole day of history over midnight", {
        "timestamp": "2024-05-10T01:00", "tank_level_m": 6.1, "demand_m3h": 600.0,
        "history": {"pumps": _MIXED, "demand_m3h": [500.0 + (k % 97) for k in range(1440)]}}),
    ("history below the quality level", {
        "timestamp": "2024-09-03T16:20", "tank_level_m": 5.4, "demand_m3h": 1400.0,
        "running_pump": "NP3",
        "history": {"pumps": ["NOP"] * 50 + ["NP3"] * 40,
                    "tank_level_m": [4.8] * 60 + [5.1] * 30}}),
    ("NP4 started today, now off: masked", {
        "timestamp": "2024-05-10T12:00", "tank_level_m": 4.6, "demand_m3h": 1250.0,
        "history": {"pumps": ["NP4"] * 60 + ["NOP"] * 30}}),
    ("a forecast", {"timestamp": "2024-08-20T14:05", "tank_level_m": 4.0, "demand_m3h": 1500.0,
                    "running_pump": "NP2", "demand_forecast_m3h": [1500.0, 1700.0, 1900.0, 800.0],
                    "demand_step_minutes": 15}),
    ("the bare proposal", {"timestamp": "2024-07-15T18:00", "tank_level_m": 3.1,
                           "demand_m3h": 1800.0, "running_pump": "NOP", "shield": False}),
    ("the default by id", {"timestamp": "2024-04-01T10:07", "tank_level_m": 6.0,
                           "demand_m3h": 950.0, "running_pump": "NP2", "policy": "{default}"}),
    ("a minute-problem learner", {"timestamp": "2024-04-01T10:07", "tank_level_m": 6.0,
                                  "demand_m3h": 950.0, "running_pump": "NP2",
                                  "policy": "{minute}"}),
    ("the operator", {"timestamp": "2024-07-15T18:00", "tank_level_m": 5.5, "demand_m3h": 900.0,
                      "policy": "operator",
                      "history": {"pumps": ["NP2"] * 30, "tank_level_m": [5.4] * 30}}),
    ("the optimum", {"timestamp": "2024-06-01T10:00", "tank_level_m": 5.0, "demand_m3h": 950.0,
                     "running_pump": "NP2", "policy": "optimum"}),
]  # fmt: skip
SCHEDULES: list[tuple[str, dict[str, Any]]] = [
    ("default policy, 3 h from 10:07", {"start": "2024-06-01T10:07", "initial_level_m": 5.0,
                                         "horizon_hours": 3, "running_pump": "NP2"}),
    ("default unshielded with a forecast", {
        "start": "2024-06-01T23:00", "initial_level_m": 6.0, "horizon_hours": 2,
        "shield": False, "demand_forecast_m3h": [900.0, 700.0]}),
    ("operator, 3 h", {"start": "2024-06-01T10:07", "initial_level_m": 5.0,
                       "horizon_hours": 3, "policy": "operator"}),
]  # fmt: skip


def decision_artifact(path: Path) -> Path:
    """An untrained REM of the objective decision problem (seeded), saved as a run would."""
    meta = {
        "algo": "rem", "reward": "energy", "replay": "per", "steps": 0, "seed": 5,
        "dataset_sha256": "ab" * 32, "problem": ProblemConfig().to_dict(),
        "decision": DecisionConfig().to_dict(), "rewards": {"kind": "energy"},
    }  # fmt: skip
    make_learner("rem", seed=5, network=NETWORK).save(path, meta)
    return path


def _stable(value: Any, ids: dict[str, str]) -> Any:
    """``value`` without the volatile fields, the policy ids as their names."""
    if isinstance(value, dict):
        return {k: _stable(v, ids) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_stable(v, ids) for v in value]
    if isinstance(value, str):
        for ident, name in ids.items():
            value = value.replace(ident, name)
    return value


def answers(tmp_path: Path) -> dict[str, Any]:
    """Every case's status and answer, from a fresh service on ``tmp_path``."""
    settings = migrated_settings(tmp_path)
    folder = settings.data_dir / "policies" / "default"
    folder.mkdir(parents=True)
    decision_artifact(folder / "policy.pt")
    (folder / "provenance.json").write_text(json.dumps({"name": "seeded-decision-rem"}))
    minute = save_policy(settings.data_dir / "minute.pt", "cd" * 32)
    engine = make_engine(settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        minute_id = register_policy(session, settings, minute).id
    engine.dispose()
    out: dict[str, Any] = {}
    with api_for(settings) as api:
        items = api.get("/v1/policies").json()["items"]
        (default_id,) = [p["id"] for p in items if p["name"] == "seeded-decision-rem"]
        ids = {default_id: "{default}", minute_id: "{minute}"}
        for path, cases in (("/v1/recommendations", RECOMMENDATIONS), ("/v1/schedules", SCHEDULES)):
            for name, body in cases:
                sent = json.loads(
                    json.dumps(body).replace("{default}", default_id).replace("{minute}", minute_id)
                )
                response = api.post(path, "operate", json=sent)
                out[f"{path} {name}"] = {
                    "status": response.status_code,
                    "answer": _stable(response.json(), ids),
                }
    return out


@pytest.fixture(scope="module")
def current(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return answers(tmp_path_factory.mktemp("answers"))


def test_every_answer_is_the_recorded_one(current):
    recorded = json.loads(RECORDED.read_text())
    assert sorted(current) == sorted(recorded)
    for case, expected in recorded.items():
        assert current[case] == expected, case


def test_the_cases_cover_what_they_say(current):
    default = current["/v1/recommendations midnight"]["answer"]
    assert default["kind"] == "decision" and default["policy"] == "{default}"
    assert default["score_kind"] == "q_value" and default["shield_applied"]
    assert current["/v1/recommendations 18:00 low, the shield steps in"]["answer"]["shield"][
        "intervened"
    ]
    assert not current["/v1/recommendations the bare proposal"]["answer"]["shield_applied"]
    assert current["/v1/recommendations a minute-problem learner"]["answer"]["kind"] == "learner"
    assert current["/v1/recommendations a forecast"]["answer"]["demand_source"] == "forecast"
    assert {case["status"] for case in current.values()} == {200, 201}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, required=True, help="where to write the answers")
    args = parser.parse_args()
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        recorded = answers(Path(tmp))
    args.write.parent.mkdir(parents=True, exist_ok=True)
    args.write.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    print(f"{len(recorded)} answers written to {args.write}")
