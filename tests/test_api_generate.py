"""Data sets through the API: ``POST /v1/datasets/generate`` as a job (states, progress,
registration, the forecaster, an ``mpc`` report on the set), the forecaster job of an
upload, ``POST /v1/datasets/{id}/forecaster``, the checks before any job, roles, rate
limits and the OpenAPI document."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from service_support import Api, add_dataset, api_for, copy_dataset, migrated_settings, scada_csv

from app.worker import Worker
from policies.mpc import FORECASTER_FILE
from simulator.dataset import Dataset

pytest_plugins = ["service_fixtures"]

#: The forecaster's six model fits (P10, P50, P90: calibration, then the final fit).
FITS = 6
#: Training rows of the tests' forecasters (the service's default is 300,000).
ROWS = 5_000


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """The in-process worker evaluates in this process: one intra-op thread, as the API runs."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    with api_for(migrated_settings(tmp_path, forecast_max_rows=ROWS)) as client:
        yield client


def jobs_total(api: Api) -> int:
    total: int = api.get("/v1/dataset-jobs").json()["total"]
    return total


def wait_for(predicate: Any, timeout: float = 300.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not reached within {timeout} s")


class Background:
    """A worker in a thread of the test process (stopped at the end)."""

    def __init__(self, api: Api, name: str = "w-bg") -> None:
        self.worker = Worker(api.settings, worker_id=name)
        self.thread = threading.Thread(target=self.worker.run, daemon=True)

    def __enter__(self) -> Worker:
        self.thread.start()
        return self.worker

    def __exit__(self, *exc: object) -> None:
        self.worker.stop.set()
        self.thread.join(120)
        self.worker.engine.dispose()


# --------------------------------------------------------------------------- checks first
BAD = [
    ({"years": 0}, ("body", "years"), "greater than or equal to 1"),
    ({"years": 6}, ("body", "years"), "less than or equal to 5"),
    ({"days": 0}, ("body", "days"), "greater than or equal to 1"),
    ({"years": 1, "days": 10}, ("body", "days"), "give years or days, not both"),
    ({"seed": -1}, ("body", "seed"), "greater than or equal to 0"),
    ({"start": "01/06/2019"}, ("body", "start"), "is not an ISO 8601 timestamp"),
    ({"start": "2026-02-30"}, ("body", "start"), "2026-02-30 is not a date of the calendar"),
    ({"start": "1900-01-01"}, ("body", "start"), "give a day from 1970 to 2199"),
    ({"initial_level_m": 10.5}, ("body", "initial_level_m"), "less than or equal to 10"),
    ({"name": ""}, ("body", "name"), "at least 1 character"),
    ({"year": 1}, ("body", "year"), "Extra inputs are not permitted"),
]


@pytest.mark.parametrize(("body", "loc", "message"), BAD)
def test_a_bad_generation_is_422_naming_the_field_before_any_job(
    api: Api, body: dict[str, Any], loc: tuple[str, ...], message: str
) -> None:
    answer = api.post("/v1/datasets/generate", json=body)
    assert answer.status_code == 422, answer.text
    found = [(tuple(e["loc"]), e["msg"]) for e in answer.json()["detail"]]
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    assert jobs_total(api) == 0
    assert not api.settings.datasets_dir.exists() or not any(api.settings.datasets_dir.iterdir())


@pytest.mark.parametrize("role", ["read", "operate"])
def test_only_an_admin_key_generates_or_trains_a_forecaster(
    api: Api, role: str, train_set: Dataset, tmp_path: Path
) -> None:
    ident = add_dataset(api.settings, copy_dataset(train_set, tmp_path / "set"))
    for path in ("/v1/datasets/generate", f"/v1/datasets/{ident}/forecaster",
                 "/v1/dataset-jobs/x/cancel"):  # fmt: skip
        answer = api.post(path, role, json={"days": 3})
        assert answer.status_code == 403, (path, answer.text)
        assert f"needs an API key of role admin; this key has role {role}" in answer.text
        assert api.post(path, None, json={"days": 3}).status_code == 401
    assert jobs_total(api) == 0
    assert api.get("/v1/dataset-jobs", role).status_code == 200  # reading needs read only
    me = api.get("/v1/me", role).json()
    assert me["role"] == role and "key" not in me and me["shown"].startswith("psk_")


def test_the_rate_limit_applies_to_the_generate_route(tmp_path: Path) -> None:
    settings = migrated_settings(tmp_path, rate_limits="admin:0.001/2")
    with api_for(settings) as api:
        codes = [api.post("/v1/datasets/generate", json={"days": 0}).status_code for _ in range(3)]
        assert codes == [422, 422, 429]
        refused = api.post("/v1/datasets/generate", json={"days": 3})
        assert refused.status_code == 429 and int(refused.headers["retry-after"]) >= 1
        assert "rate limit of the admin role reached" in refused.json()["detail"]


def test_the_openapi_document_describes_the_new_routes(api: Api) -> None:
    paths = api.get("/openapi.json", None).json()["paths"]
    generate = paths["/v1/datasets/generate"]["post"]
    assert set(generate["responses"]) == {"202", "400", "401", "403", "413", "422", "429"}
    assert generate["security"] == [{"HTTPBearer": []}]
    forecaster = paths["/v1/datasets/{dataset_id}/forecaster"]["post"]
    assert set(forecaster["responses"]) == {"202", "401", "403", "404", "409", "422", "429"}
    assert set(paths["/v1/dataset-jobs/{job_id}"]["get"]["responses"]) >= {"200", "404", "429"}
    assert "/v1/me" in paths


# --------------------------------------------------------------------------- the generate job
def test_a_generated_set_is_registered_with_its_forecaster_and_an_mpc_report_runs(
    api: Api,
) -> None:
    # 365 train days and 8 eval days: the smallest set with days before an eval day
    body = {"days": 373, "seed": 1, "start": "2019-01-01", "name": "gen-373d"}
    created = api.post("/v1/datasets/generate", json=body)
    assert created.status_code == 202, created.text
    job = created.json()
    ident = job["id"]
    assert created.headers["location"] == f"/v1/dataset-jobs/{ident}"
    assert (job["kind"], job["state"], job["phase"], job["dataset_id"]) == (
        "generate", "queued", "generating", None,
    )  # fmt: skip
    assert job["progress"] == {"step": 0, "steps": 373 + FITS, "fraction": 0.0}
    assert job["request"]["n_days"] == 373 and job["request"]["forecaster"] is True
    assert api.get("/v1/datasets").json()["total"] == 0  # nothing registered yet

    seen: list[tuple[str, str, int]] = []
    t0 = time.perf_counter()
    with Background(api):

        def done() -> bool:
            now = api.get(f"/v1/dataset-jobs/{ident}").json()
            seen.append((now["state"], now["phase"], now["progress"]["step"]))
            return now["state"] in ("succeeded", "failed", "cancelled")

        wait_for(done)
    seconds = time.perf_counter() - t0
    final = api.get(f"/v1/dataset-jobs/{ident}").json()
    assert final["state"] == "succeeded", final["log"]
    print(f"generate job, 373 days + forecaster ({ROWS} rows): {seconds:.1f} s")
    steps = [step for _, _, step in seen]
    assert steps == sorted(steps), "progress never goes back"
    assert any(s == "running" and p == "generating" and 0 < n < 373 for s, p, n in seen), seen
    assert any(s == "running" and p == "forecaster" and n >= 373 for s, p, n in seen), seen
    assert final["progress"] == {"step": 379, "steps": 379, "fraction": 1.0}
    assert final["phase"] == "forecaster" and final["dataset_id"] == ident
    assert final["result"]["dataset_id"] == ident
    assert final["result"]["forecaster"]["rows"] <= ROWS
    log = "\n".join(final["log"])
    for line in ("generating 373 days from 2019-01-01", "registered data set",
                 f"forecaster: {FITS} of {FITS} model fits done", "succeeded"):  # fmt: skip
        assert line in log, log

    listed = api.get("/v1/datasets").json()
    assert listed["total"] == 1
    data = listed["items"][0]
    assert (data["id"], data["name"], data["source"], data["rows"]) == (
        ident, "gen-373d", "generated", 373 * 1440,
    )  # fmt: skip
    assert data["rows_per_split"] == {"train": 365 * 1440, "eval": 8 * 1440, "test": 0}
    assert data["forecaster"]["state"] == "ready" and data["forecaster"]["job_id"] == ident
    folder = api.settings.datasets_dir / ident
    assert (folder / FORECASTER_FILE).is_file()
    assert api.get(f"/v1/datasets/{ident}").json() == data
    again = api.post(f"/v1/datasets/{ident}/forecaster")
    assert again.status_code == 409 and "trained" in again.json()["detail"]

    # the forecaster forecasts from the week before each day: not on the train split
    refused = api.post(
        "/v1/reports", json={"dataset_id": ident, "policies": ["mpc"], "period": "train"}
    )
    assert refused.status_code == 422, refused.text
    assert refused.json()["detail"][0]["loc"] == ["body", "period"]
    assert "7 days of demand before it" in refused.json()["detail"][0]["msg"]

    asked = {"dataset_id": ident, "policies": ["mpc", "operator"], "period": "eval",
             "days": 1, "optimum": False, "tariff": "tou"}  # fmt: skip
    report = api.post("/v1/reports", json=asked)
    assert report.status_code == 202, report.text
    assert Worker(api.settings, worker_id="w-report").run(exit_when_idle=True) == 1
    built = api.get(f"/v1/reports/{report.json()['id']}").json()
    assert built["state"] == "succeeded", (built["error"], built["log"])
    assert set(built["result"]["policies"]) == {"mpc", "operator"}


def test_a_cancelled_generation_registers_nothing(api: Api) -> None:
    queued = api.post("/v1/datasets/generate", json={"days": 3}).json()
    cancelled = api.post(f"/v1/dataset-jobs/{queued['id']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    assert Worker(api.settings).run(exit_when_idle=True) == 0

    running = api.post("/v1/datasets/generate", json={"years": 1}).json()
    with Background(api):
        wait_for(lambda: api.get(f"/v1/dataset-jobs/{running['id']}").json()["progress"]["step"])
        assert api.post(f"/v1/dataset-jobs/{running['id']}/cancel").status_code == 202
        wait_for(
            lambda: api.get(f"/v1/dataset-jobs/{running['id']}").json()["state"] == "cancelled"
        )
    job = api.get(f"/v1/dataset-jobs/{running['id']}").json()
    assert job["dataset_id"] is None and 0 < job["progress"]["step"] < 365, job
    assert "cancelled at step" in job["log"][-1]
    assert api.get("/v1/datasets").json()["total"] == 0
    assert not (api.settings.datasets_dir / running["id"]).exists()
    again = api.post(f"/v1/dataset-jobs/{running['id']}/cancel")
    assert again.status_code == 409 and "only a queued or running job" in again.json()["detail"]


def test_a_set_too_short_for_a_forecaster_is_generated_without_one(api: Api) -> None:
    job = api.post("/v1/datasets/generate", json={"days": 3, "seed": 2}).json()
    assert job["progress"]["steps"] == 3 and job["request"]["forecaster"] is False
    assert "no forecaster (fewer than 8 days)" in job["log"][0]
    assert Worker(api.settings).run(exit_when_idle=True) == 1
    done = api.get(f"/v1/dataset-jobs/{job['id']}").json()
    assert done["state"] == "succeeded" and done["progress"]["fraction"] == 1.0, done["log"]
    data = api.get(f"/v1/datasets/{job['id']}").json()
    assert data["name"] == "generated-3d-s2" and data["days_per_split"]["train"] == 3
    assert data["forecaster"]["state"] == "unavailable"
    assert "needs at least 8" in data["forecaster"]["detail"]
    refused = api.post(f"/v1/datasets/{job['id']}/forecaster")
    assert refused.status_code == 409 and "can have no forecaster" in refused.json()["detail"]
    report = api.post("/v1/reports", json={"dataset_id": job["id"], "policies": ["mpc"],
                                           "period": "all"})  # fmt: skip
    assert report.status_code == 422 and "unavailable" in report.json()["detail"][0]["msg"]
    perfect = {"dataset_id": job["id"], "policies": ["mpc:perfect"], "period": "all", "days": 1}
    assert api.post("/v1/reports", json=perfect).status_code == 202


# --------------------------------------------------------------------------- uploads
def test_an_upload_is_registered_at_once_and_its_forecaster_trained_by_a_job(
    api: Api, generated: Dataset
) -> None:
    content = scada_csv(generated, 9)
    answer = api.post("/v1/datasets", files={"file": ("nine-days.csv", content, "text/csv")})
    assert answer.status_code == 201, answer.text
    data = answer.json()
    forecaster = data["forecaster"]
    assert forecaster["state"] == "queued" and forecaster["job_id"], forecaster
    assert forecaster["progress"] == {"step": 0, "steps": FITS, "fraction": 0.0}

    report = {"dataset_id": data["id"], "policies": ["operator", "shield:mpc"], "period": "all"}
    refused = api.post("/v1/reports", json=report)
    assert refused.status_code == 422
    error = refused.json()["detail"][0]
    assert error["loc"] == ["body", "policies", "1"]
    assert "forecaster of data set" in error["msg"] and "queued" in error["msg"]
    assert f"GET /v1/dataset-jobs/{forecaster['job_id']}" in error["msg"]
    busy = api.post(f"/v1/datasets/{data['id']}/forecaster")
    assert busy.status_code == 409 and "trains it (queued" in busy.json()["detail"]

    assert Worker(api.settings).run(exit_when_idle=True) == 1
    job = api.get(f"/v1/dataset-jobs/{forecaster['job_id']}").json()
    assert (job["kind"], job["state"], job["dataset_id"]) == ("forecaster", "succeeded", data["id"])
    assert job["progress"] == {"step": FITS, "steps": FITS, "fraction": 1.0}
    assert api.get(f"/v1/datasets/{data['id']}").json()["forecaster"]["state"] == "ready"

    short = api.post("/v1/datasets", files={"file": ("two.csv", scada_csv(generated, 2))})
    assert short.status_code == 201 and short.json()["forecaster"]["state"] == "unavailable"
    assert jobs_total(api) == 1  # the short set queued nothing


def test_a_set_registered_without_a_forecaster_gets_one_on_request(
    api: Api, train_set: Dataset, tmp_path: Path
) -> None:
    ident = add_dataset(api.settings, copy_dataset(train_set, tmp_path / "set"))
    status = api.get(f"/v1/datasets/{ident}").json()["forecaster"]
    assert status["state"] == "missing" and status["job_id"] is None
    assert f"POST /v1/datasets/{ident}/forecaster" in status["detail"]
    refused = api.post("/v1/reports", json={"dataset_id": ident, "policies": ["mpc"]})
    assert refused.status_code == 422 and "is missing" in refused.json()["detail"][0]["msg"]
    unknown = api.post("/v1/datasets/nope/forecaster")
    assert unknown.status_code == 404

    queued = api.post(f"/v1/datasets/{ident}/forecaster")
    assert queued.status_code == 202, queued.text
    assert queued.headers["location"] == f"/v1/dataset-jobs/{queued.json()['id']}"
    assert api.get(f"/v1/datasets/{ident}").json()["forecaster"]["state"] == "queued"
    cancelled = api.post(f"/v1/dataset-jobs/{queued.json()['id']}/cancel").json()
    assert cancelled["state"] == "cancelled"
    status = api.get(f"/v1/datasets/{ident}").json()["forecaster"]
    assert status["state"] == "cancelled" and "trains it again" in status["detail"]
    assert api.post(f"/v1/datasets/{ident}/forecaster").status_code == 202
    assert Worker(api.settings).run(exit_when_idle=True) == 1
    assert api.get(f"/v1/datasets/{ident}").json()["forecaster"]["state"] == "ready"
    report = api.post(
        "/v1/reports", json={"dataset_id": ident, "policies": ["mpc"], "days": 1, "optimum": False}
    )
    assert report.status_code == 202, report.text
    assert api.get("/v1/dataset-jobs", params={"state": "succeeded"}).json()["total"] == 1


def test_a_requeued_generation_whose_set_was_registered_only_trains_the_forecaster(
    api: Api, train_set: Dataset, tmp_path: Path
) -> None:
    from datetime import timedelta

    from app.db import make_engine, make_sessionmaker, utcnow
    from app.models import DataSetJob

    ident = add_dataset(api.settings, copy_dataset(train_set, tmp_path / "set"))
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine).begin() as session:  # its worker died after registering
        session.add(DataSetJob(
            id="d" * 32, kind="generate", name="died", dataset_id=ident, state="running",
            worker_id="dead-worker", attempts=1, step=28, steps=28 + FITS, log="",
            request={"days": 28, "seed": 0, "start": "2019-04-01", "initial_level_m": 6.0,
                     "n_days": 28, "forecaster": True},
            heartbeat_at=utcnow() - timedelta(seconds=60),
        ))  # fmt: skip
    engine.dispose()
    assert api.get(f"/v1/datasets/{ident}").json()["forecaster"]["state"] == "running"
    assert Worker(api.settings, worker_id="w-next").run(exit_when_idle=True) == 1
    job = api.get(f"/v1/dataset-jobs/{'d' * 32}").json()
    assert job["state"] == "succeeded" and job["attempts"] == 2, job["log"]
    log = "\n".join(job["log"])
    assert "requeued: worker dead-worker silent" in log
    assert f"data set {ident} was registered already: the forecaster" in log
    assert "generating" not in log
    assert api.get("/v1/datasets").json()["total"] == 1
    assert api.get(f"/v1/datasets/{ident}").json()["forecaster"]["state"] == "ready"
