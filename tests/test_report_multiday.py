"""The multi-day optimum as a report's second bound (issue 21, item 5), and every spec of
``pumpsched evaluate`` / ``report`` checked before any policy runs.

In-process, on two or three days of the session's generated data set (tests/conftest.py).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_support import add_dataset, api_for, settings_for
from sqlalchemy import func, select

import app.cli as cli
import policies.catalog
import policies.evaluation
from app.db import make_engine, make_sessionmaker, upgrade
from app.models import Report
from app.reports import PolicyResult, report_summary
from app.worker import Worker
from policies.evaluation import RECORDED, EvalConfig, evaluate
from simulator.dataset import Dataset
from simulator.errors import InputError

pytest_plugins = ["service_fixtures"]

MULTIDAY_COLUMN = "gap to the multi-day optimum (pp)"


def run(*argv: str) -> int:
    return cli.main(list(argv))


@pytest.fixture
def never_evaluated(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every way a policy gets evaluated replaced by one that records the call: the list
    stays empty while the command refuses its input up front."""
    calls: list[str] = []

    def spy(name: str) -> Any:
        def called(*args: object, **kwargs: object) -> None:
            calls.append(name)
            raise AssertionError(f"{name} ran although the input was refused")

        return called

    for name in ("evaluate_spec", "evaluate_optimum", "evaluate_optimum_windows", "evaluate"):
        monkeypatch.setattr(policies.catalog, name, spy(name))
    monkeypatch.setattr(policies.evaluation, "evaluate", spy("policies.evaluation.evaluate"))
    return calls


# ------------------------------------------------------------------ the report's column
def test_a_report_with_the_multiday_bound_has_the_gap_of_every_policy(
    generated: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    solved: list[int] = []
    original = policies.catalog.evaluate_optimum_windows

    def counted(*args: Any, **kwargs: Any) -> Any:
        solved.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(policies.catalog, "evaluate_optimum_windows", counted)
    out = tmp_path / "report"
    code = run("report", "--policies", "recorded", "operator", "optimum:2d",
               "--data", str(generated.path), "--period", "train", "--days", "2",
               "--multiday-optimum", "2", "--out", str(out))  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert len(solved) == 1  # the bound among the policies is evaluated once
    summary = json.loads((out / "report.json").read_text())
    bound = summary["multiday_optimum"]
    assert (bound["policy"], bound["days"]) == ("optimum:2d", 2)
    assert bound["energy_vs_recorded_pct"] == pytest.approx(
        100 * (bound["corrected_energy_kwh"] / bound["recorded_energy_kwh"] - 1)
    )
    page = (out / "report.html").read_text()
    assert f"<th>{MULTIDAY_COLUMN}</th>" in page and "<th>gap to optimum %</th>" in page
    for name, p in summary["policies"].items():
        expected = p["energy_vs_recorded_pct"] - bound["energy_vs_recorded_pct"]
        assert p["gap_to_multiday_optimum_pp"] == pytest.approx(expected, abs=1e-9), name
        assert f"<td>{expected:,.2f}</td>" in page
        assert "gap_to_optimum_pct" in p  # the per-day bound beside it
    assert summary["policies"]["optimum:2d"]["gap_to_multiday_optimum_pp"] == 0.0
    assert summary["policies"]["recorded"]["gap_to_multiday_optimum_pp"] > 0.0
    printed = capsys.readouterr().out
    assert "multi-day optimum optimum:2d:" in printed and "recorded +" in printed


def test_the_summary_takes_the_bound_of_the_same_days_only(generated: Dataset) -> None:
    train = EvalConfig(split="train")
    recorded = evaluate(RECORDED, generated, train, days=[0, 1])
    other = evaluate(RECORDED, generated, train, days=[1, 2], name="later")
    summary = report_summary([PolicyResult(recorded, "recorded")], multiday_optimum=recorded)
    assert summary["policies"]["recorded"]["gap_to_multiday_optimum_pp"] == 0.0
    assert "multiday_optimum" in summary and "optimum" not in summary
    plain = report_summary([PolicyResult(recorded, "recorded")])
    assert "gap_to_multiday_optimum_pp" not in plain["policies"]["recorded"]
    with pytest.raises(InputError, match="'later' was evaluated on other days"):
        report_summary([PolicyResult(recorded, "recorded")], multiday_optimum=other)


# ------------------------------------------------------------------ refused up front
@pytest.mark.parametrize("command", ["evaluate", "report"])
@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("nope.pt", "policy 'nope.pt': no such file"),
        ("mpc:fast", "policy 'mpc:fast': unknown mpc option(s) fast"),
        ("optimum:8d", "policy 'optimum:8d': horizon of 8 days"),
        ("optimum:week", "policy 'optimum:week': the optimum's options are optimum:Nd"),
        ("operator", "policies 'operator' and 'operator' have one name"),
        ("shield:mpc", "policy 'shield:mpc': no forecaster at"),
    ],
)
def test_a_bad_spec_among_good_ones_is_refused_before_any_policy_runs(
    command: str, bad: str, message: str, generated: Dataset, tmp_path: Path,
    never_evaluated: list[str], capsys: Any,
) -> None:  # fmt: skip
    extra = ["--out", str(tmp_path / "report")] if command == "report" else []
    code = run(command, "--policies", "recorded", "operator", bad, "--data",
               str(generated.path), "--period", "train", "--days", "2", *extra)  # fmt: skip
    assert code == cli.EXIT_INPUT == 2
    err = capsys.readouterr().err
    assert f"pumpsched: error: --policies: {message}" in err, err
    assert never_evaluated == []
    assert not (tmp_path / "report").exists()


@pytest.mark.parametrize("command", ["evaluate", "report"])
def test_a_window_longer_than_the_days_is_refused_up_front(
    command: str, generated: Dataset, tmp_path: Path, never_evaluated: list[str], capsys: Any
) -> None:
    extra = ["--out", str(tmp_path / "report")] if command == "report" else []
    code = run(command, "--policies", "recorded", "optimum:3d", "--data", str(generated.path),
               "--period", "train", "--days", "2", *extra)  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "--policies: policy 'optimum:3d': the multi-day optimum plans windows of 3 days " in err
    assert "the period has 2: evaluate at least 3 days" in err
    assert never_evaluated == []


@pytest.mark.parametrize(
    ("window", "days", "message"),
    [
        ("3", "2", "--multiday-optimum 3: the multi-day optimum plans windows of 3 days and "
         "the train period evaluated has 2 (--days)"),
        ("8", "2", "--multiday-optimum 8: horizon of 8 days: the multi-day optimum plans 1 to 7"),
        ("0", "2", "--multiday-optimum 0: horizon of 0 days"),
    ],
)  # fmt: skip
def test_a_bad_multiday_bound_is_refused_up_front(
    window: str, days: str, message: str, generated: Dataset, tmp_path: Path,
    never_evaluated: list[str], capsys: Any,
) -> None:  # fmt: skip
    code = run("report", "--policies", "recorded", "--data", str(generated.path), "--period",
               "train", "--days", days, "--multiday-optimum", window,
               "--out", str(tmp_path / "report"))  # fmt: skip
    assert code == 2
    assert message in capsys.readouterr().err
    assert never_evaluated == []
    assert not (tmp_path / "report").exists()


def test_the_help_names_the_multiday_specs_and_the_bound(capsys: Any) -> None:
    with pytest.raises(SystemExit):
        run("report", "--help")
    text = " ".join(capsys.readouterr().out.split())
    assert "optimum:Nd" in text and "optimum:multiday" in text and "--multiday-optimum H" in text


# ------------------------------------------------------------------ the service
@pytest.fixture
def api(tmp_path: Path, train_set: Dataset) -> Iterator[Any]:
    settings = settings_for(tmp_path, f"sqlite:///{tmp_path / 'api.db'}")
    engine = make_engine(settings.database_url)
    upgrade(engine)
    engine.dispose()
    with api_for(settings) as client:
        client.dataset_id = add_dataset(settings, train_set, "spring")
        yield client


def reports_in(api: Any) -> int:
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine)() as session:
        total = session.scalar(select(func.count()).select_from(Report))
    engine.dispose()
    return int(total or 0)


def test_the_api_validates_the_multiday_bound_at_submission(api: Any) -> None:
    base = {"dataset_id": api.dataset_id, "policies": ["recorded"]}
    cases = [
        ({"multiday_optimum": 8}, "less than or equal to 7"),
        ({"multiday_optimum": 0}, "greater than or equal to 1"),
        ({"multiday_optimum": "2"}, "valid integer"),
        ({"multiday_optimum": 3, "days": 2}, "multiday_optimum 3: the multi-day optimum plans "
         "windows of 3 days and the report evaluates 2 days of the eval period"),
    ]  # fmt: skip
    for change, message in cases:
        answer = api.post("/v1/reports", json={**base, **change})
        assert answer.status_code == 422, answer.text
        (error,) = answer.json()["detail"]
        assert tuple(error["loc"]) == ("body", "multiday_optimum"), error
        assert message in error["msg"], error
    assert reports_in(api) == 0
    assert not (api.settings.data_dir / "reports").exists()


def test_a_report_job_with_the_multiday_bound(api: Any) -> None:
    request = {"dataset_id": api.dataset_id, "policies": ["recorded"], "days": 2,
               "optimum": False, "multiday_optimum": 2}  # fmt: skip
    created = api.post("/v1/reports", json=request)
    assert created.status_code == 202, created.text
    assert created.json()["progress"]["steps"] == 2
    assert Worker(api.settings, worker_id="w-multiday").run(exit_when_idle=True) == 1
    done = api.get(f"/v1/reports/{created.json()['id']}").json()
    assert done["state"] == "succeeded", done["log"]
    assert done["progress"]["step"] == 2
    result = done["result"]
    bound = result["multiday_optimum"]
    recorded = result["policies"]["recorded"]
    assert bound["policy"] == "optimum:2d" and "optimum" not in result
    assert recorded["gap_to_multiday_optimum_pp"] == pytest.approx(
        recorded["energy_vs_recorded_pct"] - bound["energy_vs_recorded_pct"]
    )
    assert MULTIDAY_COLUMN in api.get(f"/v1/reports/{created.json()['id']}/html").text
