"""``pumpsched evaluate`` and ``pumpsched report``: policies over a period of a data set,
against the record (and the optimum)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.cli.common import TARIFF_HELP, Commands, output_path, tariff
from simulator.choices import SPLITS
from simulator.errors import InputError

if TYPE_CHECKING:
    from simulator.dataset import Dataset

__all__ = ["DRAINED_RAW_PCT", "register", "warn_unsafe"]


def _eval_setup(
    args: argparse.Namespace, specs: list[str] | None = None
) -> tuple[Dataset, Any, range | None]:
    """The data set, evaluation config and days of ``evaluate`` and ``report``, every
    input checked before any policy runs: ``--days``, the period's complete days, and each
    spec of ``specs`` (default ``--policies``) resolved by the catalog
    (:func:`policies.catalog.check_specs`: an unknown spec, a bad option, an ``optimum:Nd``
    longer than the days evaluated, an ``mpc`` without the set's forecaster, two policies
    of one name), and for ``report`` its
    ``--multiday-optimum``."""
    from policies.catalog import check_specs
    from policies.evaluation import EvalConfig
    from policies.optimum import check_window_days
    from simulator.dataset import read_dataset
    from simulator.env import complete_day_starts, missing_days_message

    if args.days is not None and args.days < 1:
        raise InputError(f"--days {args.days}: give at least 1 (or leave it out: every day)")
    window = getattr(args, "multiday_optimum", None)
    if window is not None:
        try:
            check_window_days(window)
        except InputError as exc:
            raise InputError(f"--multiday-optimum {window}: {exc}") from None
    config = EvalConfig(split=None if args.period == "all" else args.period,
                        tariff=tariff(args.tariff))  # fmt: skip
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
    count = available if args.days is None else args.days
    try:
        check_specs(args.policies if specs is None else specs, count, args.data)
    except InputError as exc:
        raise InputError(f"--policies: {exc}") from None
    if window is not None and window > count:
        raise InputError(
            f"--multiday-optimum {window}: the multi-day optimum plans windows of {window} "
            f"days and the {args.period} period evaluated has {count} (--days): give "
            f"--days {window} or more, or a window of at most {count} days"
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


def warn_unsafe(totals: list[dict[str, Any]]) -> None:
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
    from simulator.files import json_safe, write_atomically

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
        import pandas as pd

        out = output_path(args.out)
        frame = pd.concat([e.days.assign(policy=e.name) for e in evaluations], ignore_index=True)
        write_atomically(out, lambda tmp: frame.to_csv(tmp, index=False))
    if args.json:
        print(json.dumps(json_safe(totals), indent=2))
        return
    _print_totals(totals)
    warn_unsafe(totals)
    first = totals[0]
    print(
        f"{first['split'] or 'all'} period, {first['days']} days; energy corrected for the "
        "water left in the tank; 'vs record' against the operators' logged energy"
        + (f"; per-day figures → {args.out}" if args.out else "")
    )


def _report(args: argparse.Namespace) -> None:
    from app.reports import PolicyResult, check_report_directory, write_report
    from policies.catalog import (
        OPTIMUM,
        evaluate_optimum,
        evaluate_optimum_windows,
        evaluate_spec,
        optimum_window_days,
    )
    from simulator.files import json_safe

    check_report_directory(args.out, args.overwrite)  # before any evaluation
    # the optimum is the report's reference, below
    specs = [spec for spec in args.policies if spec.strip() != OPTIMUM]
    dataset, config, days = _eval_setup(args, specs)
    window = args.multiday_optimum
    results, multiday = [], None
    for spec in specs:
        evaluation, info = evaluate_spec(spec, dataset, config, days)
        results.append(PolicyResult(evaluation, info.source, info.algo, info.reward, info.seed))
        if window is not None and optimum_window_days(spec) == window:
            multiday = evaluation  # the bound is among the policies: evaluated once
    with_optimum = not args.no_optimum
    optimum = evaluate_optimum(dataset, config, days) if with_optimum else None
    if window is not None and multiday is None:
        multiday = evaluate_optimum_windows(dataset, config, days, window)
    summary = write_report(
        results, args.out, optimum, overwrite=args.overwrite, multiday_optimum=multiday
    )
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
        return
    _print_totals([summary["policies"][r.name] for r in results])
    warn_unsafe([summary["policies"][r.name] for r in results])
    if optimum is not None:
        o = summary["optimum"]
        print(f"optimum: {o['energy_kwh']:,.0f} kWh ({o['raw_energy_vs_recorded_pct']:+.2f} % vs "
              "record); gap to it: " + ", ".join(
                  f"{name} {p['gap_to_optimum_pct']:+.2f} %"
                  for name, p in summary["policies"].items()))  # fmt: skip
    if multiday is not None:
        m = summary["multiday_optimum"]
        print(f"multi-day optimum {m['policy']}: {m['corrected_energy_kwh']:,.0f} kWh corrected "
              f"({m['energy_vs_recorded_pct']:+.2f} % vs record); gap to it: " + ", ".join(
                  f"{name} {p['gap_to_multiday_optimum_pp']:+.2f} pp"
                  for name, p in summary["policies"].items()))  # fmt: skip
    print(f"report → {Path(args.out) / 'report.html'} (+ report.json, charts/*.png)")


def _evaluation_arguments(parser: argparse.ArgumentParser) -> None:
    """The policies, data, period, days and tariff of ``evaluate`` and ``report``."""
    parser.add_argument(
        "--policies", nargs="+", required=True, metavar="SPEC",
        help="policies: recorded, operator, optimum (each day's), optimum:Nd (the multi-day "
        "optimum over windows of N = 1-7 days; needs --days N or more), optimum:multiday "
        "(= optimum:7d), mpc (options mpc:flat, mpc:perfect), a policy.pt / simil.npz / run "
        "directory, or shield:SPEC; every spec is checked before any policy runs",
    )  # fmt: skip
    parser.add_argument("--data", required=True, metavar="DIR", help="data-set directory")
    parser.add_argument(
        "--period", default="eval", choices=[*SPLITS, "all"],
        help="the period: eval (default), test, train or all",
    )  # fmt: skip
    parser.add_argument("--days", type=int, metavar="N", help="the first N days (default: all)")
    parser.add_argument(
        "--tariff", metavar="SPEC", help=TARIFF_HELP,
    )  # fmt: skip


def register(commands: Commands) -> None:
    """Add ``evaluate`` and ``report``."""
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
    rep.add_argument(
        "--multiday-optimum", type=int, metavar="H",
        help="also the multi-day optimum over windows of H = 1-7 days (optimum:Hd; needs "
        "--days H or more) as a second bound, the bound of plans that cross midnight (mpc): "
        "a column 'gap to the multi-day optimum (pp)'; opt-in, it costs minutes on a year",
    )  # fmt: skip
    rep.add_argument("--overwrite", action="store_true", help="replace an existing report")
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(handler=_report)
