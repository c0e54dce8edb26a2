"""The training job: a data set's transitions, a replay strategy and a learner, resumable.

``pumpsched train --algo rem --reward pi1 --replay per --steps N --seed S --data DIR --out
DIR`` calls :func:`train`. The algorithms are the learners of :mod:`policies.learners`
(``dqn``, ``ddqn``, ``rem``, ``bcq`` and the imitation baselines ``bc``, ``fbc``,
``topr``) and ``simil-rem``, REM on the transitions of the SIMIL k-NN policy
(:mod:`policies.simil`). What each trains on (the train split always):

``dqn``, ``ddqn``, ``rem``, ``bcq``, ``bc``
    the data set's transitions (built and saved next to it if missing);
``fbc``
    the transitions of the complete days whose return under ``--reward`` is in the top
    ``--fbc-quantile`` % (:func:`policies.learners.imitation.top_days`);
``topr``
    the transitions of the complete days, each carrying its day's advantage
    (:func:`policies.learners.imitation.day_advantages`); μ is a BC model fitted first for
    ``--behaviour-steps`` updates (default: as many as ``--steps``) on the whole train
    split, saved as ``behaviour.pt``, and TOPR starts from its weights;
``simil-rem``
    the SIMIL paper's Algorithm 1: demonstrations every ``--subsample`` minutes of the
    train split, k from ``--k`` or chosen among ``--k-candidates`` on ``--k-days``
    held-out training days (:func:`policies.simil.select_k`), the k-NN policy saved as
    ``simil.npz``, played on every training day in the vectorised simulator with the
    reward augmented by ρ·η (``--rho``), those transitions saved as
    ``simil-transitions.npz`` and replayed to REM. REM never sees an operator action:
    every transition it is trained on holds an action the k-NN policy took.

The run directory holds

``metrics.jsonl``
    one JSON object per line: ``{"kind": "train", "step", "loss", "q_mean", …}`` every
    ``log_every`` updates (means over the last ``log_every``), and ``{"kind": "eval", …}``
    every ``eval_every`` updates (:func:`policies.evaluation.rollout` on evaluation days);
    before the updates, ``simil-rem`` logs ``{"kind": "k_selection", "step": 0, …}`` (the
    k table) and ``{"kind": "collect", "step": 0, …}``, ``topr`` ``{"kind":
    "behaviour", "step": 0, …}``;
``candidates/step-NNNNNNN.pt``
    objective rewards: the learner at every ``select_every`` updates from half the run on
    and at the last (loadable policies); each played the training days (``{"kind":
    "select", …}`` lines) and the best by :func:`selection_score` is ``policy.pt``;
``checkpoint.pt``
    every ``checkpoint_every`` updates and at the end: learner (networks, optimiser, its
    random generator; TOPR's behaviour network), replay (priorities, its random
    generator) and the step, written atomically. ``--resume`` continues from it and gives
    the same result as an unbroken run of the same seed (the SIMIL policy and its
    transitions are read back from the run directory, not collected again);
``policy.pt``
    the final artifact (:meth:`Learner.save`): weights, configurations, the problem's
    normalisation bounds and the data set's hash, and the algorithm's options;
``run.json``
    the configuration of the run (checked on resume: a different one is refused).

Phases before the first update (k selection, collection, TOPR's BC fit) report their
progress as ``logging`` records of the logger ``policies.training`` (attributes
``phase``, ``done``, ``total``); ``progress`` is called after every update only.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from policies.choices import (
    BEHAVIOUR_STEPS,
    DEFAULT_K_CANDIDATES,
    FBC_QUANTILE,
    K_DAYS,
    RHO,
    SUBSAMPLE_MINUTES,
)
from policies.collection import (
    SETS,
    CollectionConfig,
    build_decision_sets,
    decision_sets_eta,
    objective_config,
    play_days,
    save_decision_sets,
)
from policies.decision_policy import DecisionAgent
from policies.evaluation import EvalConfig, evaluate, rollout
from policies.learners import ALGORITHMS, Learner, make_learner
from policies.learners.imitation import (
    BC,
    TOPR,
    TOPRConfig,
    day_advantages,
    select_days,
    top_days,
    with_rewards,
)
from policies.replay import REPLAYS, make_replay, replay_options
from policies.simil import (
    SIMIL_VERSION,
    Demonstrations,
    SimilConfig,
    SimilPolicy,
    SimilRollouts,
    collect_transitions,
    select_k,
    spread_days,
)
from simulator.choices import OBJECTIVE_KINDS, REWARD_KINDS
from simulator.dataset import Dataset, read_dataset
from simulator.decisions import DecisionConfig
from simulator.env import DayEpisodes, EnvConfig, missing_days_message, split_day_counts
from simulator.errors import InputError
from simulator.files import write_atomically
from simulator.objective import ObjectiveConfig, is_objective
from simulator.problem import ProblemConfig
from simulator.rewards import RewardConfig
from simulator.transitions import (
    ALL_REWARD_KINDS,
    Transitions,
    dataset_transitions,
    decision_transitions,
    monte_carlo_returns,
    n_step,
)

__all__ = [
    "DECISION_ALGORITHMS",
    "OBJECTIVE_DEFAULTS",
    "OPTION_USERS",
    "SIMIL_REM",
    "TRAIN_ALGORITHMS",
    "TrainConfig",
    "TrainResult",
    "learner_overrides",
    "on_policy_value_check",
    "selection_score",
    "train",
    "unused_option",
    "value_check",
]

CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"
METRICS = "metrics.jsonl"
RUN = "run.json"
SIMIL_POLICY = "simil.npz"
SIMIL_TRANSITIONS = "simil-transitions.npz"
BEHAVIOUR = "behaviour.pt"
CANDIDATES = "candidates"

#: ``--algo`` of the SIMIL paper's method: REM on the k-NN policy's transitions.
SIMIL_REM = "simil-rem"
#: Every ``--algo`` :func:`train` runs: the learners, then ``simil-rem``.
TRAIN_ALGORITHMS: tuple[str, ...] = (*ALGORITHMS, SIMIL_REM)
#: The algorithms of the objective decision problem (``--reward energy`` or ``cost``).
DECISION_ALGORITHMS: tuple[str, ...] = ("dqn", "ddqn", "rem", "bcq", "cql", "bc", SIMIL_REM)

#: Training settings of the objective decision problem where a run gives none (the
#: paper's Table 1 stays the default of its rewards): chosen by measurement, see the docs.
OBJECTIVE_DEFAULTS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "batch_size": 128,
    "target_tau": 0.0,
    "target_update_interval": 4000,
    "n_step": 8,
    "encoder": "mlp",
    "lr_schedule": "linear",
    "bcq_threshold": 0.05,
    "select_every": 10_000,
    "select_days": 365,
    "fill_from": 8.5,
}
#: The split code of rows that are only successors (never sampled): the ``fill`` set's
#: decisions below ``fill_from``.
SUCCESSOR_ONLY = -1
#: The fields of :class:`TrainConfig` that override the learner's configuration.
_LEARNER_FIELDS = (
    "learning_rate",
    "batch_size",
    "target_tau",
    "target_update_interval",
    "huber_delta",
    "cql_alpha",
)

_log = logging.getLogger(__name__)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Parameters
    ----------
    algo, reward, replay
        Algorithm (:data:`TRAIN_ALGORITHMS`: ``dqn``, ``ddqn``, ``rem``, ``bcq``, ``bc``,
        ``fbc``, ``topr``, ``simil-rem``), reward (``pi1``, ``pi2``) and replay strategy
        (``uniform``, ``per``).
    steps
        Gradient updates.
    seed
        Seed of the networks' initialisation, the replay's sampling and the learner.
    checkpoint_every, log_every, eval_every
        Updates between checkpoints, between log lines and between evaluations
        (0: no periodic evaluation; the final one runs whenever ``eval_days`` > 0).
    eval_days
        Evaluation-year days of each evaluation (the first ones of the split).
    rho
        ``simil-rem``: ρ ≥ 0 of the bonus, r′ = r + ρ·η (the paper: 0, 1 or 5; 1).
    k
        ``simil-rem``: neighbours that vote; None chooses it (``k_candidates``,
        ``k_days``).
    k_candidates
        ``simil-rem``: the k tried by the automatic choice.
    k_days
        ``simil-rem``: training days held out and rolled out to choose k (28, evenly
        spread over the year).
    subsample
        ``simil-rem``: demonstrations every this many minutes of the day (10).
    fbc_quantile
        ``fbc``: q, the top q % of the training days (by return) are cloned (10).
    behaviour_steps
        ``topr``: updates of the BC model that gives μ (0: as many as ``steps``).
    decision_minutes
        The objective rewards (``energy``, ``cost``): minutes between decisions (None: 15,
        or what the data set's transitions were built with). The paper's rewards decide
        every minute (None or 1 only).
    n_step
        Objective rewards: n of the n-step returns (None: :data:`OBJECTIVE_DEFAULTS`).
    sets
        Objective rewards: the sets of the transitions to learn from (empty: all those
        built; ``operators``, ``perturbed``, ``simil``).
    learning_rate, batch_size, target_tau, target_update_interval, encoder
        The learner's settings (None: the paper's Table 1 for Π1/Π2,
        :data:`OBJECTIVE_DEFAULTS` for the objective rewards).
    huber_delta
        Width δ of the Huber TD loss's quadratic zone, in reward units: the loss is
        ½e² for |e| ≤ δ and δ(|e| − ½δ) beyond, so a TD error e larger than δ pulls with
        a gradient of δ only (None: 1, the DQN papers' value for rewards clipped to
        [−1, 1]).
    cql_alpha
        α ≥ 0 of the conservative term of CQL added to the TD loss of ``dqn``, ``ddqn``,
        ``rem``, ``bcq`` and ``simil-rem``:
        :math:`α(\\log\\sum_a e^{Q(s,a)} - Q(s, a_{\\text{data}}))` per sample (None: 0 for
        them, 1 for ``cql``, which needs it > 0).
    lr_schedule
        ``constant`` (the paper's) or ``linear``: the learning rate falls linearly to 5 %
        of ``learning_rate`` over the run, so that the last policy is a settled one
        (None: ``constant`` for Π1/Π2, :data:`OBJECTIVE_DEFAULTS` otherwise).
    select_every, select_days
        Objective rewards: every ``select_every`` updates from half the run on, and at the
        last, the learner is a *candidate*: it plays ``select_days`` training days (all of
        them by default; fewer are evenly spread over the split), unshielded, in the
        simulator, and the candidate of fewest violating days, then fewest days with
        quality missed, then least corrected energy is the run's policy
        (:func:`selection_score`). 0 (either): the last update's policy. None:
        :data:`OBJECTIVE_DEFAULTS`. The evaluation year is never played.
    fill_from
        Objective rewards: of the ``fill`` set (:mod:`policies.collection`) only the
        decisions whose state's level is at least this (m) are learned from; the others
        are kept as successors, so that the set adds the top of the tank and not its
        whole days (None: 8.5, the fill's lowest target; 0: every decision).
    """

    algo: str = "rem"
    reward: str = "pi1"
    replay: str = "uniform"
    steps: int = 100_000
    seed: int = 0
    checkpoint_every: int = 10_000
    log_every: int = 1_000
    eval_every: int = 0
    eval_days: int = 7
    rho: float = RHO
    k: int | None = None
    k_candidates: tuple[int, ...] = DEFAULT_K_CANDIDATES
    k_days: int = K_DAYS
    subsample: int = SUBSAMPLE_MINUTES
    fbc_quantile: float = FBC_QUANTILE
    behaviour_steps: int = BEHAVIOUR_STEPS
    decision_minutes: int | None = None
    n_step: int | None = None
    sets: tuple[str, ...] = ()
    learning_rate: float | None = None
    batch_size: int | None = None
    target_tau: float | None = None
    target_update_interval: int | None = None
    encoder: str | None = None
    lr_schedule: str | None = None
    huber_delta: float | None = None
    cql_alpha: float | None = None
    select_every: int | None = None
    select_days: int | None = None
    fill_from: float | None = None

    def __post_init__(self) -> None:
        for name, value, choices in (
            ("algo", self.algo, TRAIN_ALGORITHMS),
            ("reward", self.reward, ALL_REWARD_KINDS),
            ("replay", self.replay, REPLAYS),
        ):
            if value not in choices:
                raise InputError(f"--{name} {value!r}: expected one of {', '.join(choices)}")
        self._check_decision_options()
        for name in ("steps", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise InputError(f"--{name.replace('_', '-')} {getattr(self, name)}: give >= 1")
        if self.eval_every < 0 or self.eval_days < 0 or self.seed < 0:
            raise InputError("--eval-every, --eval-days and --seed must be >= 0")
        if self.eval_every > 0 and self.eval_days == 0:
            raise InputError(
                f"--eval-every {self.eval_every}: --eval-days 0 evaluates no day; give "
                "--eval-days D, or leave --eval-every out"
            )
        self._check_options()

    @property
    def objective(self) -> bool:
        """The run learns the objective decision problem (``energy``, ``cost``)."""
        return is_objective(self.reward)

    def setting(self, name: str) -> Any:  # noqa: ANN401 - one of several field types
        """The run's ``name`` (n_step, a learner field, encoder): its own value, else the
        objective default (None for the paper's rewards: the algorithm's default)."""
        value = getattr(self, name)
        if value is None and self.objective:
            return OBJECTIVE_DEFAULTS.get(name)
        return value

    def _check_decision_options(self) -> None:
        object.__setattr__(self, "sets", tuple(self.sets))  # a list from JSON
        if not self.objective:
            if self.decision_minutes not in (None, 1):
                raise InputError(
                    f"--decision-minutes {self.decision_minutes}: the paper's rewards "
                    f"({self.reward}) decide every minute; the objective rewards "
                    "(energy, cost) take an interval"
                )
            for name in ("n_step", "sets", "select_every", "select_days", "fill_from"):
                if getattr(self, name):
                    raise InputError(
                        f"--{name.replace('_', '-')} is for the objective rewards (energy, cost)"
                    )
        elif self.algo not in DECISION_ALGORITHMS:
            raise InputError(
                f"--algo {self.algo} does not learn the objective reward; expected one of "
                f"{', '.join(DECISION_ALGORITHMS)}"
            )
        for name in ("decision_minutes", "n_step", "batch_size", "target_update_interval"):
            value = getattr(self, name)
            if value is not None and (not _is_int(value) or value < 1):
                raise InputError(f"{_flag(name)} {value!r}: give a positive integer")
        floor = self.fill_from
        if floor is not None and (
            isinstance(floor, bool)
            or not isinstance(floor, int | float)
            or not (math.isfinite(floor) and floor >= 0)
        ):
            raise InputError(f"--fill-from {floor!r}: give a level in m >= 0")
        for name in ("select_every", "select_days"):
            value = getattr(self, name)
            if value is not None and (not _is_int(value) or value < 0):
                raise InputError(f"{_flag(name)} {value!r}: give an integer >= 0 (0: none)")
        if self.decision_minutes is not None:
            DecisionConfig(decision_minutes=self.decision_minutes)  # the interval's checks
        unknown = [s for s in self.sets if s not in SETS]
        if unknown:
            raise InputError(f"--sets {','.join(unknown)}: expected names among {', '.join(SETS)}")
        for name in ("learning_rate", "target_tau"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and value >= 0):
                raise InputError(f"{_flag(name)} {value!r}: give a number >= 0")
        delta = self.huber_delta
        if delta is not None and (
            isinstance(delta, bool)
            or not isinstance(delta, int | float)
            or not (math.isfinite(delta) and delta > 0)
        ):
            raise InputError(f"--huber-delta {delta!r}: give a finite number > 0")
        alpha = self.cql_alpha
        if alpha is not None and (
            isinstance(alpha, bool)
            or not isinstance(alpha, int | float)
            or not (math.isfinite(alpha) and alpha >= 0)
            or (self.algo == "cql" and alpha == 0)
        ):
            low = "> 0 (cql is the conservative term)" if self.algo == "cql" else ">= 0"
            raise InputError(f"--cql-alpha {alpha!r}: give a finite number {low}")
        if alpha and self.algo in ("bc", "fbc", "topr"):
            raise InputError(f"--cql-alpha is for the value learners, not {self.algo}")
        if self.encoder not in (None, "lstm", "mlp"):
            raise InputError(f"--encoder {self.encoder!r}: expected lstm or mlp")
        if self.lr_schedule not in (None, "constant", "linear"):
            raise InputError(f"--lr-schedule {self.lr_schedule!r}: expected constant or linear")

    def _check_options(self) -> None:
        rho = self.rho
        if isinstance(rho, bool) or not isinstance(rho, int | float) or not math.isfinite(rho):
            raise InputError(f"--rho {rho!r}: give a finite number >= 0 (the paper: 0, 1, 5)")
        if rho < 0:
            raise InputError(f"--rho {rho!r}: give a number >= 0 (the paper: 0, 1, 5)")
        if self.k is not None and (not _is_int(self.k) or self.k < 1):
            raise InputError(f"--k {self.k!r}: give a positive integer, or auto")
        candidates = self.k_candidates
        if isinstance(candidates, str) or not isinstance(candidates, tuple | list):
            raise InputError(f"--k-candidates {candidates!r}: give positive integers")
        object.__setattr__(self, "k_candidates", tuple(candidates))  # a list from JSON
        if (
            not self.k_candidates
            or not all(_is_int(k) and k >= 1 for k in self.k_candidates)
            or len(set(self.k_candidates)) != len(self.k_candidates)
        ):
            raise InputError(
                f"--k-candidates {list(self.k_candidates)!r}: give distinct positive integers"
            )
        for name, low, high in (("k_days", 1, None), ("subsample", 1, 1440)):
            value = getattr(self, name)
            if not _is_int(value) or value < low or (high is not None and value > high):
                bound = f"an integer in {low}..{high}" if high else f"an integer >= {low}"
                raise InputError(f"{_flag(name)} {value!r}: give {bound}")
        q = self.fbc_quantile
        if (
            isinstance(q, bool)
            or not isinstance(q, int | float)
            or not (math.isfinite(q) and 0 < q <= 100)
        ):
            raise InputError(f"--fbc-quantile {q!r}: give a percentage in (0, 100]")
        if not _is_int(self.behaviour_steps) or self.behaviour_steps < 0:
            raise InputError(
                f"--behaviour-steps {self.behaviour_steps!r}: give an integer >= 0 "
                "(0: as many as --steps)"
            )


#: The value learners :func:`_setup` builds with the run's learner settings (the paper's
#: rewards; the objective ones build ``simil-rem``'s REM with them too).
_VALUE_LEARNERS = ("dqn", "ddqn", "rem", "bcq", "cql")
_OBJECTIVE_VALUE = (*_VALUE_LEARNERS, SIMIL_REM)
#: Which runs use each option of :class:`TrainConfig` that not every run uses: the
#: algorithms that read it under the paper's rewards (``pi1``, ``pi2``) and under the
#: objective ones (``energy``, ``cost``), as :func:`_setup` and :func:`train` build them.
#: An option not listed (``lr_schedule``; ``decision_minutes``, which the paper's rewards
#: take as 1 only) is used by every run. :func:`unused_option` refuses a given one.
OPTION_USERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # _setup_simil: the demonstrations, k (or its choice), the bonus of the collection;
    # _setup_decision: the bonus ρ·η only (the simil set is built beforehand)
    "rho": ((SIMIL_REM,), (SIMIL_REM,)),
    "k": ((SIMIL_REM,), ()),
    "k_candidates": ((SIMIL_REM,), ()),
    "k_days": ((SIMIL_REM,), ()),
    "subsample": ((SIMIL_REM,), ()),
    "fbc_quantile": (("fbc",), ()),  # _setup_fbc (fbc and topr learn the paper's only)
    "behaviour_steps": (("topr",), ()),  # _setup_topr's BC fit of μ
    # learner_overrides: _setup gives them to the paper's learners but not to simil-rem's
    # REM, fbc or topr (make_learner with their defaults); BC uses neither the target
    # network nor the TD loss, and BCQ's TD loss is squared on the paper's rewards
    "learning_rate": ((*_VALUE_LEARNERS, "bc"), DECISION_ALGORITHMS),
    "batch_size": ((*_VALUE_LEARNERS, "bc"), DECISION_ALGORITHMS),
    "encoder": ((*_VALUE_LEARNERS, "bc"), DECISION_ALGORITHMS),
    "target_tau": (_VALUE_LEARNERS, _OBJECTIVE_VALUE),
    "target_update_interval": (_VALUE_LEARNERS, _OBJECTIVE_VALUE),
    "cql_alpha": (_VALUE_LEARNERS, _OBJECTIVE_VALUE),
    "huber_delta": (("dqn", "ddqn", "rem", "cql"), _OBJECTIVE_VALUE),
    # _setup_decision and the candidates of train (bc: only through a replay that ranks
    # the n-step returns, see unused_option)
    "n_step": ((), DECISION_ALGORITHMS),
    "sets": ((), DECISION_ALGORITHMS),
    "fill_from": ((), DECISION_ALGORITHMS),
    "select_every": ((), DECISION_ALGORITHMS),
    "select_days": ((), DECISION_ALGORITHMS),
}


def _users(name: str) -> str:
    paper, objective = OPTION_USERS[name]
    if paper == objective:
        return f"{', '.join(paper)} (any reward)"
    parts = [
        f"{', '.join(algos)} with {' or '.join(rewards)}"
        for algos, rewards in ((paper, REWARD_KINDS), (objective, OBJECTIVE_KINDS))
        if algos
    ]
    return "; ".join(parts)


def unused_option(
    config: TrainConfig,
    given: Iterable[str],
    sources: Sequence[str] | None = None,
    label: Callable[[str], str] = _flag,
) -> tuple[str, str] | None:
    """The first option of ``given`` (names of :class:`TrainConfig` fields the user set;
    those whose value is None ask for the default and count as not given) that the run
    of ``config`` would not use, and the message saying which runs use it; None if every
    one is used.

    :data:`OPTION_USERS` by the run's algorithm and reward, then what another setting
    turns off: ``k_candidates`` and ``k_days`` choose k when ``k`` is not given; the hard
    target copies (``target_update_interval``) are not made when ``target_tau`` > 0; a
    candidate selection needs both ``select_every`` and ``select_days`` above 0; ``bc``
    reads ``n_step``'s returns only through a replay that ranks them (``nstep``,
    ``gsil``); ``fill_from`` applies to the ``fill`` set only, among ``sets`` or, those
    empty, among ``sources`` (the sets of the decision transitions the run learns from,
    where known). ``label`` names an option in the message (``--k`` by default)."""
    chosen = [name for name in given if getattr(config, name, None) is not None]
    run = f"{config.algo} with {config.reward}"

    def shown(name: str) -> str:
        value = getattr(config, name)
        return f"{label(name)} {list(value) if isinstance(value, tuple) else value!r}"

    for name in chosen:
        paper, objective = OPTION_USERS.get(name, (TRAIN_ALGORITHMS, DECISION_ALGORITHMS))
        if config.algo not in (objective if config.objective else paper):
            return name, f"{shown(name)}: {run} does not use it (only {_users(name)}); leave it out"
    fixed = f"{shown('k')} fixes k" if config.k is not None else ""
    soft = (config.setting("target_tau") or 0) > 0
    no_candidate = config.select_days != 0 and config.setting("select_every") == 0
    no_day = config.select_every != 0 and config.setting("select_days") == 0
    ranking = [r for r in REPLAYS if "gamma" in replay_options(r)]  # rank n-step returns
    no_return = config.algo == "bc" and "gamma" not in replay_options(config.replay)
    # option: why another setting turns it off ("": it does not)
    turned_off = {
        "k_candidates": fixed and f"{fixed}: the candidates choose it otherwise",
        "k_days": fixed and f"{fixed}: the held-out days choose it otherwise",
        "target_update_interval": (
            f"{shown('target_tau')} > 0 moves the target network softly: no hard copy is made"
            if soft
            else ""
        ),
        "select_days": (
            f"{shown('select_every')} makes no candidate to play the days" if no_candidate else ""
        ),
        "select_every": (
            f"{shown('select_days')} plays no day to choose among the candidates" if no_day else ""
        ),
        "n_step": (
            "bc imitates the actions and learns no return; only the replays that rank the "
            f"returns ({', '.join(ranking)}) read them, not {config.replay}"
            if no_return
            else ""
        ),
    }
    for name in chosen:
        why = turned_off.get(name)
        if why:
            return name, f"{shown(name)}: unused, {why}; leave it out"
    sets = config.sets or sources
    if "fill_from" in chosen and sets is not None and "fill" not in sets:
        whose = label("sets") if config.sets else "the decision transitions' sets"
        return "fill_from", (
            f"{shown('fill_from')}: unused, it applies to the fill set, not among {whose} "
            f"({', '.join(sets) or 'none'}); leave it out, or learn from fill too"
        )
    return None


@dataclass(frozen=True)
class TrainResult:
    """Where the run wrote and what its last figures were.

    ``notes`` holds what an algorithm adds: ``k_selection`` (the k table of
    :meth:`policies.simil.KSelection.as_dict`) and ``simil`` (k, ρ, the collection's
    figures) for ``simil-rem``, ``fbc_days`` for ``fbc``, ``topr`` for ``topr``, and
    ``prepare_seconds`` (s before the first update: transitions, k, collection, μ);
    ``seconds`` counts the updates and evaluations only.
    """

    out: Path
    steps: int
    seconds: float
    last_train: dict[str, float]
    last_eval: dict[str, float | int] | None
    notes: dict[str, Any] = field(default_factory=dict)


def _transitions(dataset: Dataset, kind: str) -> Transitions:
    """The set's saved transitions of ``kind``, built and saved first if missing or stale."""
    assert dataset.path is not None
    try:
        return Transitions.load(dataset.path, kind)
    except (InputError, OSError):
        transitions = dataset_transitions(dataset, kind)
        transitions.save(dataset.path)
        return transitions


def _append(path: Path, record: dict[str, Any]) -> None:
    with path.open("a") as handle:
        handle.write(json.dumps(record) + "\n")


@dataclass(frozen=True)
class _Hooks:
    """What the preparation phases share with :func:`train`'s caller: the SIMIL collection
    cache and ``check``, called whenever a phase reports progress (raising from it stops
    the run there, as raising from ``progress`` does during the updates)."""

    cache_dir: str | Path | None = None
    check: Callable[[], object] | None = None

    def phase(self, name: str) -> Callable[[int, int], None]:
        """A progress callback of the phase ``name``: logs done/total, then checks."""

        def report(done: int, total: int) -> None:
            extra = {"phase": name, "done": done, "total": total}
            _log.info("%s: %d/%d", name, done, total, extra=extra)
            if self.check is not None:
                self.check()

        return report


@dataclass
class _Setup:
    """What an algorithm trains on and with, and what it adds to the artifact and result."""

    transitions: Transitions
    learner: Learner
    meta: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, Any] = field(default_factory=dict)


def _days_iso(days: np.ndarray) -> list[str]:
    return [str(np.datetime64(int(d), "D")) for d in days]


def _setup_fbc(config: TrainConfig, transitions: Transitions) -> _Setup:
    learner = make_learner("fbc", seed=config.seed, top_percent=float(config.fbc_quantile))
    days = top_days(transitions, config.fbc_quantile, split="train")
    kept = {"fbc_quantile": config.fbc_quantile, "fbc_days": _days_iso(days)}
    return _Setup(select_days(transitions, days), learner, kept, kept)


def _setup_topr(
    config: TrainConfig, transitions: Transitions, out: Path, resume: bool, hooks: _Hooks
) -> _Setup:
    learner = make_learner("topr", seed=config.seed)
    assert isinstance(learner, TOPR) and isinstance(learner.config, TOPRConfig)
    advantages = day_advantages(
        transitions, learner.config.baseline, learner.config.scale_returns, split="train"
    )
    steps = config.behaviour_steps or config.steps
    notes = {
        "topr": {
            "days": len(advantages.days),
            "positive_days": int((advantages.advantage >= 0).sum()),
            "baseline": advantages.baseline,
            "scale": advantages.scale,
            "behaviour_steps": steps,
        }
    }
    if not resume:  # a resumed run reads the behaviour network from its checkpoint
        behaviour = make_learner("bc", seed=config.seed)
        replay = make_replay("uniform", transitions, split="train", seed=config.seed)
        report = hooks.phase("behaviour")
        figures: dict[str, float] = {}
        for step in range(1, steps + 1):
            figures = behaviour.update(replay.sample(behaviour.config.batch_size))
            if step % 100 == 0 or step == steps:
                report(step, steps)
        behaviour.save(out / BEHAVIOUR, {"algo": "bc", "steps": steps, "purpose": "TOPR μ"})
        learner.set_behaviour(behaviour)
        _append(out / METRICS, {"kind": "behaviour", "step": 0, "updates": steps, **figures})
    selected = select_days(with_rewards(transitions, advantages.per_row), advantages.days)
    return _Setup(selected, learner, notes, notes)


def simil_cache_path(
    cache_dir: str | Path, dataset: Dataset, transitions: Transitions, k: int, subsample: int
) -> Path:
    """Where the k-NN policy's collected transitions for this data set, reward, k and
    demonstration interval are cached in ``cache_dir`` (before the bonus: any ρ re-weights
    them, :meth:`~policies.simil.SimilRollouts.with_rho`). The name holds a hash of all of
    it, so a cache directory can be shared by every run of a grid."""
    key = {
        "dataset_sha256": dataset.sha256,
        "kind": transitions.kind,
        "problem": transitions.problem_config.to_dict(),
        "rewards": transitions.reward_config.to_dict(),
        "k": k,
        "subsample": subsample,
        "simil_version": SIMIL_VERSION,
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    return Path(cache_dir) / f"simil-{transitions.kind}-k{k}-{digest}.npz"


def _collect(
    policy: SimilPolicy,
    dataset: Dataset,
    transitions: Transitions,
    env_config: EnvConfig,
    config: TrainConfig,
    hooks: _Hooks,
) -> SimilRollouts:
    """π_kNN's transitions with the bonus ρ·η, read from ``cache_dir`` when a run of the
    same data set, reward, k and interval collected them already (the collection does not
    depend on the seed or on ρ), else collected and, with ``cache_dir``, cached."""
    cache = None
    if hooks.cache_dir is not None:
        cache = simil_cache_path(hooks.cache_dir, dataset, transitions, policy.k, config.subsample)
        if cache.is_file():
            cached, _ = SimilRollouts.load(cache)
            if cached.transitions.dataset_sha256 == dataset.sha256:
                _log.info("SIMIL transitions read from %s", cache)
                return cached.with_rho(config.rho)
    rollouts = collect_transitions(
        policy, dataset, env_config, rho=config.rho, progress=hooks.phase("collect")
    )
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        rollouts.save(cache, {"k": policy.k, "subsample": config.subsample})
    return rollouts


def _setup_simil(
    config: TrainConfig,
    dataset: Dataset,
    transitions: Transitions,
    out: Path,
    resume: bool,
    hooks: _Hooks,
) -> _Setup:
    problem, rewards = transitions.problem_config, transitions.reward_config
    assert isinstance(problem, ProblemConfig) and isinstance(rewards, RewardConfig)
    env_config = EnvConfig(reward=config.reward, split="train", problem=problem, rewards=rewards)
    policy_path, rollouts_path = out / SIMIL_POLICY, out / SIMIL_TRANSITIONS
    if resume and policy_path.is_file() and rollouts_path.is_file():
        policy = SimilPolicy.load(policy_path)
        rollouts, _ = SimilRollouts.load(rollouts_path)
        selection = policy.meta.get("k_selection")
    else:
        demonstrations = Demonstrations.from_dataset(dataset, "train", config.subsample, problem)
        simil = SimilConfig(subsample_minutes=config.subsample)
        selection = None
        k = config.k
        if k is None:
            chosen = select_k(
                demonstrations, dataset, env_config, candidates=config.k_candidates,
                k_days=config.k_days, config=simil, progress=hooks.phase("k selection"),
            )  # fmt: skip
            selection = chosen.as_dict()
            k = chosen.best_k
            if not resume:
                _append(out / METRICS, {"kind": "k_selection", "step": 0, **selection})
        policy = SimilPolicy(
            demonstrations, replace(simil, k=k), problem,
            meta={"dataset_sha256": dataset.sha256, "k_selection": selection},
        )  # fmt: skip
        policy.save(policy_path)
        rollouts = _collect(policy, dataset, transitions, env_config, config, hooks)
        rollouts.save(rollouts_path, {"k": k, "subsample": config.subsample})
        if not resume:
            _append(out / METRICS, {"kind": "collect", "step": 0, **rollouts.summary()})
    simil_meta = {
        "k": policy.k,
        "rho": rollouts.rho,
        "subsample_minutes": policy.config.subsample_minutes,
        "demonstrations": len(policy),
        "policy_file": SIMIL_POLICY,
        "k_selection": selection,
    }
    notes = {"simil": {**simil_meta, "collect": rollouts.summary()}, "k_selection": selection}
    learner = make_learner("rem", seed=config.seed)
    return _Setup(rollouts.transitions, learner, {"simil": simil_meta}, notes)


def _decision_transitions(dataset: Dataset, config: TrainConfig, hooks: _Hooks) -> Transitions:
    """The data set's decision transitions of the run's reward, built (with the default
    sets) and saved first if missing; InputError if they were built for another interval."""
    assert dataset.path is not None
    try:
        transitions = Transitions.load(dataset.path, config.reward)
    except InputError:
        transitions = None
    if transitions is None or not transitions.is_decision:
        decision = DecisionConfig(decision_minutes=config.decision_minutes or 15)
        objective = objective_config(config.reward)
        collection = CollectionConfig()

        def progress(phase: str, done: int, total: int) -> None:
            hooks.phase(f"collect {phase}")(done, total)

        transitions, eta = build_decision_sets(dataset, decision, objective, collection, progress)
        save_decision_sets(dataset.path, transitions, eta, collection)
    built = transitions.problem_config
    assert isinstance(built, DecisionConfig)
    decision = built
    if config.decision_minutes is not None and decision.decision_minutes != config.decision_minutes:
        raise InputError(
            f"the {config.reward} transitions of {dataset.path} decide every "
            f"{decision.decision_minutes} min, not {config.decision_minutes}: rebuild them with "
            f"`pumpsched data transitions {dataset.path} --reward {config.reward} "
            f"--decision-minutes {config.decision_minutes}`"
        )
    return transitions


def learner_overrides(config: TrainConfig) -> dict[str, Any]:
    """The learner fields the run sets (its own, or the objective defaults)."""
    overrides = {name: config.setting(name) for name in _LEARNER_FIELDS}
    if config.objective:
        overrides["gamma"] = 1.0  # each transition carries its own discount γ^k
        if config.target_update_interval is not None and config.target_tau is None:
            overrides["target_tau"] = 0.0  # hard copies asked for
        if config.algo == "bcq":
            overrides["loss"] = "huber"  # penalties of hundreds: a squared loss would blow up
            # the paper's 0.3 masks NOP once a pump runs (the data stop a running pump at
            # fewer than 1 in 10 decisions): the learner could never switch it off
            overrides["threshold"] = OBJECTIVE_DEFAULTS["bcq_threshold"]
    return {k: v for k, v in overrides.items() if v is not None}


def _fill_rows(
    transitions: Transitions, decision: DecisionConfig, floor_m: float
) -> tuple[Transitions, int]:
    """The transitions with the ``fill`` rows whose state's level is below ``floor_m`` (m)
    marked :data:`SUCCESSOR_ONLY` (their n-step targets are already summed: the rows
    after stay whole), and how many fill rows are learned from."""
    fill = transitions.source == transitions.sources.index("fill")
    column = decision.feature_names.index("tank_level")
    low, high = decision.level_bounds_m
    state = transitions.observations[transitions.stack_index[:, -1], column]
    level = low + state.astype(np.float64) * (high - low)
    skip = fill & (level < floor_m - 1e-9)
    split = np.where(skip, SUCCESSOR_ONLY, transitions.split).astype(transitions.split.dtype)
    return replace(transitions, split=split), int((fill & ~skip).sum())


def _setup_decision(config: TrainConfig, dataset: Dataset, transitions: Transitions) -> _Setup:
    """The objective problem: the chosen sets, n-step returns, η for ``simil-rem``."""
    assert dataset.path is not None
    decision = transitions.problem_config
    assert isinstance(decision, DecisionConfig)
    sets = config.sets or transitions.sources
    notes: dict[str, Any] = {"sets": list(sets), "source_rows": transitions.source_rows()}
    chosen = transitions
    if config.algo == SIMIL_REM:
        eta = decision_sets_eta(dataset.path, transitions)
        chosen = replace(
            transitions, reward=(transitions.reward + config.rho * eta).astype(np.float32)
        )
        notes["simil"] = {"rho": config.rho, "mean_eta": float(eta.mean())}
    chosen = n_step(chosen.select(chosen.source_mask(list(sets))), config.setting("n_step"))
    if "fill" in sets:
        chosen, notes["fill_rows"] = _fill_rows(chosen, decision, config.setting("fill_from"))
    network = {
        "n_features": decision.n_features,
        "stack": decision.stack,
        "n_actions": decision.n_actions,
        "encoder": config.setting("encoder") or "lstm",
    }
    algo = "rem" if config.algo == SIMIL_REM else config.algo
    learner = make_learner(algo, seed=config.seed, network=network, **learner_overrides(config))
    meta = {
        "decision": decision.to_dict(),
        "objective": transitions.reward_config.to_dict(),
        "n_step": config.setting("n_step"),
        "sets": list(sets),
    }
    return _Setup(chosen, learner, meta, notes)


def value_check(
    learner: Learner, transitions: Transitions, split: str = "train", source: str = "operators"
) -> dict[str, float | int]:
    """Q of the logged actions against their Monte Carlo return under the same reward.

    Over the rows of ``source`` in ``split`` of one-step transitions (decision transitions:
    the set ``source``; the paper's minute transitions are the recorded days already, and
    their return is discounted by the learner's γ): the mean of :math:`Q(s_t, a_t)` and of
    :math:`G_t`, their relative gap :math:`|\\bar Q - \\bar G| / |\\bar G|` (a policy is
    compared only when it is below 10 %), the mean absolute error and the correlation.
    """
    returns = monte_carlo_returns(transitions, learner.config.gamma)
    chosen = transitions.split_mask(split)
    if transitions.source is not None:
        chosen &= transitions.source_mask([source])
    rows = np.flatnonzero(chosen)
    if not len(rows):
        raise InputError(f"value check: no {source} rows in split {split!r}")
    q = np.empty(len(rows))
    for start in range(0, len(rows), 8192):
        chunk = rows[start : start + 8192]
        values = learner.q_values(transitions.obs(chunk))
        q[start : start + len(chunk)] = values[np.arange(len(chunk)), transitions.action[chunk]]
    g = returns[rows]
    gap = abs(q.mean() - g.mean()) / max(abs(g.mean()), 1e-9)
    return {
        "rows": len(rows),
        "q_mean": float(q.mean()),
        "return_mean": float(g.mean()),
        "relative_gap": float(gap),
        "mae": float(np.abs(q - g).mean()),
        "correlation": float(np.corrcoef(q, g)[0, 1]) if len(rows) > 1 else float("nan"),
        "agrees": bool(gap <= 0.10),
    }


def on_policy_value_check(
    learner: Learner,
    dataset: Dataset,
    decision: DecisionConfig,
    objective: ObjectiveConfig,
    days: Sequence[int],
    split: str = "eval",
) -> dict[str, float | int]:
    """Q of the policy's own decisions against the returns it then earns.

    The learner (as a :class:`~policies.decision_policy.DecisionAgent`) plays ``days`` of
    ``split`` in the simulator; on the decision transitions of those days, the gap between
    the mean of :math:`Q(s_j, π(s_j))` and the mean Monte Carlo return :math:`G_j` of the
    same reward (the figures of :func:`value_check`). Unlike the check on the operators'
    actions, both sides follow the same policy.
    """
    agent = DecisionAgent(learner, decision)
    runs, _ = play_days(agent, dataset, days, EnvConfig(split=split))
    played = decision_transitions([("policy", runs)], decision, objective)
    return value_check(learner, played, split=split, source="policy")


def selection_score(totals: dict[str, Any]) -> tuple[int, int, float]:
    """The order of candidates (smaller is better): violating days (any minute below the
    safety level or overflowing), then days with the quality condition missed, then the
    corrected energy against the record (%) — the report's rule
    (``app.reports.best_policy``) with the quality condition between its two terms."""
    return (
        int(totals["violating_days"]),
        int(totals["quality_missed_days"]),
        float(totals["energy_vs_recorded_pct"]),
    )


#: What a ``select`` line of the metrics keeps of a candidate's totals.
_SELECT_FIGURES = (
    "days",
    "violating_days",
    "quality_missed_days",
    "energy_vs_recorded_pct",
    "minutes_below_safety",
    "minutes_overflow",
    "pump_starts_per_day",
    "switches_per_day",
)


def _setup(
    config: TrainConfig,
    dataset: Dataset,
    transitions: Transitions,
    out: Path,
    resume: bool,
    hooks: _Hooks,
) -> _Setup:
    if config.objective:
        return _setup_decision(config, dataset, transitions)
    if config.algo == SIMIL_REM:
        return _setup_simil(config, dataset, transitions, out, resume, hooks)
    if config.algo == "fbc":
        return _setup_fbc(config, transitions)
    if config.algo == "topr":
        return _setup_topr(config, transitions, out, resume, hooks)
    network = {"encoder": config.encoder} if config.encoder else None
    learner = make_learner(
        config.algo, seed=config.seed, network=network, **learner_overrides(config)
    )
    return _Setup(transitions, learner)


def _check_days(dataset: Dataset, config: TrainConfig) -> None:
    """Refuse, before any work, a run whose training or evaluation days are missing: the
    learner trains on the train split and its summary plays the first ``eval_days`` days
    of the eval split."""
    problem = ProblemConfig()
    counts = split_day_counts(dataset.frame, problem)
    if not counts["train"]:
        raise InputError(missing_days_message(dataset.frame, "train", problem))
    if config.eval_days and not counts["eval"]:
        raise InputError(
            f"{missing_days_message(dataset.frame, 'eval', problem)}; train on it with "
            "--eval-days 0 (no evaluation days in the run's summary)"
        )
    if config.eval_days > counts["eval"]:
        raise InputError(
            f"--eval-days {config.eval_days}: the eval split has {counts['eval']} complete days"
        )


def train(
    data_dir: str | Path,
    out_dir: str | Path,
    config: TrainConfig,
    resume: bool = False,
    progress: Callable[[int, dict[str, float]], object] | None = None,
    cache_dir: str | Path | None = None,
    check: Callable[[], object] | None = None,
) -> TrainResult:
    """Run (or, with ``resume``, continue) the training of ``config`` on the set in ``data_dir``.

    ``progress`` is called after every update with the number of updates done and the
    latest figures (loss, Q-value). ``cache_dir``: where ``simil-rem`` runs share the k-NN
    policy's collected transitions (:func:`simil_cache_path`); None collects every time.
    ``check`` is called whenever a preparation phase (k selection, collection, TOPR's BC
    fit) reports progress: an exception raised from it (or from ``progress``) stops the
    run, which keeps its last checkpoint.
    """
    dataset = read_dataset(data_dir)
    _check_days(dataset, config)
    out = Path(out_dir)
    run = json.loads(json.dumps({"config": asdict(config), "dataset_sha256": dataset.sha256}))
    checkpoint_path = out / CHECKPOINT
    if resume:
        if not checkpoint_path.is_file():
            raise InputError(f"--resume: no {CHECKPOINT} in {out}")
        stored = json.loads((out / RUN).read_text())
        if stored != run:
            raise InputError(
                f"--resume: {out} holds a run of another configuration or data set; "
                "start a new one with another --out"
            )
    else:
        if out.exists() and any(out.iterdir()):
            raise InputError(f"--out {out} is not empty (use --resume, or another directory)")
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN).write_text(json.dumps(run, indent=2) + "\n")

    # The updates are too small to split across threads (measured): one thread leaves
    # the other core to sampling and evaluation.
    torch.set_num_threads(1)
    t_prepare = time.perf_counter()
    hooks = _Hooks(cache_dir, check)
    if config.objective:
        transitions = _decision_transitions(dataset, config, hooks)
    else:
        transitions = _transitions(dataset, config.reward)
    setup = _setup(config, dataset, transitions, out, resume, hooks)
    notes = {**setup.notes, "prepare_seconds": time.perf_counter() - t_prepare}
    # PER's β anneals from 0.4 to 1 over the whole run; N-step returns discount by γ.
    wanted = {"beta_steps": config.steps, "gamma": setup.learner.config.gamma}
    options = {k: v for k, v in wanted.items() if k in replay_options(config.replay)}
    replay = make_replay(
        config.replay, setup.transitions, split="train", seed=config.seed, **options
    )
    learner = setup.learner
    minute_reward = "pi1" if config.objective else config.reward  # the env's own figures
    env_config = replace(EnvConfig(), reward=minute_reward, split="eval")
    decision = setup.transitions.problem_config
    select_every = int(config.setting("select_every") or 0)
    select_days = int(config.setting("select_days") or 0)
    select_on: NDArray[np.int64] | None = None
    if isinstance(decision, DecisionConfig) and select_every and select_days:
        n_days = len(DayEpisodes(dataset.frame, "train", env_config.problem))
        if not n_days:
            raise InputError("candidate selection: the train split has no complete day")
        select_on = spread_days(n_days, select_days)
    selection: dict[str, Any] = {"candidates": [], "best": None}
    step = 0
    if resume:
        state = torch.load(checkpoint_path, weights_only=True)
        learner.load_state_dict(state["learner"])
        replay.load_state_dict(state["replay"])
        step = int(state["step"])
        selection = state.get("selection", selection)
        # Lines logged after the checkpoint will be logged again.
        lines = (out / METRICS).read_text().splitlines() if (out / METRICS).exists() else []
        kept = [line for line in lines if json.loads(line)["step"] <= step]
        (out / METRICS).write_text("".join(line + "\n" for line in kept))

    def acting() -> Any:  # noqa: ANN401 - a minute policy
        if isinstance(decision, DecisionConfig):
            return DecisionAgent(learner, decision)
        return learner.act

    def evaluate_days(chosen: int | None = None) -> dict[str, float | int]:
        figures = rollout(acting(), dataset, env_config, days=range(config.eval_days))
        record: dict[str, float | int] = {"step": step, **figures.as_dict()}
        if chosen is not None:  # the selected candidate's figures, after the last update
            record["policy_step"] = chosen
        _append(out / METRICS, {"kind": "eval", **record})
        return record

    def meta(extra: dict[str, Any]) -> dict[str, Any]:
        return {
            "algo": config.algo,
            "reward": config.reward,
            "replay": config.replay,
            "steps": step,
            "seed": config.seed,
            "dataset_sha256": dataset.sha256,
            # the minute observations the policy is called with (a decision learner builds
            # its own from them: "decision" in setup.meta)
            "problem": (
                ProblemConfig() if config.objective else transitions.problem_config
            ).to_dict(),
            "rewards": transitions.reward_config.to_dict(),
            **setup.meta,
            **extra,
        }

    def candidate() -> None:
        """Play the selection's training days; keep the learner if it is the best so far."""
        assert select_on is not None
        played = evaluate(
            acting(), dataset, EvalConfig(split="train", env=env_config), select_on.tolist()
        ).totals()
        record = {"step": step, **{k: played[k] for k in _SELECT_FIGURES}}
        _append(out / METRICS, {"kind": "select", **record})
        learner.save(out / CANDIDATES / f"step-{step:07d}.pt", meta({"candidate": record}))
        selection["candidates"].append(record)
        best = selection["best"]
        if best is None or selection_score(record) < selection_score(best["record"]):
            selection["best"] = {"record": record, "state": copy.deepcopy(learner.state_dict())}

    def save_checkpoint() -> None:
        state = {
            "learner": learner.state_dict(),
            "replay": replay.state_dict(),
            "step": step,
            "selection": selection,
        }
        write_atomically(checkpoint_path, lambda p: torch.save(state, p))

    t0 = time.perf_counter()
    window: dict[str, list[float]] = {}
    last_train: dict[str, float] = {}
    last_eval: dict[str, float | int] | None = None
    schedule = config.setting("lr_schedule") or "constant"
    while step < config.steps:
        if schedule == "linear":  # down to 5 % of the rate by the last update
            rate = learner.config.learning_rate * max(0.05, 1.0 - step / config.steps)
            for group in learner.optimizer.param_groups:
                group["lr"] = rate
        batch = replay.sample(learner.config.batch_size)
        figures = learner.update(batch)
        replay.update(batch.indices, learner.last_td_errors, q_values=learner.last_q_values)
        step += 1
        for key, value in figures.items():
            window.setdefault(key, []).append(value)
        if progress is not None:
            progress(step, figures)
        if step % config.log_every == 0 or step == config.steps:
            last_train = {k: float(np.mean(v)) for k, v in window.items()}
            _append(out / METRICS, {"kind": "train", "step": step, **last_train})
            window = {}
        if config.eval_every and step % config.eval_every == 0 and config.eval_days:
            last_eval = evaluate_days()
        if select_on is not None and (
            step == config.steps or (step % select_every == 0 and 2 * step >= config.steps)
        ):
            candidate()
        if step % config.checkpoint_every == 0 or step == config.steps:
            save_checkpoint()
    if config.eval_days and (last_eval is None or last_eval["step"] != step):
        last_eval = evaluate_days()
    extra: dict[str, Any] = {}
    best = selection["best"]
    if best is not None:
        assert select_on is not None  # candidates are only made where days are played
        if best["record"]["step"] != step:
            learner.load_state_dict(best["state"])
        chosen = {
            "rule": "fewest violating days, then fewest days with quality missed, then least "
            "corrected energy (%) on the training days played, unshielded",
            "split": "train",
            "days": len(select_on),
            "chosen_step": best["record"]["step"],
            "candidates": selection["candidates"],
        }
        notes["selection"] = chosen
        extra["selection"] = chosen
        extra["policy_step"] = best["record"]["step"]
        if config.eval_days and best["record"]["step"] != step:
            last_eval = evaluate_days(best["record"]["step"])
    if not isinstance(learner, BC):  # imitation learners have no values to check
        check_figures = value_check(learner, transitions)
        notes["value_check"] = check_figures
        extra["value_check"] = check_figures
        _append(out / METRICS, {"kind": "value_check", "step": step, **check_figures})
        if isinstance(decision, DecisionConfig) and config.eval_days:
            objective = transitions.reward_config
            assert isinstance(objective, ObjectiveConfig)
            own = on_policy_value_check(
                learner, dataset, decision, objective, range(config.eval_days)
            )
            notes["value_check_on_policy"] = own
            extra["value_check_on_policy"] = own
            _append(out / METRICS, {"kind": "value_check_on_policy", "step": step, **own})
    learner.save(out / POLICY, meta(extra))  # written atomically by the learner
    seconds = time.perf_counter() - t0
    return TrainResult(out, step, seconds, last_train, last_eval, notes)
