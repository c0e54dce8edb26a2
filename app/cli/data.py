"""``pumpsched data generate|import|transitions|export|info``: operation data sets."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING, Any

from app.cli.common import NETWORK_HELP, Commands, names, plant_layout, plant_start, tariff
from simulator.choices import (
    GENERATE_INITIAL_LEVEL_M,
    GENERATE_START,
    IMPORT_MAX_FILL_MINUTES,
    IMPORT_MAX_GAP_MINUTES,
    OBJECTIVE_KINDS,
    OBSERVATION_VERSION,
    OBSERVATION_VERSIONS,
    REWARD_KINDS,
    SPLITS,
)
from simulator.errors import InputError

if TYPE_CHECKING:
    from tqdm import tqdm

    from simulator.dataset import Dataset
    from simulator.network import PlantLayout

__all__ = ["register"]


def _dataset_figures(dataset: Dataset, layout: PlantLayout) -> dict[str, object]:
    """Rows, span, action shares and the per-day constraint counts of a data set."""
    from simulator.constraints import daily_constraints, days_summary, pumps_on_from_names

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
    from simulator.files import json_safe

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


def _data_generate(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from simulator.generate import GenerateConfig, generate_dataset

    config = GenerateConfig(
        years=GenerateConfig.years if args.years is None else args.years, seed=args.seed,
        start=plant_start(args.start), days=args.days,
        initial_level_m=args.initial_level,
    )  # fmt: skip
    days = config.n_days()
    with tqdm(total=days, unit="day", disable=None, file=sys.stderr) as bar:
        dataset = generate_dataset(args.out, config, overwrite=args.overwrite, progress=bar.update)
    figures = _dataset_figures(dataset, plant_layout(None))
    figures["generation_seconds"] = dataset.manifest.get("generation_seconds")
    _print_figures(figures, args.json)
    if not args.json:
        print(f"generated in {figures['generation_seconds']} s (seed {args.seed})")


def _data_import(args: argparse.Namespace) -> None:
    from simulator.files import json_safe
    from simulator.network import resolve_network
    from simulator.scada import ImportConfig, import_scada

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


def _levels(spec: str, option: str) -> tuple[float, float]:
    """``LOW,HIGH`` (m) of ``option``; an error names anything else."""
    parts = spec.split(",")
    try:
        low, high = (float(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        low = high = None
    if low is None or high is None:
        raise InputError(f"{option} {spec!r}: give two levels in metres, LOW,HIGH (e.g. 3.3,8.5)")
    return low, high


def _band(spec: str | None, plant: PlantLayout) -> dict[str, float]:
    """``--band LOW,HIGH`` (m) as the objective reward's margins (none: its defaults)."""
    if spec is None:
        return {}
    from simulator.objective import ObjectiveConfig

    low, high = _levels(spec, "--band")
    return ObjectiveConfig.band_margins(low, high, plant.tank_max_level_m)


def _objective_transitions(args: argparse.Namespace, dataset: Dataset, plant: PlantLayout) -> None:
    """``data transitions --reward energy|cost``: the decision sets, played and saved."""
    from dataclasses import replace

    from tqdm import tqdm

    from policies.collection import (
        CollectionConfig,
        build_decision_sets,
        objective_config,
        save_decision_sets,
    )
    from simulator.decisions import DecisionConfig
    from simulator.files import json_safe

    decision = DecisionConfig(decision_minutes=args.decision_minutes).for_layout(plant)
    fill: dict[str, Any] = {  # the options given; CollectionConfig holds the defaults
        name: value
        for name, value in (("fill_copies", args.fill_copies), ("fill_window", args.fill_window))
        if value is not None
    }
    if args.fill_levels is not None:
        fill["fill_levels_m"] = _levels(args.fill_levels, "--fill-levels")
    collection = CollectionConfig(
        sets=names(args.sets),
        copies=args.copies, epsilon=args.epsilon, seed=args.seed, policy=args.policy, **fill,
    )  # fmt: skip
    band: dict[str, Any] = _band(args.band, plant)  # the margins, typed for the overrides
    objective = objective_config(args.reward, tariff(args.tariff), **band)
    if args.band_sides is not None and args.observation_version < 3:
        raise InputError("--band-sides: only observation version 3 observes the band")
    if args.observation_version >= 3:  # it observes the band the reward penalises
        decision = replace(decision, version=args.observation_version, band_m=objective.band_m)
        if args.band_sides is not None:
            decision = replace(decision, band_sides=names(args.band_sides))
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
    from simulator.dataset import read_dataset
    from simulator.files import json_safe
    from simulator.problem import ProblemConfig
    from simulator.rewards import RewardConfig
    from simulator.transitions import dataset_transitions

    plant = plant_layout(args.network)
    dataset = read_dataset(args.directory, plant.actions, plant.tank_max_level_m)
    if args.reward in OBJECTIVE_KINDS:
        _objective_transitions(args, dataset, plant)
        return
    for name, default in (
        ("decision_minutes", 15), ("copies", 8), ("epsilon", 0.2), ("policy", None),
        ("band", None), ("fill_copies", None), ("fill_window", None), ("fill_levels", None),
        ("observation_version", OBSERVATION_VERSION), ("band_sides", None),
    ):  # fmt: skip
        if getattr(args, name) != default:
            raise InputError(
                f"--{name.replace('_', '-')} is for the objective rewards (energy, cost); the "
                "paper's rewards decide every minute on the recorded days"
            )
    problem = ProblemConfig().for_layout(plant)
    kinds = list(REWARD_KINDS) if args.reward == "both" else [args.reward]
    rewards = RewardConfig(max_level_m=plant.tank_max_level_m, tariff=tariff(args.tariff))
    rows = []
    for kind in kinds:
        t0 = time.perf_counter()
        transitions = dataset_transitions(
            dataset, kind, problem, rewards, tank_area_m2=plant.tank_area_m2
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


def _data_export(args: argparse.Namespace) -> None:
    """``data export DIR --format minari --out NAME``: the transitions as a Minari data set."""
    from tqdm import tqdm

    from simulator.files import json_safe
    from simulator.minari_export import EXPORT_FORMATS, export_minari

    if args.format not in EXPORT_FORMATS:
        raise InputError(
            f"--format {args.format!r}: unknown; the formats are {', '.join(EXPORT_FORMATS)}"
        )
    sets = None
    if args.sets is not None:
        sets = names(args.sets)
        if not sets:
            raise InputError(f"--sets {args.sets!r}: give set names, e.g. operators,perturbed")
    bars: list[tqdm[Any]] = []  # made at the first episodes written, after every check

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, unit="day", disable=None, file=sys.stderr))
        bars[0].n = done
        bars[0].refresh()

    try:
        result = export_minari(
            args.directory, args.out, reward=args.reward, sets=sets, split=args.split,
            root=args.root, force=args.force, progress=progress,
        )  # fmt: skip
    finally:
        for bar in bars:
            bar.close()
    if args.json:
        print(json.dumps(json_safe(result.as_dict()), indent=2))
        return
    sets_text = ", ".join(f"{name} {days:,}" for name, days in result.sets.items())
    steps = (
        f"{result.steps:,} decisions every {result.decision_minutes} min"
        if result.decision_minutes is not None
        else f"{result.steps:,} minute steps"
    )
    evaluation = (
        f", eval env on the {result.eval_split} split" if result.eval_split else ", no eval env"
    )
    print(
        f"{result.reward} → Minari data set {result.dataset_id}: {result.episodes:,} days "
        f"({sets_text}) of split {result.split}, {steps}, reward sum {result.reward_sum:,.2f}; "
        f"env {result.env_id}{evaluation} → {result.path} ({result.seconds} s)"
    )
    print(
        f"load it with MINARI_DATASETS_PATH={result.root} and "
        f"minari.load_dataset({result.dataset_id!r})"
    )


def _data_info(args: argparse.Namespace) -> None:
    from simulator.dataset import read_dataset

    plant = plant_layout(args.network)
    dataset = read_dataset(args.directory, plant.actions, plant.tank_max_level_m)
    _print_figures(_dataset_figures(dataset, plant), args.json)


def register(commands: Commands) -> None:
    """Add ``data generate``, ``data import``, ``data transitions``, ``data export`` and
    ``data info``."""
    data = commands.add_parser(
        "data", help="operation data sets: generate, import, inspect, export"
    )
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
        "--start", default=GENERATE_START, metavar="DATE",
        help=f"first day (default {GENERATE_START})",
    )  # fmt: skip
    gen.add_argument(
        "--initial-level", type=float, default=GENERATE_INITIAL_LEVEL_M, metavar="M",
        help=f"tank level at the start (m, default {GENERATE_INITIAL_LEVEL_M:g})",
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
        "--max-gap", type=float, default=IMPORT_MAX_GAP_MINUTES, metavar="MIN",
        help="a hole longer than this (minutes) between rows is a gap "
        f"(default {IMPORT_MAX_GAP_MINUTES:g})",
    )  # fmt: skip
    imp.add_argument(
        "--max-fill", type=float, default=IMPORT_MAX_FILL_MINUTES, metavar="MIN",
        help="--repair never fills a gap longer than this "
        f"(minutes, default {IMPORT_MAX_FILL_MINUTES:g})",
    )  # fmt: skip
    imp.add_argument("--overwrite", action="store_true", help="replace a data set in DIR")
    imp.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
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
        help="objective rewards: which sets (default operators,perturbed,simil; also fill, "
        "and learned with --policy)",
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
    trans.add_argument(
        "--fill-copies", type=int, metavar="K",
        help="objective rewards: plays of every training day in the 'fill' set, where one "
        "pump a day is kept on until the tank reaches a random level of --fill-levels "
        "(default 4)",
    )  # fmt: skip
    trans.add_argument(
        "--fill-window", type=int, metavar="N",
        help="objective rewards: a fill starts at one of the day's first N decisions "
        "(default: any of the day's)",
    )  # fmt: skip
    trans.add_argument(
        "--fill-levels", metavar="LOW,HIGH",
        help="objective rewards: the range of a fill's target level in m (default 8.5,10)",
    )  # fmt: skip
    trans.add_argument(
        "--band", metavar="LOW,HIGH",
        help="objective rewards: the levels (m) outside which every minute is penalised "
        "(default 3.3,9.0: 0.3 m above the safety level, 1 m below the maximum)",
    )  # fmt: skip
    trans.add_argument(
        "--observation-version", type=int, choices=OBSERVATION_VERSIONS,
        default=OBSERVATION_VERSION, metavar="V",
        help=f"objective rewards: the decision observation (default {OBSERVATION_VERSION}; "
        "3 adds the height above and below --band)",
    )  # fmt: skip
    trans.add_argument(
        "--band-sides", metavar="LIST",
        help="objective rewards, observation version 3: which heights it observes, above, "
        "below or above,below (default both)",
    )  # fmt: skip
    trans.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
    trans.add_argument(
        "--tariff", metavar="SPEC",
        help="price the rewards' energy term by this tariff (as evaluate's --tariff): "
        "learners trained on them minimise cost; default energy",
    )  # fmt: skip
    trans.add_argument("--json", action="store_true", help="print JSON")
    trans.set_defaults(handler=_data_transitions)

    export = data_commands.add_parser(
        "export",
        help="write a data set's transitions as a standard offline-RL data set (Minari)",
        description=(
            "Write the transitions of one reward (built by `pumpsched data transitions`) as "
            "a Minari data set: one episode per operating day, the logged actions, the "
            "rewards as stored, and the Gymnasium spec of the environment "
            "(pumpsched/Decisions-v0 for energy and cost, pumpsched/Minutes-v0 for pi1 "
            "and pi2) that rebuilds the problem from DIR, so that "
            "minari.load_dataset(NAME).recover_environment() gives it back. Written under "
            "--root, else MINARI_DATASETS_PATH, else ~/.minari/datasets; nothing is "
            "downloaded."
        ),
    )
    export.add_argument("directory", metavar="DIR", help="data-set directory")
    export.add_argument(
        "--format", default="minari", metavar="FORMAT",
        help="the data-set format: minari (the default and, so far, the only one)",
    )  # fmt: skip
    export.add_argument(
        "--out", required=True, metavar="NAME",
        help="the Minari data-set id, (NAMESPACE/)NAME-vN, e.g. pumpsched/worms-energy-v0",
    )  # fmt: skip
    export.add_argument(
        "--reward", choices=[*REWARD_KINDS, *OBJECTIVE_KINDS], default="energy",
        help="whose transitions-<reward>.npz: energy (default), cost, pi1 or pi2",
    )  # fmt: skip
    export.add_argument(
        "--sets", metavar="LIST",
        help="energy and cost: which sets of the transitions (default every set they hold, "
        "e.g. operators,perturbed,simil)",
    )  # fmt: skip
    export.add_argument(
        "--split", choices=[*SPLITS, "all"], default="train",
        help="the split whose days are exported (default train: what `pumpsched train` "
        "learns from)",
    )  # fmt: skip
    export.add_argument(
        "--root", metavar="DIR",
        help="Minari's data-set root (default MINARI_DATASETS_PATH, else ~/.minari/datasets)",
    )  # fmt: skip
    export.add_argument(
        "--force", action="store_true", help="replace a Minari data set of the same id"
    )
    export.add_argument("--json", action="store_true", help="print JSON")
    export.set_defaults(handler=_data_export)

    show = data_commands.add_parser(
        "info", help="rows, action shares and constraint counts of a data set"
    )
    show.add_argument("directory", metavar="DIR", help="data-set directory")
    show.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(handler=_data_info)
