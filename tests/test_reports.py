"""Comparison reports: the numbers, the tables beside the paper's, the charts and the page,
written all or nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.reports import CHARTS, PAPER_ENERGY_VS_REAL_PCT, PolicyResult, write_report
from policies.evaluation import RECORDED, EvalConfig, evaluate
from policies.learners import make_learner
from simulator.errors import InputError

TRAIN = EvalConfig(split="train")
DAYS = [0, 1]
SMALL = {"lstm_hidden": 8, "hidden": (8,)}


@pytest.fixture(scope="module")
def results(generated):
    recorded = PolicyResult(evaluate(RECORDED, generated, TRAIN, days=DAYS), "recorded")
    learned = [
        PolicyResult(
            evaluate(
                make_learner("rem", seed=s, network=SMALL).act,
                generated,
                TRAIN,
                days=DAYS,
                name=f"rem-pi1-s{s}",
            ),
            f"runs/rem-{s}/policy.pt",
            algo="rem",
            reward="pi1",
            seed=s,
        )
        for s in (0, 1)
    ]
    return [recorded, *learned]


def test_report_numbers_tables_and_files(results, tmp_path):
    optimum = results[0].evaluation  # stands in for the optimum: the gaps are then known
    summary = write_report(results, tmp_path / "report", optimum=optimum)
    out = tmp_path / "report"
    stored = json.loads((out / "report.json").read_text())
    assert stored["days"] == 2 and set(stored["policies"]) == {r.name for r in results}
    for r in results:
        totals = r.evaluation.totals()
        entry = stored["policies"][r.name]
        assert entry["corrected_energy_kwh"] == pytest.approx(totals["corrected_energy_kwh"])
        mine = r.evaluation.days["corrected_energy_kwh"].sum()
        best = optimum.days["energy_kwh"].sum()
        assert entry["gap_to_optimum_pct"] == pytest.approx(100 * (mine - best) / best)
    (row,) = stored["table_2_energy_vs_real_world"]
    pct = [stored["policies"][f"rem-pi1-s{s}"]["energy_vs_recorded_pct"] for s in (0, 1)]
    assert row["energy_vs_real_world_pct"]["mean"] == pytest.approx(np.mean(pct))
    assert row["energy_vs_real_world_pct"]["std"] == pytest.approx(np.std(pct, ddof=1))
    assert row["paper_pct"] == list(PAPER_ENERGY_VS_REAL_PCT["rem", "pi1"])
    shares = stored["table_3_action_shares_pct"]
    assert shares["best_policy"] in {"rem-pi1-s0", "rem-pi1-s1"}
    assert "recorded" in shares["ours"] and shares["paper"]["real world"][2] == 43.4
    assert summary["policies"].keys() == stored["policies"].keys()
    for name in CHARTS:
        png = (out / "charts" / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2_000
    page = (out / "report.html").read_text()
    for r in results:
        assert r.name in page
    assert page.count("data:image/png;base64,") == len(CHARTS)
    assert "http://" not in page and "https://" not in page  # nothing fetched
    assert "−1.11" in page or "-1.11" in page  # the paper's REM Π1 figure beside ours


def test_bad_reports_are_refused_and_leave_nothing(results, tmp_path, generated):
    out = tmp_path / "r"
    with pytest.raises(InputError, match="at least one"):
        write_report([], out)
    with pytest.raises(InputError, match="distinct"):
        write_report([results[0], results[0]], out)
    other = evaluate(RECORDED, generated, TRAIN, days=[3, 4], name="other")
    with pytest.raises(InputError, match="other days"):
        write_report([results[0], PolicyResult(other, "recorded")], out)
    assert list(tmp_path.iterdir()) == []  # no staging directory left behind
    write_report(results[:1], out)
    with pytest.raises(InputError, match="not empty"):
        write_report(results[:1], out)
    write_report(results[:2], out, overwrite=True)
    assert "rem-pi1-s0" in (out / "report.html").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_the_best_policy_breaks_the_fewest_limits_then_uses_the_least_energy():
    from app.reports import best_policy

    def figures(violating, energy):
        return {"violating_days": violating, "energy_vs_recorded_pct": energy}

    never_pumps = figures(366, -59.97)
    assert best_policy({"a": never_pumps, "b": figures(5, 8.8), "c": figures(14, 9.1)}) == "b"
    assert best_policy({"a": never_pumps, "b": figures(0, 2.0), "c": figures(0, -1.5)}) == "c"
    assert best_policy({}) is None


def test_unsafe_policies_are_flagged_and_the_best_is_given_per_shielding(
    generated, tmp_path, capsys
):
    from app.cli.evaluate import warn_unsafe

    def never_pumps(obs):
        return np.zeros(len(obs), dtype=np.int64)

    drained = evaluate(never_pumps, generated, TRAIN, days=DAYS, name="rem-energy-s0")
    shielded = evaluate(RECORDED, generated, TRAIN, days=DAYS, name="shield:rem-energy-s0")
    results = [
        PolicyResult(evaluate(RECORDED, generated, TRAIN, days=DAYS), "recorded"),
        PolicyResult(drained, "a.pt", algo="rem", reward="energy", seed=0),
        PolicyResult(shielded, "shield:a.pt", algo="rem", reward="energy", seed=0),
    ]
    summary = write_report(results, tmp_path / "report")
    policies = summary["policies"]
    assert policies["rem-energy-s0"]["violating_days"] == 2
    assert policies["rem-energy-s0"]["safe"] is False
    assert policies["shield:rem-energy-s0"]["safe"] is True and policies["recorded"]["safe"]
    assert summary["best_unshielded"] == "rem-energy-s0"
    assert summary["best_behind_the_shield"] == "shield:rem-energy-s0"
    page = (tmp_path / "report" / "report.html").read_text()
    assert "UNSAFE: broken" in page
    assert "Best learned policy unshielded: rem-energy-s0" in page
    warn_unsafe([policies[r.name] for r in results])
    err = capsys.readouterr().err
    assert "warning: rem-energy-s0 used -100.00 % raw energy against the record" in err
    assert "warning: rem-energy-s0 is unsafe: it broke the tank's limits on 2 days" in err
    assert "warning: recorded" not in err and "warning: shield:" not in err


def test_report_refuses_a_full_folder_before_evaluating(generated, tmp_path, monkeypatch, capsys):
    import app.cli as cli
    import policies.catalog

    def never(*args, **kwargs):
        raise AssertionError("evaluated although --out was refused")

    monkeypatch.setattr(policies.catalog, "evaluate_spec", never)
    (tmp_path / "old.txt").write_text("keep")
    code = cli.main(["report", "--policies", "recorded", "--data", str(generated.path),
                     "--period", "train", "--out", str(tmp_path)])  # fmt: skip
    assert code == cli.EXIT_INPUT
    assert "is not empty (use --overwrite" in capsys.readouterr().err
    assert (tmp_path / "old.txt").read_text() == "keep"
