"""The sweep commands: ``pumpsched study sampling`` and ``pumpsched experiment paper``.

``study sampling`` (issue 6) trains one value-based learner (``--algo rem|bcq|ddqn``)
with every replay strategy × ``--seeds`` seeds, evaluates each policy on the evaluation
year (or its first ``--eval-days`` days) and writes into ``--out``

``study.json``
    the per-strategy table (energy vs the operators % — stored-water corrected — mean ±
    std over seeds, violating days, quality-missed days, final mean \\|Q\\|, wall time), the
    winner and every run's result;
``study.md``
    the table in Markdown and the winner;
``learning_curves.png``
    loss and mean Q against the update step, mean over seeds, one line per strategy.

The winner is the strategy of lowest mean corrected energy among those none of whose
runs broke a limit (a violating day); if every strategy has violations, the one with the
fewest violating days on average (ties: lower energy).

``experiment paper`` (issue 7, item 5) trains the SIMIL paper's grid — REM, BCQ and
SIMIL + REM under Π1 and Π2, ``--seeds`` seeds each — plus SIMIL + REM Π1 for every ρ of
``--rhos`` other than 1 (ρ = 1 is the main grid's), evaluates all of them, the recorded
operation and (unless ``--no-optimum``) the perfect-foresight optimum on the same days,
and writes ``report/`` (:func:`app.reports.write_report`: Table 2 mean ± std beside the
paper's, the best policy's action shares, the gap to the optimum), ``experiment.json``
(the tables and the ρ sensitivity) and ``experiment.md``.

Both keep every run in ``--out``/``runs/NAME`` (and the baselines in ``baselines/``):
run the same command again and finished runs are read back, killed ones resume from their
checkpoint (:mod:`app.sweeps`). They run on local worker processes (``--workers``) or as
Ray tasks (``--ray ADDRESS``; ``--ray local`` starts Ray on this machine).

This module imports no torch, Ray or matplotlib at import time (the command line must
start fast): the handlers do.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from simulator.errors import InputError
from simulator.files import write_atomically

if TYPE_CHECKING:
    from app.sweeps import Run, TaskResult
    from policies.training import TrainConfig

__all__ = [
    "LEARNING_CURVES",
    "OBJECTIVE_ALGOS",
    "PAPER_ALGOS",
    "PAPER_REWARDS",
    "SAMPLING_ALGOS",
    "add_experiment_commands",
    "default_strategies",
    "experiment_markdown",
    "mean_curve",
    "mean_std",
    "objective_markdown",
    "objective_runs",
    "objective_table",
    "paper_runs",
    "rho_table",
    "sampling_markdown",
    "sampling_runs",
    "sampling_table",
    "sampling_winner",
    "value_checks",
    "winner_line",
]

#: Learners the sampling study compares strategies with.
SAMPLING_ALGOS: tuple[str, ...] = ("rem", "bcq", "ddqn")
#: The paper's algorithms and rewards (docs/training.md).
PAPER_ALGOS: tuple[str, ...] = ("rem", "bcq", "simil-rem")
PAPER_REWARDS: tuple[str, ...] = ("pi1", "pi2")
#: ρ of the paper's main grid.
MAIN_RHO = 1.0
LEARNING_CURVES = "learning_curves.png"
STUDY_JSON, STUDY_MD = "study.json", "study.md"
EXPERIMENT_JSON, EXPERIMENT_MD = "experiment.json", "experiment.md"
REPORT_DIR = "report"
#: Where the grid's SIMIL + REM runs share the k-NN policy's collected transitions.
CACHE_DIR = "cache"


# ---------------------------------------------------------------------- aggregates
def mean_std(values: Iterable[float | int | None]) -> dict[str, Any]:
    """Mean, sample standard deviation (0 for one value) and count of the known values
    (None — a NaN in the results — is left out); mean and std None without any."""
    known = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not known:
        return {"mean": None, "std": None, "n": 0}
    std = statistics.stdev(known) if len(known) > 1 else 0.0
    return {"mean": statistics.fmean(known), "std": std, "n": len(known)}


def _count(n: int, noun: str) -> str:
    """``1 seed``, ``5 seeds``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _pm(stats: Mapping[str, Any], digits: int = 2, signed: bool = False) -> str:
    """``mean ± std`` of :func:`mean_std`, or — without values."""
    if stats.get("mean") is None:
        return "—"
    sign = "+" if signed else ""
    return f"{stats['mean']:{sign}.{digits}f} ± {stats['std']:.{digits}f}"


def _wall_seconds(result: Mapping[str, Any]) -> float | None:
    trained = result.get("training", {}).get("seconds")
    evaluated = result.get("eval_seconds")
    if trained is None or evaluated is None:
        return None
    return float(trained) + float(evaluated)


def sampling_table(results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per strategy (``labels.strategy``, in order of appearance) over its seeds.

    Columns: ``energy_vs_recorded_pct`` (corrected) and ``raw_energy_vs_recorded_pct``,
    ``violating_days``, ``quality_missed_days``, ``q_abs_mean`` (the final mean \\|Q\\|) and
    ``wall_seconds`` (training + evaluation per run), each :func:`mean_std`; ``seeds``,
    ``runs`` and ``violating_runs`` (runs with at least one violating day).
    """
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault(str(r["labels"]["strategy"]), []).append(r)
    table = []
    for strategy, members in groups.items():
        totals = [m["evaluation"] for m in members]
        table.append(
            {
                "strategy": strategy,
                "runs": [m["name"] for m in members],
                "seeds": [m["seed"] for m in members],
                "energy_vs_recorded_pct": mean_std(t["energy_vs_recorded_pct"] for t in totals),
                "raw_energy_vs_recorded_pct": mean_std(
                    t["raw_energy_vs_recorded_pct"] for t in totals
                ),
                "violating_days": mean_std(t["violating_days"] for t in totals),
                "violating_runs": sum(int(t["violating_days"]) > 0 for t in totals),
                "quality_missed_days": mean_std(t["quality_missed_days"] for t in totals),
                "q_abs_mean": mean_std(m["q_abs_mean"] for m in members),
                "wall_seconds": mean_std(_wall_seconds(m) for m in members),
            }
        )
    return table


def _rank_key(row: Mapping[str, Any]) -> tuple[float, ...]:
    energy = row["energy_vs_recorded_pct"]["mean"]
    energy = math.inf if energy is None else float(energy)
    if row["violating_runs"] == 0:
        return (0.0, energy)
    return (1.0, float(row["violating_days"]["mean"]), energy)


def sampling_winner(table: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The winning strategy of :func:`sampling_table`, the rule that chose it and margins.

    Lowest mean corrected energy vs the operators among the strategies without any
    violating day in any run; if there is none, fewest violating days (mean over seeds),
    ties broken by energy; ``tied_with`` lists the strategies that equal the winner on both
    (then the order of the table decided). ``margin_vs_runner_up_pp`` and
    ``margin_vs_uniform_pp``: how many percentage points of energy the winner is below the
    next strategy of the ranking and below ``uniform`` (positive: the winner uses less).
    """
    if not table:
        return None
    ranked = sorted(table, key=_rank_key)
    best = ranked[0]
    energy = best["energy_vs_recorded_pct"]["mean"]

    def margin(other: Mapping[str, Any] | None) -> float | None:
        if other is None or other is best:
            return None
        theirs = other["energy_vs_recorded_pct"]["mean"]
        return None if theirs is None or energy is None else float(theirs) - float(energy)

    uniform = next((row for row in table if row["strategy"] == "uniform"), None)
    runner_up = ranked[1] if len(ranked) > 1 else None
    tied = [row["strategy"] for row in ranked[1:] if _rank_key(row) == _rank_key(best)]
    return {
        "strategy": best["strategy"],
        "rule": "lowest energy without violations"
        if best["violating_runs"] == 0
        else "fewest violating days (every strategy has violations)",
        "energy_vs_recorded_pct": energy,
        "violating_days": best["violating_days"]["mean"],
        "ranking": [row["strategy"] for row in ranked],
        "tied_with": tied,
        "runner_up": None if runner_up is None else runner_up["strategy"],
        "margin_vs_runner_up_pp": margin(runner_up),
        "margin_vs_uniform_pp": margin(uniform),
    }


def winner_line(winner: Mapping[str, Any] | None) -> str:
    """The sentence that names the winner of :func:`sampling_winner`, its rule and margins."""
    if winner is None:
        return "No winner (no runs)."
    text = (
        f"Winner: **{winner['strategy']}** ({winner['rule']}): "
        f"{winner['energy_vs_recorded_pct']:+.2f} % energy vs the operators"
    )
    if winner["margin_vs_runner_up_pp"] is not None and not winner["tied_with"]:
        text += f", {winner['margin_vs_runner_up_pp']:.2f} pp below {winner['runner_up']}"
    if winner["margin_vs_uniform_pp"] is not None:
        text += f", {winner['margin_vs_uniform_pp']:.2f} pp below uniform"
    if winner["tied_with"]:
        text += (
            f"; tied with {', '.join(winner['tied_with'])} (same violations and energy: "
            "these runs do not separate them)"
        )
    return text + "."


def _period(result: Mapping[str, Any]) -> str:
    days = result["evaluation"]["days"]
    key = result["key"]["eval"]
    return f"{_count(days, 'day')} of the {key['split']} split"


def sampling_markdown(study: Mapping[str, Any]) -> str:
    """``study.md``: the table and the winner."""
    header = (
        "| strategy | energy vs operator % | violating days | quality-missed days "
        "| final mean abs Q | wall time s |"
    )
    lines = [
        f"# Sampling study: {study['algo']}, {study['reward']}, "
        f"{_count(len(study['seeds']), 'seed')} × {study['steps']:,} updates",
        "",
        f"Evaluated on {study['period']} ({study['first_day']} … {study['last_day']}); "
        "energy corrected for the stored water, vs the recorded operation; mean ± std "
        "over seeds; wall time per run (training + evaluation).",
        "",
        header,
        "|---|---|---|---|---|---|",
    ]
    for row in study["table"]:
        lines.append(
            f"| {row['strategy']} | {_pm(row['energy_vs_recorded_pct'], 2, True)} "
            f"| {_pm(row['violating_days'], 1)} | {_pm(row['quality_missed_days'], 1)} "
            f"| {_pm(row['q_abs_mean'], 3)} | {_pm(row['wall_seconds'], 1)} |"
        )
    lines += ["", winner_line(study["winner"]), ""]
    return "\n".join(lines)


def mean_curve(
    curves: Sequence[Sequence[Mapping[str, float]]], key: str
) -> tuple[list[float], list[float]]:
    """Steps logged by every curve and the mean of ``key`` over the curves at each."""
    if not curves:
        return [], []
    by_step = [{p["step"]: p for p in c if key in p} for c in curves]
    steps = sorted(set.intersection(*(set(b) for b in by_step)))
    return steps, [statistics.fmean(b[s][key] for b in by_step) for s in steps]


def _plot_learning_curves(
    groups: Mapping[str, Sequence[Mapping[str, Any]]], path: Path, title: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for label, members in groups.items():
        curves = [m["learning_curve"] for m in members]
        for ax, key in zip(axes, ("loss", "q_mean"), strict=True):
            steps, values = mean_curve(curves, key)
            ax.plot(steps, values, lw=1.0, label=label)
    axes[0].set_ylabel("training loss (mean over seeds)")
    axes[1].set_ylabel("mean Q of the batch (mean over seeds)")
    for ax in axes:
        ax.set_xlabel("update step")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    write_atomically(path, lambda tmp: fig.savefig(tmp, format="png", dpi=90))
    plt.close(fig)


# ---------------------------------------------------------------------- input
def _positive(value: int, flag: str) -> int:
    if value < 1:
        raise InputError(f"{flag} {value}: give an integer >= 1")
    return value


def default_strategies() -> list[str]:
    """Every base strategy and its ``+is`` variant, aliases of one strategy once (``per``
    stands for ``td`` and ``prioritized+is``); no ``+last`` (for online data)."""
    from policies.replay.names import REPLAYS, canonical_name

    chosen: dict[str, str] = {}
    for name in REPLAYS:
        if not name.endswith("+last"):
            chosen.setdefault(canonical_name(name), name)
    return list(chosen.values())


def _strategies(text: str | None) -> list[str]:
    if text is None:
        return default_strategies()
    from policies.replay.names import REPLAYS, canonical_name

    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise InputError("--strategies: give at least one strategy")
    unknown = [n for n in names if n not in REPLAYS]
    if unknown:
        raise InputError(
            f"--strategies: unknown {', '.join(unknown)}; expected among {', '.join(REPLAYS)}"
        )
    seen: dict[str, str] = {}
    for name in names:
        same = seen.setdefault(canonical_name(name), name)
        if same != name or names.count(name) > 1:
            raise InputError(f"--strategies: {same} and {name} are the same strategy; give one")
    return names


def _rhos(text: str) -> list[float]:
    try:
        rhos = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise InputError(f"--rhos {text!r}: give comma-separated numbers >= 0") from None
    if not rhos or any(not math.isfinite(r) or r < 0 for r in rhos):
        raise InputError(f"--rhos {text!r}: give comma-separated numbers >= 0 (e.g. 0,1,5)")
    if len(set(rhos)) != len(rhos):
        raise InputError(f"--rhos {text!r}: give each ρ once")
    return rhos


def _base_config(steps: int, log_every: int | None, checkpoint_every: int | None) -> TrainConfig:
    """A run of ``steps`` updates, its log and checkpoint intervals, no evaluation of its own
    (the sweep evaluates)."""
    from policies.training import TrainConfig

    return TrainConfig(
        steps=steps,
        log_every=max(1, steps // 50) if log_every is None else log_every,
        checkpoint_every=max(1, min(10_000, steps // 10))
        if checkpoint_every is None
        else checkpoint_every,
        eval_every=0,
        eval_days=0,
    )


# ---------------------------------------------------------------------- grids
def sampling_runs(
    algo: str,
    reward: str,
    strategies: Sequence[str],
    seeds: int,
    steps: int,
    log_every: int | None = None,
    checkpoint_every: int | None = None,
) -> list[Run]:
    """The study's runs: ``STRATEGY-sSEED`` for every strategy × seed 0 … seeds − 1.

    Logs every ``steps // 50`` updates and checkpoints every ``steps // 10`` (at most
    10,000) unless told; the training job's own evaluation is off (the sweep evaluates).
    """
    from app.sweeps import Run

    if algo not in SAMPLING_ALGOS:
        raise InputError(f"--algo {algo!r}: expected one of {', '.join(SAMPLING_ALGOS)}")
    base = _base_config(steps, log_every, checkpoint_every)
    return [
        Run(
            f"{strategy}-s{seed}",
            replace(base, algo=algo, reward=reward, replay=strategy, seed=seed),
            {"strategy": strategy},
        )
        for strategy in strategies
        for seed in range(seeds)
    ]


def paper_runs(
    seeds: int,
    steps: int,
    rhos: Sequence[float] = (0.0, 1.0, 5.0),
    replay: str = "per",
    k: int | None = None,
    k_days: int = 28,
    subsample: int = 10,
    log_every: int | None = None,
    checkpoint_every: int | None = None,
    rho_seeds: int | None = None,
) -> list[Run]:
    """The paper's grid: ``ALGO-REWARD-sSEED`` for REM, BCQ, SIMIL + REM × Π1, Π2 × seeds
    (SIMIL with ρ = 1), then ``simil-rem-pi1-rhoR-sSEED`` for every other ρ of ``rhos`` and
    the first ``rho_seeds`` seeds (default: all of them).

    The SIMIL options (k, k_days, subsample, ρ) are set on the SIMIL runs only, so that
    changing them leaves the REM and BCQ runs valid for resumption.
    """
    from app.sweeps import Run

    base = replace(_base_config(steps, log_every, checkpoint_every), replay=replay)
    simil = replace(base, algo="simil-rem", k=k, k_days=k_days, subsample=subsample)
    runs = []
    for algo in PAPER_ALGOS:
        for reward in PAPER_REWARDS:
            for seed in range(seeds):
                config = replace(simil if algo == "simil-rem" else base, algo=algo, seed=seed,
                                 reward=reward, rho=MAIN_RHO)  # fmt: skip
                labels: dict[str, Any] = {"group": "main", "algo": algo, "reward": reward}
                runs.append(Run(f"{algo}-{reward}-s{seed}", config, labels))
    for rho in rhos:
        if rho == MAIN_RHO:
            continue
        for seed in range(seeds if rho_seeds is None else min(rho_seeds, seeds)):
            config = replace(simil, reward="pi1", seed=seed, rho=rho)
            labels = {"group": "rho", "algo": "simil-rem", "reward": "pi1", "rho": rho}
            runs.append(Run(f"simil-rem-pi1-rho{rho:g}-s{seed}", config, labels))
    return runs


#: The learners of the objective grid and its reward.
OBJECTIVE_ALGOS: tuple[str, ...] = ("rem", "bcq", "simil-rem")
OBJECTIVE_JSON, OBJECTIVE_MD = "objective.json", "objective.md"


def objective_runs(
    algos: Sequence[str],
    seeds: int,
    steps: int,
    reward: str = "energy",
    log_every: int | None = None,
    checkpoint_every: int | None = None,
    **settings: Any,  # noqa: ANN401 - TrainConfig fields of several types
) -> list[Run]:
    """The objective grid: ``ALGO-REWARD-sSEED`` for every algorithm × seed, with the
    training settings ``settings`` (fields of :class:`~policies.training.TrainConfig`:
    ``n_step``, ``target_tau`` … ; None keeps the objective defaults)."""
    from app.sweeps import Run
    from policies.training import DECISION_ALGORITHMS

    unknown = [a for a in algos if a not in DECISION_ALGORITHMS]
    if unknown or not algos:
        raise InputError(
            f"--algos {','.join(algos)!r}: expected names among {', '.join(DECISION_ALGORITHMS)}"
        )
    base = replace(_base_config(steps, log_every, checkpoint_every), reward=reward, **settings)
    return [
        Run(
            f"{algo}-{reward}-s{seed}",
            replace(base, algo=algo, seed=seed, rho=0.1 if algo == "simil-rem" else MAIN_RHO),
            {"group": "objective", "algo": algo, "reward": reward},
        )
        for algo in algos
        for seed in range(seeds)
    ]


def _figures(totals: Mapping[str, Any]) -> dict[str, Any]:
    """The columns of the objective table from an evaluation's totals."""
    return {
        "energy_vs_recorded_pct": totals["energy_vs_recorded_pct"],
        "corrected_energy_kwh": totals["corrected_energy_kwh"],
        "violating_days": totals["violating_days"],
        "minutes_below_safety": totals["minutes_below_safety"],
        "minutes_overflow": totals["minutes_overflow"],
        "quality_missed_days": totals["quality_missed_days"],
        "pump_starts_per_day": totals["pump_starts_per_day"],
    }


def objective_table(
    results: Sequence[Mapping[str, Any]], baselines: Mapping[str, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One row per algorithm (mean ± std over seeds, worst seed's limits) unshielded and
    shielded, then one per baseline."""
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault(str(r["algo"]), []).append(r)
    rows: list[dict[str, Any]] = []
    for algo, runs in groups.items():
        for shielded in (False, True):
            evaluated = [
                (r["shielded"]["evaluation"] if shielded else r["evaluation"])
                for r in runs
                if not shielded or r.get("shielded")
            ]
            if not evaluated:
                continue
            figures = [_figures(t) for t in evaluated]
            energy = mean_std(f["energy_vs_recorded_pct"] for f in figures)
            checks = [r.get("value_check") or {} for r in runs]
            rows.append(
                {
                    "policy": f"shield:{algo}" if shielded else algo,
                    "seeds": len(figures),
                    "energy_vs_recorded_pct": energy,
                    "seed_spread_pp": max(f["energy_vs_recorded_pct"] for f in figures)
                    - min(f["energy_vs_recorded_pct"] for f in figures),
                    "violating_days_total": sum(f["violating_days"] for f in figures),
                    "violating_days_max": max(f["violating_days"] for f in figures),
                    "minutes_below_safety": sum(f["minutes_below_safety"] for f in figures),
                    "minutes_overflow": sum(f["minutes_overflow"] for f in figures),
                    "quality_missed_days_total": sum(f["quality_missed_days"] for f in figures),
                    "pump_starts_per_day": mean_std(f["pump_starts_per_day"] for f in figures),
                    "interventions_per_day": mean_std(
                        r["shielded"]["interventions_per_day"] for r in runs if r.get("shielded")
                    )
                    if shielded
                    else None,
                    "overrides_per_day": mean_std(
                        r["shielded"].get("overrides_per_day") for r in runs if r.get("shielded")
                    )
                    if shielded
                    else None,
                    "value_gap": mean_std(c.get("relative_gap") for c in checks),
                    "seed_energy_pct": [f["energy_vs_recorded_pct"] for f in figures],
                }
            )
    for name, totals in baselines.items():
        f = _figures(totals)
        rows.append(
            {
                "policy": name,
                "seeds": 1,
                "energy_vs_recorded_pct": mean_std([f["energy_vs_recorded_pct"]]),
                "seed_spread_pp": 0.0,
                "violating_days_total": f["violating_days"],
                "violating_days_max": f["violating_days"],
                "minutes_below_safety": f["minutes_below_safety"],
                "minutes_overflow": f["minutes_overflow"],
                "quality_missed_days_total": f["quality_missed_days"],
                "pump_starts_per_day": mean_std([f["pump_starts_per_day"]]),
                "interventions_per_day": None,
                "overrides_per_day": None,
                "value_gap": mean_std([]),
                "seed_energy_pct": [f["energy_vs_recorded_pct"]],
            }
        )
    return rows


def objective_markdown(experiment: Mapping[str, Any]) -> str:
    """The objective grid's table in Markdown."""
    lines = [
        f"# The objective grid: {experiment['reward']} reward, "
        f"{_count(experiment['seeds'], 'seed')} × {experiment['steps']:,} updates",
        "",
        f"Period: {experiment['period']}, {experiment['days']} days "
        f"({experiment['first_day']} … {experiment['last_day']}). Energy is corrected for the "
        "stored water, against the recorded operation; violating days, minutes and quality "
        "days are summed over the seeds.",
        "",
        "| policy | seeds | energy vs record % | seed spread pp | violating days (sum / worst "
        "seed) | min < 3 m | overflow min | quality missed days | starts/day | shield "
        "overrides/day (replaced min/day) | value-check gap |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in experiment["table"]:
        interventions = row["interventions_per_day"]
        overrides = row.get("overrides_per_day")
        shield = (
            "—"
            if interventions is None or overrides is None
            else f"{_pm(overrides, 2)} ({interventions['mean']:.1f})"
        )
        lines.append(
            f"| {row['policy']} | {row['seeds']} | {_pm(row['energy_vs_recorded_pct'], 2, True)} "
            f"| {row['seed_spread_pp']:.2f} | {row['violating_days_total']} / "
            f"{row['violating_days_max']} | {row['minutes_below_safety']:,.0f} | "
            f"{row['minutes_overflow']:,.0f} | {row['quality_missed_days_total']} | "
            f"{_pm(row['pump_starts_per_day'])} | {shield} | {_pm(row['value_gap'], 3)} |"
        )
    return "\n".join(lines) + "\n"


def _report_algo(result: Mapping[str, Any]) -> str:
    """The algorithm label of a run in the report: ρ runs form their own Table 2 row."""
    labels = result["labels"]
    if labels.get("group") == "rho":
        return f"simil-rem ρ={float(labels['rho']):g}"
    return str(result["algo"])


def rho_table(
    runs: Sequence[Mapping[str, Any]],
    rhos: Sequence[float],
    policies: Mapping[str, Mapping[str, Any]] | None = None,
    rho_seeds: int | None = None,
) -> list[dict[str, Any]]:
    """The ρ sensitivity of SIMIL + REM Π1: one row per ρ, over its seeds.

    ρ = 1 is the main grid's ``simil-rem-pi1`` runs (those of the first ``rho_seeds``
    seeds, so that every row has the same seeds), the others the ``rho`` runs.
    ``policies`` (the report's, by run name) adds the gap to the optimum.
    """
    table = []
    for rho in rhos:
        if rho == MAIN_RHO:
            members = [
                r
                for r in runs
                if r["labels"].get("group") == "main"
                and r["algo"] == "simil-rem"
                and r["reward"] == "pi1"
                and (rho_seeds is None or r["seed"] < rho_seeds)
            ]
        else:
            members = [
                r
                for r in runs
                if r["labels"].get("group") == "rho" and float(r["labels"]["rho"]) == rho
            ]
        row: dict[str, Any] = {
            "rho": rho,
            "source": "main grid" if rho == MAIN_RHO else "sensitivity runs",
            "runs": [m["name"] for m in members],
            "energy_vs_real_world_pct": mean_std(
                m["evaluation"]["energy_vs_recorded_pct"] for m in members
            ),
            "violating_days": mean_std(m["evaluation"]["violating_days"] for m in members),
            "q_abs_mean": mean_std(m["q_abs_mean"] for m in members),
        }
        if policies is not None and all(
            "gap_to_optimum_pct" in policies.get(m["name"], {}) for m in members
        ):
            row["gap_to_optimum_pct"] = mean_std(
                policies[m["name"]]["gap_to_optimum_pct"] for m in members
            )
        table.append(row)
    return table


def value_checks(results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The runs' value checks (:func:`policies.training.value_check`, from their training
    notes) by algorithm and reward, mean ± std over seeds; runs without one are left out."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in results:
        check = (r.get("training") or {}).get("notes", {}).get("value_check")
        if check:
            groups.setdefault((_report_algo(r), str(r["reward"])), []).append(check)
    return [
        {
            "algo": algo,
            "reward": reward,
            **{
                key: mean_std(c.get(key) for c in checks)
                for key in ("q_mean", "return_mean", "relative_gap", "correlation")
            },
        }
        for (algo, reward), checks in groups.items()
    ]


def experiment_markdown(experiment: Mapping[str, Any]) -> str:
    """``experiment.md``: Table 2 beside the paper's, the ρ sensitivity, the best policy."""
    has_gap = experiment["optimum"] is not None
    lines = [
        f"# The paper's experiment grid: {_count(experiment['seeds'], 'seed')} × "
        f"{experiment['steps']:,} updates",
        "",
        f"Evaluated on {experiment['period']} ({experiment['first_day']} … "
        f"{experiment['last_day']}); energy corrected for the stored water, vs the recorded "
        "operation; mean ± std over seeds.",
        "",
        "| policy | reward | energy vs real world % | paper % | violating days"
        + (" | gap to optimum %" if has_gap else "")
        + " |",
        "|---|---|---|---|---" + ("|---" if has_gap else "") + "|",
    ]
    for row in experiment["table_2"]:
        paper = row.get("paper_pct")
        cells = [
            row["algo"],
            row["reward"],
            _pm(row["energy_vs_real_world_pct"], 2, True),
            "—" if not paper else f"{paper[0]:+.2f} ± {paper[1]:.2f}",
            _pm(row["violating_days"], 1),
        ]
        if has_gap:
            cells.append(_pm(row.get("gap_to_optimum_pct") or {}, 2, True))
        lines.append("| " + " | ".join(cells) + " |")
    recorded = experiment["recorded"]
    lines += [
        "",
        f"Real world (recorded operation replayed): {recorded['energy_kwh']:,.0f} kWh, "
        f"{recorded['violating_days']} violating days.",
    ]
    if has_gap:
        opt = experiment["optimum"]
        lines.append(
            f"Optimum: {opt['energy_kwh']:,.0f} kWh ({opt['energy_vs_recorded_pct']:+.2f} % vs "
            f"real world), {opt['feasible_days']} of {opt['days']} days feasible."
        )
    lines += [
        "",
        "## ρ sensitivity of SIMIL + REM (Π1)",
        "",
        "| ρ | runs | energy vs real world % | violating days"
        + (" | gap to optimum %" if has_gap else "")
        + " |",
        "|---|---|---|---" + ("|---" if has_gap else "") + "|",
    ]
    for row in experiment["rho_sensitivity"]:
        cells = [
            f"{row['rho']:g}",
            str(len(row["runs"])),
            _pm(row["energy_vs_real_world_pct"], 2, True),
            _pm(row["violating_days"], 1),
        ]
        if has_gap:
            cells.append(_pm(row.get("gap_to_optimum_pct") or {}, 2, True))
        lines.append("| " + " | ".join(cells) + " |")
    checks = value_checks(experiment.get("runs", []))
    if checks:
        lines += [
            "",
            "## Value check: Q of the logged actions against their Monte Carlo return",
            "",
            "| policy | reward | mean Q | mean return | relative gap | correlation |",
            "|---|---|---|---|---|---|",
        ]
        for row in checks:
            lines.append(
                f"| {row['algo']} | {row['reward']} | {_pm(row['q_mean'])} | "
                f"{_pm(row['return_mean'])} | {_pm(row['relative_gap'], 3)} | "
                f"{_pm(row['correlation'], 3)} |"
            )
    best = experiment["best_policy"]
    shares = experiment["table_3"]["ours"]
    lines += ["", "## Action shares (%, NOP / NP1 / NP2 / NP3 / NP4)", ""]
    for name, row in shares.items():
        label = f"best policy {name}" if name == best else name
        lines.append(f"- {label}: " + " / ".join(f"{v:.1f}" for v in row.values()))
    lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------- commands
def _common(args: argparse.Namespace, rewards: Sequence[str]) -> tuple[Any, Any, Path, Path]:
    """Check the shared options; the evaluation spec, the prepared data set, data and out."""
    from app.sweeps import EvalSpec, prepare_dataset

    if args.workers < 0:
        raise InputError(f"--workers {args.workers}: give >= 0 (0: run in this process)")
    if args.ray is not None and not args.ray.strip():
        raise InputError("--ray: give a Ray address (host:port, auto, or local)")
    spec = EvalSpec(split=args.split, days=args.eval_days)
    data = Path(args.data).resolve()
    out = Path(args.out).resolve()
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a directory")
    dataset = prepare_dataset(data, rewards)
    spec.day_indices(dataset)  # the split has enough days
    return spec, dataset, data, out


def _write_text(path: Path, text: str) -> None:
    write_atomically(path, lambda tmp: tmp.write_text(text))


def _write_json(path: Path, data: object) -> None:
    from app.sweeps import jsonable

    _write_text(path, json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")


def _period_fields(result: TaskResult) -> dict[str, Any]:
    dates = result.evaluation.days["date"].tolist()
    return {
        "period": _period(result.result),
        "split": result.result["key"]["eval"]["split"],
        "days": len(dates),
        "first_day": dates[0],
        "last_day": dates[-1],
    }


def _study_sampling(args: argparse.Namespace) -> None:
    """``pumpsched study sampling``."""
    seeds = _positive(args.seeds, "--seeds")
    steps = _positive(args.steps, "--steps")
    strategies = _strategies(args.strategies)
    runs = sampling_runs(
        args.algo, args.reward, strategies, seeds, steps, args.log_every, args.checkpoint_every
    )
    from app.sweeps import Task, execute

    spec, dataset, data, out = _common(args, [args.reward])
    tasks = [Task(str(data), str(out / "runs" / r.name), spec, run=r) for r in runs]
    done = execute(tasks, workers=args.workers, ray_address=args.ray, description="study sampling")
    results = [d.result for d in done]
    table = sampling_table(results)
    study = {
        "format": "pumpsched-study",
        "study": "sampling",
        "algo": args.algo,
        "reward": args.reward,
        "steps": steps,
        "seeds": list(range(seeds)),
        "strategies": strategies,
        "data": str(data),
        "dataset_sha256": dataset.sha256,
        "executor": f"ray {args.ray}" if args.ray else f"{args.workers} local workers",
        **_period_fields(done[0]),
        "table": table,
        "winner": sampling_winner(table),
        "runs": results,
    }
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / STUDY_JSON, study)
    markdown = sampling_markdown(study)
    _write_text(out / STUDY_MD, markdown)
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault(str(r["labels"]["strategy"]), []).append(r)
    _plot_learning_curves(
        groups, out / LEARNING_CURVES,
        f"{args.algo} ({args.reward}): learning curves by replay strategy, mean of {seeds} seeds",
    )  # fmt: skip
    print(markdown)
    print(f"wrote {out / STUDY_JSON}, {out / STUDY_MD}, {out / LEARNING_CURVES}")


def _experiment_paper(args: argparse.Namespace) -> None:
    """``pumpsched experiment paper``."""
    seeds = _positive(args.seeds, "--seeds")
    steps = _positive(args.steps, "--steps")
    rhos = _rhos(args.rhos)
    rho_seeds = None if args.rho_seeds is None else _positive(args.rho_seeds, "--rho-seeds")
    from policies.replay.names import REPLAYS

    if args.replay not in REPLAYS:
        raise InputError(f"--replay {args.replay!r}: expected one of {', '.join(REPLAYS)}")
    k = None if args.k in (None, "auto") else _k(args.k)
    runs = paper_runs(
        seeds, steps, rhos, args.replay, k, args.k_days, args.subsample,
        args.log_every, args.checkpoint_every, rho_seeds,
    )  # fmt: skip
    from app.reports import PolicyResult, write_report
    from app.sweeps import OPTIMUM, Task, execute
    from policies.evaluation import RECORDED

    spec, dataset, data, out = _common(args, PAPER_REWARDS)
    # the optimum first (its task is the longest), the record last (the quickest)
    baselines = [] if args.no_optimum else [OPTIMUM]
    tasks = [Task(str(data), str(out / "baselines" / b), spec, baseline=b) for b in baselines]
    cache = str(out / CACHE_DIR)
    tasks += [
        Task(str(data), str(out / "runs" / r.name), spec, run=r, cache_dir=cache) for r in runs
    ]
    tasks.append(Task(str(data), str(out / "baselines" / RECORDED), spec, baseline=RECORDED))
    done = {d.name: d for d in execute(
        tasks, workers=args.workers, ray_address=args.ray, description="experiment paper"
    )}  # fmt: skip
    run_results = [done[r.name].result for r in runs]
    policies = [
        PolicyResult(
            done[r["name"]].evaluation, r["policy"], _report_algo(r), r["reward"], r["seed"]
        )
        for r in run_results
    ]
    recorded = done[RECORDED]
    policies.append(PolicyResult(recorded.evaluation, "recorded operation replayed"))
    optimum = done.get(OPTIMUM)
    summary = write_report(
        policies, out / REPORT_DIR, optimum=None if optimum is None else optimum.evaluation,
        title=f"The SIMIL paper's experiment grid: {_count(seeds, 'seed')} × {steps:,} updates",
        overwrite=True,
    )  # fmt: skip
    optimum_figures = None
    if optimum is not None:
        figures = optimum.result["optimum"]
        optimum_figures = {
            **optimum.result["evaluation"],
            **{k: v for k, v in figures.items() if k != "days"},
            "per_day": figures["days"],
        }
    experiment = {
        "format": "pumpsched-experiment",
        "experiment": "paper",
        "seeds": seeds,
        "steps": steps,
        "rhos": rhos,
        "replay": args.replay,
        "k": k,
        "data": str(data),
        "dataset_sha256": dataset.sha256,
        "executor": f"ray {args.ray}" if args.ray else f"{args.workers} local workers",
        **_period_fields(recorded),
        "report": str(out / REPORT_DIR / "report.html"),
        "table_2": summary["table_2_energy_vs_real_world"],
        "table_3": summary["table_3_action_shares_pct"],
        "best_policy": summary["table_3_action_shares_pct"]["best_policy"],
        "rho_seeds": rho_seeds or seeds,
        "rho_sensitivity": rho_table(run_results, rhos, summary["policies"], rho_seeds),
        "recorded": recorded.result["evaluation"],
        "optimum": optimum_figures,
        "runs": run_results,
    }
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / EXPERIMENT_JSON, experiment)
    markdown = experiment_markdown(experiment)
    _write_text(out / EXPERIMENT_MD, markdown)
    print(markdown)
    print(f"wrote {out / EXPERIMENT_JSON}, {out / EXPERIMENT_MD}, {out / REPORT_DIR}/report.html")


def _experiment_objective(args: argparse.Namespace) -> None:
    """``pumpsched experiment objective``."""
    seeds = _positive(args.seeds, "--seeds")
    steps = _positive(args.steps, "--steps")
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    settings = {
        name: getattr(args, name)
        for name in ("n_step", "target_tau", "target_update_interval", "learning_rate",
                     "batch_size", "encoder", "lr_schedule", "huber_delta", "cql_alpha",
                     "select_every", "select_days")
        if getattr(args, name) is not None
    }  # fmt: skip
    runs = objective_runs(
        algos, seeds, steps, args.reward, args.log_every, args.checkpoint_every, **settings
    )
    from app.sweeps import OPTIMUM, Task, execute
    from policies.evaluation import RECORDED

    spec, dataset, data, out = _common(args, [args.reward])
    baselines = [RECORDED] if args.no_optimum else [OPTIMUM, RECORDED]
    tasks = [Task(str(data), str(out / "baselines" / b), spec, baseline=b) for b in baselines]
    tasks += [
        Task(str(data), str(out / "runs" / r.name), spec, run=r, shielded=not args.no_shield)
        for r in runs
    ]
    done = {d.name: d for d in execute(
        tasks, workers=args.workers, ray_address=args.ray, description="experiment objective"
    )}  # fmt: skip
    results = [done[r.name].result for r in runs]
    base = {b: done[b].result["evaluation"] for b in baselines}
    experiment = {
        "format": "pumpsched-experiment",
        "experiment": "objective",
        "reward": args.reward,
        "seeds": seeds,
        "steps": steps,
        "algos": algos,
        "settings": settings,
        "data": str(data),
        "dataset_sha256": dataset.sha256,
        "executor": f"ray {args.ray}" if args.ray else f"{args.workers} local workers",
        **_period_fields(done[RECORDED]),
        "table": objective_table(results, base),
        "runs": results,
    }
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / OBJECTIVE_JSON, experiment)
    markdown = objective_markdown(experiment)
    _write_text(out / OBJECTIVE_MD, markdown)
    print(markdown)
    print(f"wrote {out / OBJECTIVE_JSON}, {out / OBJECTIVE_MD}")


def _k(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise InputError(f"--k {text!r}: give a positive integer, or auto") from None
    if k < 1:
        raise InputError(f"--k {text!r}: give a positive integer, or auto")
    return k


def _add_common(parser: argparse.ArgumentParser, seeds: int) -> None:
    """The options both commands take."""
    add = parser.add_argument
    add(
        "--seeds",
        type=int,
        default=seeds,
        metavar="N",
        help=f"seeds 0 … N-1 of every run (default {seeds})",
    )
    add("--steps", type=int, required=True, metavar="N", help="gradient updates of every run")
    add("--data", required=True, metavar="DIR", help="data set directory")
    add(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory; it keeps every run (runs/NAME): the same command again "
        "reads finished runs back and resumes killed ones",
    )
    add(
        "--eval-days",
        type=int,
        default=None,
        metavar="D",
        help="evaluate on the first D days of the split only (default: all)",
    )
    add(
        "--split",
        choices=("eval", "test"),
        default="eval",
        help="period of the evaluation (default: eval, the evaluation year)",
    )
    add(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="N",
        help="local worker processes, one torch thread each (default: the CPU count; 0: in "
        "this process); with --ray local, Ray's CPUs",
    )
    add(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run the tasks on the Ray cluster at ADDRESS (host:port or auto; 'local' starts "
        "Ray on this machine); the data and --out must be on a file system the nodes share",
    )
    add(
        "--log-every",
        type=int,
        default=None,
        metavar="N",
        help="updates between log lines (default: steps/50)",
    )
    add("--checkpoint-every", type=int, default=None, metavar="N",
        help="updates between checkpoints (default: steps/10, at most 10,000)")  # fmt: skip


def add_experiment_commands(
    commands: argparse._SubParsersAction[argparse.ArgumentParser],
) -> None:
    """Register ``study sampling`` and ``experiment paper`` on the command line's
    sub-commands; each handler is ``args.handler(args)`` and raises InputError on bad input."""
    study = commands.add_parser(
        "study", help="studies that compare training options (replay sampling)"
    )
    studies = study.add_subparsers(dest="study_command", required=True, metavar="STUDY")
    sampling = studies.add_parser(
        "sampling",
        help="train with every replay strategy × seeds, evaluate, name the best strategy",
        description=(
            "Trains --algo with each replay strategy and seed, evaluates every policy on the "
            "evaluation year (or its first --eval-days days) and writes study.json, study.md "
            "(energy vs operator % mean ± std over seeds, violating and quality-missed "
            "days, final mean |Q|, wall time) and learning_curves.png. The winner has the "
            "lowest energy among the strategies without violations."
        ),
    )
    sampling.add_argument("--algo", choices=SAMPLING_ALGOS, default="rem", help="learner (rem)")
    sampling.add_argument("--reward", choices=PAPER_REWARDS, default="pi1", help="reward (pi1)")
    sampling.add_argument(
        "--strategies", default=None, metavar="A,B,…",
        help="replay strategies (default: every base and its +is variant, aliases once)",
    )  # fmt: skip
    _add_common(sampling, seeds=3)
    sampling.set_defaults(handler=_study_sampling)

    experiment = commands.add_parser("experiment", help="the paper's experiment grid")
    experiments = experiment.add_subparsers(
        dest="experiment_command", required=True, metavar="EXPERIMENT"
    )
    paper = experiments.add_parser(
        "paper",
        help="REM, BCQ, SIMIL + REM × Π1, Π2 × seeds and the ρ sensitivity: one report",
        description=(
            "Trains REM, BCQ and SIMIL + REM under Π1 and Π2 (--seeds each) and SIMIL + REM "
            "Π1 for every ρ of --rhos other than 1, evaluates them, the recorded operation "
            "and the optimum on the same days, and writes report/ (Table 2 mean ± std beside "
            "the paper's, the best policy's action shares, the gap to the optimum), "
            "experiment.json and experiment.md."
        ),
    )
    _add_common(paper, seeds=5)
    paper.add_argument(
        "--rhos",
        default="0,1,5",
        metavar="R,R,…",
        help="ρ of the SIMIL sensitivity (default 0,1,5; 1 is the main grid's)",
    )
    paper.add_argument(
        "--rho-seeds",
        type=int,
        default=None,
        metavar="N",
        help="seeds 0 … N-1 of the ρ sensitivity runs (default: --seeds); its ρ = 1 row "
        "then takes the main grid's runs of those seeds",
    )
    paper.add_argument(
        "--no-optimum", action="store_true", help="leave out the perfect-foresight optimum"
    )
    paper.add_argument(
        "--replay", default="per", metavar="NAME", help="replay strategy of every run (per)"
    )
    paper.add_argument(
        "--k", default=None, metavar="K", help="SIMIL's k (default: auto, chosen per run)"
    )
    paper.add_argument(
        "--k-days",
        type=int,
        default=28,
        metavar="N",
        help="SIMIL: training days held out to choose k (28)",
    )
    paper.add_argument(
        "--subsample",
        type=int,
        default=10,
        metavar="N",
        help="SIMIL: demonstrations every N minutes (10)",
    )
    paper.set_defaults(handler=_experiment_paper)

    objective = experiments.add_parser(
        "objective",
        help="REM, BCQ, SIMIL + REM on the objective reward × seeds, with and without the shield",
        description=(
            "Trains every --algos learner on the objective decision problem (--reward energy, "
            "or cost) with --seeds seeds, evaluates each without and with the safety shield "
            "(interventions per day), beside the recorded operation and the optimum, and "
            "writes objective.json and objective.md. The data set's decision sets are built "
            "first if missing (pumpsched data transitions DIR --reward energy)."
        ),
    )
    _add_common(objective, seeds=5)
    objective.add_argument(
        "--algos", default=",".join(OBJECTIVE_ALGOS), metavar="A,B,…",
        help=f"learners (default {','.join(OBJECTIVE_ALGOS)})",
    )  # fmt: skip
    objective.add_argument("--reward", choices=("energy", "cost"), default="energy")
    objective.add_argument("--n-step", type=int, default=None, metavar="N")
    objective.add_argument("--target-tau", type=float, default=None, metavar="TAU")
    objective.add_argument("--target-update-interval", type=int, default=None, metavar="C")
    objective.add_argument("--learning-rate", type=float, default=None, metavar="LR")
    objective.add_argument("--batch-size", type=int, default=None, metavar="B")
    objective.add_argument("--encoder", choices=("lstm", "mlp"), default=None)
    objective.add_argument("--lr-schedule", choices=("constant", "linear"), default=None)
    objective.add_argument("--huber-delta", type=float, default=None, metavar="D")
    objective.add_argument("--cql-alpha", type=float, default=None, metavar="A")
    objective.add_argument("--select-every", type=int, default=None, metavar="N")
    objective.add_argument("--select-days", type=int, default=None, metavar="D")
    objective.add_argument(
        "--no-optimum", action="store_true", help="leave out the perfect-foresight optimum"
    )
    objective.add_argument(
        "--no-shield", action="store_true", help="evaluate the runs without the shield only"
    )
    objective.set_defaults(handler=_experiment_objective)
