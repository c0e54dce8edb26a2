"""/v1/recommendations, /v1/schedules and /v1/reports through the test client: answers with
numbers, the shipped default policy, a report built by a worker in-process, and the
errors (401, 403, 404, 409, 422 naming the field) with nothing written."""

import itertools
import json

import numpy as np
import pandas as pd
import pytest
import torch
from service_support import add_dataset, api_for, save_policy, settings_for
from sqlalchemy import func, select

from app.db import make_engine, make_sessionmaker, upgrade
from app.models import Policy, Report, Schedule
from app.worker import Worker
from policies.forecast import DemandForecaster
from policies.planning import PlantNow, load_planning_policy, recommend
from policies.pump_model import pump_model

pytest_plugins = ["service_fixtures"]

ROUTES = [
    ("POST", "/v1/recommendations", "operate"),
    ("POST", "/v1/schedules", "operate"),
    ("GET", "/v1/schedules", "read"),
    ("GET", "/v1/schedules/x", "read"),
    ("POST", "/v1/reports", "admin"),
    ("GET", "/v1/reports", "read"),
    ("GET", "/v1/reports/x", "read"),
    ("GET", "/v1/reports/x/html", "read"),
    ("POST", "/v1/reports/x/cancel", "admin"),
]
NOW = {"timestamp": "2024-07-15T18:00:00", "tank_level_m": 3.1, "demand_m3h": 1800.0}
PLAN = {"start": "2024-06-01T00:00:00", "initial_level_m": 5.0, "horizon_hours": 24}


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The in-process worker evaluates batch-1 episodes in this (main) thread: one intra-op
    thread, as the API runs, keeps it quick on a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def migrated(tmp_path, default=True):
    settings = settings_for(tmp_path, f"sqlite:///{tmp_path / 'api.db'}")
    engine = make_engine(settings.database_url)
    upgrade(engine)
    engine.dispose()
    if default:  # the shipped default policy: an untrained REM and its provenance
        folder = settings.data_dir / "policies" / "default"
        folder.mkdir(parents=True)
        save_policy(folder / "policy.pt", "cd" * 32, steps=7)
        provenance = {"name": "default-rem-pi1", "evaluation": {"days": 7, "energy_kwh": 1.5}}
        (folder / "provenance.json").write_text(json.dumps(provenance))
    return settings


@pytest.fixture
def api(tmp_path):
    with api_for(migrated(tmp_path)) as api:
        yield api


def count(api, model):
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine)() as session:
        total = session.scalar(select(func.count()).select_from(model))
    engine.dispose()
    return total


def errors_of(response, status=422):
    assert response.status_code == status, response.text
    return [(tuple(e["loc"]), e["msg"]) for e in response.json()["detail"]]


@pytest.mark.parametrize(("method", "path", "role"), ROUTES)
def test_every_route_needs_a_key_of_its_role(api, method, path, role):
    send = api.client.request
    assert send(method, path).status_code == 401
    bad = send(method, path, headers={"Authorization": "Bearer psk_not-a-key"})
    assert bad.status_code == 401
    roles = ("read", "operate", "admin")
    for low in roles[: roles.index(role)]:
        answer = send(method, path, headers=api.headers[low])
        assert answer.status_code == 403
        assert answer.json()["detail"].endswith(f"needs an API key of role {role}; this key has "
                                                f"role {low}")  # fmt: skip


def test_the_default_policy_is_registered_once_at_start_up(api):
    items = api.get("/v1/policies").json()["items"]
    assert [(p["name"], p["algo"], p["steps"]) for p in items] == [("default-rem-pi1", "rem", 7)]
    assert items[0]["evaluation"] == {"days": 7, "energy_kwh": 1.5}
    with api_for(api.settings) as again:  # a restart finds it registered
        assert again.get("/v1/policies").json()["total"] == 1
    assert count(api, Policy) == 1


def test_a_recommendation_of_the_default_policy_with_the_shield_overriding(api):
    answer = api.post("/v1/recommendations", "operate", json={**NOW, "running_pump": "NOP"})
    assert answer.status_code == 200, answer.text
    body = answer.json()
    default_id = api.get("/v1/policies").json()["items"][0]["id"]
    assert (body["policy"], body["policy_id"]) == (default_id, default_id)
    assert body["policy_name"] == "shield:rem-pi1-s0" and body["kind"] == "learner"
    assert body["score_kind"] == "q_value" and list(body["scores"]) == [
        "NOP", "NP1", "NP2", "NP3", "NP4",
    ]  # fmt: skip
    scores = np.array(list(body["scores"].values()))
    assert (
        body["policy_action"]
        == body["shield"]["proposed"]
        == ["NOP", "NP1", "NP2", "NP3", "NP4"][int(scores.argmax())]
    )
    # at 3.1 m with 1,800 m³/h every pump but NP1 lets the level fall: the shield steps in
    assert body["shield"]["intervened"] and body["action"] == body["shield"]["action"] == "NP1"
    levels, _ = pump_model().integrate(3.1, 1, np.full(60, 1800.0))
    assert body["predicted_level_m"] == pytest.approx(levels[-1], abs=1e-12)
    # the same numbers as the planning module's, called directly on the artifact
    path = api.settings.data_dir / "policies" / "default" / "policy.pt"
    direct = recommend(
        load_planning_policy(f"shield:{path}"), PlantNow("2024-07-15T18:00", 3.1, 1800.0)
    ).as_dict()
    assert {k: body[k] for k in ("scores", "shield", "predicted_levels_m", "action")} == {
        k: direct[k] for k in ("scores", "shield", "predicted_levels_m", "action")
    }
    lines = set(api.get("/metrics", None).text.splitlines())
    assert f'pumpsched_recommendations_served_total{{policy="{default_id}"}} 1.0' in lines
    assert f'pumpsched_shield_interventions_total{{policy="{default_id}"}} 1.0' in lines
    calm = api.post("/v1/recommendations", "operate", json={**NOW, "tank_level_m": 6.0,
                                                            "demand_m3h": 700.0})  # fmt: skip
    assert calm.status_code == 200 and not calm.json()["shield"]["intervened"]
    lines = set(api.get("/metrics", None).text.splitlines())
    assert f'pumpsched_recommendations_served_total{{policy="{default_id}"}} 2.0' in lines
    assert f'pumpsched_shield_interventions_total{{policy="{default_id}"}} 1.0' in lines


def test_a_recommendation_of_the_operator_with_history_and_forecast(api):
    body = {
        **NOW, "tank_level_m": 5.5, "demand_m3h": 900.0, "policy": "operator",
        "history": {"pumps": ["NP2"] * 30, "tank_level_m": [5.4] * 30},
        "demand_forecast_m3h": [900.0, 1000.0], "nearest": 0,
    }  # fmt: skip
    answer = api.post("/v1/recommendations", "operate", json=body)
    assert answer.status_code == 200, answer.text
    result = answer.json()
    assert (result["policy"], result["policy_id"], result["kind"]) == (
        "operator", None, "operator",
    )  # fmt: skip
    assert result["score_kind"] == "choice" and sum(result["scores"].values()) == 1.0
    assert result["demand_source"] == "forecast" and result["horizon_minutes"] == 60


def test_a_schedule_is_computed_stored_and_read_back(api):
    answer = api.post(
        "/v1/schedules",
        "operate",
        json={**PLAN, "policy": "operator", "tariff_eur_kwh": [0.2] * 24},
    )
    assert answer.status_code == 201, answer.text
    plan = answer.json()
    assert answer.headers["location"] == f"/v1/schedules/{plan['id']}"
    assert (plan["policy"], plan["kind"], plan["shielded"]) == ("operator", "operator", False)
    assert (plan["start"], plan["end"]) == ("2024-06-01T00:00:00", "2024-06-02T00:00:00")
    blocks = plan["blocks"]
    assert blocks[0]["start"] == plan["start"] and blocks[-1]["end"] == plan["end"]
    assert all(a["end"] == b["start"] for a, b in itertools.pairwise(blocks))
    assert sum(b["energy_kwh"] for b in blocks) == pytest.approx(plan["energy_kwh"], abs=0.01)
    assert plan["cost"] == pytest.approx(0.2 * plan["energy_kwh"], rel=1e-9)
    assert len(plan["trajectory"]) == 97 and plan["trajectory"][0]["tank_level_m"] == 5.0
    # the emulated operators keep the limits, but run the main pump again for the night fill
    assert plan["constraints"]["violations"] == ["2024-06-01: NP2 started again (once a day)"]
    assert not plan["constraints"]["feasible"]
    (day,) = plan["constraints"]["days"]
    assert day["date"] == "2024-06-01" and not day["violating"] and day["quality_met"]
    assert day["pump_starts"]["NP2"] == 2 and day["minutes_below_safety"] == 0
    assert plan["demand_source"] == "demand model" and plan["request"]["policy"] == "operator"
    assert api.get(f"/v1/schedules/{plan['id']}").json() == plan
    assert api.get("/v1/schedules").json() == {"items": [plan], "total": 1}
    assert count(api, Schedule) == 1


def test_the_optimum_schedule(api):
    answer = api.post("/v1/schedules", "operate", json={**PLAN, "policy": "optimum",
                                                        "shield": True})  # fmt: skip
    assert answer.status_code == 201, answer.text
    plan = answer.json()
    assert (plan["kind"], plan["shielded"], plan["policy_id"]) == ("optimum", False, None)
    assert plan["constraints"]["feasible"] and plan["attempts"] >= 1
    assert plan["end_level_m"] >= plan["terminal_level_m"] - 1e-3 == 5.0 - 1e-3
    assert 2500 < plan["energy_kwh"] < 4500  # a 20,000 m³ day: ~0.17 kWh/m³
    assert plan["blocks"][-1]["end"] == "2024-06-02T00:00:00"
    day = plan["constraints"]["days"][0]
    assert day["quality_met"] and day["minutes_below_safety"] == 0
    assert all(n <= 1 for n in day["pump_starts"].values())


def test_the_default_policy_schedules_behind_the_shield(api):
    answer = api.post("/v1/schedules", "operate", json={**PLAN, "horizon_hours": 2,
                                                        "initial_level_m": 9.5})  # fmt: skip
    assert answer.status_code == 201, answer.text
    plan = answer.json()
    assert plan["shielded"] and plan["policy_name"] == "shield:rem-pi1-s0"
    assert plan["shield_interventions"] is not None and plan["horizon_hours"] == 2.0
    assert plan["max_level_m"] <= 9.9 + 1e-3  # the shield stops the pump before overflow
    bare = api.post(
        "/v1/schedules",
        "operate",
        json={**PLAN, "horizon_hours": 2, "initial_level_m": 9.5, "shield": False},
    )
    assert not bare.json()["shielded"] and bare.json()["shield_interventions"] is None


BAD_NOW = [
    ({"tank_level_m": 12}, ("body", "tank_level_m"), "less than or equal to 10"),
    ({"tank_level_m": -0.5}, ("body", "tank_level_m"), "greater than or equal to 0"),
    ({"demand_m3h": -1}, ("body", "demand_m3h"), "greater than or equal to 0"),
    ({"running_pump": "NP9"}, ("body", "running_pump"), "unknown pump 'NP9'"),
    ({"history": {"pumps": ["NP2", "XX"]}}, ("body", "history", "pumps", 1), "unknown pump 'XX'"),
    ({"history": {"pumps": ["NP2"], "tank_level_m": [5, 5]}}, ("body", "history"),
     "history.tank_level_m has 2 values for 1 steps"),
    ({"history": {"pumps": ["NP2"]}, "running_pump": "NOP"}, ("body", "running_pump"),
     "must agree"),
    ({"timestamp": "1970-01-01T00:30:00+02:00"}, ("body", "timestamp"), "from 1970 to 2199"),
    ({"timestamp": "yesterday"}, ("body", "timestamp"), "valid datetime"),
    ({"policy": "nope"}, ("body", "policy"), "policy 'nope': no such policy"),
    ({"policy": "recorded"}, ("body", "policy"), "no such policy"),
    ({"demand_forecast_m3h": [900, -5]}, ("body", "demand_forecast_m3h", 1), "greater than"),
    ({"demand_forecast_m3h": []}, ("body", "demand_forecast_m3h"), "at least 1 item"),
    ({"nearest": 26}, ("body", "nearest"), "less than or equal to 25"),
    ({"extra": 1}, ("body", "extra"), "Extra inputs are not permitted"),
]  # fmt: skip


def test_times_with_an_offset_are_converted_to_plant_time(api):
    naive = api.post("/v1/recommendations", "operate", json={**NOW, "policy": "operator"})
    assert naive.status_code == 200, naive.text
    for moment in ("2024-07-15T17:00:00Z", "2024-07-15T19:00:00+02:00", "2024-07-15T12:00-05:00"):
        given = api.post(
            "/v1/recommendations",
            "operate",
            json={**NOW, "policy": "operator", "timestamp": moment},
        )
        assert given.status_code == 200, given.text
        assert given.json()["time"] == naive.json()["time"] == "2024-07-15T18:00:00"
    plan = {**PLAN, "horizon_hours": 1, "policy": "operator"}
    utc = api.post("/v1/schedules", "operate", json={**plan, "start": "2024-05-31T23:00:00Z"})
    assert utc.status_code == 201, utc.text
    assert utc.json()["start"] == "2024-06-01T00:00:00"
    assert utc.json()["request"]["start"] == "2024-06-01T00:00:00"


def test_the_document_refuses_an_empty_forecast_as_the_routes_do(api):
    # the served Schemathesis test (tests/test_api_fuzz_served.py, positive data) found
    # [] valid by the document and refused by both routes
    schemas = api.client.get("/openapi.json").json()["components"]["schemas"]
    for name in ("RecommendationCreate", "ScheduleCreate"):
        field = schemas[name]["properties"]["demand_forecast_m3h"]
        assert [option.get("minItems") for option in field["anyOf"]] == [1, None], field


@pytest.mark.parametrize(("change", "loc", "message"), BAD_NOW)
def test_a_bad_recommendation_is_422_naming_the_field(api, change, loc, message):
    found = errors_of(api.post("/v1/recommendations", "operate", json={**NOW, **change}))
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found


def test_nan_and_a_missing_default_are_422(api, tmp_path):
    raw = b'{"timestamp": "2024-07-15T18:00", "tank_level_m": 5, "demand_m3h": NaN}'
    found = errors_of(api.post("/v1/recommendations", "operate", content=raw,
                               headers={"content-type": "application/json"}))  # fmt: skip
    assert found == [(("body", "demand_m3h"), "Input should be a finite number")]
    raw = b'{"start": "2024-06-01T00:00", "initial_level_m": 5, "demand_forecast_m3h": [Infinity]}'
    found = errors_of(api.post("/v1/schedules", "operate", content=raw,
                               headers={"content-type": "application/json"}))  # fmt: skip
    assert found == [(("body", "demand_forecast_m3h", 0), "Input should be a finite number")]
    with api_for(migrated(tmp_path / "bare", default=False)) as bare:
        found = errors_of(bare.post("/v1/recommendations", "operate", json=NOW))
        assert found[0][0] == ("body", "policy") and "no default policy is installed" in found[0][1]
        assert bare.post("/v1/recommendations", "operate",
                         json={**NOW, "policy": "operator"}).status_code == 200  # fmt: skip


BAD_PLANS = [
    ({"initial_level_m": 12}, ("body", "initial_level_m"), "less than or equal to 10"),
    ({"horizon_hours": 49}, ("body", "horizon_hours"), "less than or equal to 48"),
    ({"horizon_hours": 0}, ("body", "horizon_hours"), "greater than 0"),
    ({"horizon_hours": 1.001}, ("body", "horizon_hours"), "whole number of minutes"),
    ({"running_pump": "NP0"}, ("body", "running_pump"), "unknown pump 'NP0'"),
    ({"tariff_eur_kwh": [0.1] * 23}, ("body", "tariff_eur_kwh"), "at least 24"),
    ({"demand_forecast_m3h": [900] * 12}, ("body", "demand_forecast_m3h"),
     "12 values of 60 min cover 12 h of the 24 h horizon"),
    ({"demand_forecast_m3h": []}, ("body", "demand_forecast_m3h"), "at least 1 item"),
    ({"policy": "shield:nope"}, ("body", "policy"), "no such policy"),
    ({"terminal_level_m": 10.5}, ("body", "terminal_level_m"), "less than or equal to 10"),
    ({"start": "2300-01-01T00:00"}, ("body", "start"), "from 1970 to 2199"),
]  # fmt: skip


@pytest.mark.parametrize(("change", "loc", "message"), BAD_PLANS)
def test_a_bad_schedule_is_422_naming_the_field_and_writes_nothing(api, change, loc, message):
    found = errors_of(api.post("/v1/schedules", "operate", json={**PLAN, **change}))
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    assert count(api, Schedule) == 0


def test_unknown_schedules_and_reports_are_404(api):
    for path, what in (("/v1/schedules/nope", "schedule"), ("/v1/reports/nope", "report"),
                       ("/v1/reports/nope/html", "report")):  # fmt: skip
        answer = api.get(path)
        assert answer.status_code == 404 and answer.json() == {"detail": f"{what} 'nope' not found"}
    answer = api.post("/v1/reports/nope/cancel")
    assert answer.status_code == 404


@pytest.fixture
def dataset_id(api, train_set):
    return add_dataset(api.settings, train_set, "spring")


def test_a_report_job_is_built_by_a_worker_and_names_every_policy(api, dataset_id):
    default_id = api.get("/v1/policies").json()["items"][0]["id"]
    request = {"dataset_id": dataset_id, "policies": ["recorded", "operator", default_id],
               "days": 1, "title": "one eval day"}  # fmt: skip
    created = api.post("/v1/reports", json=request)
    assert created.status_code == 202, created.text
    report = created.json()
    assert created.headers["location"] == f"/v1/reports/{report['id']}"
    assert (report["state"], report["progress"]["steps"], report["result"]) == ("queued", 4, None)
    assert api.get(f"/v1/reports/{report['id']}/html").status_code == 409
    assert Worker(api.settings, worker_id="w-report").run(exit_when_idle=True) == 1
    done = api.get(f"/v1/reports/{report['id']}").json()
    assert done["state"] == "succeeded", done["log"]
    assert done["progress"] == {"step": 4, "steps": 4, "fraction": 1.0}
    assert done["worker_id"] == "w-report" and done["error"] is None
    names = set(done["result"]["policies"])
    assert names == {"recorded", "operator", "rem-pi1-s0"}
    assert done["result"]["optimum"]["energy_kwh"] > 0
    page = api.get(f"/v1/reports/{report['id']}/html")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.headers["etag"] == f'"{done["report_html"]["sha256"]}"'
    for name in (*names, "optimum", "one eval day"):
        assert name in page.text
    folder = api.settings.data_dir / "reports" / report["id"]
    assert sorted(p.name for p in folder.iterdir()) == ["charts", "report.html", "report.json"]
    assert api.get("/v1/reports", params={"state": "succeeded"}).json()["total"] == 1
    again = api.post(f"/v1/reports/{report['id']}/cancel")
    assert again.status_code == 409 and "only a queued or running report" in again.json()["detail"]


def test_a_queued_report_is_cancelled(api, dataset_id):
    created = api.post("/v1/reports", json={"dataset_id": dataset_id, "policies": ["operator"]})
    cancelled = api.post(f"/v1/reports/{created.json()['id']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    assert Worker(api.settings).run(exit_when_idle=True) == 0


def test_a_bad_report_is_422_naming_the_field_and_writes_nothing(api, dataset_id):
    base = {"dataset_id": dataset_id, "policies": ["operator"]}
    cases = [
        ({"days": 8}, ("body", "days"), "holds 7 complete days; give at most 7"),
        ({"period": "test"}, ("body", "period"), "has no complete day in it"),
        ({"policies": ["operator", "nope"]}, ("body", "policies", "1"), "no such policy"),
        ({"policies": ["optimum"]}, ("body", "policies", "0"), "set optimum: true"),
        ({"policies": ["operator", "operator"]}, ("body", "policies", "1"), "distinct names"),
        ({"policies": []}, ("body", "policies"), "at least 1 item"),
        ({"period": "winter"}, ("body", "period"), "Input should be 'eval'"),
        ({"tariff_eur_kwh": [50.0] * 24}, ("body", "tariff_eur_kwh"), "did you give €/MWh"),
    ]
    for change, loc, message in cases:
        found = errors_of(api.post("/v1/reports", json={**base, **change}))
        assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    unknown = api.post("/v1/reports", json={**base, "dataset_id": "nope"})  # as documented
    assert unknown.status_code == 404 and "no such data set" in unknown.json()["detail"]
    assert count(api, Report) == 0
    assert not (api.settings.data_dir / "reports").exists()


def test_the_openapi_document_lists_the_planning_routes(api):
    paths = api.get("/openapi.json", None).json()["paths"]
    assert {"/v1/recommendations", "/v1/schedules", "/v1/schedules/{schedule_id}",
            "/v1/reports", "/v1/reports/{report_id}", "/v1/reports/{report_id}/html",
            "/v1/reports/{report_id}/cancel"} <= set(paths)  # fmt: skip
    schema = api.get("/openapi.json", None).json()["components"]["schemas"]
    level = schema["RecommendationCreate"]["properties"]["tank_level_m"]
    assert (level["minimum"], level["maximum"]) == (0.0, 10.0)
    assert pd.Timestamp(schema["ScheduleCreate"]["properties"]["start"]["examples"][0])


def test_mpc_schedules_with_a_tariff_object_and_the_services_forecaster(api, generated):
    tou = {"kind": "tou", "table_eur_kwh": [0.2] * 6 + [0.32] * 16 + [0.2] * 2}
    body = {**PLAN, "start": "2024-06-05T05:00:00", "horizon_hours": 4, "tariff": tou}
    answer = api.post("/v1/schedules", "operate", json={**body, "policy": "shield:mpc"})
    assert answer.status_code == 201, answer.text
    plan = answer.json()
    assert (plan["policy_name"], plan["kind"], plan["shielded"]) == ("shield:mpc", "mpc", True)
    assert plan["demand_source"] == "demand model" and plan["constraints"]["violations"] == []
    assert plan["cost"] > 0.2 * plan["energy_kwh"]  # 05:00–09:00: three hours at the day rate
    # with a forecaster in the data dir, a request without a forecast plans on its P50
    DemandForecaster.fit_dataset(generated).save(api.settings.data_dir / "forecaster.joblib")
    answer = api.post("/v1/schedules", "operate", json={**body, "policy": "mpc:flat"})
    assert answer.status_code == 201, answer.text
    assert answer.json()["demand_source"] == "forecaster"
    refused = api.post(
        "/v1/schedules", "operate", json={**body, "tariff": {"kind": "flat", "eur_kwh": 250}}
    )
    assert any("did you give €/MWh" in m for _, m in errors_of(refused))
    both = api.post("/v1/schedules", "operate", json={**body, "tariff_eur_kwh": [0.2] * 24})
    assert any("not both" in m for _, m in errors_of(both))
    # the command line's spec strings work in the API too; a server file does not
    spec = api.post("/v1/schedules", "operate", json={**body, "policy": "operator",
                                                      "tariff": "tou"})  # fmt: skip
    assert spec.status_code == 201, spec.text
    assert spec.json()["cost"] > 0.1 * spec.json()["energy_kwh"]
    flat = api.post("/v1/schedules", "operate", json={**body, "policy": "operator",
                                                      "tariff": "flat:0.25"})  # fmt: skip
    assert flat.json()["cost"] == pytest.approx(0.25 * flat.json()["energy_kwh"], rel=1e-6)
    series = api.post("/v1/schedules", "operate", json={**body, "tariff": "series:/etc/hosts"})
    assert any("names a file on the server" in m for _, m in errors_of(series))
    bad = api.post("/v1/schedules", "operate", json={**body, "tariff": "flat:cheap"})
    assert bad.status_code == 422 and any("flat:cheap" in m for _, m in errors_of(bad))
    unknown = api.post("/v1/schedules", "operate", json={**body, "policy": "mpc:hourly"})
    assert any("unknown mpc option" in m for _, m in errors_of(unknown))


def test_an_unsafe_policy_is_served_only_behind_the_shield(api, tmp_path):
    from app.artifacts import register_policy

    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        row = register_policy(
            session, api.settings, save_policy(tmp_path / "u.pt", "ab" * 32, steps=3),
            evaluation={"days": 7, "minutes_below_safety": 6712.0, "minutes_overflow": 0.0},
        )  # fmt: skip
        unsafe = row.id
    engine.dispose()
    bare = api.post("/v1/recommendations", "operate",
                    json={**NOW, "policy": unsafe, "shield": False})  # fmt: skip
    assert bare.status_code == 422
    assert any(loc[-1] == "shield" and "is unsafe" in m for loc, m in errors_of(bare))
    shielded = api.post("/v1/recommendations", "operate", json={**NOW, "policy": unsafe})
    assert shielded.status_code == 200, shielded.text
    assert shielded.json()["shield_applied"] is True
    assert shielded.json()["policy_name"].startswith("shield:")
    plan = api.post("/v1/schedules", "operate", json={**PLAN, "policy": unsafe, "shield": False})
    assert any("is unsafe" in m for _, m in errors_of(plan))
    plan = api.post("/v1/schedules", "operate", json={**PLAN, "horizon_hours": 2,
                                                      "policy": unsafe})  # fmt: skip
    assert plan.status_code == 201, plan.text
    assert plan.json()["shielded"] is True
