"""The REST API through the test client: every endpoint, its answer and its errors
(401, 403, 404, 409, 413, 422 naming the field), and nothing written on error."""

import hashlib
import re

import pytest
from service_support import add_dataset, api_for, save_policy, scada_csv, settings_for

from app.artifacts import register_policy
from app.db import make_engine, make_sessionmaker, upgrade
from app.schemas import OPTION_FIELDS
from simulator.files import file_sha256

ROUTES = [
    ("GET", "/v1/policies", "read"),
    ("GET", "/v1/policies/x", "read"),
    ("GET", "/v1/training-runs", "read"),
    ("GET", "/v1/training-runs/x", "read"),
    ("POST", "/v1/training-runs", "admin"),
    ("POST", "/v1/training-runs/x/cancel", "admin"),
    ("GET", "/v1/datasets", "read"),
    ("GET", "/v1/datasets/x", "read"),
    ("POST", "/v1/datasets", "admin"),
]

pytest_plugins = ["service_fixtures"]


def migrated(tmp_path, **overrides):
    settings = settings_for(tmp_path, f"sqlite:///{tmp_path / 'api.db'}", **overrides)
    engine = make_engine(settings.database_url)
    upgrade(engine)
    engine.dispose()
    return settings


@pytest.fixture
def api(tmp_path):
    with api_for(migrated(tmp_path)) as api:
        yield api


@pytest.fixture
def dataset_id(api, train_set):
    return add_dataset(api.settings, train_set, "spring")


def errors_of(response, status=422):
    assert response.status_code == status, response.text
    return [(tuple(e["loc"]), e["msg"]) for e in response.json()["detail"]]


def test_openapi_lists_the_routes_and_the_bearer_scheme(api):
    schema = api.get("/openapi.json", None).json()
    assert set(schema["paths"]) == {
        "/healthz", "/metrics", "/v1/policies", "/v1/policies/{policy_id}",
        "/v1/training-runs", "/v1/training-runs/{run_id}", "/v1/training-runs/{run_id}/cancel",
        "/v1/datasets", "/v1/datasets/{dataset_id}", "/v1/recommendations", "/v1/schedules",
        "/v1/schedules/{schedule_id}", "/v1/reports", "/v1/reports/{report_id}",
        "/v1/reports/{report_id}/html", "/v1/reports/{report_id}/cancel",
        "/v1/api-keys", "/v1/api-keys/{key_id}/revoke", "/v1/datasets/generate",
        "/v1/datasets/{dataset_id}/forecaster", "/v1/dataset-jobs", "/v1/dataset-jobs/{job_id}",
        "/v1/dataset-jobs/{job_id}/cancel", "/v1/me",
    }  # fmt: skip
    assert schema["components"]["securitySchemes"]["HTTPBearer"] == {
        "type": "http", "scheme": "bearer",
        "description": "An API key (pumpsched apikey create --role read|operate|admin)",
    }  # fmt: skip
    create = schema["components"]["schemas"]["TrainingRunCreate"]["properties"]
    assert create["algo"]["enum"][:4] == ["dqn", "ddqn", "rem", "bcq"]
    assert create["steps"]["minimum"] == 1 and create["eval_days"]["default"] == 7
    page = api.get("/docs", None).text
    assert "<title>pumpsched" in page and "/v1/recommendations" in page


def test_healthz_checks_the_database(api, tmp_path):
    answer = api.get("/healthz", None)
    assert answer.status_code == 200
    assert answer.json() == {"status": "ok", "database": "ok", "revision": "0002"}
    bare = settings_for(tmp_path, f"sqlite:///{tmp_path / 'bare.db'}")
    with api_for_unmigrated(bare) as client:
        answer = client.get("/healthz")
    assert answer.status_code == 503
    assert answer.json() == {
        "status": "unavailable",
        "database": "at revision None, expected 0002: run pumpsched db upgrade",
        "revision": None,
    }


def api_for_unmigrated(settings):
    from fastapi.testclient import TestClient

    from app.main import create_app

    return TestClient(create_app(settings))


@pytest.mark.parametrize(("method", "path", "role"), ROUTES)
def test_every_v1_route_needs_a_key_of_its_role(api, method, path, role):
    send = api.client.request
    answer = send(method, path)
    assert answer.status_code == 401 and answer.headers["www-authenticate"] == "Bearer"
    assert answer.json() == {
        "detail": "missing API key: send the header 'Authorization: Bearer <key>'"
    }
    answer = send(method, path, headers={"Authorization": "Bearer psk_not-a-key"})
    assert answer.status_code == 401
    assert answer.json() == {"detail": "invalid or revoked API key in the Authorization header"}
    answer = send(method, path, headers={"Authorization": "Basic dXNlcjpwdw=="})
    assert answer.status_code == 401
    for low in ("read", "operate")[: ("read", "operate", "admin").index(role)]:
        answer = send(method, path, headers=api.headers[low])
        assert answer.status_code == 403
        assert answer.json() == {
            "detail": f"{method} {path} needs an API key of role {role}; this key has role {low}"
        }
    for high in ("read", "operate", "admin")[("read", "operate", "admin").index(role) :]:
        assert send(method, path, headers=api.headers[high]).status_code not in (401, 403)


def test_policies_list_and_provenance(api, tmp_path):
    assert api.get("/v1/policies").json() == {"items": [], "total": 0}
    path = save_policy(tmp_path / "policy.pt", "ab" * 32, steps=12)
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        policy = register_policy(
            session, api.settings, path, evaluation={"days": 1, "energy_kwh": float("nan")}
        )
    engine.dispose()
    page = api.get("/v1/policies").json()
    assert page["total"] == 1
    item = page["items"][0]
    assert item == {
        "id": policy.id, "name": "rem-pi1-12", "algo": "rem", "reward": "pi1",
        "replay": "uniform", "steps": 12, "seed": 0, "dataset_sha256": "ab" * 32,
        "dataset_id": None, "training_run_id": None,
        "artifact": {"sha256": file_sha256(path), "size_bytes": path.stat().st_size},
        "evaluation": {"days": 1, "energy_kwh": None}, "training": None, "safe": None,
        "created_at": item["created_at"],
    }  # fmt: skip
    detail = api.get(f"/v1/policies/{policy.id}").json()
    assert {k: detail[k] for k in item} == item
    assert detail["learner_config"]["network"]["heads"] == 5
    assert detail["problem"]["episode_steps"] == 1440 and "pump_names" not in detail["rewards"]
    answer = api.get("/v1/policies/nope")
    assert answer.status_code == 404 and answer.json() == {"detail": "policy 'nope' not found"}
    assert errors_of(api.get("/v1/policies", params={"limit": 0})) == [
        (("query", "limit"), "Input should be greater than or equal to 1")
    ]
    assert api.get("/v1/policies", params={"offset": 1}).json() == {"items": [], "total": 1}


def test_a_policy_whose_evaluation_broke_a_limit_is_marked_unsafe(api, tmp_path):
    engine = make_engine(api.settings.database_url)
    figures = {"days": 7, "minutes_below_safety": 0.0, "minutes_overflow": 0.0}
    with make_sessionmaker(engine).begin() as session:
        kept = register_policy(
            session, api.settings, save_policy(tmp_path / "a.pt", "ab" * 32, steps=5),
            evaluation=figures,
        )  # fmt: skip
        broke = register_policy(
            session, api.settings, save_policy(tmp_path / "b.pt", "ab" * 32, steps=6),
            evaluation={**figures, "minutes_below_safety": 6712.0},
        )  # fmt: skip
        year = register_policy(
            session, api.settings, save_policy(tmp_path / "c.pt", "ab" * 32, steps=7),
            evaluation={"days": 366, "violating_days": 14},
        )  # fmt: skip
    engine.dispose()
    safe = {p["id"]: p["safe"] for p in api.get("/v1/policies").json()["items"]}
    assert safe == {kept.id: True, broke.id: False, year.id: False}
    assert api.get(f"/v1/policies/{broke.id}").json()["safe"] is False


def test_training_runs_are_queued_listed_read_and_cancelled(api, dataset_id):
    created = api.post(
        "/v1/training-runs", json={"dataset_id": dataset_id, "algo": "rem", "steps": 100}
    )
    assert created.status_code == 202
    run = created.json()
    assert created.headers["location"] == f"/v1/training-runs/{run['id']}"
    assert {k: run[k] for k in ("name", "state", "algo", "reward", "replay", "steps", "seed")} == {
        "name": "rem-pi1-uniform-100", "state": "queued", "algo": "rem", "reward": "pi1",
        "replay": "uniform", "steps": 100, "seed": 0,
    }  # fmt: skip
    assert (run["checkpoint_every"], run["log_every"], run["eval_every"], run["eval_days"]) == (
        10_000, 1_000, 0, 7,
    )  # fmt: skip
    assert run["progress"] == {"step": 0, "steps": 100, "fraction": 0.0}
    assert (run["attempts"], run["worker_id"], run["policy_id"], run["result"]) == (
        0,
        None,
        None,
        None,
    )
    assert run["log"][0].endswith(f"queued: rem-pi1-uniform-100 on data set {dataset_id}")
    assert api.get(f"/v1/training-runs/{run['id']}").json() == run
    assert api.get("/v1/training-runs").json() == {"items": [run], "total": 1}
    assert api.get("/v1/training-runs", params={"state": "running"}).json()["total"] == 0
    assert errors_of(api.get("/v1/training-runs", params={"state": "done"}))[0][0] == (
        "query", "state",
    )  # fmt: skip
    cancelled = api.post(f"/v1/training-runs/{run['id']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    again = api.post(f"/v1/training-runs/{run['id']}/cancel")
    assert again.status_code == 409 and again.json() == {
        "detail": f"training run {run['id']!r} is cancelled: only a queued or running run "
        "can be cancelled"
    }
    for answer in (api.post("/v1/training-runs/nope/cancel"), api.get("/v1/training-runs/nope")):
        assert answer.status_code == 404
        assert answer.json() == {"detail": "training run 'nope' not found"}


BAD_RUNS = [
    ({"algo": "sac"}, ("body", "algo"), "algo 'sac': expected one of dqn, ddqn, rem, bcq"),
    ({"steps": 0}, ("body", "steps"), "Input should be greater than or equal to 1"),
    ({"steps": "many"}, ("body", "steps"), "Input should be a valid integer"),
    ({"steps": 10_000_001}, ("body", "steps"), "Input should be less than or equal to 10000000"),
    ({"seed": -1}, ("body", "seed"), "Input should be greater than or equal to 0"),
    ({"reward": "pi3"}, ("body", "reward"), "reward 'pi3': expected one of pi1, pi2"),
    ({"replay": "rank"}, ("body", "replay"), "replay 'rank': expected one of uniform, per"),
    ({"foo": 1}, ("body", "foo"), "Extra inputs are not permitted"),
    ({"eval_days": 8}, ("body", "eval_days"), "holds 7 complete days in its eval split"),
    ({"steps": None}, ("body", "steps"), "Input should be a valid integer"),
    ({"options": {"zzz": 1}}, ("body", "options"), "options: unknown 'zzz'; known: "),
    ({"options": []}, ("body", "options"), "Input should be a valid dictionary"),
]
if "rho" in OPTION_FIELDS:  # the SIMIL options of the training job
    BAD_RUNS += [
        ({"options": {"rho": -1}}, ("body", "options", "rho"), "--rho -1: give a number >= 0"),
        ({"options": {"k": "x"}}, ("body", "options", "k"), "--k 'x': give a positive integer"),
    ]


@pytest.mark.parametrize(("change", "loc", "message"), BAD_RUNS)
def test_a_bad_training_run_is_422_naming_the_field_and_writes_nothing(
    api, dataset_id, change, loc, message
):
    body = {"dataset_id": dataset_id, "algo": "rem", "steps": 100, **change}
    found = errors_of(api.post("/v1/training-runs", json=body))
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    assert api.get("/v1/training-runs").json()["total"] == 0
    assert not api.settings.runs_dir.exists()


def test_a_body_that_is_not_json_is_422(api):
    answer = api.post(
        "/v1/training-runs", content=b"{", headers={"content-type": "application/json"}
    )
    assert errors_of(answer)[0][0] == ("body", 1)
    missing = errors_of(api.post("/v1/training-runs", json={}))
    assert sorted(loc for loc, _ in missing) == [
        ("body", "algo"),
        ("body", "dataset_id"),
        ("body", "steps"),
    ]


def upload(api, content, filename="logs.csv", role="admin", **form):
    return api.post(
        "/v1/datasets", role, files={"file": (filename, content, "text/csv")}, data=form
    )


def test_a_scada_log_becomes_a_data_set(api, train_set):
    content = scada_csv(train_set, 2)
    answer = upload(api, content, "two-days.csv", name="two days")
    assert answer.status_code == 201, answer.text
    data = answer.json()
    assert {k: data[k] for k in ("name", "source", "origin", "rows", "step_seconds")} == {
        "name": "two days", "source": "imported", "origin": "two-days.csv", "rows": 2880,
        "step_seconds": 60,
    }  # fmt: skip
    assert data["origin_sha256"] == hashlib.sha256(content).hexdigest()
    assert (data["first_timestamp"], data["last_timestamp"]) == (
        "2019-04-01T00:00:00", "2019-04-02T23:59:00",
    )  # fmt: skip
    assert data["rows_per_split"] == {"train": 2880, "eval": 0, "test": 0}
    assert data["days_per_split"] == {"train": 2, "eval": 0, "test": 0}
    assert data["import_report"] == {
        "repair": False, "rows_read": 2880, "rows_dropped": 0, "minutes_interpolated": 0,
        "minutes_bridged": 0, "problem_counts": {}, "problems": [],
        "derived": ["energy_kwh = power_kw · 60 s / 3600"],
    }  # fmt: skip
    folder = api.settings.datasets_dir / data["id"]
    assert sorted(p.name for p in folder.iterdir()) == ["manifest.json", "operation.parquet"]
    assert file_sha256(folder / "operation.parquet") == data["sha256"]
    assert list(api.settings.uploads_dir.iterdir()) == []
    assert api.get("/v1/datasets").json() == {"items": [data], "total": 1}
    assert api.get(f"/v1/datasets/{data['id']}").json() == data
    missing = api.get("/v1/datasets/nope")
    assert missing.status_code == 404 and missing.json() == {"detail": "data set 'nope' not found"}
    body = {"algo": "dqn", "steps": 5, "eval_days": 0}
    run = api.post("/v1/training-runs", json={"dataset_id": data["id"], **body})
    assert run.status_code == 202
    short = upload(api, scada_csv(train_set, 0.5), "half-day.csv")
    assert short.status_code == 201 and short.json()["days_per_split"]["train"] == 0
    refused = api.post("/v1/training-runs", json={"dataset_id": short.json()["id"], **body})
    assert errors_of(refused) == [
        (("body", "dataset_id"), f"dataset_id {short.json()['id']!r}: the data set has no "
         "complete operating day in its train split (year 1); a training run needs at least one")
    ]  # fmt: skip


def spoil(content, changes):
    lines = content.decode().splitlines()
    for number, (column, value) in changes.items():  # number: the CSV line, header = 1
        header = lines[0].split(",")
        fields = lines[number - 1].split(",")
        fields[header.index(column)] = value
        lines[number - 1] = ",".join(fields)
    return ("\n".join(lines) + "\n").encode()


def test_a_bad_log_is_422_naming_its_lines_and_writes_nothing(api, train_set):
    content = spoil(scada_csv(train_set, 1), {3: ("pump", "NP9"), 7: ("tank_level_m", "abc")})
    found = errors_of(upload(api, content))
    assert found == [
        (("body", "file"), "SCADA log logs.csv: 2 problems (1 missing or unparsable number, 1 "
         "unknown pump state): line 3: unknown pump 'NP9'; expected one of NOP, NP1, NP2, NP3, "
         "NP4; line 7: tank_level_m 'abc' is not a finite number; nothing written (--repair drops "
         "the bad rows and fills the gaps)")
    ]  # fmt: skip
    assert api.get("/v1/datasets").json()["total"] == 0
    assert list(api.settings.datasets_dir.glob("*")) == []
    assert list(api.settings.uploads_dir.iterdir()) == []
    repaired = upload(api, content, repair="true")
    assert repaired.status_code == 201
    report = repaired.json()["import_report"]
    assert (report["repair"], report["rows_read"], report["rows_dropped"]) == (True, 1440, 2)
    assert [p.split(":")[0] for p in report["problems"]] == ["line 3", "line 7"]


@pytest.mark.parametrize(
    ("filename", "form", "loc", "message"),
    [
        ("logs.png", {}, ("body", "file"), "SCADA log logs.png.csv is empty"),
        ("logs.csv", {"max_gap_minutes": "0"}, ("body", "max_gap_minutes"), "greater than 0"),
        ("logs.csv", {"max_fill_minutes": "inf"}, ("body", "max_fill_minutes"), "finite number"),
        ("logs.csv", {"repair": "maybe"}, ("body", "repair"), "Input should be a valid boolean"),
        ("logs.csv", {"name": "x" * 201}, ("body", "name"), "at most 200 characters"),
    ],
)
def test_bad_upload_fields_are_422(api, train_set, filename, form, loc, message):
    found = errors_of(upload(api, b"timestamp,tank_level_m,pump\n", filename, **form))
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    assert api.get("/v1/datasets").json()["total"] == 0


def test_an_uploaded_file_name_is_made_safe(api, train_set):
    answer = upload(api, scada_csv(train_set, 1), "../../etc/x\x00y " + "z" * 300 + ".CSV")
    assert answer.status_code == 201, answer.text
    origin = answer.json()["origin"]  # the client may encode the NUL: x%00y
    assert re.fullmatch(r"x_(00)?y_z+\.csv", origin) and len(origin) == 100
    assert answer.json()["name"] == origin[:-4]


def test_an_empty_log_and_a_missing_file_are_422(api):
    found = errors_of(upload(api, b""))
    assert found[0][0] == ("body", "file") and "cannot be read" in found[0][1]
    assert errors_of(api.post("/v1/datasets", data={"name": "x"}))[0][0] == ("body", "file")


def test_a_too_large_upload_is_413_and_writes_nothing(tmp_path, train_set):
    with api_for(migrated(tmp_path, max_upload_bytes=10_000)) as api:
        answer = upload(api, scada_csv(train_set, 1))
        assert answer.status_code == 413
        size = int(answer.request.headers["content-length"])
        assert answer.json() == {
            "detail": f"request body (the uploaded file) of {size:,} bytes is larger than the "
            "limit of 10,000 bytes (PUMPSCHED_MAX_UPLOAD_BYTES); split the log"
        }
        chunks = iter([b"x" * 6_000, b"x" * 6_000])  # no Content-Length: cut while read
        streamed = api.post(
            "/v1/datasets", content=chunks,
            headers={"content-type": "multipart/form-data; boundary=b"},
        )  # fmt: skip
        assert streamed.status_code == 413
        assert streamed.json()["detail"].startswith(
            "request body (the uploaded file) of more than 10,000 bytes is larger than the limit"
        )
        assert api.get("/v1/datasets").json()["total"] == 0
        assert not api.settings.datasets_dir.exists()


def test_metrics_count_requests_and_jobs(api, dataset_id):
    api.get("/v1/policies")
    api.get("/v1/policies")
    api.get("/v1/policies/abc", None)
    api.post("/v1/training-runs", json={"dataset_id": dataset_id, "algo": "rem", "steps": 10})
    api.client.app.state.metrics.recommendations_served.labels("operator").inc(3)
    text = api.get("/metrics", None).text
    lines = set(text.splitlines())
    assert 'pumpsched_jobs{kind="training_run",state="queued"} 1.0' in lines
    assert 'pumpsched_jobs{kind="training_run",state="running"} 0.0' in lines
    assert 'pumpsched_jobs{kind="report",state="succeeded"} 0.0' in lines
    count = "pumpsched_http_request_duration_seconds_count"
    assert f'{count}{{method="GET",route="/v1/policies",status="200"}} 2.0' in lines
    assert f'{count}{{method="GET",route="/v1/policies/{{policy_id}}",status="401"}} 1.0' in lines
    assert f'{count}{{method="POST",route="/v1/training-runs",status="202"}} 1.0' in lines
    assert 'pumpsched_recommendations_served_total{policy="operator"} 3.0' in lines
    assert "# TYPE pumpsched_shield_interventions_total counter" in lines
