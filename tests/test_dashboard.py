"""The operator dashboard (``GET /``) in a real browser: headless Chromium (Debian's
``/usr/bin/chromium``, which ``make test`` installs) driven by Playwright, against
``pumpsched serve`` as a subprocess with a temporary data dir, the shipped default policy,
a free port and a key of each role.

Every test fails on a JavaScript error (an uncaught exception, or a console message of
type error other than the few a test expects, such as the browser's note on a 401) and on
any request to somewhere other than the service. Screenshots at 1366×768 are kept in
``.artifacts/dashboard/`` (git-ignored by the ``.gitignore`` the tests write there;
``PUMPSCHED_TEST_ARTIFACTS`` moves them).
"""

import os
import re
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx2 as httpx
import pytest
from service_support import free_port, scada_csv, stop_process

playwright_api = pytest.importorskip(
    "playwright.sync_api", reason="the browser tests need playwright (pip install -e '.[dev]')"
)
expect = playwright_api.expect
expect.set_options(timeout=30_000)  # a loaded 2-core machine answers slowly at times

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path(os.environ.get("PUMPSCHED_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(os.environ.get("PUMPSCHED_TEST_ARTIFACTS", ROOT / ".artifacts")) / "dashboard"
STATIC = ROOT / "app" / "dashboard" / "static"
VIEWPORT = {"width": 1366, "height": 768}
PLAN_TIMEOUT_MS = 180_000  # three 24 h schedules, one of them shielded, on a loaded machine
SVG_NAMESPACE = "http://www.w3.org/2000/svg"

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason=f"{CHROMIUM} is missing: `make test` installs Debian's chromium "
    "(apt-get install -y chromium); PUMPSCHED_CHROMIUM names another binary",
)
pytest_plugins = ["service_fixtures"]


class Service:
    """``pumpsched serve`` (``python -m app.service_cli serve``) in the background."""

    def __init__(self, data_dir, log_path, keys):
        self.data_dir = data_dir
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.keys = keys
        self.log_path = log_path
        env = {
            **os.environ,
            "PUMPSCHED_DATA_DIR": str(data_dir),
            "PUMPSCHED_PORT": str(self.port),
            "PUMPSCHED_WORKERS": "1",
            "PUMPSCHED_HEARTBEAT_SECONDS": "0.2",
            "PUMPSCHED_POLL_SECONDS": "0.2",
            "PUMPSCHED_API_KEYS": ",".join(f"{role}:{key}" for role, key in keys.items()),
        }
        env.pop("PUMPSCHED_DATABASE_URL", None)
        self.log = log_path.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.service_cli", "serve"],
            cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT,
        )  # fmt: skip

    def client(self, role="admin"):
        headers = {"Authorization": f"Bearer {self.keys[role]}"}
        return httpx.Client(base_url=self.base, headers=headers, timeout=60)

    def wait_ready(self, timeout=120.0):
        deadline = time.monotonic() + timeout
        with httpx.Client(base_url=self.base, timeout=5) as client:
            while time.monotonic() < deadline:
                assert self.process.poll() is None, f"serve exited:\n{self.output()}"
                try:
                    if client.get("/healthz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.2)
        raise AssertionError(f"serve not ready within {timeout} s:\n{self.output()}")

    def output(self):
        self.log.flush()
        return self.log_path.read_text()[-3000:]

    def stop(self):
        stop_process(self.process)
        self.log.close()


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """The service on a fresh data dir holding the shipped default policy."""
    folder = tmp_path_factory.mktemp("dashboard")
    data_dir = folder / "data"
    shutil.copytree(ROOT / "data" / "policies" / "default", data_dir / "policies" / "default")
    keys = {role: f"psk_test_{role}_{secrets.token_urlsafe(16)}" for role in ("read", "operate")}
    keys["admin"] = f"psk_test_admin_{secrets.token_urlsafe(16)}"
    running = Service(data_dir, folder / "serve.log", keys)
    try:
        running.wait_ready()
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        yield launched
        launched.close()


class Watch:
    """What a page reported: console errors, uncaught exceptions, requests elsewhere."""

    def __init__(self, page, base):
        self.base = base
        self.errors = []
        self.allowed = []
        self.foreign = []
        self.requests = []
        page.on("console", self._console)
        page.on("pageerror", lambda error: self.errors.append(f"page error: {error}"))
        page.on("request", self._request)

    def _console(self, message):
        if message.type == "error":
            self.errors.append(f"console error: {message.text}")

    def _request(self, request):
        self.requests.append(request)
        url = request.url
        if not (url.startswith(self.base + "/") or url.startswith(("blob:", "data:", "about:"))):
            self.foreign.append(url)

    def allow(self, pattern):
        """Let console errors matching ``pattern`` pass (a status the test provokes)."""
        self.allowed.append(re.compile(pattern))

    def check(self):
        errors = [e for e in self.errors if not any(p.search(e) for p in self.allowed)]
        assert not errors, "the page reported errors:\n" + "\n".join(errors)
        assert not self.foreign, f"requests outside the service: {self.foreign}"


@pytest.fixture
def page(browser, service):
    context = browser.new_context(viewport=VIEWPORT)
    opened = context.new_page()
    opened.set_default_timeout(30_000)
    watch = Watch(opened, service.base)
    opened.watch = watch
    yield opened
    try:
        watch.check()
    finally:
        context.close()


def artifact(name):
    """A path in the artifact folder (which git ignores by its own .gitignore)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    ignore = ARTIFACTS.parent / ".gitignore"
    if not ignore.exists():
        ignore.write_text("# screenshots of tests/test_dashboard.py\n*\n")
    return ARTIFACTS / name


def open_dashboard(page, service, role="operate"):
    page.goto(f"{service.base}/#key={service.keys[role]}")
    expect(page.locator("#key-status")).to_have_text("Key accepted")


def wait_plan(page):
    page.wait_for_selector("#plan[data-state=ready]", timeout=PLAN_TIMEOUT_MS)


def test_the_page_shows_the_level_the_recommendation_and_the_plan(page, service, tmp_path):
    with page.expect_response(lambda r: r.url.endswith("/v1/recommendations")) as answer:
        open_dashboard(page, service)
    assert "key=" not in page.url, "the key stays in the address bar"
    stored = page.evaluate("sessionStorage.getItem('pumpsched.apiKey')")
    assert stored == service.keys["operate"]

    expect(page.locator("#gauge-caption")).to_contain_text("Tank level 5.00 m")
    expect(page.locator("#gauge-water")).to_be_visible()
    recommendation = answer.value.json()
    action = page.locator("#rec-action")
    expect(action).to_have_text(recommendation["action"])
    assert recommendation["action"] in ("NOP", "NP1", "NP2", "NP3", "NP4")
    expect(page.locator("#rec-verdict")).to_contain_text("Shield:")
    expect(page.locator("#rec-scores tbody tr")).to_have_count(5)
    for name, score in recommendation["scores"].items():
        row = page.locator("#rec-scores tbody tr", has_text=name)
        expect(row).to_contain_text(f"{score:,.2f}")

    wait_plan(page)
    for key in ("plan", "operator", "optimum"):
        path = page.locator(f"#series-{key}")
        assert int(path.get_attribute("data-points")) == 24 * 4 + 1
        assert path.get_attribute("d").startswith("M")
    assert page.locator("#gantt rect[class^=block-NP]").count() >= 3
    rows = page.locator("#plan-table tbody tr[data-plan]")
    expect(rows).to_have_count(3)
    expect(rows.nth(0)).to_contain_text("Plan: rem-energy-s1")
    description = page.locator("#chart-desc")
    expect(description).to_contain_text("Plan (rem-energy-s1): from 5.00 m")
    expect(page.locator("#plan-status")).to_contain_text("Planned in")
    assert page.evaluate("document.documentElement.scrollWidth") <= VIEWPORT["width"]

    page.screenshot(path=artifact("dashboard-1366x768.png"))
    page.screenshot(path=artifact("dashboard-full.png"), full_page=True)
    assert artifact("dashboard-1366x768.png").stat().st_size > 10_000
    page.watch.check()


def test_a_what_if_replans_and_the_chart_changes(page, service):
    open_dashboard(page, service)
    wait_plan(page)
    before = page.locator("#series-plan").get_attribute("d")
    sent = []
    page.on(
        "request",
        lambda r: sent.append(r.post_data_json) if r.url.endswith("/v1/schedules") else None,
    )

    page.select_option("#wi-policy", "operator")
    page.locator("#wi-level").focus()  # by keyboard: type, Tab to the next field, Enter
    page.keyboard.press("Control+A")
    page.keyboard.type("8.5")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "wi-scale"
    page.keyboard.press("Control+A")
    page.keyboard.type("120")
    page.keyboard.press("Enter")  # submits the what-if form

    page.wait_for_function(
        "before => document.querySelector('#plan').dataset.state === 'ready'"
        " && document.querySelector('#series-plan').getAttribute('d') !== before",
        arg=before,
        timeout=PLAN_TIMEOUT_MS,
    )
    expect(page.locator("#plan-status")).to_contain_text("at 8.50 m")
    expect(page.locator("#plan-status")).to_contain_text("demand model × 120 %")
    assert {body.get("policy") for body in sent} == {"operator", "optimum"}
    assert all(body["initial_level_m"] == 8.5 for body in sent)
    with service.client("read") as client:
        start = sent[0]["start"]
        expected = client.get("/dashboard/expected-demand", params={"start": start}).json()
    assert sent[0]["demand_step_minutes"] == 15
    assert sent[0]["demand_forecast_m3h"] == pytest.approx(
        [1.2 * v for v in expected["demand_m3h"]], abs=1e-3
    )
    expect(page.locator("#plan-table tbody tr[data-plan=plan]")).to_contain_text("operator")
    after = page.locator("#series-plan").get_attribute("d")
    first_y = float(re.match(r"M[\d.]+,([\d.]+)", after).group(1))
    assert first_y < float(re.match(r"M[\d.]+,([\d.]+)", before).group(1))  # higher start
    page.watch.check()


@pytest.fixture(scope="module")
def dataset_id(service, train_set):
    """Two days of the session's generated operation, uploaded as a SCADA log."""
    with service.client("admin") as client:
        upload = client.post(
            "/v1/datasets", files={"file": ("two-days.csv", scada_csv(train_set, 2), "text/csv")}
        )
    assert upload.status_code == 201, upload.text
    return upload.json()["id"]


def test_a_training_run_is_cancelled_from_the_page(browser, page, service, dataset_id):
    with service.client("admin") as client:
        run = {"algo": "rem", "replay": "uniform", "steps": 200_000, "checkpoint_every": 1000,
               "log_every": 50, "eval_days": 0, "name": "dashboard-cancel-me"}  # fmt: skip
        created = client.post("/v1/training-runs", json={"dataset_id": dataset_id, **run})
        assert created.status_code == 202, created.text
        ident = created.json()["id"]

        # A read key sees the run but may not cancel it: the API's 403 is shown.
        reader = browser.new_context(viewport=VIEWPORT).new_page()
        try:
            watch = Watch(reader, service.base)
            watch.allow(r"status of 403")  # the recommendation and the cancel need higher roles
            open_dashboard(reader, service, "read")
            row = reader.locator(f"#runs-table tr[data-run-id='{ident}']")
            expect(row).to_be_visible()
            row.get_by_role("button", name="Cancel training run dashboard-cancel-me").click()
            error = reader.locator("#runs-error")
            expect(error).to_contain_text("403 (key's role too low): POST /v1/training-runs/")
            expect(error).to_contain_text("this key has role read")
            expect(reader.locator("#rec-body")).to_contain_text("needs an API key of role operate")
            watch.check()
        finally:
            reader.context.close()

        open_dashboard(page, service, "admin")
        row = page.locator(f"#runs-table tr[data-run-id='{ident}']")
        expect(row).to_have_attribute("data-state", "running", timeout=120_000)
        page.wait_for_function(  # live progress: the bar moves between polls
            "sel => document.querySelector(sel).value > 0",
            arg=f"#runs-table tr[data-run-id='{ident}'] progress",
            timeout=120_000,
        )
        button = row.get_by_role("button", name="Cancel training run dashboard-cancel-me")
        button.focus()
        page.keyboard.press("Enter")
        expect(page.locator("#runs-message")).to_contain_text("Cancel of dashboard-cancel-me")
        deadline = time.monotonic() + 90
        while (state := client.get(f"/v1/training-runs/{ident}").json()["state"]) != "cancelled":
            assert state == "running" and time.monotonic() < deadline, state
            time.sleep(0.3)
    expect(row).to_have_attribute("data-state", "cancelled", timeout=30_000)
    expect(row.get_by_role("button")).to_have_count(0)
    page.watch.check()


def test_a_report_link_opens_its_page(page, service, dataset_id):
    title = "dashboard: one day, the operator emulation"
    body = {"dataset_id": dataset_id, "policies": ["operator"], "period": "all", "days": 1,
            "optimum": False, "title": title}  # fmt: skip
    with service.client("admin") as client:
        created = client.post("/v1/reports", json=body)
        assert created.status_code == 202, created.text
        url = f"/v1/reports/{created.json()['id']}"
        deadline = time.monotonic() + 180
        while (state := client.get(url).json()["state"]) != "succeeded":
            assert state in ("queued", "running") and time.monotonic() < deadline, state
            time.sleep(0.3)
        html = client.get(f"{url}/html").text

    open_dashboard(page, service, "read")
    page.watch.allow(r"status of 403")  # a read key: no recommendation, no plan
    link = page.get_by_role("link", name=f"Open the page of {title}")
    expect(link).to_have_attribute("href", f"{url}/html")
    with page.context.expect_page() as opened:
        link.click()
    report = opened.value
    report.wait_for_url(re.compile(r"^blob:"))  # about:blank until the page is fetched
    report.wait_for_load_state()
    assert report.url.startswith(f"blob:{service.base}/")
    assert report.title() == title
    assert report.content().count("<table") == html.count("<table")
    page.watch.check()


def test_the_clock_is_the_plants_whatever_the_browsers_time_zone(browser, service):
    import datetime as dt

    for zone in ("America/New_York", "Asia/Tokyo"):
        context = browser.new_context(viewport=VIEWPORT, timezone_id=zone)
        try:
            page = context.new_page()
            watch = Watch(page, service.base)
            watch.allow(r"status of 403")  # a read key: no recommendation, no plan
            open_dashboard(page, service, "read")
            shown = dt.datetime.fromisoformat(page.locator("#plant-time").input_value())
            plant = dt.datetime.now(dt.UTC) + dt.timedelta(hours=1)  # UTC+01:00, no DST
            assert abs(shown - plant.replace(tzinfo=None)) < dt.timedelta(minutes=2), zone
            expect(page.locator("label[for=plant-time]")).to_have_text("Time (plant, UTC+01:00)")
            watch.check()
        finally:
            context.close()


def test_a_failed_report_shows_its_reason(page, service):
    """A job that failed in the worker says why on the page, not only "failed"."""
    from app.db import make_engine, make_sessionmaker
    from app.models import Report

    reason = "mpc: no demand forecaster for data set 'worms' (pumpsched forecast train DIR)"
    engine = make_engine(f"sqlite:///{service.data_dir / 'pumpsched.db'}")
    with make_sessionmaker(engine).begin() as session:
        session.add(Report(id="f" * 32, request={"title": "dashboard: a failed report"},
                           state="failed", steps=3, step=1, error=reason))  # fmt: skip
    engine.dispose()
    open_dashboard(page, service, "read")
    page.watch.allow(r"status of 403")  # a read key: no recommendation, no plan
    row = page.locator(f"#reports-table tr[data-report-id='{'f' * 32}']")
    expect(row).to_contain_text("failed")
    expect(row).to_contain_text(f"Failed: {reason}")
    page.watch.check()


def test_without_a_key_the_page_asks_for_one_and_refuses_a_bad_one(page, service):
    shell = httpx.get(f"{service.base}/")
    assert shell.status_code == 200 and shell.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in shell.headers["content-security-policy"]
    assert "psk_" not in shell.text.replace("psk_…", "")  # the shell holds no key, no data

    page.goto(service.base + "/")
    status = page.locator("#key-status")
    expect(status).to_contain_text("No API key")
    page.wait_for_timeout(500)
    assert not [r.url for r in page.watch.requests if "/v1/" in r.url], "asked without a key"

    page.watch.allow(r"status of 401")
    page.get_by_label("API key").fill("psk_not-a-valid-key-at-all")
    page.get_by_label("API key").press("Enter")
    expect(status).to_have_class(re.compile("refused"))
    expect(status).to_contain_text("invalid or revoked API key")

    page.watch.allow(r"status of 403")
    page.get_by_label("API key").fill(service.keys["read"])
    page.get_by_role("button", name="Use key").click()
    expect(status).to_have_text("Key accepted")
    expect(page.locator("#rec-body")).to_contain_text("403 (key's role too low)")
    expect(page.locator("#plan-status")).to_contain_text("this key has role read")
    page.get_by_role("button", name="Forget key").click()
    expect(status).to_contain_text("No API key")
    assert page.evaluate("sessionStorage.getItem('pumpsched.apiKey')") is None
    page.watch.check()


def test_every_control_is_labelled_and_reachable_by_keyboard(page, service):
    open_dashboard(page, service)
    unlabelled = page.evaluate(
        """() => [...document.querySelectorAll('input, select, textarea, button')]
            .filter(el => !(el.labels && el.labels.length) && !el.getAttribute('aria-label')
                          && !(el.tagName === 'BUTTON' && el.textContent.trim()))
            .map(el => el.outerHTML)"""
    )
    assert unlabelled == []
    assert page.locator("[onclick], div[role=button], span[role=button]").count() == 0
    for chart in ("#level-chart", "#gantt", "#gauge"):
        assert page.locator(chart).get_attribute("role") == "img"
        assert page.locator(chart).get_attribute("aria-labelledby")

    order = []
    for _ in range(5):
        page.keyboard.press("Tab")
        order.append(page.evaluate("(e => e.id || e.textContent)(document.activeElement)"))
    assert order == ["Skip to the 24 h plan", "api-key", "Use key", "key-forget", "plant-time"]
    outline = page.evaluate("getComputedStyle(document.activeElement).outlineStyle")
    assert outline not in ("", "none"), "the focused control shows no focus ring"
    page.watch.check()


def test_the_assets_are_package_data_and_name_no_other_site(service):
    config = (ROOT / "pyproject.toml").read_text()
    assert '"app.dashboard" = ["static/*"]' in config
    names = sorted(p.name for p in STATIC.iterdir())
    assert names == ["charts.js", "dashboard.css", "dashboard.js", "favicon.svg", "index.html"]
    for path in STATIC.iterdir():
        text = path.read_text().replace(SVG_NAMESPACE, "")
        assert not re.search(r"https?:|//[a-z0-9.-]+\.[a-z]{2,}/|@import", text), path.name
    with httpx.Client(base_url=service.base) as client:
        for name in ("charts.js", "dashboard.css", "dashboard.js", "favicon.svg"):
            answer = client.get(f"/dashboard/static/{name}")
            assert answer.status_code == 200 and answer.text == (STATIC / name).read_text()
            assert "default-src 'none'" in answer.headers["content-security-policy"]
        assert client.get("/dashboard/static/index.html").status_code == 404
        assert client.get("/dashboard/static/..%2Fpyproject.toml").status_code == 404
        assert client.get("/dashboard/expected-demand?start=2026-06-01T00:00").status_code == 401
        schema = client.get("/openapi.json").json()
        assert not [p for p in schema["paths"] if p == "/" or p.startswith("/dashboard")]
