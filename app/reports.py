"""Comparison reports: policies against the real-world operation and the optimum.

:func:`write_report` takes evaluations (:func:`policies.evaluation.evaluate`) of any
policies over one period, with their provenance, and writes into a new directory

``report.json``
    every total of every policy with its ``safe`` flag (:func:`is_safe`: no day broke the
    tank's limits), the gap to the optimum, with a multi-day optimum (``optimum:Nd``) the
    gap to it in percentage points of the record (``gap_to_multiday_optimum_pp``: the
    policy's energy vs the record minus the multi-day optimum's, both stored-water
    corrected), the per-algorithm table (mean ± std over
    seeds), the best learned policy unshielded and the best behind the shield (each by
    :func:`best_policy`), the best policy's action shares and the paper's Tables 2 and 3;
``report.html``
    one self-contained page (charts embedded, nothing fetched) with those tables;
``charts/*.png``
    daily energy per policy vs the real world, action shares (the paper's Table 3), tank
    level by time of day (median and P5–P95 band), energy vs optimum, violations.

The directory is built beside its destination and renamed into place, so a report is
either complete or absent.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import shutil
import statistics
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt
import numpy as np

from policies.catalog import SHIELD_PREFIX
from policies.evaluation import Evaluation, is_safe
from simulator.errors import InputError
from simulator.files import json_safe

__all__ = [
    "CHARTS",
    "PAPER_ENERGY_VS_REAL_PCT",
    "PAPER_SHARES_PCT",
    "PolicyResult",
    "report_summary",
    "write_report",
]

#: The paper's Table 2: electricity vs real-world operation, mean ± std over 5 models (%),
#: by (algorithm, reward) (docs/training.md).
PAPER_ENERGY_VS_REAL_PCT: dict[tuple[str, str], tuple[float, float]] = {
    ("rem", "pi1"): (-1.11, 9.78),
    ("rem", "pi2"): (4.08, 7.93),
    ("simil-rem", "pi1"): (-4.05, 1.97),
    ("simil-rem", "pi2"): (-3.33, 5.77),
    ("bcq", "pi1"): (-3.54, 2.71),
    ("bcq", "pi2"): (-1.40, 3.33),
}
#: The paper's Table 3: action shares NOP, NP1 … NP4 (%) of the real world and of the best
#: policy π1* of each algorithm.
PAPER_SHARES_PCT: dict[str, tuple[float, ...]] = {
    "real world": (30.5, 8.3, 43.4, 8.3, 9.5),
    "simil-rem π1*": (17.1, 0.2, 28.5, 5.3, 49.0),
    "bcq π1*": (22.9, 17.8, 8.1, 51.1, 0.1),
    "rem π1*": (11.4, 4.9, 0.9, 82.8, 0.0),
}
#: Chart file names (without ``.png``) in the order of the page.
CHARTS = (
    "daily_energy",
    "action_shares",
    "level_by_time_of_day",
    "energy_vs_optimum",
    "violations",
)


@dataclass(frozen=True)
class PolicyResult:
    """One policy's evaluation with where it came from.

    ``algo``, ``reward`` and ``seed`` come from a learner artifact (None for the record,
    the optimum or a rule); ``source`` names the artifact path or the built-in policy.
    """

    evaluation: Evaluation
    source: str
    algo: str | None = None
    reward: str | None = None
    seed: int | None = None

    @property
    def name(self) -> str:
        """The evaluation's policy name."""
        return self.evaluation.name


def _mean_std(values: Sequence[float]) -> dict[str, float | int]:
    return {
        "mean": float(statistics.fmean(values)),
        "std": float(statistics.stdev(values)) if len(values) > 1 else 0.0,
        "n": len(values),
    }


def report_summary(
    results: Sequence[PolicyResult],
    optimum: Evaluation | None = None,
    multiday_optimum: Evaluation | None = None,
) -> dict[str, Any]:
    """The numbers of the report (JSON data): see the module docstring.

    ``optimum`` is the per-day optimum (:func:`policies.catalog.evaluate_optimum`), the
    bound of a policy that plans each day on its own; ``multiday_optimum`` the multi-day
    one (:func:`policies.catalog.evaluate_optimum_windows`), the bound of plans that cross
    midnight. Its per-day energies shift water between the days of a window, so its gap
    is the period's: ``gap_to_multiday_optimum_pp`` = the policy's ``energy_vs_recorded_pct``
    − the multi-day optimum's (percentage points of the recorded energy).

    Raises
    ------
    InputError
        Without results, with two policies of one name, or with evaluations of different
        days (the comparison would not be like for like).
    """
    if not results:
        raise InputError("report: give at least one policy")
    names = [r.name for r in results]
    if len(set(names)) != len(names):
        raise InputError(f"report: policy names must be distinct, got {names}")
    dates = results[0].evaluation.days["date"].tolist()
    bounds = [PolicyResult(b, "bound") for b in (optimum, multiday_optimum) if b is not None]
    for r in [*results[1:], *bounds]:
        if r.evaluation.days["date"].tolist() != dates:
            raise InputError(f"report: {r.name!r} was evaluated on other days than {names[0]!r}")
    multiday = None if multiday_optimum is None else multiday_optimum.totals()
    policies: dict[str, Any] = {}
    for r in results:
        totals = r.evaluation.totals()
        entry: dict[str, Any] = {
            "source": r.source,
            "algo": r.algo,
            "reward": r.reward,
            "seed": r.seed,
            **totals,
            "safe": is_safe(totals),
        }
        if optimum is not None:
            lowest = optimum.days["energy_kwh"].to_numpy()
            mine = r.evaluation.days["corrected_energy_kwh"].to_numpy()
            gap = 100.0 * (mine - lowest) / lowest
            entry["gap_to_optimum_pct"] = float(100.0 * (mine.sum() - lowest.sum()) / lowest.sum())
            entry["daily_gap_to_optimum_pct"] = {
                "median": float(np.median(gap)),
                "p5": float(np.percentile(gap, 5)),
                "p95": float(np.percentile(gap, 95)),
            }
        if multiday is not None:
            entry["gap_to_multiday_optimum_pp"] = float(
                totals["energy_vs_recorded_pct"] - multiday["energy_vs_recorded_pct"]
            )
        policies[r.name] = entry
    groups: dict[tuple[str, str], list[PolicyResult]] = {}
    for r in results:
        if r.algo is not None and r.reward is not None:
            groups.setdefault((r.algo, r.reward), []).append(r)
    table_2 = []
    for (algo, reward), members in sorted(groups.items()):
        pct = [policies[m.name]["energy_vs_recorded_pct"] for m in members]
        row: dict[str, Any] = {
            "algo": algo,
            "reward": reward,
            "energy_vs_real_world_pct": _mean_std(pct),
            "violating_days": _mean_std([policies[m.name]["violating_days"] for m in members]),
            "paper_pct": PAPER_ENERGY_VS_REAL_PCT.get((algo, reward)),
        }
        if optimum is not None:
            row["gap_to_optimum_pct"] = _mean_std(
                [policies[m.name]["gap_to_optimum_pct"] for m in members]
            )
        if multiday is not None:
            row["gap_to_multiday_optimum_pp"] = _mean_std(
                [policies[m.name]["gap_to_multiday_optimum_pp"] for m in members]
            )
        table_2.append(row)
    learned = [r for r in results if r.algo is not None]
    best = best_policy({r.name: policies[r.name] for r in learned})
    bare = [r for r in learned if not r.name.startswith(SHIELD_PREFIX)]
    behind = [r for r in learned if r.name.startswith(SHIELD_PREFIX)]
    summary: dict[str, Any] = {
        "period": results[0].evaluation.split,
        "days": len(dates),
        "first_day": dates[0],
        "last_day": dates[-1],
        "policies": policies,
        "table_2_energy_vs_real_world": table_2,
        "best_unshielded": best_policy({r.name: policies[r.name] for r in bare}),
        "best_behind_the_shield": best_policy({r.name: policies[r.name] for r in behind}),
        "table_3_action_shares_pct": {
            "best_policy": best,
            "ours": {
                name: policies[name]["action_shares_pct"]
                for name in ([] if best is None else [best])
                + [r.name for r in results if r.algo is None]
            },
            "paper": {k: list(v) for k, v in PAPER_SHARES_PCT.items()},
        },
    }
    if optimum is not None:
        summary["optimum"] = optimum.totals()
    if multiday is not None:
        summary["multiday_optimum"] = multiday
    return summary


# ---------------------------------------------------------------------- charts
def _save(fig: Any, path: Path) -> None:  # noqa: ANN401 - a matplotlib Figure
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _charts(
    results: Sequence[PolicyResult],
    optimum: Evaluation | None,
    summary: Mapping[str, Any],
    folder: Path,
    multiday_optimum: Evaluation | None = None,
) -> None:
    bounds = [b for b in (optimum, multiday_optimum) if b is not None]
    evaluations = [r.evaluation for r in results] + bounds
    fig, ax = plt.subplots(figsize=(9, 3.6))
    first = results[0].evaluation.days
    x = np.arange(len(first))
    ax.plot(x, first["recorded_energy_kwh"], color="black", lw=1.6, label="real world")
    for ev in evaluations:
        ax.plot(x, ev.days["corrected_energy_kwh"], lw=0.9, label=ev.name)
    ax.set_xlabel(f"day of the period (from {first['date'].iloc[0]})")
    ax.set_ylabel("energy, stored-water corrected (kWh/day)")
    ax.legend(fontsize=7, ncol=3)
    _save(fig, folder / "daily_energy.png")

    fig, ax = plt.subplots(figsize=(9, 3.6))
    actions = list(evaluations[0].totals()["action_shares_pct"])
    rows = {ev.name: ev.totals()["action_shares_pct"] for ev in evaluations}
    rows["paper: real world"] = dict(zip(actions, PAPER_SHARES_PCT["real world"], strict=True))
    width = 0.8 / len(rows)
    for i, (name, shares) in enumerate(rows.items()):
        ax.bar(np.arange(len(actions)) + i * width, [shares[a] for a in actions], width, label=name)
    ax.set_xticks(np.arange(len(actions)) + 0.4 - width / 2, actions)
    ax.set_ylabel("share of the minutes (%)")
    ax.legend(fontsize=7, ncol=3)
    _save(fig, folder / "action_shares.png")

    fig, ax = plt.subplots(figsize=(9, 3.6))
    for ev in evaluations:
        levels = ev.levels_m
        if levels.size == 0:
            continue
        hours = np.arange(levels.shape[1]) * 24.0 / levels.shape[1]
        (line,) = ax.plot(hours, np.median(levels, axis=0), lw=1.0, label=ev.name)
        low, high = np.percentile(levels, [5, 95], axis=0)
        ax.fill_between(hours, low, high, color=line.get_color(), alpha=0.15)
    ax.axhline(3.0, color="red", lw=0.8, ls="--", label="safety level 3 m")
    ax.set_xlabel("time of day (h)")
    ax.set_ylabel("tank level (m): median, P5–P95")
    ax.legend(fontsize=7, ncol=3)
    _save(fig, folder / "level_by_time_of_day.png")

    fig, ax = plt.subplots(figsize=(9, 3.2))
    names = list(summary["policies"])
    if optimum is not None:
        gaps = [summary["policies"][n]["gap_to_optimum_pct"] for n in names]
        ax.bar(names, gaps, color="tab:blue")
        ax.set_ylabel("energy above the optimum (%)")
    else:
        ax.text(0.5, 0.5, "no optimum in this report", ha="center", transform=ax.transAxes)
    ax.tick_params(axis="x", labelsize=7, rotation=20)
    _save(fig, folder / "energy_vs_optimum.png")

    fig, ax = plt.subplots(figsize=(9, 3.2))
    below = [summary["policies"][n]["minutes_below_safety"] for n in names]
    overflow = [summary["policies"][n]["minutes_overflow"] for n in names]
    ax.bar(np.arange(len(names)) - 0.2, below, 0.4, label="minutes below 3 m")
    ax.bar(np.arange(len(names)) + 0.2, overflow, 0.4, label="overflow minutes")
    ax.set_xticks(np.arange(len(names)), names, fontsize=7, rotation=20)
    ax.set_ylabel("minutes over the period")
    ax.legend(fontsize=7)
    _save(fig, folder / "violations.png")


# ---------------------------------------------------------------------- the page
def _fmt(value: object, digits: int = 2) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:,.{digits}f}"
    return html.escape(str(value))


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _pm(stats: Mapping[str, float] | None) -> str:
    if not stats:
        return "—"
    return f"{stats['mean']:+.2f} ± {stats['std']:.2f} % (n = {stats.get('n', 5)})"


def _page(summary: Mapping[str, Any], folder: Path, title: str) -> str:
    policies = summary["policies"]
    has_gap = "optimum" in summary
    multiday = summary.get("multiday_optimum")
    has_multiday = multiday is not None
    has_cost = any("corrected_cost_eur" in p for p in policies.values())
    overview = _table(
        [
            "policy",
            "source",
            "limits",
            "energy kWh (corrected)",
            *(["cost € (corrected)"] if has_cost else []),
            "vs real world %",
            "raw vs real world %",
            "kWh/m³",
            *(["gap to optimum %"] if has_gap else []),
            *(["gap to the multi-day optimum (pp)"] if has_multiday else []),
            "violating days",
            "min below 3 m",
            "overflow min",
            "quality missed days",
            "starts/day",
            "switches/day",
        ],
        [
            [
                name,
                p["source"],
                "kept" if p["safe"] else "UNSAFE: broken",
                p["corrected_energy_kwh"],
                *([p.get("corrected_cost_eur")] if has_cost else []),
                p["energy_vs_recorded_pct"],
                p["raw_energy_vs_recorded_pct"],
                p["kwh_per_m3"],
                *([p["gap_to_optimum_pct"]] if has_gap else []),
                *([p["gap_to_multiday_optimum_pp"]] if has_multiday else []),
                p["violating_days"],
                p["minutes_below_safety"],
                p["minutes_overflow"],
                p["quality_missed_days"],
                p["pump_starts_per_day"],
                p["switches_per_day"],
            ]
            for name, p in policies.items()
        ],
    )
    table_2 = _table(
        ["algorithm", "reward", "ours: energy vs real world", "paper (Table 2)"],
        [
            [
                row["algo"],
                row["reward"],
                _pm(row["energy_vs_real_world_pct"]),
                "—"
                if row["paper_pct"] is None
                else f"{row['paper_pct'][0]:+.2f} ± {row['paper_pct'][1]:.2f} %",
            ]
            for row in summary["table_2_energy_vs_real_world"]
        ],
    )
    shares = summary["table_3_action_shares_pct"]
    table_3 = _table(
        ["", "NOP", "NP1", "NP2", "NP3", "NP4"],
        [[f"ours: {n}", *s.values()] for n, s in shares["ours"].items()]
        + [[f"paper: {n}", *s] for n, s in shares["paper"].items()],
    )
    charts = "".join(
        f'<figure><img alt="{name}" src="data:image/png;base64,'
        f'{base64.b64encode((folder / f"{name}.png").read_bytes()).decode()}">'
        f"<figcaption>{html.escape(name.replace('_', ' '))}</figcaption></figure>"
        for name in CHARTS
    )
    period = f"{summary['period']} period, {summary['days']} days"
    bound = (
        ""
        if multiday is None
        else f"""<p>The multi-day optimum {html.escape(str(multiday["policy"]))} (the bound of
plans that cross midnight): {_fmt(multiday["corrected_energy_kwh"])} kWh corrected,
{_fmt(multiday["energy_vs_recorded_pct"])} % vs real world; a policy's gap to it is its
"vs real world %" minus that (percentage points).</p>"""
    )
    span = f"{summary['first_day']} – {summary['last_day']}"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }}
th, td {{ border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }}
th:first-child, td:first-child {{ text-align: left; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{html.escape(period)} ({html.escape(span)}). Energy is corrected for the water left in
the tank at the end of each day (priced at the cheapest pump's kWh/m³); "vs real world"
compares it with the recorded operation of the same days.</p>
<h2>Policies</h2>{overview}{bound}
<h2>Energy vs real world by algorithm (the paper's Table 2)</h2>{table_2}
<h2>Action shares (the paper's Table 3)</h2>
<p>Best learned policy unshielded: {_fmt(summary["best_unshielded"])}; best behind the
safety shield: {_fmt(summary["best_behind_the_shield"])} (fewest days that break a limit,
then least energy; the table's policy: {_fmt(shares["best_policy"])}).</p>{table_3}
<h2>Charts</h2>{charts}
</body></html>
"""


def best_policy(figures: Mapping[str, Mapping[str, Any]]) -> str | None:
    """The best of the learned policies ``figures`` (name → its evaluation figures): the
    fewest days that break a limit (none, where any keeps them all), then the least
    energy against the record. A policy that saves by emptying the tank is never the best
    while another breaks fewer limits. None for no policy."""
    return min(
        figures,
        key=lambda name: (figures[name]["violating_days"], figures[name]["energy_vs_recorded_pct"]),
        default=None,
    )


def check_report_directory(out_dir: str | Path, overwrite: bool = False) -> Path:
    """``out_dir`` as a place a report may be written (absent, empty, or replaced with
    ``overwrite``), else :class:`InputError`; checked before the evaluations, too."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise InputError(f"--out {out} is not empty (use --overwrite, or another directory)")
    return out


def write_report(
    results: Sequence[PolicyResult],
    out_dir: str | Path,
    optimum: Evaluation | None = None,
    title: str = "pumpsched comparison report",
    overwrite: bool = False,
    multiday_optimum: Evaluation | None = None,
) -> dict[str, Any]:
    """Write the report of ``results`` (and the per-day and multi-day optimum, the bounds
    of :func:`report_summary`) into ``out_dir``; returns its summary.

    Raises
    ------
    InputError
        If ``out_dir`` exists and is not empty (unless ``overwrite``), or on the problems
        :func:`report_summary` names. Nothing is left behind on error.
    """
    out = check_report_directory(out_dir, overwrite)
    summary = report_summary(results, optimum, multiday_optimum)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    staging.chmod(0o755)  # mkdtemp makes it private; a report is for reading
    try:
        charts = staging / "charts"
        charts.mkdir()
        _charts(results, optimum, summary, charts, multiday_optimum)
        text = json.dumps(json_safe(summary), indent=2, allow_nan=False, default=str)
        (staging / "report.json").write_text(text + "\n")
        (staging / "report.html").write_text(_page(summary, charts, title))
        if out.exists():
            shutil.rmtree(out)
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return summary
