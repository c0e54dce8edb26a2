"""The dashboard's data-set and job controls in a real browser (headless Chromium, as in
tests/test_dashboard.py), against ``pumpsched serve`` as a subprocess with one worker:
only an admin key sees them; an admin uploads a SCADA log, generates a data set, starts a
training run and a report from the page; every policy shows its safe flag and an unsafe
one is offered only behind the shield."""

from __future__ import annotations

import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_support import Served, save_policy, scada_csv
from test_dashboard import CHROMIUM, ROOT, VIEWPORT, Watch, expect, playwright_api

from simulator.dataset import Dataset

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason=f"{CHROMIUM} is missing: `make test` installs Debian's chromium",
)
pytest_plugins = ["service_fixtures"]

JOB_TIMEOUT_MS = 240_000  # a year generated and its forecaster fitted, on a loaded machine


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """The service with one worker, the shipped default policy and an unsafe policy."""
    folder = tmp_path_factory.mktemp("dashboard-data")
    data_dir = folder / "data"
    shutil.copytree(ROOT / "data" / "policies" / "default", data_dir / "policies" / "default")
    running = Served(data_dir, folder / "serve.log", workers="1", forecast_max_rows="5000")
    try:
        running.wait_ready()
        add_unsafe_policy(data_dir)
        yield running
    finally:
        running.stop()


def add_unsafe_policy(data_dir: Path) -> None:
    """A policy whose registered evaluation broke the tank's limits (safe: false)."""
    from app.artifacts import register_policy
    from app.db import make_engine, make_sessionmaker
    from app.settings import Settings

    settings = Settings(data_dir=data_dir, database_url=f"sqlite:///{data_dir / 'pumpsched.db'}")
    path = save_policy(data_dir / "unsafe.pt", "0" * 64)
    evaluation = {"minutes_below_safety": 6832, "minutes_overflow": 0, "days": 7}
    engine = make_engine(settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        register_policy(session, settings, path, name="drains-the-tank", evaluation=evaluation)
    engine.dispose()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with playwright_api.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        yield launched
        launched.close()


@pytest.fixture
def page(browser: Any, service: Served) -> Iterator[Any]:
    context = browser.new_context(viewport=VIEWPORT)
    opened = context.new_page()
    opened.set_default_timeout(30_000)
    opened.watch = Watch(opened, service.base)
    yield opened
    try:
        opened.watch.check()
    finally:
        context.close()


def open_as(page: Any, service: Served, role: str) -> None:
    page.goto(f"{service.base}/#key={service.keys[role]}")
    expect(page.locator("#key-status")).to_have_text("Key accepted")


@pytest.mark.parametrize("role", ["read", "operate"])
def test_only_an_admin_key_sees_the_data_and_job_controls(
    page: Any, service: Served, role: str
) -> None:
    page.watch.allow(r"status of 403")  # a read key: no recommendation, no plan
    open_as(page, service, role)
    expect(page.locator("#datasets-status")).to_contain_text("data set(s)")
    for selector in ("#upload-form", "#generate-form", "#run-form", "#report-form"):
        expect(page.locator(selector)).to_be_hidden()
    expect(page.locator("#role-hint")).to_be_visible()


def test_every_policy_shows_its_safe_flag_and_an_unsafe_one_only_shielded(
    page: Any, service: Served
) -> None:
    open_as(page, service, "admin")
    options = page.locator("#plant-policy option", has_text="drains-the-tank")
    expect(options).to_have_count(1)
    expect(options).to_have_text(re.compile(r"UNSAFE: only behind the shield\) behind the shield"))
    assert options.get_attribute("value").startswith("shield:")
    safe = page.locator("#plant-policy option", has_text="rem-per-energy-s1")
    expect(safe).to_have_count(2)  # behind the shield and without it
    expect(safe.first).to_contain_text("safe")
    labels = page.locator("#rep-policies label", has_text="drains-the-tank")
    expect(labels).to_have_count(1)
    expect(labels).to_contain_text("behind the shield (unsafe alone)")


def test_an_admin_uploads_generates_and_starts_a_run_and_a_report(
    page: Any, service: Served, train_set: Dataset, tmp_path: Path
) -> None:
    open_as(page, service, "admin")
    for selector in ("#upload-form", "#generate-form", "#run-form", "#report-form"):
        expect(page.locator(selector)).to_be_visible()
    expect(page.locator("#role-hint")).to_be_hidden()

    log = tmp_path / "nine-days.csv"
    log.write_bytes(scada_csv(train_set, 9))
    page.set_input_files("#up-file", str(log))
    page.fill("#up-name", "nine days")
    page.get_by_role("button", name="Upload").click()
    expect(page.locator("#datasets-message")).to_contain_text("Uploaded nine days: 12,960 rows")
    row = page.locator("#datasets-table tr", has_text="nine days")
    expect(row).to_have_attribute("data-forecaster", "ready", timeout=JOB_TIMEOUT_MS)

    page.fill("#gen-years", "9")
    page.get_by_role("button", name="Generate").click()
    expect(page.locator("#datasets-error")).to_contain_text(
        "Years: give a whole number from 1 to 5"
    )
    page.fill("#gen-years", "1")
    page.fill("#gen-seed", "4")
    page.fill("#gen-name", f"page-{secrets.token_hex(2)}")
    name = page.input_value("#gen-name")
    page.get_by_role("button", name="Generate").click()
    expect(page.locator("#datasets-message")).to_contain_text(f"Generating {name}")
    job = page.locator("#dsjobs-table tr", has_text=name)
    expect(job).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    generated = page.locator("#datasets-table tr", has_text=name)
    expect(generated).to_have_attribute("data-forecaster", "ready", timeout=JOB_TIMEOUT_MS)
    expect(generated).to_contain_text("365 · 0 · 0")

    nine = page.locator("#run-dataset option", has_text="nine days").get_attribute("value")
    page.select_option("#run-dataset", nine)
    page.fill("#run-steps", "20")
    page.fill("#run-eval-days", "0")
    page.get_by_role("button", name="Start training").click()
    expect(page.locator("#start-message")).to_contain_text("Training run")
    expect(page.locator("#runs-table tbody tr[data-run-id]")).to_have_count(1)

    page.select_option("#rep-dataset", nine)
    page.select_option("#rep-period", "all")
    page.fill("#rep-days", "1")
    page.get_by_role("button", name="Start report").click()
    expect(page.locator("#start-message")).to_contain_text("policies on 1 all day(s)")
    report = page.locator("#reports-table tr[data-report-id]")
    expect(report).to_have_count(1)
    expect(report).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)

    # a refused report names the field: mpc forecasts from the week before each day
    page.watch.allow(r"status of 422")
    page.locator("#rep-policies label", has_text="mpc (forecaster)").locator("input").check()
    page.get_by_role("button", name="Start report").click()
    expect(page.locator("#start-error")).to_contain_text("422 (invalid input): period")
