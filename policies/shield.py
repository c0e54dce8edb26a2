"""A safety shield: any policy's action is checked against the tank's limits before it runs.

Before an action is applied the shield looks ahead ``lookahead_minutes`` (45 min by
default) on the tabulated pump model (:mod:`policies.pump_model`). The action a is held
for ``commit_minutes`` c (5 min, the time to react), then the *recovery* runs for the rest
of the window — the largest pump (one that has not run today if there is one) on the low
side, NOP on the high side — and the level must stay at or above the safety level plus a
margin under a *high* demand estimate, and at or below the tank's maximum minus a margin
under a *low* one::

    min_t h_t(a ⟶ largest pump, d·(1 + δ)) ≥ h_safe + m_s
    max_t h_t(a ⟶ NOP,          d·(1 − δ)) ≤ h_max − m_o

with d the demand ahead — the recorded (or forecast) demand of the coming steps when the
shield is given it, else the current demand held (persistence) — and δ
``demand_margin``: a is safe if the tank can still be saved after it. (With c equal to the
window, a is held throughout: a stricter but myopic check, see :class:`ShieldConfig`.)
An action that passes is applied unchanged. Otherwise the shield substitutes **the
cheapest safe action**, in this order:

1. among the safe actions, those that start no pump that has already run today (NOP, the
   running pump and the unused pumps) before those that do;
2. then the least electric power at the current level (NOP = 0 kW first, then NP4, NP3,
   NP2, NP1 for the reference plant);
3. if no action is safe: the one whose worst level over the window stays farthest inside
   the limits (the largest pump when the tank runs low, NOP when it runs full).

Each substitution counts as an intervention (per episode: :attr:`SafetyShield.interventions`).

Hysteresis, so that the shield does not switch a pump on and off every minute:

* a pump the shield starts because the level runs low (a *rescue*) keeps running, whatever
  the policy proposes, until the level reaches ``release_level_m`` and it has run
  ``min_rescue_minutes`` — unless the policy itself proposes another safe pump that has
  not run today; if the rescue pump stops being safe (too small for the demand), the
  cheapest safe pump takes over;
* after the shield stops a pump because the tank runs full, pumps stay off until the
  level has fallen to ``resume_level_m`` (or NOP itself would become unsafe).

The shield works on batches — :class:`SafetyShield` is itself a policy for
:func:`policies.evaluation.rollout` and :func:`policies.evaluation.evaluate`: it reads
level, demand, previous action and time of day from the observation as
:mod:`simulator.problem` lays it out, keeps per episode the pumps used today and the
latches (reset at 00:00), and takes the days' demand for its look-ahead from
``evaluate``'s ``start_days`` call (or ``demand_m3h``) — and for a single recommendation:
:func:`shield_verdict`, the API's "shield's verdict", stateless, from a
:class:`~policies.pump_model.PlantState` and a demand forecast.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policies.pump_model import PlantState, PumpModel, pump_model
from simulator.constraints import OperatingLimits
from simulator.dataset import Dataset
from simulator.env import DayEpisodes
from simulator.errors import InputError
from simulator.problem import ProblemConfig, as_float_array

__all__ = [
    "SafetyShield",
    "ShieldConfig",
    "ShieldVerdict",
    "recorded_demand",
    "shield_verdict",
]

Policy = Callable[[NDArray[np.float32]], NDArray[np.int64]]

_FREE, _RESCUE, _BLOCK = 0, 1, 2
#: Score offsets of the substitution order (kW scale: far above any pump's power).
_RESTART_RANK = 1e6
_UNSAFE_RANK = 1e9


@dataclass(frozen=True)
class ShieldConfig:
    """How the shield looks ahead and substitutes.

    Parameters
    ----------
    lookahead_minutes
        Length of the look-ahead window (min); 30–60 min is a pump's reaction time.
    commit_minutes
        c: the proposed action is held for c minutes (the time to react), then the
        recovery runs for the rest of the window — the largest pump (one that has not run
        today if possible) for the low side, NOP for the high side. c =
        ``lookahead_minutes`` holds the action over the whole window instead: the shield
        then acts earlier, but cannot tell that a small pump is only delaying an
        emptying that a larger one could still stop (on a generated hot day of
        30,000 m³ it let an always-NOP policy's tank fall below 3 m for 296 min; c = 5
        kept it above).
    demand_forecast
        ``"known"``: look ahead on the demand of the episodes' days when the shield is
        given it (``demand_m3h``, or :meth:`SafetyShield.start_days` as
        :func:`policies.evaluation.evaluate` calls it), else hold the current demand;
        ``"persistence"``: always hold the current demand (no foresight at all).
    safety_margin_m
        The window's lowest level must stay this far above the safety level (m).
    overflow_margin_m
        The window's highest level must stay this far below the tank's maximum (m).
    demand_margin
        δ: relative error allowed on the demand ahead (0.1 = ±10 %).
    release_level_m
        A rescue pump runs until the level reaches this (m).
    min_rescue_minutes
        …and for at least this long (min).
    resume_level_m
        After a stop for a full tank, pumps stay off until the level falls to this (m).
    limits
        The operating limits (safety level).
    """

    lookahead_minutes: int = 45
    commit_minutes: int = 5
    demand_forecast: str = "known"
    safety_margin_m: float = 0.05
    overflow_margin_m: float = 0.10
    demand_margin: float = 0.10
    release_level_m: float = 4.5
    min_rescue_minutes: int = 30
    resume_level_m: float = 9.0
    limits: OperatingLimits = field(default_factory=OperatingLimits)

    def __post_init__(self) -> None:
        for name in ("lookahead_minutes", "commit_minutes", "min_rescue_minutes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"{name} {value!r}: it must be a whole number >= 0")
        if self.lookahead_minutes < 1:
            raise InputError("lookahead_minutes: it must be at least 1")
        commit = self.commit_minutes
        if isinstance(commit, bool) or not 1 <= commit <= self.lookahead_minutes:
            raise InputError(
                f"commit_minutes {commit!r}: it must be a whole number in "
                f"1..{self.lookahead_minutes} (the look-ahead)"
            )
        for name in (
            "safety_margin_m",
            "overflow_margin_m",
            "demand_margin",
            "release_level_m",
            "resume_level_m",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InputError(f"{name} {value!r}: it must be a finite number >= 0")
        if self.demand_forecast not in ("known", "persistence"):
            raise InputError(
                f"demand_forecast {self.demand_forecast!r}: expected 'known' or 'persistence'"
            )
        if self.demand_margin >= 1:
            raise InputError(f"demand_margin {self.demand_margin}: it must be below 1")


#: The settings of a verdict given none (a frozen dataclass: shared).
_DEFAULT_CONFIG = ShieldConfig()


# ---------------------------------------------------------------------- the core check
@dataclass(frozen=True)
class _Outlook:
    """Every action over the window, per episode: ``(B, A)`` arrays."""

    low_m: NDArray[np.float64]
    high_m: NDArray[np.float64]
    low_ok: NDArray[np.bool_]
    high_ok: NDArray[np.bool_]
    margin_m: NDArray[np.float64]
    power_kw: NDArray[np.float64]

    @property
    def safe(self) -> NDArray[np.bool_]:
        result: NDArray[np.bool_] = self.low_ok & self.high_ok
        return result


def _outlook(
    model: PumpModel,
    level_m: NDArray[np.float64],
    demand_ahead: NDArray[np.float64],
    fresh: NDArray[np.bool_],
    config: ShieldConfig,
    candidates: NDArray[np.int64] | None = None,
) -> _Outlook:
    """The ``candidates`` (B, C) (default: every action) over the window from ``level_m``
    (B,) against ``demand_ahead`` (B, L) raised and lowered by δ — held for the commitment,
    then the recovery — with the extreme levels, the checks and the current power."""
    n = model.n_actions
    rows = len(level_m)
    acts = (
        np.broadcast_to(np.arange(n), (rows, n))
        if candidates is None
        else np.asarray(candidates, dtype=np.int64)
    )
    steps = demand_ahead.shape[1]
    commit = min(steps, max(1, round(config.commit_minutes * 60 / model.step_seconds)))
    # (B, 2, 1, L): the high demand estimate (for the low side), then the low one
    factors = np.array([1.0 + config.demand_margin, 1.0 - config.demand_margin])
    demand = demand_ahead[:, None, None, :] * factors[None, :, None, None]
    held, _ = model.integrate(level_m[:, None, None], acts[:, None, :], demand[..., :commit])
    low, high = held[:, 0].min(axis=-1), held[:, 1].max(axis=-1)
    if commit < steps:
        # recovery: the largest pump that starts no second time (else the largest), or NOP
        flow = model.flow_at(level_m[:, None], np.arange(n)[None, :]) + _RESTART_RANK * fresh
        flow[:, 0] = -np.inf
        recovery = np.stack((np.argmax(flow, axis=1), np.zeros(rows, dtype=np.int64)), axis=1)
        after, _ = model.integrate(held[..., -1], recovery[:, :, None], demand[..., commit:])
        low = np.minimum(low, after[:, 0].min(axis=-1))
        high = np.maximum(high, after[:, 1].max(axis=-1))
    low_limit = config.limits.safety_level_m + config.safety_margin_m
    high_limit = model.max_level_m - config.overflow_margin_m
    margin = np.minimum(low - low_limit, high_limit - high)
    power = model.power_at(level_m[:, None], acts)
    return _Outlook(low, high, low >= low_limit, high <= high_limit, margin, power)


def _merged(
    batch: int, n: int, parts: Sequence[tuple[NDArray[np.intp], NDArray[np.int64], _Outlook]]
) -> _Outlook:
    """``(B, A)`` outlook from ``parts``: each gives the episodes ``rows`` (R,), the actions
    ``candidates`` (R, C) and their outlook (R, C). Entries no part gives count as unsafe
    and are never chosen."""
    arrays = []
    for name, fill in (
        ("low_m", np.nan),
        ("high_m", np.nan),
        ("low_ok", False),
        ("high_ok", False),
        ("margin_m", -np.inf),
        ("power_kw", np.inf),
    ):
        dtype = getattr(parts[0][2], name).dtype
        table = np.full((batch, n), fill, dtype=dtype)
        for rows, candidates, outlook in parts:
            table[rows[:, None], candidates] = getattr(outlook, name)
        arrays.append(table)
    return _Outlook(*arrays)


def _fresh(
    model: PumpModel, used: NDArray[np.int64], previous: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """``(B, A)``: taking the action starts no pump that has already run today."""
    actions = np.arange(model.n_actions)[None, :]
    bits = np.concatenate(([0], 1 << np.arange(model.n_actions - 1)))[None, :]
    fresh: NDArray[np.bool_] = (
        (actions == 0) | (actions == previous[:, None]) | ((used[:, None] & bits) == 0)
    )
    return fresh


def _cheapest(
    outlook: _Outlook, fresh: NDArray[np.bool_], pumps_only: NDArray[np.bool_] | None = None
) -> NDArray[np.int64]:
    """The substitution order of the module docstring, per episode."""
    score = outlook.power_kw + _RESTART_RANK * ~fresh + _UNSAFE_RANK * ~outlook.safe
    margin = outlook.margin_m.copy()
    if pumps_only is not None:
        score[pumps_only, 0] = np.inf
        margin[pumps_only, 0] = -np.inf
    best = np.argmin(score, axis=1)
    none_safe = ~np.take_along_axis(outlook.safe, best[:, None], axis=1)[:, 0]
    result: NDArray[np.int64] = np.where(none_safe, np.argmax(margin, axis=1), best).astype(
        np.int64
    )
    return result


# ---------------------------------------------------------------------- single verdict
@dataclass(frozen=True)
class ShieldVerdict:
    """The shield's view of one proposed action.

    Attributes
    ----------
    proposed, action
        The proposed action and the one to apply (names; equal when it passes).
    safe
        The proposed action keeps the limits over the window.
    intervened
        The shield substitutes another action.
    reason
        Why, in a sentence (empty when it passes).
    proposed_min_level_m, proposed_max_level_m
        The proposed action's lowest (high demand) and highest (low demand) level over the
        window (m).
    action_min_level_m, action_max_level_m
        The same for the action applied (m).
    lookahead_minutes
        The window (min).
    """

    proposed: str
    action: str
    safe: bool
    intervened: bool
    reason: str
    proposed_min_level_m: float
    proposed_max_level_m: float
    action_min_level_m: float
    action_max_level_m: float
    lookahead_minutes: int

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return dict(self.__dict__)


def _window(
    demand_m3h: ArrayLike, steps: int, field_name: str = "demand_m3h"
) -> NDArray[np.float64]:
    """The demand of the window's steps: a forecast (held at its last value) or a scalar."""
    values = np.atleast_1d(np.asarray(demand_m3h, dtype=np.float64))
    demand = as_float_array(values, field_name)
    if len(demand) == 0:
        raise InputError(f"{field_name} is empty: give the demand ahead (m³/h)")
    if (demand < 0).any():
        raise InputError(f"{field_name} must be >= 0 (m³/h)")
    if len(demand) >= steps:
        return demand[:steps]
    return np.concatenate((demand, np.full(steps - len(demand), demand[-1])))


def _reason(outlook: _Outlook, proposed: int, config: ShieldConfig, model: PumpModel) -> str:
    name, window = model.actions[proposed], config.lookahead_minutes
    held = config.commit_minutes >= window
    if not outlook.low_ok[0, proposed]:
        after = "" if held else " even with the largest pump after it"
        return (
            f"{name} for {config.commit_minutes} min would let the level fall to "
            f"{outlook.low_m[0, proposed]:.2f} m within {window} min{after} "
            f"(limit {config.limits.safety_level_m + config.safety_margin_m:.2f} m)"
        )
    after = "" if held else " even with every pump off after it"
    return (
        f"{name} for {config.commit_minutes} min would raise the level to "
        f"{outlook.high_m[0, proposed]:.2f} m within {window} min{after} "
        f"(limit {model.max_level_m - config.overflow_margin_m:.2f} m)"
    )


def shield_verdict(
    state: PlantState,
    proposed: str | int,
    demand_m3h: ArrayLike,
    *,
    model: PumpModel | None = None,
    config: ShieldConfig | None = None,
) -> ShieldVerdict:
    """The shield's verdict on one proposed action (stateless: no latches).

    Parameters
    ----------
    state
        The plant now (level, running action, pumps used today).
    proposed
        The proposed action (name or index).
    demand_m3h
        The demand ahead (m³/h): a forecast per engine step from now (held at its last
        value to fill the window), or one number (held).
    model, config
        The tabulated pump model (default: the reference's) and the shield's settings.
    """
    config = config or _DEFAULT_CONFIG
    model = model or pump_model()
    checked = state.checked(model)
    index = model.action_index(proposed, "proposed")
    steps = max(1, round(config.lookahead_minutes * 60 / model.step_seconds))
    window = _window(demand_m3h, steps)[None, :]
    fresh = _fresh(model, np.array([checked.used_mask]), np.array([checked.previous]))
    level = np.array([checked.level_m])
    # The proposal alone first (each trajectory is integrated on its own: the same numbers
    # as in the whole table); the whole table only when a substitute must be chosen.
    own = _outlook(model, level, window, fresh, config, np.array([[index]]))
    if bool(own.safe[0, 0]):
        low, high = float(own.low_m[0, 0]), float(own.high_m[0, 0])
        return ShieldVerdict(
            proposed=model.actions[index],
            action=model.actions[index],
            safe=True,
            intervened=False,
            reason="",
            proposed_min_level_m=low,
            proposed_max_level_m=high,
            action_min_level_m=low,
            action_max_level_m=high,
            lookahead_minutes=config.lookahead_minutes,
        )
    outlook = _outlook(model, level, window, fresh, config)
    safe = bool(outlook.safe[0, index])
    chosen = index if safe else int(_cheapest(outlook, fresh)[0])
    return ShieldVerdict(
        proposed=model.actions[index],
        action=model.actions[chosen],
        safe=safe,
        intervened=chosen != index,
        reason="" if safe else _reason(outlook, index, config, model),
        proposed_min_level_m=float(outlook.low_m[0, index]),
        proposed_max_level_m=float(outlook.high_m[0, index]),
        action_min_level_m=float(outlook.low_m[0, chosen]),
        action_max_level_m=float(outlook.high_m[0, chosen]),
        lookahead_minutes=config.lookahead_minutes,
    )


# ---------------------------------------------------------------------- batched shield
def recorded_demand(
    dataset: Dataset,
    split: str | None,
    days: Sequence[int | str],
    problem: ProblemConfig | None = None,
) -> NDArray[np.float64]:
    """``(B, steps)``: the recorded demand (m³/h) of each chosen day, in the given order,
    for a shield that looks ahead on the demand the episodes will face."""
    episodes = DayEpisodes(dataset.frame, split, problem or ProblemConfig())
    return np.stack([episodes.demand(episodes.index_of(d)) for d in days])


class SafetyShield:
    """A batched policy wrapped by the safety shield (see the module docstring).

    Parameters
    ----------
    policy
        Any batched policy: observations ``(B, stack, features)`` → actions ``(B,)``.
    model
        The tabulated pump model (default: the reference network's, cached).
    config
        The shield's settings (default: :class:`ShieldConfig` with ``problem``'s limits).
    problem
        The observation layout, normalisation bounds and operating limits the policy is
        run with.
    demand_m3h
        Optional ``(B, steps)`` demand of each episode's day (m³/h; e.g.
        :func:`recorded_demand`): the window then uses the demand ahead instead of
        holding the current one. Indexed by the observation's time of day.

    Attributes
    ----------
    interventions
        ``(B,)`` steps at which the shield replaced the policy's action, per episode since
        the last :meth:`reset` (not reset at midnight).
    overrides
        ``(B,)`` runs of consecutive replaced steps: how often the shield stepped in (a
        rescue that holds a pump for 40 minutes is one override of 40 interventions).
    rescues, stops
        ``(B,)`` rescue latches started (low level) and stops for a full tank.
    """

    def __init__(
        self,
        policy: Policy,
        model: PumpModel | None = None,
        config: ShieldConfig | None = None,
        problem: ProblemConfig | None = None,
        demand_m3h: ArrayLike | None = None,
    ) -> None:
        self.policy = policy
        self.model = model or pump_model()
        self.problem = problem or ProblemConfig()
        # without settings of its own, the shield keeps the limits the policy is judged by
        self.config = config or ShieldConfig(limits=self.problem.limits)
        names = self.problem.feature_names
        if self.problem.actions != self.model.actions:
            raise InputError(
                f"shield: the problem's actions {self.problem.actions} are not the pump "
                f"model's {self.model.actions}"
            )
        self._columns = {
            name: names.index(name)
            for name in ("tank_level", "demand", "previous_action", "time_of_day")
        }
        bounds = self.problem.feature_bounds
        self._bounds = {name: bounds[i] for name, i in self._columns.items()}
        self._steps = max(1, round(self.config.lookahead_minutes * 60 / self.model.step_seconds))
        self._demand: NDArray[np.float64] | None = None
        if demand_m3h is not None:
            self.set_demand(demand_m3h)
        self.reset(0)

    # ------------------------------------------------------------------ state
    def set_demand(self, demand_m3h: ArrayLike | None) -> None:
        """Give (or, with ``None``, drop) the ``(B, steps)`` demand of the episodes' days."""
        if demand_m3h is None:
            self._demand = None
            return
        table = np.asarray(demand_m3h, dtype=np.float64)
        if table.ndim != 2 or not np.isfinite(table).all() or (table < 0).any():
            raise InputError("shield demand_m3h: a (episodes, steps) array of finite m³/h >= 0")
        self._demand = table

    def start_days(self, dates: Sequence[Any], demand_m3h: ArrayLike) -> None:
        """New day episodes: ``dates`` and their ``(days, steps)`` demand (m³/h).

        :func:`policies.evaluation.evaluate` calls this before the first step; it is
        passed on to the wrapped policy if it plans days too. The counts start afresh and,
        with ``demand_forecast="known"``, the demand becomes the look-ahead.
        """
        inner = getattr(self.policy, "start_days", None)
        if callable(inner):
            inner(dates, demand_m3h)
        self.reset(len(dates))
        if self.config.demand_forecast == "known":
            self.set_demand(demand_m3h)

    def reset(self, batch: int) -> None:
        """Forget every episode's state and counts; ``batch`` episodes follow."""
        self._used = np.zeros(batch, dtype=np.int64)
        self._latch = np.zeros(batch, dtype=np.int64)
        self._latch_pump = np.zeros(batch, dtype=np.int64)
        self._latch_steps = np.zeros(batch, dtype=np.int64)
        self.interventions = np.zeros(batch, dtype=np.int64)
        self.overrides = np.zeros(batch, dtype=np.int64)
        self._overriding = np.zeros(batch, dtype=bool)
        self.rescues = np.zeros(batch, dtype=np.int64)
        self.stops = np.zeros(batch, dtype=np.int64)

    @property
    def total_interventions(self) -> int:
        """Interventions summed over the episodes."""
        return int(self.interventions.sum())

    def _decode(self, obs: NDArray[np.float32], column: str) -> NDArray[np.float64]:
        low, high = self._bounds[column]
        values = obs[:, -1, self._columns[column]].astype(np.float64)
        result: NDArray[np.float64] = low + values * (high - low)
        return result

    def _demand_ahead(
        self, step: NDArray[np.int64], current: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``(B, L)`` demand of the window: the episodes' own ahead, or the current held."""
        if self._demand is None or self.config.demand_forecast == "persistence":
            return np.repeat(current[:, None], self._steps, axis=1)
        table = self._demand
        if len(table) != len(step):
            raise InputError(f"shield: demand of {len(table)} days for {len(step)} episodes")
        index = np.minimum(step[:, None] + np.arange(self._steps)[None, :], table.shape[1] - 1)
        ahead: NDArray[np.float64] = np.take_along_axis(table, index, axis=1)
        return ahead

    # ------------------------------------------------------------------ deciding
    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        """The policy's actions for ``obs``, each checked and if need be replaced."""
        proposed = np.asarray(self.policy(obs), dtype=np.int64).reshape(-1)
        batch = len(obs)
        if len(proposed) != batch:
            raise InputError(f"shield: the policy gave {len(proposed)} actions for {batch}")
        if batch and (proposed.min() < 0 or proposed.max() >= self.model.n_actions):
            raise InputError(
                f"shield: the policy's actions must be indices 0..{self.model.n_actions - 1}"
            )
        if len(self._used) != batch:
            self.reset(batch)
        level = np.clip(self._decode(obs, "tank_level"), self.model.min_level_m, None)
        demand = np.maximum(self._decode(obs, "demand"), 0.0)
        previous = np.rint(self._decode(obs, "previous_action")).astype(np.int64)
        minute = np.rint(self._decode(obs, "time_of_day")).astype(np.int64)
        step = minute * 60 // self.model.step_seconds
        midnight = minute == 0
        self._used[midnight] = 0
        self._latch[midnight] = _FREE
        return self._decide(proposed, level, previous, self._demand_ahead(step, demand))

    def _decide(
        self,
        proposed: NDArray[np.int64],
        level: NDArray[np.float64],
        previous: NDArray[np.int64],
        demand_ahead: NDArray[np.float64],
    ) -> NDArray[np.int64]:
        config, model = self.config, self.model
        fresh = _fresh(model, self._used, previous)
        # The proposed action first; a latch's own action (the rescue pump, NOP for a stop)
        # where one holds; every action only where a substitute may be needed (most of
        # the time none is: the rest of the table is never read).
        n, batch = model.n_actions, len(proposed)
        rows = np.arange(batch)
        alone = _outlook(model, level, demand_ahead, fresh, config, proposed[:, None])
        parts = [(rows, proposed[:, None], alone)]
        unsafe_proposal = ~(alone.low_ok[:, 0] & alone.high_ok[:, 0])
        latched = np.flatnonzero((self._latch != _FREE) & ~unsafe_proposal)
        need = unsafe_proposal
        if len(latched):
            own = np.where(self._latch[latched] == _RESCUE, self._latch_pump[latched], 0)
            held = _outlook(
                model, level[latched], demand_ahead[latched], fresh[latched], config, own[:, None]
            )
            parts.append((latched, own[:, None], held))
            rescue_unsafe = (self._latch[latched] == _RESCUE) & ~(held.low_ok & held.high_ok)[:, 0]
            need = need.copy()
            need[latched[rescue_unsafe]] = True
        rows_full = np.flatnonzero(need)
        if len(rows_full):
            full = _outlook(
                model, level[rows_full], demand_ahead[rows_full], fresh[rows_full], config
            )
            every = np.broadcast_to(np.arange(n), (len(rows_full), n))
            parts.append((rows_full, every, full))
        outlook = _merged(batch, n, parts)
        safe = outlook.safe
        applied = proposed.copy()
        proposed_safe = safe[rows, proposed]
        proposed_fresh = fresh[rows, proposed]
        step_minutes = model.step_seconds / 60.0

        # 1. rescues in force: keep pumping until the level has recovered
        rescue = self._latch == _RESCUE
        released = rescue & (level >= config.release_level_m)
        released &= self._latch_steps * step_minutes >= config.min_rescue_minutes
        policy_pumps = rescue & (proposed != 0) & proposed_safe & proposed_fresh
        self._latch[released | policy_pumps] = _FREE
        keep = rescue & ~released & ~policy_pumps
        if keep.any():
            latch_safe = safe[rows, self._latch_pump]
            replacement = _cheapest(outlook, fresh, pumps_only=np.ones(len(rows), dtype=bool))
            pump = np.where(latch_safe, self._latch_pump, replacement)
            applied[keep] = pump[keep]
            self._latch_pump[keep] = pump[keep]
            self._latch_steps[keep] += 1

        # 2. stops for a full tank in force: no pump until the level has fallen
        stop = self._latch == _BLOCK
        resumed = stop & ((level <= config.resume_level_m) | ~safe[:, 0])
        self._latch[resumed] = _FREE
        blocked = stop & ~resumed & (proposed != 0)
        applied[blocked] = 0

        # 3. the rest: the proposed action if safe, else the cheapest safe one
        free = (self._latch == _FREE) & ~keep & ~blocked
        unsafe = free & ~proposed_safe
        if unsafe.any():
            substitute = _cheapest(outlook, fresh)
            applied[unsafe] = substitute[unsafe]
            running_low = unsafe & ~outlook.low_ok[rows, proposed] & (substitute != 0)
            running_full = (
                unsafe & ~outlook.high_ok[rows, proposed] & outlook.low_ok[rows, proposed]
            )
            self._latch[running_low] = _RESCUE
            self._latch_pump[running_low] = substitute[running_low]
            self._latch_steps[running_low] = 1
            self._latch[running_full] = _BLOCK
            self.rescues += running_low
            self.stops += running_full

        bits = np.where(applied > 0, 1 << np.maximum(applied - 1, 0), 0)
        self._used |= bits
        replaced = applied != proposed
        self.interventions += replaced
        self.overrides += replaced & ~self._overriding  # a new run of replaced steps
        self._overriding = replaced
        return applied

    def verdict(
        self, state: PlantState, proposed: str | int, demand_m3h: ArrayLike
    ) -> ShieldVerdict:
        """:func:`shield_verdict` with this shield's model and settings."""
        return shield_verdict(state, proposed, demand_m3h, model=self.model, config=self.config)
