"""The ``pumpsched`` command line.

Every command has ``--help``. Bad input ends the command with one line on stderr,
``pumpsched: error: …``, exit status 2, and no output file written.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from app.experiments import add_experiment_commands
from app.service_cli import add_service_commands
from simulator.constraints import (
    OperatingLimits,
    daily_constraints,
    days_summary,
    pumps_on_from_names,
)
from simulator.dataset import SPLITS, Dataset, read_dataset
from simulator.env import complete_day_starts, missing_days_message
from simulator.errors import HydraulicError, InputError
from simulator.files import json_safe, write_atomically
from simulator.generate import GenerateConfig, generate_dataset
from simulator.hydraulics import HydraulicEngine
from simulator.network import PlantLayout, resolve_network, write_network
from simulator.objective import OBJECTIVE_KINDS
from simulator.problem import ProblemConfig
from simulator.replay import replay_schedule
from simulator.rewards import REWARD_KINDS, RewardConfig
from simulator.scada import ImportConfig, import_scada
from simulator.schedule import parse_start, step_times
from simulator.tariff import Tariff, parse_tariff
from simulator.transitions import dataset_transitions

__all__ = ["main"]

EXIT_INPUT = 2
EXIT_SIMULATION = 1


def _output_path(text: str) -> Path:
    path = Path(text)
    if path.is_dir():
        raise InputError(f"--out {path} is a directory; give a file name")
    return path


def _write_csv_atomically(frame: pd.DataFrame, path: Path) -> None:
    write_atomically(
        path,
        lambda tmp: frame.to_csv(
            tmp, index=False, float_format="%.7g", date_format="%Y-%m-%dT%H:%M:%S%z"
        ),
    )


# --------------------------------------------------------------------------- network
def _network_export(args: argparse.Namespace) -> None:
    wn = resolve_network(args.network)
    out = _output_path(args.out)
    write_network(wn, out)
    layout = PlantLayout.from_network(wn, source=str(out))
    print(
        f"wrote {out}: {wn.num_nodes} nodes, {wn.num_links} links, tank {layout.tank_name}, "
        f"pumps {', '.join(layout.pump_names)} (EPANET 2.2, flow units CMH)"
    )


def _network_info(args: argparse.Namespace) -> None:
    with HydraulicEngine(resolve_network(args.network)) as engine:
        layout = engine.layout
        points = [
            {
                "pump": pump,
                "tank_level_m": level,
                "flow_m3h": flow,
                "power_kw": power,
                "specific_energy_wh_m3": 1000.0 * power / flow if flow > 0 else None,
            }
            for pump in layout.pump_names
            for level in args.levels
            for flow, power in [engine.operating_point(level, pump)]
        ]
    if args.json:
        info = {"layout": {**vars(layout), "actions": layout.actions}, "operating_points": points}
        print(json.dumps(json_safe(info), indent=2))
        return
    print(
        f"tank {layout.tank_name}: bottom {layout.tank_elevation_m:g} m, levels "
        f"{layout.tank_min_level_m:g}–{layout.tank_max_level_m:g} m, "
        f"{layout.tank_area_m2:,.0f} m²; demand at "
        + ", ".join(f"{n} ({w:.0%})" for n, w in layout.demand_weights)
    )
    print(f"{'pump':<6}{'level m':>9}{'flow m³/h':>11}{'power kW':>10}{'Wh/m³':>8}")
    for p in points:
        wh = p["specific_energy_wh_m3"]
        print(
            f"{p['pump']:<6}{p['tank_level_m']:>9g}{p['flow_m3h']:>11.0f}{p['power_kw']:>10.1f}"
            f"{wh if wh is None else format(wh, '.1f'):>8}"
        )


# --------------------------------------------------------------------------- simulate
def _simulate(args: argparse.Namespace) -> None:
    start = parse_start(args.start, ImportConfig().utc_offset_hours)
    out = _output_path(args.out)
    with HydraulicEngine(resolve_network(args.network)) as engine:
        steps = len(step_times(start, args.days, engine.step_seconds))
        with tqdm(total=steps, unit="step", unit_scale=True, disable=None, file=sys.stderr) as bar:
            replay = replay_schedule(
                engine,
                args.schedule,
                start,
                args.days,
                initial_level_m=args.initial_level,
                demand_path=args.demand,
                limits=OperatingLimits(),
                progress=bar.update,
            )
    _write_csv_atomically(replay.table, out)
    summary = replay.summary
    if args.json:
        print(json.dumps(json_safe({"out": str(out), **summary.as_dict()}), indent=2))
    else:
        print(f"{summary.line()} | {summary.steps} steps → {out}")


# --------------------------------------------------------------------------- data
def _dataset_figures(dataset: Dataset, layout: PlantLayout) -> dict[str, object]:
    """Rows, span, action shares and the per-day constraint counts of a data set."""
    frame = dataset.frame
    pumps = list(layout.pump_names)
    on = pumps_on_from_names(frame["pump"], pumps)
    days = daily_constraints(
        frame["timestamp"], frame["tank_level_m"].to_numpy(), on, pumps,
        layout.tank_max_level_m, int(dataset.manifest.get("step_seconds", 60)),
    )  # fmt: skip
    shares = frame["pump"].value_counts(normalize=True)
    return {
        "path": str(dataset.path),
        "source": dataset.manifest.get("source"),
        "rows": len(frame),
        "rows_per_split": dataset.manifest.get("rows_per_split"),
        "first_timestamp": dataset.manifest.get("first_timestamp"),
        "last_timestamp": dataset.manifest.get("last_timestamp"),
        "action_shares_pct": {a: round(100 * float(shares.get(a, 0.0)), 2) for a in layout.actions},
        "mean_daily_volume_m3": round(float(frame["demand_m3h"].mean() * 24), 1),
        **days_summary(days, pumps),
        "sha256": dataset.sha256,
    }


def _print_figures(figures: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(json_safe(figures), indent=2))
        return
    per_split = figures["rows_per_split"]
    splits = (
        " · ".join(f"{k} {v:,}" for k, v in per_split.items())
        if isinstance(per_split, dict)
        else ""
    )
    shares = figures["action_shares_pct"]
    assert isinstance(shares, dict)
    print(
        f"{figures['path']}: {figures['rows']:,} rows ({splits}), "
        f"{figures['first_timestamp']} → {figures['last_timestamp']}"
    )
    print("action shares: " + " · ".join(f"{a} {v:.2f} %" for a, v in shares.items()))
    print(
        f"{figures['days']} days, {figures['mean_daily_volume_m3']:,.0f} m³/day on average; "
        f"{figures['violating_days']} violating days ({figures['minutes_below_safety']:g} min "
        f"below 3 m, {figures['minutes_overflow']:g} min overflowing), quality missed on "
        f"{figures['quality_missed_days']} days; {figures['switches_per_day']} switches/day"
    )


def _plant_start(text: str) -> str:
    """``--start`` as the plant's time: as given when naive, converted from its offset
    otherwise (:func:`~simulator.schedule.parse_timestamp`)."""
    plant = parse_start(text, ImportConfig().utc_offset_hours)
    try:
        parse_start(text)
    except InputError:  # it had an offset
        return plant.isoformat()
    return text


def _data_generate(args: argparse.Namespace) -> None:
    config = GenerateConfig(
        years=GenerateConfig.years if args.years is None else args.years, seed=args.seed,
        start=_plant_start(args.start), days=args.days,
        initial_level_m=args.initial_level,
    )  # fmt: skip
    days = config.n_days()
    with tqdm(total=days, unit="day", disable=None, file=sys.stderr) as bar:
        dataset = generate_dataset(args.out, config, overwrite=args.overwrite, progress=bar.update)
    figures = _dataset_figures(dataset, _layout(None))
    figures["generation_seconds"] = dataset.manifest.get("generation_seconds")
    _print_figures(figures, args.json)
    if not args.json:
        print(f"generated in {figures['generation_seconds']} s (seed {args.seed})")


def _data_import(args: argparse.Namespace) -> None:
    network = resolve_network(args.network) if args.network else None
    report = import_scada(
        args.file, args.out, repair=args.repair, overwrite=args.overwrite, network=network,
        config=ImportConfig(max_gap_minutes=args.max_gap, max_fill_minutes=args.max_fill),
    )  # fmt: skip
    if args.json:
        print(json.dumps(json_safe(report.as_dict()), indent=2))
        return
    for line in report.lines():
        print(line)


def _layout(network: str | None) -> PlantLayout:
    return PlantLayout.from_network(resolve_network(network))


def _objective_transitions(args: argparse.Namespace, dataset: Dataset, layout: PlantLayout) -> None:
    """``data transitions --reward energy|cost``: the decision sets, played and saved."""
    from policies.collection import (
        CollectionConfig,
        build_decision_sets,
        objective_config,
        save_decision_sets,
    )
    from simulator.decisions import DecisionConfig

    decision = DecisionConfig(decision_minutes=args.decision_minutes).for_layout(layout)
    collection = CollectionConfig(
        sets=tuple(s.strip() for s in args.sets.split(",") if s.strip()),
        copies=args.copies, epsilon=args.epsilon, seed=args.seed, policy=args.policy,
    )  # fmt: skip
    objective = objective_config(args.reward, _tariff(args.tariff))
    t0 = time.perf_counter()
    bars: dict[str, tqdm[Any]] = {}

    def progress(phase: str, done: int, total: int) -> None:
        bar = bars.get(phase)
        if bar is None:
            bar = bars[phase] = tqdm(total=total, desc=phase, unit="min", disable=None,
                                     file=sys.stderr)  # fmt: skip
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    transitions, eta = build_decision_sets(dataset, decision, objective, collection, progress)
    path = save_decision_sets(args.directory, transitions, eta, collection)
    row = {
        "reward": args.reward,
        "path": str(path),
        "decision_minutes": decision.decision_minutes,
        "transitions": len(transitions),
        "sets": transitions.source_rows(),
        "days": int(transitions.done.sum()),
        "reward_mean": float(transitions.reward.mean()),
        "reward_min": float(transitions.reward.min()),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if args.json:
        print(json.dumps(json_safe([row]), indent=2))
        return
    sets = ", ".join(f"{name} {rows:,}" for name, rows in row["sets"].items())
    print(
        f"{row['reward']}: {row['transitions']:,} decisions every {row['decision_minutes']} min "
        f"({sets}; {row['days']:,} days), reward mean {row['reward_mean']:.4f}, min "
        f"{row['reward_min']:.1f} → {row['path']} ({row['seconds']} s)"
    )


def _data_transitions(args: argparse.Namespace) -> None:
    layout = _layout(args.network)
    dataset = read_dataset(args.directory, layout.actions, layout.tank_max_level_m)
    if args.reward in OBJECTIVE_KINDS:
        _objective_transitions(args, dataset, layout)
        return
    for name, default in (
        ("decision_minutes", 15), ("copies", 8), ("epsilon", 0.2), ("policy", None),
    ):  # fmt: skip
        if getattr(args, name) != default:
            raise InputError(
                f"--{name.replace('_', '-')} is for the objective rewards (energy, cost); the "
                "paper's rewards decide every minute on the recorded days"
            )
    problem = ProblemConfig().for_layout(layout)
    kinds = list(REWARD_KINDS) if args.reward == "both" else [args.reward]
    rewards = RewardConfig(max_level_m=layout.tank_max_level_m, tariff=_tariff(args.tariff))
    rows = []
    for kind in kinds:
        t0 = time.perf_counter()
        transitions = dataset_transitions(
            dataset, kind, problem, rewards, tank_area_m2=layout.tank_area_m2
        )
        path = transitions.save(args.directory)
        reward = transitions.reward
        rows.append(
            {
                "reward": kind,
                "path": str(path),
                "transitions": len(transitions),
                "episodes": int(transitions.done.sum()),
                "per_split": {n: int(transitions.split_mask(n).sum()) for n in SPLITS},
                "reward_mean": float(reward.mean()),
                "reward_min": float(reward.min()),
                "reward_max": float(reward.max()),
                "seconds": round(time.perf_counter() - t0, 2),
            }
        )
    if args.json:
        print(json.dumps(json_safe(rows), indent=2))
        return
    for row in rows:
        print(
            f"{row['reward']}: {row['transitions']:,} transitions ({row['episodes']} day ends), "
            f"reward mean {row['reward_mean']:.4f} in [{row['reward_min']:.3f}, "
            f"{row['reward_max']:.3f}] → {row['path']} ({row['seconds']} s)"
        )


def _data_info(args: argparse.Namespace) -> None:
    layout = _layout(args.network)
    dataset = read_dataset(args.directory, layout.actions, layout.tank_max_level_m)
    _print_figures(_dataset_figures(dataset, layout), args.json)


# --------------------------------------------------------------------------- evaluate, report
def _tariff(text: str | None) -> Tariff | None:
    """``--tariff SPEC``: a :class:`~simulator.tariff.Tariff` (:func:`parse_tariff`)."""
    if text is None:
        return None
    try:
        return parse_tariff(text)
    except InputError as exc:
        raise InputError(f"--tariff: {exc}") from None


def _eval_setup(args: argparse.Namespace) -> tuple[Dataset, Any, range | None]:
    from policies.evaluation import EvalConfig

    if args.days is not None and args.days < 1:
        raise InputError(f"--days {args.days}: give at least 1 (or leave it out: every day)")
    config = EvalConfig(split=None if args.period == "all" else args.period,
                        tariff=_tariff(args.tariff))  # fmt: skip
    dataset = read_dataset(args.data)
    problem = config.env.problem
    available = len(complete_day_starts(dataset.frame, config.split, problem))
    if not available:  # said before any policy is loaded or played
        raise InputError(missing_days_message(dataset.frame, config.split, problem))
    if args.days is not None and args.days > available:
        raise InputError(
            f"--days {args.days}: the {args.period} period of {args.data} has {available} "
            "complete days"
        )
    return dataset, config, None if args.days is None else range(args.days)


_EVAL_COLUMNS = (
    ("policy", "policy", "<24", "{}"),
    ("limits", "limits", "<6", "{}"),
    ("days", "days", ">4", "{}"),
    ("corrected_energy_kwh", "energy kWh", ">11", "{:,.0f}"),
    ("corrected_cost_eur", "cost €", ">9", "{:,.0f}"),
    ("energy_vs_recorded_pct", "vs record %", ">11", "{:+.2f}"),
    ("kwh_per_m3", "kWh/m³", ">7", "{:.4f}"),
    ("violating_days", "violating d", ">11", "{}"),
    ("minutes_below_safety", "min < 3 m", ">9", "{:,.0f}"),
    ("minutes_overflow", "overflow min", ">12", "{:,.0f}"),
    ("quality_missed_days", "quality missed d", ">16", "{}"),
    ("pump_starts_per_day", "starts/d", ">8", "{:.2f}"),
    ("switches_per_day", "switches/d", ">10", "{:.2f}"),
)


def _print_totals(totals: list[dict[str, Any]]) -> None:
    from policies.evaluation import is_safe

    print("  ".join(f"{title:{align}}" for _, title, align, _ in _EVAL_COLUMNS))
    for row in totals:
        row = {**row, "limits": "kept" if is_safe(row) else "BROKEN"}
        cells = []
        for key, _, align, fmt in _EVAL_COLUMNS:
            value = row.get(key)
            text = "—" if value is None else fmt.format(value)
            cells.append(f"{text:{align}}")
        print("  ".join(cells))


#: Raw energy this far below the record (%) means the tank was drained, not that
#: electricity was saved: the CLI warns.
DRAINED_RAW_PCT = -50.0


def _warn_unsafe(totals: list[dict[str, Any]]) -> None:
    """A warning on stderr for every policy that broke the limits or drained the tank."""
    for row in totals:
        raw = row.get("raw_energy_vs_recorded_pct")
        if raw is not None and raw < DRAINED_RAW_PCT:
            print(
                f"warning: {row['policy']} used {raw:+.2f} % raw energy against the record: "
                "it drained the tank rather than saving electricity (compare the corrected "
                "figure, and the violating days)",
                file=sys.stderr,
            )
        if row.get("violating_days"):
            print(
                f"warning: {row['policy']} is unsafe: it broke the tank's limits on "
                f"{row['violating_days']} days ({row['minutes_below_safety']:,.0f} min below "
                f"the safety level, {row['minutes_overflow']:,.0f} min overflowing); serve "
                "it only behind the shield (shield:SPEC)",
                file=sys.stderr,
            )


def _evaluate(args: argparse.Namespace) -> None:
    from policies.catalog import evaluate_spec

    dataset, config, days = _eval_setup(args)
    evaluations, totals = [], []
    for spec in args.policies:
        evaluation, info = evaluate_spec(spec, dataset, config, days)
        evaluations.append(evaluation)
        totals.append({**evaluation.totals(), "source": info.source})
    names = [t["policy"] for t in totals]
    if len(set(names)) != len(names):
        raise InputError(f"--policies: two policies have one name ({', '.join(names)})")
    if args.out:
        out = _output_path(args.out)
        frame = pd.concat([e.days.assign(policy=e.name) for e in evaluations], ignore_index=True)
        write_atomically(out, lambda tmp: frame.to_csv(tmp, index=False))
    if args.json:
        print(json.dumps(json_safe(totals), indent=2))
        return
    _print_totals(totals)
    _warn_unsafe(totals)
    first = totals[0]
    print(
        f"{first['split'] or 'all'} period, {first['days']} days; energy corrected for the "
        "water left in the tank; 'vs record' against the operators' logged energy"
        + (f"; per-day figures → {args.out}" if args.out else "")
    )


def _report(args: argparse.Namespace) -> None:
    from app.reports import PolicyResult, check_report_directory, write_report
    from policies.catalog import OPTIMUM, evaluate_optimum, evaluate_spec

    check_report_directory(args.out, args.overwrite)  # before any evaluation
    dataset, config, days = _eval_setup(args)
    results = []
    for spec in args.policies:
        if spec == OPTIMUM:
            continue  # the optimum is the report's reference, below
        evaluation, info = evaluate_spec(spec, dataset, config, days)
        results.append(PolicyResult(evaluation, info.source, info.algo, info.reward, info.seed))
    with_optimum = not args.no_optimum
    optimum = evaluate_optimum(dataset, config, days) if with_optimum else None
    summary = write_report(results, args.out, optimum, overwrite=args.overwrite)
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
        return
    _print_totals([summary["policies"][r.name] for r in results])
    _warn_unsafe([summary["policies"][r.name] for r in results])
    if optimum is not None:
        o = summary["optimum"]
        print(f"optimum: {o['energy_kwh']:,.0f} kWh ({o['raw_energy_vs_recorded_pct']:+.2f} % vs "
              "record); gap to it: " + ", ".join(
                  f"{name} {p['gap_to_optimum_pct']:+.2f} %"
                  for name, p in summary["policies"].items()))  # fmt: skip
    print(f"report → {Path(args.out) / 'report.html'} (+ report.json, charts/*.png)")


def _evaluation_arguments(parser: argparse.ArgumentParser) -> None:
    """The policies, data, period, days and tariff of ``evaluate`` and ``report``."""
    parser.add_argument(
        "--policies", nargs="+", required=True, metavar="SPEC",
        help="policies: recorded, operator, optimum, mpc (options mpc:flat, mpc:perfect), a "
        "policy.pt / simil.npz / run directory, or shield:SPEC",
    )  # fmt: skip
    parser.add_argument("--data", required=True, metavar="DIR", help="data-set directory")
    parser.add_argument(
        "--period", default="eval", choices=[*SPLITS, "all"],
        help="the period: eval (default), test, train or all",
    )  # fmt: skip
    parser.add_argument("--days", type=int, metavar="N", help="the first N days (default: all)")
    parser.add_argument(
        "--tariff", metavar="SPEC",
        help="the price of electricity: flat:0.25 (€/kWh), tou (the default day/night "
        "tariff), tou:P0,…,P23 (or 168 values, Monday first), series:FILE.csv (€/MWh per "
        "hour), or 24 prices per hour of day",
    )  # fmt: skip


# --------------------------------------------------------------------------- train
def _k_option(text: str) -> int | None:
    """``--k``: ``auto`` (None: chosen by the k selection) or a number (checked by TrainConfig)."""
    if text.strip().lower() == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise InputError(f"--k {text!r}: give a positive integer, or auto") from None


def _k_candidates(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise InputError(
            f"--k-candidates {text!r}: give comma-separated positive integers (1,3,5)"
        ) from None


class _PhaseBars(logging.Handler):
    """Shows the training job's preparation phases (k selection, collection, μ) as bars."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.bars: dict[str, tqdm] = {}

    def emit(self, record: logging.LogRecord) -> None:
        phase = getattr(record, "phase", None)
        if phase is None:
            return
        done, total = int(getattr(record, "done", 0)), int(getattr(record, "total", 0))
        bar = self.bars.get(phase)
        if bar is None or bar.total != total:
            if bar is not None:
                bar.close()
            bar = tqdm(total=total, desc=phase, disable=None, file=sys.stderr, leave=False)
            self.bars[phase] = bar
        bar.n = done
        bar.refresh()

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
        super().close()


def _train(args: argparse.Namespace) -> None:
    from policies.simil import KSelection
    from policies.training import TrainConfig, train

    config = TrainConfig(
        algo=args.algo, reward=args.reward, replay=args.replay, steps=args.steps,
        seed=args.seed, checkpoint_every=args.checkpoint_every, log_every=args.log_every,
        eval_every=args.eval_every, eval_days=args.eval_days, rho=args.rho,
        k=_k_option(args.k), k_candidates=_k_candidates(args.k_candidates),
        k_days=args.k_days, subsample=args.subsample, fbc_quantile=args.fbc_quantile,
        behaviour_steps=args.behaviour_steps, decision_minutes=args.decision_minutes,
        n_step=args.n_step,
        sets=tuple(s.strip() for s in (args.sets or "").split(",") if s.strip()),
        learning_rate=args.learning_rate, batch_size=args.batch_size,
        target_tau=args.target_tau, target_update_interval=args.target_update_interval,
        encoder=args.encoder, lr_schedule=args.lr_schedule, huber_delta=args.huber_delta,
        cql_alpha=args.cql_alpha, select_every=args.select_every, select_days=args.select_days,
    )  # fmt: skip
    phases = _PhaseBars()
    logger = logging.getLogger("policies.training")
    logger.addHandler(phases)
    level = logger.level
    logger.setLevel(logging.INFO)
    try:
        with tqdm(total=config.steps, unit="upd", disable=None, file=sys.stderr) as bar:

            def progress(step: int, figures: dict[str, float]) -> None:
                bar.n = step
                if step % 100 == 0 or step == config.steps:
                    bar.set_postfix(
                        loss=f"{figures.get('loss', float('nan')):.4g}",
                        q=f"{figures.get('q_mean', float('nan')):.3g}",
                        refresh=False,
                    )
                    bar.refresh()

            result = train(args.data, args.out, config, resume=args.resume, progress=progress)
    finally:
        logger.removeHandler(phases)
        logger.setLevel(level)
        phases.close()
    summary = {
        "out": str(result.out),
        "steps": result.steps,
        "seconds": round(result.seconds, 1),
        "train": result.last_train,
        "eval": result.last_eval,
        **result.notes,
    }
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
        return
    selection = result.notes.get("k_selection")
    if selection:
        print(KSelection.from_dict(selection).format())
    simil = result.notes.get("simil")
    if simil:
        collect = simil["collect"]
        print(
            f"SIMIL k-NN policy: k = {simil['k']}, {simil['demonstrations']:,} demonstrations "
            f"(every {simil['subsample_minutes']} min) → {result.out / 'simil.npz'}; "
            f"{collect['transitions']:,} transitions on {collect['days']} training days, "
            f"mean reward {collect['mean_env_reward']:.4g} + ρ {simil['rho']:g} · mean η "
            f"{collect['mean_eta']:.3f}"
        )
    if "fbc_days" in result.notes:
        days = result.notes["fbc_days"]
        print(f"filtered BC: the {len(days)} best days of the top {config.fbc_quantile:g} %")
    if "topr" in result.notes:
        topr = result.notes["topr"]
        print(
            f"TOPR: {topr['positive_days']} of {topr['days']} days above the baseline "
            f"{topr['baseline']:.4g}; μ from BC after {topr['behaviour_steps']:,} updates"
        )
    chosen = result.notes.get("selection")
    if chosen:
        best = next(c for c in chosen["candidates"] if c["step"] == chosen["chosen_step"])
        print(
            f"selection: {len(chosen['candidates'])} candidates on {chosen['days']} training "
            f"days; update {chosen['chosen_step']:,} chosen: {best['violating_days']} "
            f"violating days, quality missed on {best['quality_missed_days']}, "
            f"{best['energy_vs_recorded_pct']:+.2f} % corrected energy vs recorded"
        )
    t = result.last_train
    print(
        f"trained {config.algo} ({config.reward}, {config.replay} replay) to update "
        f"{result.steps:,} in {result.seconds:.1f} s: loss {t.get('loss', float('nan')):.4g}, "
        f"mean Q {t.get('q_mean', float('nan')):.4g} → {result.out / 'policy.pt'}"
    )
    e = result.last_eval
    if e is not None:
        print(
            f"evaluation on {e['days']} eval days: {e['energy_kwh']:,.0f} kWh "
            f"({e['energy_vs_recorded_pct']:+.2f} % vs recorded, raw), "
            f"{e['minutes_below_safety']:g} min below 3 m, {e['minutes_overflow']:g} min "
            f"overflowing, quality missed on {e['quality_missed_days']} days, "
            f"{e['switches_per_day']:.1f} switches/day"
        )
        from policies.evaluation import is_safe

        if not is_safe(e):
            print(
                f"warning: the policy broke the tank's limits on its {e['days']} evaluation "
                "days (unsafe): serve it only behind the shield (shield:SPEC)",
                file=sys.stderr,
            )


# --------------------------------------------------------------------------- parser
def _levels(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of levels"
        ) from None


class StrictParser(argparse.ArgumentParser):
    """An argument parser without prefix matching of long options: ``--year 1`` is an
    unknown option, not ``--years 1``. Its sub-commands' parsers are of the same class
    (``add_subparsers`` makes them of the parent's type)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # noqa: ANN401 - argparse's own
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command (also used to test ``--help``)."""
    parser: argparse.ArgumentParser = StrictParser(
        prog="pumpsched",
        description="Pump scheduling for a water works: simulate, learn, recommend.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_service_commands(commands)
    add_experiment_commands(commands)

    network_help = "EPANET .inp of another network (one tank, its pumps); default: Worms reference"

    net = commands.add_parser("network", help="the water network in use")
    net_commands = net.add_subparsers(dest="network_command", required=True, metavar="ACTION")
    export = net_commands.add_parser("export", help="write the network as an EPANET 2.2 file")
    export.add_argument("--out", required=True, metavar="FILE.inp", help="file to write")
    export.add_argument("--network", metavar="FILE.inp", help=network_help)
    export.set_defaults(handler=_network_export)
    info = net_commands.add_parser(
        "info", help="tank, pumps and single-pump operating points from EPANET"
    )
    info.add_argument("--network", metavar="FILE.inp", help=network_help)
    info.add_argument(
        "--levels", type=_levels, default=[3.0, 5.0, 7.0], metavar="M,M,…",
        help="tank levels (m) of the operating points (default 3,5,7)",
    )  # fmt: skip
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(handler=_network_info)

    sim = commands.add_parser(
        "simulate",
        help="replay a pump schedule through the step-wise EPANET simulator",
        description=(
            "Replay a schedule (CSV timestamp,pump; each row holds until the next) on a "
            "demand series and write one row per step. Without --demand, the default daily "
            "curve of 20,000 m³/day is used."
        ),
    )
    sim.add_argument("--schedule", required=True, metavar="FILE.csv", help="timestamp,pump")
    sim.add_argument("--start", required=True, metavar="ISO", help="e.g. 2026-06-01T00:00")
    sim.add_argument("--days", required=True, type=float, metavar="N", help="days to simulate")
    sim.add_argument("--out", required=True, metavar="FILE.csv", help="per-step results")
    sim.add_argument(
        "--initial-level", type=float, metavar="M",
        help="tank level at the start (m above the bottom; default: the network's)",
    )  # fmt: skip
    sim.add_argument(
        "--demand", metavar="FILE", help="demand series, CSV or Parquet: timestamp,demand_m3h"
    )
    sim.add_argument("--network", metavar="FILE.inp", help=network_help)
    sim.add_argument("--json", action="store_true", help="print the summary as JSON")
    sim.set_defaults(handler=_simulate)

    data = commands.add_parser("data", help="operation data sets: generate, import, inspect")
    data_commands = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    gen = data_commands.add_parser(
        "generate",
        help="generate operation data: demand + operator emulation through the simulator",
        description=(
            "Generate a data set: seeded 1-minute demand, the rule-based operator emulation "
            "deciding each minute from the logged level, the step-wise EPANET simulator, "
            "sensor noise; written as Parquet + manifest. Year 1 is train, 2 eval, 3 test."
        ),
    )
    length = gen.add_mutually_exclusive_group()
    length.add_argument("--years", type=int, metavar="N", help="years (default 3)")
    length.add_argument("--days", type=int, metavar="N", help="days instead of whole years")
    gen.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    gen.add_argument(
        "--start", default=GenerateConfig.start, metavar="DATE",
        help=f"first day (default {GenerateConfig.start})",
    )  # fmt: skip
    gen.add_argument(
        "--initial-level", type=float, default=GenerateConfig.initial_level_m, metavar="M",
        help=f"tank level at the start (m, default {GenerateConfig.initial_level_m:g})",
    )  # fmt: skip
    gen.add_argument("--out", required=True, metavar="DIR", help="data-set directory")
    gen.add_argument("--overwrite", action="store_true", help="replace a data set in DIR")
    gen.add_argument("--json", action="store_true", help="print the figures as JSON")
    gen.set_defaults(handler=_data_generate)

    imp = data_commands.add_parser(
        "import",
        help="import SCADA logs (CSV/Parquet) into a data set",
        description=(
            "Read real SCADA logs (see the README for the columns), resample to 1 minute, "
            "validate and write the data-set layout. Any bad row fails the import and "
            "writes nothing, unless --repair drops or interpolates them."
        ),
    )
    imp.add_argument("file", metavar="FILE", help="the log, .csv or .parquet")
    imp.add_argument("--out", required=True, metavar="DIR", help="data-set directory")
    imp.add_argument(
        "--repair", action="store_true",
        help="drop bad rows and interpolate gaps instead of failing (and say how many)",
    )  # fmt: skip
    imp.add_argument(
        "--max-gap", type=float, default=ImportConfig.max_gap_minutes, metavar="MIN",
        help="a hole longer than this (minutes) between rows is a gap "
        f"(default {ImportConfig.max_gap_minutes:g})",
    )  # fmt: skip
    imp.add_argument(
        "--max-fill", type=float, default=ImportConfig.max_fill_minutes, metavar="MIN",
        help="--repair never fills a gap longer than this "
        f"(minutes, default {ImportConfig.max_fill_minutes:g})",
    )  # fmt: skip
    imp.add_argument("--overwrite", action="store_true", help="replace a data set in DIR")
    imp.add_argument("--network", metavar="FILE.inp", help=network_help)
    imp.add_argument("--json", action="store_true", help="print the report as JSON")
    imp.set_defaults(handler=_data_import)

    trans = data_commands.add_parser(
        "transitions",
        help="turn a data set into offline-RL transitions, saved next to it",
        description=(
            "Build (observation stack, action, reward, next stack, done) arrays of a data set "
            "for reward Π1 (pi1), Π2 (pi2) or both, and save them as transitions-<reward>.npz "
            "in the data-set directory. With the objective reward (energy, or cost under "
            "--tariff) the transitions are decisions every --decision-minutes of the sets "
            "--sets: the operators' recorded days, the operator emulation with random "
            "perturbations played in the simulator (--copies, --epsilon) and the SIMIL k-NN "
            "imitation played in the simulator."
        ),
    )
    trans.add_argument("directory", metavar="DIR", help="data-set directory")
    trans.add_argument(
        "--reward", choices=[*REWARD_KINDS, *OBJECTIVE_KINDS, "both"], default="both",
        help="which reward: pi1, pi2, both (default), or the objective energy or cost",
    )  # fmt: skip
    trans.add_argument(
        "--decision-minutes", type=int, default=15, metavar="N",
        help="objective rewards: minutes between decisions (default 15)",
    )  # fmt: skip
    trans.add_argument(
        "--sets", default="operators,perturbed,simil", metavar="LIST",
        help="objective rewards: which sets (default operators,perturbed,simil; learned with "
        "--policy)",
    )  # fmt: skip
    trans.add_argument(
        "--policy", metavar="FILE",
        help="objective rewards: the decision policy the 'learned' set plays (policy.pt)",
    )  # fmt: skip
    trans.add_argument(
        "--copies", type=int, default=8, metavar="K",
        help="objective rewards: perturbed plays of every training day (default 8)",
    )  # fmt: skip
    trans.add_argument(
        "--epsilon", type=float, default=0.2, metavar="E",
        help="objective rewards: chance of a random action at a decision (default 0.2)",
    )  # fmt: skip
    trans.add_argument(
        "--seed", type=int, default=0, metavar="S", help="objective rewards: seed of the plays"
    )
    trans.add_argument("--network", metavar="FILE.inp", help=network_help)
    trans.add_argument(
        "--tariff", metavar="SPEC",
        help="price the rewards' energy term by this tariff (as evaluate's --tariff): "
        "learners trained on them minimise cost; default energy",
    )  # fmt: skip
    trans.add_argument("--json", action="store_true", help="print JSON")
    trans.set_defaults(handler=_data_transitions)

    tr = commands.add_parser(
        "train",
        help="train an offline learner on a data set's transitions (resumable job)",
        description=(
            "Train DQN, Double DQN, REM or discrete BCQ, the imitation baselines BC, "
            "filtered BC and TOPR, or SIMIL + REM on the LSTM-DQN network from the train "
            "split of a data set, with uniform or prioritised replay; checkpoints, "
            "metrics.jsonl, periodic evaluation on eval-year days, and policy.pt at the end. "
            "simil-rem imitates the operators with k nearest neighbours (k chosen by "
            "rolling candidates through the simulator and printed as a table), plays the "
            "training year with that policy in the simulator, adds rho times the density "
            "bonus to the reward and trains REM on those transitions."
        ),
    )
    tr.add_argument(
        "--algo", required=True,
        help="dqn, ddqn, rem, bcq, bc (behaviour cloning), fbc (filtered BC), topr "
        "(tapered off-policy REINFORCE) or simil-rem (SIMIL + REM)",
    )  # fmt: skip
    tr.add_argument(
        "--reward", default="pi1",
        help="pi1 (efficiency) or pi2 (electricity), the paper's; energy or cost, the "
        "objective decision problem",
    )  # fmt: skip
    tr.add_argument(
        "--replay", default="uniform", metavar="NAME",
        help=(
            "sample-selection strategy, e.g. uniform, per, nstep, gsil, pseudocount, "
            "uncertainty, likelihood, age, sequences, hybrid+is, uniform+last (default "
            "uniform; a wrong name lists them all)"
        ),
    )  # fmt: skip
    tr.add_argument("--steps", type=int, required=True, metavar="N", help="gradient updates")
    tr.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    tr.add_argument("--data", required=True, metavar="DIR", help="data-set directory")
    tr.add_argument("--out", required=True, metavar="DIR", help="run directory")
    tr.add_argument(
        "--checkpoint-every", type=int, default=10_000, metavar="M",
        help="updates between checkpoints (default 10000)",
    )  # fmt: skip
    tr.add_argument(
        "--log-every", type=int, default=1_000, metavar="L",
        help="updates between metric lines (default 1000)",
    )  # fmt: skip
    tr.add_argument(
        "--eval-every", type=int, default=0, metavar="E",
        help="updates between evaluations on eval-year days (default 0: only at the end)",
    )  # fmt: skip
    tr.add_argument(
        "--eval-days", type=int, default=7, metavar="D",
        help="eval-year days per evaluation (default 7; 0: none)",
    )  # fmt: skip
    tr.add_argument(
        "--rho", type=float, default=1.0, metavar="R",
        help="simil-rem: weight of the density bonus, r' = r + R·η (paper: 0, 1, 5; default 1)",
    )  # fmt: skip
    tr.add_argument(
        "--k", default="auto", metavar="K",
        help="simil-rem: neighbours that vote, or auto (default: chosen by the k selection)",
    )  # fmt: skip
    tr.add_argument(
        "--k-candidates", default="1,3,5,9,15,25", metavar="LIST",
        help="simil-rem: the k tried by --k auto (default 1,3,5,9,15,25)",
    )  # fmt: skip
    tr.add_argument(
        "--k-days", type=int, default=28, metavar="D",
        help="simil-rem: held-out training days rolled out to choose k (default 28)",
    )  # fmt: skip
    tr.add_argument(
        "--subsample", type=int, default=10, metavar="MIN",
        help="simil-rem: one demonstration every MIN minutes of the day (default 10)",
    )  # fmt: skip
    tr.add_argument(
        "--fbc-quantile", type=float, default=10.0, metavar="Q",
        help="fbc: clone the days whose return is in the top Q %% (default 10)",
    )  # fmt: skip
    tr.add_argument(
        "--behaviour-steps", type=int, default=0, metavar="N",
        help="topr: updates of the BC model giving the behaviour policy (default 0: --steps)",
    )  # fmt: skip
    tr.add_argument(
        "--decision-minutes", type=int, metavar="N",
        help="energy/cost: minutes between decisions (default: the transitions', built at 15)",
    )  # fmt: skip
    tr.add_argument(
        "--n-step", type=int, metavar="N", help="energy/cost: n-step returns (default 8)"
    )
    tr.add_argument(
        "--sets", metavar="LIST",
        help="energy/cost: the sets to learn from (default all: operators,perturbed,simil)",
    )  # fmt: skip
    tr.add_argument("--learning-rate", type=float, metavar="LR", help="Adam step size")
    tr.add_argument("--batch-size", type=int, metavar="B", help="transitions per update")
    tr.add_argument(
        "--target-tau", type=float, metavar="TAU",
        help="soft target updates by TAU after every update (0: hard copies)",
    )  # fmt: skip
    tr.add_argument(
        "--target-update-interval", type=int, metavar="C",
        help="hard target copies every C updates (the paper: 12000)",
    )  # fmt: skip
    tr.add_argument(
        "--encoder", choices=["lstm", "mlp"],
        help="network body (default: lstm for pi1/pi2, mlp for energy/cost)",
    )  # fmt: skip
    tr.add_argument(
        "--lr-schedule", choices=["constant", "linear"],
        help="learning rate: constant, or linear down to 5 %% (default: constant for "
        "pi1/pi2, linear for energy/cost)",
    )  # fmt: skip
    tr.add_argument(
        "--huber-delta", type=float, metavar="D",
        help="width of the Huber TD loss's quadratic zone, in reward units (default 1)",
    )  # fmt: skip
    tr.add_argument(
        "--cql-alpha", type=float, metavar="A",
        help="weight of CQL's conservative term, log-sum-exp of Q(s, .) minus Q(s, a_data), "
        "added to the TD loss (default 0; 1 for --algo cql)",
    )  # fmt: skip
    tr.add_argument(
        "--select-every", type=int, metavar="N",
        help="energy/cost: from half the run on, every N updates (and at the last) the "
        "learner is a candidate, and the best candidate on the training days played is the "
        "policy (default 10000; 0: the last update's)",
    )  # fmt: skip
    tr.add_argument(
        "--select-days", type=int, metavar="D",
        help="energy/cost: training days each candidate plays, unshielded (default 365, "
        "every day of the split; fewer are evenly spread; 0: no selection)",
    )  # fmt: skip
    tr.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    tr.add_argument("--json", action="store_true", help="print the summary as JSON")
    tr.set_defaults(handler=_train)

    ev = commands.add_parser(
        "evaluate",
        help="run policies over a period of a data set and compare them with the record",
        description=(
            "Each day of the period is an episode from its recorded 00:00 level with its "
            "recorded demand; energy is corrected for the water left in the tank and "
            "compared with the operators' logged energy (docs/evaluation.md)."
        ),
    )
    _evaluation_arguments(ev)
    ev.add_argument("--out", metavar="FILE.csv", help="write the per-day figures")
    ev.add_argument("--json", action="store_true", help="print JSON")
    ev.set_defaults(handler=_evaluate)

    rep = commands.add_parser(
        "report",
        help="a comparison report (JSON, HTML, charts) of policies against the record",
        description=(
            "Evaluate the policies and the perfect-foresight optimum on the period and "
            "write report.json, report.html (self-contained) and charts/*.png into DIR, "
            "with the paper's Tables 2 and 3 beside ours."
        ),
    )
    _evaluation_arguments(rep)
    rep.add_argument("--out", required=True, metavar="DIR", help="report directory")
    rep.add_argument("--no-optimum", action="store_true", help="leave the optimum out")
    rep.add_argument("--overwrite", action="store_true", help="replace an existing report")
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(handler=_report)

    _forecast_parser(commands)

    show = data_commands.add_parser(
        "info", help="rows, action shares and constraint counts of a data set"
    )
    show.add_argument("directory", metavar="DIR", help="data-set directory")
    show.add_argument("--network", metavar="FILE.inp", help=network_help)
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(handler=_data_info)
    return parser


# --------------------------------------------------------------------------- forecast
def _forecast_train(args: argparse.Namespace) -> None:
    from policies.forecast import DemandForecaster, ForecastConfig
    from policies.mpc import FORECASTER_FILE

    dataset = read_dataset(args.data)
    out = Path(args.out) if args.out else Path(args.data) / FORECASTER_FILE
    if out.exists() and not args.overwrite:
        raise InputError(f"{out} exists: give --overwrite to replace it")
    splits = [part.strip() for part in args.splits.split(",") if part.strip()]
    t0 = time.perf_counter()
    forecaster = DemandForecaster.fit_dataset(dataset, splits, ForecastConfig(seed=args.seed))
    forecaster.save(out)
    figures = {"forecaster": str(out), "fit_seconds": time.perf_counter() - t0, **forecaster.meta}
    if args.json:
        print(json.dumps(json_safe(figures), indent=2, default=str))
    else:
        print(
            f"forecaster trained on {', '.join(splits)} in {figures['fit_seconds']:.1f} s → {out}"
        )


def _forecast_evaluate(args: argparse.Namespace) -> None:
    from policies.forecast import DemandForecaster, evaluate_dataset
    from policies.mpc import FORECASTER_FILE

    dataset = read_dataset(args.data)
    path = Path(args.forecaster) if args.forecaster else Path(args.data) / FORECASTER_FILE
    forecaster = DemandForecaster.load(path)
    result = evaluate_dataset(forecaster, dataset, args.period, hours=args.hours)
    figures = result.as_dict()
    if args.json:
        print(json.dumps(json_safe(figures), indent=2, default=str))
        return
    print(f"{args.period}: {figures['origins']} forecasts of {args.hours:g} h from 00:00")
    mape, naive = figures["mape_pct"], figures["naive_mape_pct"]
    print(f"  MAPE (P50)      {mape:6.2f} %   seasonal naive {naive:6.2f} %")
    pinball = ", ".join(f"P{round(float(q) * 100)} {v:.1f}" for q, v in figures["pinball"].items())
    print(f"  pinball (m³/h)  {pinball}   naive as P50 {figures['naive_pinball_50']:.1f}")
    print(f"  P10–P90 covers  {figures['coverage_pct']:.1f} % of the step means")


def _forecast_parser(commands: Any) -> None:  # noqa: ANN401 - argparse's private subparsers type
    fc = commands.add_parser(
        "forecast", help="the demand forecaster (P10/P50/P90): train, evaluate"
    )
    sub = fc.add_subparsers(dest="forecast_command", required=True, metavar="COMMAND")
    train = sub.add_parser("train", help="learn the quantile forecaster from a data set's demand")
    train.add_argument("data", metavar="DIR", help="data-set directory")
    train.add_argument(
        "--splits", default="train", help="splits whose demand it learns from (default train)"
    )
    train.add_argument("--out", metavar="FILE", help="default DIR/forecaster.joblib")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--overwrite", action="store_true", help="replace an existing file")
    train.add_argument("--json", action="store_true", help="print JSON")
    train.set_defaults(handler=_forecast_train)
    ev = sub.add_parser("evaluate", help="score it on a split against the seasonal-naive forecast")
    ev.add_argument("data", metavar="DIR", help="data-set directory")
    ev.add_argument("--forecaster", metavar="FILE", help="default DIR/forecaster.joblib")
    ev.add_argument("--period", default="eval", choices=list(SPLITS))
    ev.add_argument("--hours", type=float, default=24.0, help="lead of each forecast (h)")
    ev.add_argument("--json", action="store_true", help="print JSON")
    ev.set_defaults(handler=_forecast_evaluate)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    handler: Callable[[argparse.Namespace], None] = args.handler
    try:
        handler(args)
    except InputError as exc:
        print(f"pumpsched: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except HydraulicError as exc:
        print(f"pumpsched: simulation failed: {exc}", file=sys.stderr)
        return EXIT_SIMULATION
    return 0


if __name__ == "__main__":
    sys.exit(main())
