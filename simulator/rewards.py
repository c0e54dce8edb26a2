"""The rewards Π1 (efficiency) and Π2 (electricity) of docs/engine.md (SIMIL paper).

For a step t with action :math:`a_t`, the running pump's mean flow Q (m³/h) and electric
power kW (kW), both min–max normalised with lower bound 0
(:math:`Q_n = Q / Q_{\\max}`, :math:`kW_n = kW / kW_{\\max}`):

.. math::

    r^{\\Pi_1}_t &= \\exp\\!\\left(\\frac{1}{-Q_n / kW_n}\\right) - B_t \\psi
        + \\log \\frac{1}{P_t + \\omega_t} \\\\
    r^{\\Pi_2}_t &= -\\exp\\!\\left(-\\frac{1}{kW_n}\\right) - B_t \\psi
        + \\log \\frac{1}{P_t + \\omega_t}

The first (energy) term is dropped under NOP; :math:`\\exp(-kW_n/Q_n)` is taken as 0 when
:math:`Q_n = 0` and :math:`\\exp(-1/kW_n)` as 0 when :math:`kW_n = 0` (their limits).

* :math:`\\psi` = 10 weighs the constraint term :math:`B_t`, from the step-end level
  :math:`h^{end}_t`, in this order of precedence:

  - overflow: :math:`B_t = 1` (the step's overflow flag, or without one
    :math:`h^{end}_t \\ge h_{\\max} - \\text{overflow margin}`);
  - (near) shortage, :math:`h^{end}_t < h_{safe} + m` (3 m + 1 m):
    :math:`B_t = \\min(1, (h_{safe} + m - h^{end}_t) / m)` — the paper's
    :math:`|level - boundary| \\in (0, 1]` with the boundary at safety level + margin,
    normalised by the margin (interpretation);
  - water quality reached: :math:`B_t = -1` (a bonus) at the one step of the day whose
    end level is first below 5 m while no step-start level of the day so far was;
  - else 0.
* :math:`P_t` is the run time (steps × ``runtime_unit``) of the chosen action over
  [t − W, t − 1]; NOP accumulates under Π2 only (interpretation of docs/engine.md).
* :math:`\\omega_t` = 30 on a switch (:math:`a_t \\ne a_{t-1}`) to a pump that already ran
  earlier in the same operating day, else 1.

:func:`reward` works on arrays (data sets), :func:`step_reward` on one step of an
environment (an :class:`~simulator.problem.ActionContext`) in a few µs; both do the same
float64 operations in the same order and give the same numbers, bit for bit (tested).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.choices import REWARD_KINDS
from simulator.constraints import OperatingLimits
from simulator.errors import InputError, known_fields
from simulator.network import TankConfig
from simulator.problem import ActionContext, StepHistory, as_action_array, as_float_array
from simulator.tariff import Tariff

__all__ = [
    "REWARD_KINDS",
    "RewardConfig",
    "RewardKind",
    "check_kind",
    "constraint_weight",
    "energy_term",
    "history_rewards",
    "repeat_weight",
    "reward",
    "runtime_term",
    "step_reward",
]

RewardKind = Literal["pi1", "pi2"]


def _reference_max_level_m() -> float:
    return TankConfig().max_level_m


@dataclass(frozen=True)
class RewardConfig:
    """Constants of Π1 and Π2 (docs/engine.md, SIMIL paper).

    Parameters
    ----------
    psi
        ψ, weight of the constraint term B (10).
    omega_repeat
        ω on a switch to a pump that already ran that operating day (30).
    omega
        ω otherwise (1).
    shortage_margin_m
        m: a step-end level below safety level + m (3 + 1 m) is a (near) shortage, with
        B = min(1, (safety + m − level) / m) (interpretation).
    flow_bound_m3h
        Upper normalisation bound of the pump flow (m³/h); lower bound 0. Not clipped:
        the reference pumps stay below it (NP1 ≤ 1,850 m³/h).
    power_bound_kw
        Upper normalisation bound of the pump power (kW); lower bound 0 (NP1 ≈ 324 kW).
    max_level_m
        The tank's maximum level (m), the overflow boundary (10 m).
    limits
        Operating limits: safety level (3 m), quality level (5 m), and the overflow
        margin (0.02 m) used when a step has no overflow flag (logged data).
    runtime_unit
        What one step of run time adds to P (1 per step).
    nop_accumulates
        Rewards under which NOP accumulates run time P (Π2 only; under Π1 NOP has P = 0).
    tariff
        With a :class:`~simulator.tariff.Tariff` the energy term prices the power: kW is
        weighed by the step's price relative to the tariff's mean,
        :math:`kW_n \\to kW_n \\, \\max(0, \\pi_t) / \\bar\\pi` (:meth:`price_factors`), so the
        rewards favour cheap hours (cost instead of energy); a flat tariff changes nothing.
        ``None`` (default): energy, the paper's rewards.
    """

    psi: float = 10.0
    omega_repeat: float = 30.0
    omega: float = 1.0
    shortage_margin_m: float = 1.0
    flow_bound_m3h: float = 2000.0
    power_bound_kw: float = 400.0
    max_level_m: float = field(default_factory=_reference_max_level_m)
    limits: OperatingLimits = field(default_factory=OperatingLimits)
    runtime_unit: float = 1.0
    nop_accumulates: tuple[str, ...] = ("pi2",)
    tariff: Tariff | None = None

    def __post_init__(self) -> None:
        for name in (
            "omega_repeat",
            "omega",
            "shortage_margin_m",
            "flow_bound_m3h",
            "power_bound_kw",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"reward {name} is {value!r}: it must be positive")
        for name in ("psi", "max_level_m", "runtime_unit"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"reward {name} is {value!r}: it must be non-negative")
        for kind in self.nop_accumulates:
            check_kind(kind)
        if self.tariff is not None and not self.tariff_mean_eur_kwh > 0:
            raise InputError(
                f"reward tariff {self.tariff.name!r}: its mean price must be above 0 to weigh "
                "the power by it"
            )

    @property
    def tariff_mean_eur_kwh(self) -> float:
        """The tariff's mean price (€/kWh, :attr:`Tariff.mean_eur_kwh`); 1 without one."""
        return 1.0 if self.tariff is None else self.tariff.mean_eur_kwh

    def price_factors(self, times: pd.DatetimeIndex) -> NDArray[np.float64]:
        """The energy term's weight of each step starting at ``times``:
        :math:`\\max(0, \\pi_t) / \\bar\\pi`, or 1 without a tariff."""
        if self.tariff is None:
            return np.ones(len(times))
        prices = np.maximum(self.tariff.prices_eur_kwh(times), 0.0)
        result: NDArray[np.float64] = prices / self.tariff_mean_eur_kwh
        return result

    @property
    def safety_level_m(self) -> float:
        """Safety level (m): 3 m."""
        return self.limits.safety_level_m

    @property
    def shortage_level_m(self) -> float:
        """Step-end levels below this (m) are (near) shortages: safety + margin, 4 m."""
        return self.limits.safety_level_m + self.shortage_margin_m

    @property
    def quality_level_m(self) -> float:
        """Water-quality level (m): 5 m."""
        return self.limits.quality_level_m

    @property
    def overflow_margin_m(self) -> float:
        """A step-end level within this (m) of the maximum is an overflow (no flag given)."""
        return self.limits.overflow_margin_m

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        data = asdict(replace(self, tariff=None))
        data["tariff"] = None if self.tariff is None else self.tariff.as_dict()
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RewardConfig:
        """The configuration written by :meth:`to_dict`."""
        values = known_fields(cls, data, "reward configuration")
        if "nop_accumulates" in values:
            values["nop_accumulates"] = tuple(values["nop_accumulates"])
        if "limits" in values:
            values["limits"] = OperatingLimits(**dict(values["limits"]))
        if values.get("tariff") is not None:
            values["tariff"] = Tariff.from_dict(values["tariff"])
        return cls(**values)


def check_kind(kind: str) -> RewardKind:
    """``kind`` if it names a reward (``pi1``, ``pi2``), else :class:`InputError`."""
    if kind == "pi1":
        return "pi1"
    if kind == "pi2":
        return "pi2"
    raise InputError(f"unknown reward kind {kind!r}: expected one of {', '.join(REWARD_KINDS)}")


_DEFAULT_CONFIG = RewardConfig()


def _bool_array(values: ArrayLike, name: str, length: int) -> NDArray[np.bool_]:
    array = np.asarray(values)
    if array.ndim == 0:
        array = np.full(length, bool(array))
    if array.shape != (length,):
        raise InputError(f"{name} has shape {array.shape} for {length} steps")
    if array.dtype != np.bool_:
        raise InputError(f"{name} must be booleans, got dtype {array.dtype}")
    return array


def energy_term(
    kind: str,
    action: NDArray[np.int64],
    flow_m3h: NDArray[np.float64],
    power_kw: NDArray[np.float64],
    config: RewardConfig,
    price_factor: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The first term: Π1 :math:`\\exp(-kW_n/Q_n)`, Π2 :math:`-\\exp(-1/kW_n)`; 0 for NOP.
    ``price_factor`` weighs :math:`kW_n` per step (:meth:`RewardConfig.price_factors`)."""
    kind = check_kind(kind)
    running = action != 0
    qn = flow_m3h / config.flow_bound_m3h
    kwn = power_kw / config.power_bound_kw
    if price_factor is not None:
        kwn = kwn * price_factor
    term = np.zeros(len(action), dtype=np.float64)
    if kind == "pi1":
        # exp(1 / (−Qn/kWn)) = exp(−kWn/Qn); its limit for Qn → 0 is 0.
        ok = running & (qn > 0)
        term[ok] = np.exp(-kwn[ok] / qn[ok])
    else:
        ok = running & (kwn > 0)
        term[ok] = -np.exp(-1.0 / kwn[ok])
    return term


def constraint_weight(
    level_end_m: NDArray[np.float64],
    quality_met: NDArray[np.bool_],
    overflow: NDArray[np.bool_] | None,
    config: RewardConfig,
) -> NDArray[np.float64]:
    """B of each step: 1 overflow > (0, 1] (near) shortage > −1 quality first reached > 0."""
    if overflow is None:
        overflow = level_end_m >= config.max_level_m - config.overflow_margin_m
    shortage = level_end_m < config.shortage_level_m
    weight = np.zeros(len(level_end_m), dtype=np.float64)
    first_quality = (level_end_m < config.quality_level_m) & ~quality_met
    weight[first_quality] = -1.0
    depth = (config.shortage_level_m - level_end_m[shortage]) / config.shortage_margin_m
    weight[shortage] = np.minimum(1.0, depth)
    weight[overflow] = 1.0
    return weight


def runtime_term(
    kind: str, action: NDArray[np.int64], runtime_steps: NDArray[np.float64], config: RewardConfig
) -> NDArray[np.float64]:
    """P: run time of the chosen action over the window × ``runtime_unit``; NOP per kind."""
    kind = check_kind(kind)
    p = runtime_steps * config.runtime_unit
    if kind not in config.nop_accumulates:
        p = np.where(action == 0, 0.0, p)
    result: NDArray[np.float64] = p
    return result


def repeat_weight(
    action: NDArray[np.int64],
    previous_action: NDArray[np.int64],
    ran_today: NDArray[np.bool_],
    config: RewardConfig,
) -> NDArray[np.float64]:
    """ω: ``omega_repeat`` on a switch to a pump that already ran today, else ``omega``."""
    repeat = (action != previous_action) & (action != 0) & ran_today
    result: NDArray[np.float64] = np.where(repeat, config.omega_repeat, config.omega)
    return result


def reward(
    kind: str,
    *,
    action: ArrayLike,
    previous_action: ArrayLike,
    runtime_steps: ArrayLike,
    ran_today: ArrayLike,
    quality_met: ArrayLike,
    flow_m3h: ArrayLike,
    power_kw: ArrayLike,
    level_end_m: ArrayLike,
    overflow: ArrayLike | None = None,
    config: RewardConfig | None = None,
    price_factor: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """The reward of every step (float64), Π1 or Π2 (module doc).

    Parameters
    ----------
    kind
        ``"pi1"`` or ``"pi2"``.
    action, previous_action
        ``(N,)`` action indices of the step and of the step before (0 = NOP).
    runtime_steps
        ``(N,)`` steps in [t − W, t − 1] with the chosen action (NOP steps for NOP).
    ran_today
        ``(N,)`` the chosen action was taken earlier in the same operating day.
    quality_met
        ``(N,)`` a step-start level of the day up to and including t was below 5 m.
    flow_m3h, power_kw
        ``(N,)`` mean flow (m³/h) and electric power (kW) of the running pump.
    level_end_m
        ``(N,)`` tank level at the step end (m).
    overflow
        ``(N,)`` the step's overflow flags (a simulation's); without them the step-end
        level decides.
    config
        The constants (default :class:`RewardConfig`).
    price_factor
        ``(N,)`` weight of each step's power in the energy term
        (:meth:`RewardConfig.price_factors`; default none: energy).
    """
    config = config or RewardConfig()
    kind = check_kind(kind)
    level_end = as_float_array(level_end_m, "level_end_m")
    n = len(level_end)
    a = as_action_array(action, None, "action", n)
    previous = as_action_array(previous_action, None, "previous_action", n)
    runtime = as_float_array(runtime_steps, "runtime_steps", n)
    if (runtime < 0).any():
        raise InputError("runtime_steps must not be negative")
    flow = as_float_array(flow_m3h, "flow_m3h", n)
    power = as_float_array(power_kw, "power_kw", n)
    today = _bool_array(ran_today, "ran_today", n)
    quality = _bool_array(quality_met, "quality_met", n)
    flags = None if overflow is None else _bool_array(overflow, "overflow", n)

    factor = None if price_factor is None else as_float_array(price_factor, "price_factor", n)
    energy = energy_term(kind, a, flow, power, config, factor)
    weight = constraint_weight(level_end, quality, flags, config)
    p = runtime_term(kind, a, runtime, config)
    omega = repeat_weight(a, previous, today, config)
    # log(1 / (P + ω)) written as −log(P + ω).
    result: NDArray[np.float64] = energy - weight * config.psi - np.log(p + omega)
    return result


def step_reward(
    kind: str,
    context: ActionContext,
    flow_m3h: float,
    power_kw: float,
    level_end_m: float,
    overflow: bool | None = None,
    config: RewardConfig | None = None,
    price_factor: float | None = None,
) -> float:
    """The reward of one step of an environment, equal bit for bit to :func:`reward`.

    The same float64 operations in the same order as :func:`reward`, on scalars (a few
    µs instead of the array path's ~70 µs per call).

    Parameters
    ----------
    kind
        ``"pi1"`` or ``"pi2"``.
    context
        From :meth:`~simulator.problem.ObservationTracker.record` (or ``context``).
    flow_m3h, power_kw, level_end_m, overflow
        The step's simulated pump flow (m³/h), power (kW), end level (m) and overflow flag
        (without one the end level decides).
    """
    config = config or _DEFAULT_CONFIG
    kind = check_kind(kind)
    flow, power, level_end = np.float64(flow_m3h), np.float64(power_kw), np.float64(level_end_m)
    if not (np.isfinite(flow) and np.isfinite(power) and np.isfinite(level_end)):
        raise InputError(
            f"step reward: flow_m3h={float(flow)}, power_kw={float(power)} and "
            f"level_end_m={float(level_end)} must be finite"
        )
    if context.runtime_steps < 0:
        raise InputError(f"runtime_steps is {context.runtime_steps}: it must not be negative")
    action = context.action
    energy = np.float64(0.0)
    if action != 0:
        qn = flow / config.flow_bound_m3h
        kwn = power / config.power_bound_kw
        if price_factor is not None:
            kwn = kwn * np.float64(price_factor)
        if kind == "pi1":
            if qn > 0:
                energy = np.exp(-kwn / qn)
        elif kwn > 0:
            energy = -np.exp(-1.0 / kwn)
    if overflow is None:
        overflow = bool(level_end >= config.max_level_m - config.overflow_margin_m)
    if overflow:
        weight = np.float64(1.0)
    elif level_end < config.shortage_level_m:
        weight = min(
            np.float64(1.0), (config.shortage_level_m - level_end) / config.shortage_margin_m
        )
    elif level_end < config.quality_level_m and not context.quality_met:
        weight = np.float64(-1.0)
    else:
        weight = np.float64(0.0)
    p = np.float64(context.runtime_steps) * config.runtime_unit
    if action == 0 and kind not in config.nop_accumulates:
        p = np.float64(0.0)
    repeat = action != context.previous_action and action != 0 and context.ran_today
    omega = config.omega_repeat if repeat else config.omega
    return float(energy - weight * config.psi - np.log(p + omega))


def history_rewards(
    kind: str,
    history: StepHistory,
    action: ArrayLike,
    flow_m3h: ArrayLike,
    power_kw: ArrayLike,
    level_end_m: ArrayLike,
    overflow: ArrayLike | None = None,
    config: RewardConfig | None = None,
    price_factor: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """:func:`reward` of every step of a run, the past read off its :class:`StepHistory`."""
    n = len(history)
    a = as_action_array(action, history.runtime_steps.shape[1], "action", n)
    rows = np.arange(n)
    return reward(
        kind,
        action=a,
        previous_action=history.previous_action,
        runtime_steps=history.runtime_steps[rows, a],
        ran_today=history.today_steps[rows, a] > 0,
        quality_met=history.quality_met,
        flow_m3h=flow_m3h,
        power_kw=power_kw,
        level_end_m=level_end_m,
        overflow=overflow,
        config=config,
        price_factor=price_factor,
    )
