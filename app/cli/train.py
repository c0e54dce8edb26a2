"""``pumpsched train``: an offline learner on a data set's transitions (a resumable job).

The options are :class:`policies.training.TrainConfig`'s: a flag not given leaves its
default (``--help`` shows it, from :mod:`policies.choices`), and a flag the run would not use is
refused before any work, by the rule the service applies to a run's ``options``
(:func:`train_config`, :func:`policies.training.unused_option`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from app.cli.common import Commands, names
from policies.choices import TRAIN_OPTION_DEFAULTS
from simulator.errors import InputError

if TYPE_CHECKING:
    from tqdm import tqdm

    from policies.training import TrainConfig

__all__ = ["register", "train_config"]

#: The fields of :class:`policies.training.TrainConfig` that ``train`` sets from the
#: arguments of the same name (``--k-days`` → ``k_days``). A flag not given is None and
#: leaves TrainConfig's own default: the defaults live there only, and a flag given is an
#: option the user set, which :func:`policies.training.unused_option` refuses when the run
#: would ignore it.
CONFIG_FLAGS: tuple[str, ...] = (
    "rho", "k", "k_candidates", "k_days", "subsample", "fbc_quantile", "behaviour_steps",
    "decision_minutes", "n_step", "sets", "learning_rate", "batch_size", "target_tau",
    "target_update_interval", "encoder", "lr_schedule", "huber_delta", "cql_alpha",
    "select_every", "select_days", "fill_from",
)  # fmt: skip
#: The fields every run takes (given or defaulted by the parser): never "unused".
_RUN_FLAGS = ("algo", "reward", "replay", "steps", "seed", "checkpoint_every", "log_every",
              "eval_every", "eval_days")  # fmt: skip
#: In a help text, TrainConfig's default of the option (filled in by :class:`_HelpDefaults`).
DEFAULT = "{default}"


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


def config_defaults() -> dict[str, object]:
    """TrainConfig's defaults of the options whose help shows them
    (:data:`policies.choices.TRAIN_OPTION_DEFAULTS`: a module that imports nothing, so
    that ``--help`` loads no torch, ``tests/test_cli_imports.py``)."""
    return dict(TRAIN_OPTION_DEFAULTS)


def _shown(name: str, value: object) -> str:
    if name == "k" and value is None:
        return "auto"
    if isinstance(value, tuple | list):
        return ",".join(str(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


class _HelpDefaults(argparse.HelpFormatter):
    """Fills :data:`DEFAULT` in a help text with TrainConfig's default of the option, when
    the help is shown (:func:`config_defaults`)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = super()._get_help_string(action)
        if text is not None and DEFAULT in text:
            text = text.replace(DEFAULT, _shown(action.dest, config_defaults()[action.dest]))
        return text


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The run of ``args``: TrainConfig of the options given (the others at its defaults),
    refused (:class:`InputError` naming the flag) when TrainConfig refuses a value or when
    the run would not use an option given (:func:`policies.training.unused_option`:
    ``--k 5: rem with pi1 does not use it (only simil-rem with pi1 or pi2); leave it
    out``). Nothing is read: this runs before any work."""
    from policies.training import TrainConfig, unused_option

    parse: dict[str, Callable[[str], Any]] = {
        "k": _k_option, "k_candidates": _k_candidates, "sets": names,
    }  # fmt: skip
    given: dict[str, Any] = {
        name: parse[name](value) if name in parse else value
        for name in CONFIG_FLAGS
        if (value := getattr(args, name)) is not None
    }
    config = TrainConfig(**{name: getattr(args, name) for name in _RUN_FLAGS}, **given)
    found = unused_option(config, list(given))
    if found is not None:
        raise InputError(found[1])
    return config


class _PhaseBars(logging.Handler):
    """Shows the training job's preparation phases (k selection, collection, μ) as bars."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.bars: dict[str, tqdm[Any]] = {}

    def emit(self, record: logging.LogRecord) -> None:
        phase = getattr(record, "phase", None)
        if phase is None:
            return
        done, total = int(getattr(record, "done", 0)), int(getattr(record, "total", 0))
        bar = self.bars.get(phase)
        if bar is None or bar.total != total:
            if bar is not None:
                bar.close()
            from tqdm import tqdm

            bar = tqdm(total=total, desc=phase, disable=None, file=sys.stderr, leave=False)
            self.bars[phase] = bar
        bar.n = done
        bar.refresh()

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
        super().close()


def _train(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from policies.simil import KSelection
    from policies.training import train
    from simulator.files import json_safe

    config = train_config(args)  # before any work: a bad option first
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


def register(commands: Commands) -> None:
    """Add ``train``."""
    tr = commands.add_parser(
        "train",
        formatter_class=_HelpDefaults,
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
        "--rho", type=float, metavar="R",
        help="simil-rem: weight of the density bonus, r' = r + R·η (paper: 0, 1, 5; default "
        f"{DEFAULT})",
    )  # fmt: skip
    tr.add_argument(
        "--k", metavar="K",
        help=f"simil-rem: neighbours that vote, or auto (default {DEFAULT}: chosen by the k "
        "selection)",
    )  # fmt: skip
    tr.add_argument(
        "--k-candidates", metavar="LIST",
        help=f"simil-rem: the k tried by --k auto (default {DEFAULT})",
    )  # fmt: skip
    tr.add_argument(
        "--k-days", type=int, metavar="D",
        help=f"simil-rem: held-out training days rolled out to choose k (default {DEFAULT})",
    )  # fmt: skip
    tr.add_argument(
        "--subsample", type=int, metavar="MIN",
        help=f"simil-rem: one demonstration every MIN minutes of the day (default {DEFAULT})",
    )  # fmt: skip
    tr.add_argument(
        "--fbc-quantile", type=float, metavar="Q",
        help=f"fbc: clone the days whose return is in the top Q %% (default {DEFAULT})",
    )  # fmt: skip
    tr.add_argument(
        "--behaviour-steps", type=int, metavar="N",
        help="topr: updates of the BC model giving the behaviour policy (default "
        f"{DEFAULT}: --steps)",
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
        "--fill-from", type=float, metavar="M",
        help="energy/cost: learn from the 'fill' set's decisions at a level of at least M m "
        "only, the others kept as successors (default 8.5; 0: all)",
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
