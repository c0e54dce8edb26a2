"""Policies by name: what ``pumpsched evaluate``, ``pumpsched report`` and the service accept.

A *policy spec* is one of

``recorded``
    the operators' actions replayed (the "real world" row);
``operator``
    the operator emulation deciding in closed loop
    (:class:`~policies.operator_policy.OperatorPolicy`);
``optimum``
    the perfect-foresight optimum of each day (:func:`policies.optimum.optimum_days`),
    evaluated as fixed day schedules;
``optimum:Nd`` (N = 1 … 7), ``optimum:multiday`` (= ``optimum:7d``)
    the multi-day optimum (:func:`policies.optimum.optimum_windows`): the period in
    windows of N consecutive days, each ending at the recorded level, evaluated as the
    chained days of each window (:func:`evaluate_optimum_windows`);
a path
    a learner artifact (``policy.pt``), a SIMIL k-NN policy (``simil.npz``) or a training
    run directory (its ``policy.pt``);
``mpc``
    the receding-horizon planner (:mod:`policies.mpc`): the optimum re-planned every hour
    on the data set's demand forecaster, minimising the evaluation's tariff; ``mpc:flat``
    minimises energy instead, ``mpc:perfect`` plans on the true demand;
``shield:SPEC``
    SPEC (a learned policy, SIMIL, the operator emulation or ``mpc``) behind the safety
    shield (:class:`~policies.shield.SafetyShield`).

:func:`evaluate_spec` evaluates one spec on days of a data set; :func:`describe_policy`
gives a spec's provenance without evaluating it; :func:`check_specs` resolves a list of
specs for a period of a given length before any of them is evaluated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from policies.decision_policy import DecisionAgent, decision_config_of
from policies.evaluation import RECORDED, EvalConfig, Evaluation, Policy, evaluate
from policies.learners import Learner
from policies.mpc import FORECASTER_FILE, MPC, dataset_mpc, is_mpc_spec, mpc_options
from policies.operator_policy import OperatorPolicy
from policies.optimum import MAX_WINDOW_DAYS, check_window_days, optimum_days, optimum_windows
from policies.pump_model import pump_model
from policies.shield import SafetyShield
from policies.simil import SimilPolicy
from simulator.dataset import Dataset
from simulator.env import DayEpisodes
from simulator.errors import InputError
from simulator.network import build_network
from simulator.problem import ProblemConfig

__all__ = [
    "BUILT_IN",
    "OPERATOR",
    "OPTIMUM",
    "SHIELD_PREFIX",
    "PolicyInfo",
    "check_specs",
    "describe_policy",
    "evaluate_optimum",
    "evaluate_optimum_windows",
    "evaluate_spec",
    "load_policy",
    "optimum_window_days",
]

OPERATOR = "operator"
OPTIMUM = "optimum"
SHIELD_PREFIX = "shield:"
#: ``optimum:multiday`` is the multi-day optimum of the longest window.
MULTIDAY = "multiday"
#: The specs that name no file.
BUILT_IN = (RECORDED, OPERATOR, OPTIMUM)
POLICY_FILE = "policy.pt"
SIMIL_FILE = "simil.npz"


@dataclass(frozen=True)
class PolicyInfo:
    """Where a policy comes from.

    ``name`` is its label in tables (``rem-pi1-s0``, ``simil-k3``, ``shield:…``);
    ``algo``, ``reward`` and ``seed`` come from a learner artifact, ``meta`` is the
    artifact's metadata (data-set hash, problem, …).
    """

    spec: str
    name: str
    kind: str
    source: str
    algo: str | None = None
    reward: str | None = None
    seed: int | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def optimum_window_days(spec: str) -> int | None:
    """The window (days) of a multi-day optimum spec ``optimum:Nd`` or ``optimum:multiday``
    (7 days), ``None`` for any spec that is not ``optimum:…``; ``InputError`` naming the
    problem for a malformed one (``optimum:8d``, ``optimum:week``)."""
    spec = spec.strip()
    if not spec.startswith(OPTIMUM + ":"):
        return None
    option = spec.removeprefix(OPTIMUM + ":").strip()
    if option == MULTIDAY:
        return MAX_WINDOW_DAYS
    number = option.removesuffix("d")
    if option.endswith("d") and number.isdigit():
        try:
            return check_window_days(int(number))
        except InputError as error:
            raise InputError(f"policy {spec!r}: {error}") from None
    raise InputError(
        f"policy {spec!r}: the optimum's options are optimum:Nd (a window of N = 1 to "
        f"{MAX_WINDOW_DAYS} days) and optimum:{MULTIDAY} (= optimum:{MAX_WINDOW_DAYS}d)"
    )


def _artifact(path: Path) -> Path:
    if path.is_dir():
        for name in (POLICY_FILE, SIMIL_FILE):
            if (path / name).is_file():
                return path / name
        raise InputError(
            f"policy {path}: the directory holds neither {POLICY_FILE} nor {SIMIL_FILE}"
        )
    if not path.is_file():
        raise InputError(
            f"policy {str(path)!r}: no such file, and not one of {', '.join(BUILT_IN)} "
            f"(or {SHIELD_PREFIX}SPEC)"
        )
    return path


def load_policy(spec: str) -> tuple[Policy | str, PolicyInfo]:
    """The policy of ``spec`` (a batched callable, or ``"recorded"``/``"optimum"``) and its
    provenance. ``InputError`` on an unknown name or an unreadable file."""
    spec = spec.strip()
    unshielded = spec.removeprefix(SHIELD_PREFIX).strip()
    if is_mpc_spec(unshielded):  # built from the data set it is evaluated on: evaluate_spec
        mpc_options(unshielded)
        kind = MPC if unshielded == spec else "shield"
        return spec, PolicyInfo(spec, spec, kind, "built-in")
    if spec.startswith(SHIELD_PREFIX):
        inner, info = load_policy(spec.removeprefix(SHIELD_PREFIX))
        if isinstance(inner, str):
            raise InputError(f"policy {spec!r}: the shield wraps a deciding policy, not {inner!r}")
        shielded = replace(info, spec=spec, name=SHIELD_PREFIX + info.name, kind="shield")
        # the shield reads the observation with the policy's own normalisation bounds
        problem = info.meta.get("problem")
        config = ProblemConfig.from_dict(problem) if isinstance(problem, dict) else None
        return SafetyShield(inner, pump_model(), problem=config), shielded
    if spec in (RECORDED, OPTIMUM):
        return spec, PolicyInfo(spec, spec, spec, "built-in")
    window = optimum_window_days(spec)
    if window is not None:
        return spec, PolicyInfo(spec, f"{OPTIMUM}:{window}d", OPTIMUM, "built-in")
    if spec == OPERATOR:
        return OperatorPolicy(), PolicyInfo(spec, OPERATOR, OPERATOR, "built-in")
    path = _artifact(Path(spec))
    if path.suffix == ".npz":
        simil = SimilPolicy.load(path)
        info = PolicyInfo(spec, f"simil-k{simil.k}", "simil", str(path), meta=dict(simil.meta))
        return simil.act, info
    learner = Learner.load(path)
    meta = dict(learner.meta)
    reward, seed = meta.get("reward"), meta.get("seed")
    algo = str(meta.get("algo", learner.algo))
    name = "-".join(str(p) for p in (algo, reward, None if seed is None else f"s{seed}") if p)
    decision = decision_config_of(meta)
    # a learner of the decision problem acts every decision_minutes on its own observation
    policy: Policy = learner.act if decision is None else DecisionAgent(learner, decision)
    return policy, PolicyInfo(
        spec,
        name,
        "learner",
        str(path),
        algo=algo,
        reward=None if reward is None else str(reward),
        seed=None if seed is None else int(seed),
        meta=meta,
    )


def describe_policy(spec: str) -> PolicyInfo:
    """The provenance of ``spec`` (loads the artifact)."""
    return load_policy(spec)[1]


def check_specs(
    specs: Sequence[str], days: int, folder: str | Path | None = None
) -> list[PolicyInfo]:
    """Resolve every spec of ``specs`` for a period of ``days`` days before any policy is
    evaluated (:func:`describe_policy`: an unknown name, a missing or unreadable file, a
    bad ``mpc`` or ``optimum`` option) and check that each multi-day optimum's window fits
    the period (``optimum:Nd`` needs at least N days) and, given the data set's
    ``folder``, that an ``mpc`` that forecasts finds the set's forecaster there (as
    :func:`policies.mpc.dataset_mpc` will look for it). Returns the specs' provenance.

    Raises
    ------
    InputError
        Naming the first spec at fault; also for two specs of one policy name.
    """
    infos: list[PolicyInfo] = []
    for spec in specs:
        try:
            info = describe_policy(spec)
        except InputError as error:
            text = str(error)
            raise (error if repr(spec.strip()) in text else InputError(
                f"policy {spec.strip()!r}: {text}")) from None  # fmt: skip
        window = optimum_window_days(spec)
        if window is not None and window > days:
            raise InputError(
                f"policy {spec.strip()!r}: the multi-day optimum plans windows of {window} "
                f"days and the period has {days}: evaluate at least {window} days, or give "
                f"a window of at most {days} (optimum:{days}d)"
            )
        inner = spec.strip().removeprefix(SHIELD_PREFIX).strip()
        if folder is not None and is_mpc_spec(inner) and "perfect" not in mpc_options(inner):
            path = Path(folder) / FORECASTER_FILE
            if not path.is_file():
                raise InputError(
                    f"policy {spec.strip()!r}: no forecaster at {path}; train one with "
                    f"`pumpsched forecast train {folder}` (or use mpc:perfect)"
                )
        infos.append(info)
    names = [info.name for info in infos]
    for i, name in enumerate(names):
        if name in names[:i]:
            first = specs[names.index(name)].strip()
            raise InputError(
                f"policies {first!r} and {specs[i].strip()!r} have one name, {name!r}: "
                "give policies of distinct names"
            )
    return infos


def evaluate_optimum(
    dataset: Dataset, config: EvalConfig, days: Sequence[int] | None = None
) -> Evaluation:
    """The optimum of each day (recorded end level as its terminal level), re-simulated and
    judged by :func:`~policies.evaluation.evaluate` like any other policy."""
    env = config.env
    if days is None:
        days = range(len(DayEpisodes(dataset.frame, config.split, env.problem)))
    chosen = list(days)
    network = build_network(env.network)
    results = optimum_days(
        dataset, config.split, chosen, network=network, engine_config=env.engine,
        problem=env.problem, tariff_per_kwh=config.tariff,
    )  # fmt: skip
    schedules = np.stack([r.schedule.plan.actions for r in results]).astype(np.int64)
    return evaluate(schedules, dataset, config, chosen, name=OPTIMUM)


def evaluate_optimum_windows(
    dataset: Dataset,
    config: EvalConfig,
    days: Sequence[int] | None = None,
    horizon_days: int = MAX_WINDOW_DAYS,
) -> Evaluation:
    """The multi-day optimum (windows of ``horizon_days``), judged by
    :func:`~policies.evaluation.evaluate` like any other policy: each window's first day
    from its recorded 00:00 level, its other days continuing the window's schedule from
    the re-simulated level at their 00:00 (``start_states``), and the stored-water
    correction once per window, on its last day. Named ``optimum:Nd``."""
    env = config.env
    if days is None:
        days = range(len(DayEpisodes(dataset.frame, config.split, env.problem)))
    chosen = list(days)
    network = build_network(env.network)
    windows = optimum_windows(
        dataset, config.split, chosen, horizon_days=horizon_days, network=network,
        engine_config=env.engine, problem=env.problem, tariff_per_kwh=config.tariff,
    )  # fmt: skip
    schedules = np.concatenate([w.day_actions() for w in windows]).astype(np.int64)
    starts: list[tuple[float, int] | None] = []
    for w in windows:
        starts += [None, *w.day_starts()[1:]]
    order = [d for w in windows for d in w.days]
    return evaluate(
        schedules, dataset, config, order, name=f"{OPTIMUM}:{horizon_days}d", start_states=starts
    )


def evaluate_spec(
    spec: str, dataset: Dataset, config: EvalConfig, days: Sequence[int] | None = None
) -> tuple[Evaluation, PolicyInfo]:
    """Evaluate the policy of ``spec`` on ``days`` of ``config.split``."""
    inner = spec.strip().removeprefix(SHIELD_PREFIX)
    if is_mpc_spec(inner):  # the planner forecasts from the data set it is evaluated on
        problem = config.env.problem
        planner = dataset_mpc(inner, dataset.frame, dataset.path, config.tariff, problem)
        shielded = inner != spec.strip()
        decide: Policy = (
            SafetyShield(planner, pump_model(), problem=problem) if shielded else planner
        )
        name = SHIELD_PREFIX + inner if shielded else inner
        info = PolicyInfo(spec, name, "shield" if shielded else MPC, "built-in")
        return evaluate(decide, dataset, config, days, name=name), info
    policy, info = load_policy(spec)
    if policy == OPTIMUM:
        return evaluate_optimum(dataset, config, days), info
    window = optimum_window_days(spec)
    if window is not None:
        return evaluate_optimum_windows(dataset, config, days, window), info
    return evaluate(policy, dataset, config, days, name=info.name), info
