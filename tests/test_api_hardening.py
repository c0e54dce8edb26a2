"""Service hardening through the test client: the OpenAPI document and the behaviour agree
(404 for an unknown data set, any upload name, 405 with every method), checks at
submission, bodies (the key before the body, a short 422, the JSON limit), headers, scratch
files and rate limits."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import anyio
import pytest
from service_support import (
    Api,
    add_dataset,
    api_for,
    copy_dataset,
    migrated_settings,
    scada_csv,
)

from app.main import BodyLimitMiddleware
from simulator.dataset import Dataset

pytest_plugins = ["service_fixtures"]


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    with api_for(migrated_settings(tmp_path)) as client:
        yield client


@pytest.fixture
def dataset_id(api: Api, train_set: Dataset, tmp_path: Path) -> str:
    return add_dataset(api.settings, copy_dataset(train_set, tmp_path / "set"))


# --------------------------------------------------------------------------- item 6
def test_an_unknown_data_set_is_404_as_documented(api: Api) -> None:
    run = api.post("/v1/training-runs", json={"dataset_id": "nope", "algo": "rem", "steps": 5})
    assert run.status_code == 404 and "no such data set" in run.json()["detail"]
    schema = api.get("/openapi.json", None).json()
    for path in ("/v1/training-runs", "/v1/reports"):
        assert "404" in schema["paths"][path]["post"]["responses"]


def test_an_upload_of_any_name_is_imported(api: Api, train_set: Dataset) -> None:
    body = scada_csv(train_set, 1)
    answer = api.post("/v1/datasets", files={"file": ("export.png", body, "image/png")})
    assert answer.status_code == 201, answer.text
    assert answer.json()["name"] == "export.png"


@pytest.mark.parametrize(
    ("path", "methods"),
    [
        ("/v1/datasets", "GET, POST"),
        ("/v1/policies", "GET"),
        ("/v1/api-keys", "GET, POST"),
        ("/v1/training-runs/x/cancel", "POST"),
        ("/v1/datasets/generate", "POST"),
    ],
)
def test_a_method_a_path_lacks_is_405_listing_every_method(
    api: Api, path: str, methods: str
) -> None:
    for method in ("OPTIONS", "PATCH", "DELETE"):
        answer = api.client.request(method, path, headers=api.headers["admin"])
        assert answer.status_code == 405, (method, answer.text)
        assert answer.headers["allow"] == methods


def test_a_path_without_parameters_wins_over_a_templated_one(api: Api) -> None:
    # the served Schemathesis run (allow-header check) found GET in the Allow of
    # /v1/datasets/generate: /v1/datasets/{dataset_id} matched it too, and a GET of it was
    # a 404 for the data set "generate"
    answer = api.client.get("/v1/datasets/generate", headers=api.headers["admin"])
    assert answer.status_code == 405, answer.text
    assert answer.headers["allow"] == "POST"
    assert api.get("/v1/datasets/0123456789abcdef", "admin").status_code == 404


# --------------------------------------------------------------------------- item 7
@pytest.mark.parametrize(
    ("change", "loc", "message"),
    [
        ({"options": {"k_candidates": [10**9]}}, ("body", "options", "k_candidates"), "at most"),
        ({"options": {"k_days": 10**9}}, ("body", "options", "k_days"), "at most"),
    ],
)
def test_option_ranges_are_checked_at_submission(
    api: Api, dataset_id: str, change: dict[str, Any], loc: tuple[str, ...], message: str
) -> None:
    body = {"dataset_id": dataset_id, "algo": "simil-rem", "steps": 1, **change}
    answer = api.post("/v1/training-runs", json=body)
    assert answer.status_code == 422, answer.text
    found = [(tuple(e["loc"]), e["msg"]) for e in answer.json()["detail"]]
    assert len(found) == 1 and found[0][0] == loc and message in found[0][1], found
    assert api.get("/v1/training-runs").json()["total"] == 0


def test_a_report_with_mpc_and_no_forecaster_is_422(api: Api, dataset_id: str) -> None:
    body = {"dataset_id": dataset_id, "policies": ["mpc"]}
    answer = api.post("/v1/reports", json=body)
    assert answer.status_code == 422, answer.text
    error = answer.json()["detail"][0]
    assert error["loc"] == ["body", "policies", "0"] and "forecaster" in error["msg"]
    assert api.get("/v1/reports").json()["total"] == 0


# --------------------------------------------------------------------------- item 3
def test_a_422_does_not_echo_a_large_input(api: Api) -> None:
    huge = "x" * 2_000_000
    answer = api.post("/v1/api-keys", json={"role": "admin", "name": huge})
    assert answer.status_code == 413  # beyond the JSON limit: refused unread
    big = "x" * 500_000
    answer = api.post("/v1/api-keys", json={"role": big})
    assert answer.status_code == 422
    assert len(answer.content) < 5_000, len(answer.content)
    assert "…" in json.dumps(answer.json()["detail"][0]["input"], ensure_ascii=False)


def test_the_json_limit_is_far_below_the_upload_limit(tmp_path: Path) -> None:
    settings = migrated_settings(tmp_path)
    assert settings.max_json_bytes * 16 <= settings.max_upload_bytes


def test_a_tariff_series_has_a_length_limit(api: Api) -> None:
    series = [[f"2024-06-01T{h % 24:02d}:00", 80.0] for h in range(20_000)]
    body = {
        "start": "2024-06-01T00:00:00",
        "initial_level_m": 5.0,
        "horizon_hours": 1,
        "policy": "operator",
        "tariff": {"kind": "series", "prices_eur_mwh": series},
    }
    answer = api.post("/v1/schedules", "operate", json=body)
    assert answer.status_code == 422, answer.text[:300]
    assert "at most" in answer.json()["detail"][0]["msg"]


def test_the_key_is_checked_before_the_body(api: Api) -> None:
    def never() -> Iterator[bytes]:  # a body that would fail the test if it were read
        raise AssertionError("the body was read")
        yield b""

    answer = api.client.post(
        "/v1/training-runs",
        content=never(),
        headers={"content-type": "application/json", "content-length": "1000"},
    )
    assert answer.status_code == 401


def test_a_body_that_never_comes_is_408_after_the_read_timeout() -> None:
    sent: list[dict[str, Any]] = []
    seen: list[str] = []

    async def app(scope: Any, receive: Any, send: Any) -> None:
        seen.append((await receive())["type"])

    async def never() -> dict[str, Any]:
        await anyio.sleep(3600)
        return {}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    middleware = BodyLimitMiddleware(app, 10**6, read_timeout=0.2)
    scope = {"type": "http", "path": "/v1/training-runs", "headers": [(b"content-length", b"9")]}
    anyio.run(middleware, scope, never, send)
    assert sent[0]["status"] == 408 and seen == ["http.disconnect"]
    assert (b"connection", b"close") in sent[0]["headers"]


# --------------------------------------------------------------------------- item 10
def test_scratch_files_go_after_an_import_and_at_start_up(tmp_path: Path) -> None:
    settings = migrated_settings(tmp_path)
    left = settings.uploads_dir / "0123" / "log.csv"  # what a killed import left
    left.parent.mkdir(parents=True)
    left.write_text("timestamp\n")
    with api_for(settings) as api:
        assert not settings.uploads_dir.exists() or not any(settings.uploads_dir.iterdir())
        bad = api.post("/v1/datasets", files={"file": ("x.csv", b"timestamp\n1\n", "text/csv")})
        assert bad.status_code == 422
        assert not any(settings.uploads_dir.iterdir())
