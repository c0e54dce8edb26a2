"""The objective reward: minus the energy (or cost) the evaluation bills, and the limits as
penalties no saving can pay for.

Per minute step t of an operating day, with :math:`E_t` its pump energy (kWh), :math:`π_t`
its price (€/kWh; 1 for ``energy``), :math:`\\bar π` the tariff's mean price (1 for
``energy``) and S the scale (``energy_scale_kwh``, 60 kWh: about one reward unit per
15-minute decision of the main pump):

.. math::

    r_t = -\\frac{E_t \\, π_t}{S \\, \\bar π}
          - c_{band} \\, Δ \\, [h \\notin [h_{safe} + m_l,\\ h_{max} - m_h]]
          - c_{viol} \\, Δ \\, [\\text{below safety or overflow}]

with Δ the step's minutes and the band judged on the step's lowest and highest level
(:func:`simulator.constraints.step_flags`, the definitions of the evaluation). The last
step of the day adds the water-quality penalty and the value of the stored water:

.. math::

    r_T \\mathrel{+}= -c_{qual} \\, [\\text{quality not met}]
        - \\frac{(h^{rec}_{end} - h_{end}) \\, A \\, e^*(h_{end}) \\, π_{min}}{S \\, \\bar π},

:math:`h^{rec}_{end}` the recorded level at the next 00:00, A the tank area, :math:`e^*`
the lowest specific energy of any pump at the end level (kWh/m³, the pump table's) and
:math:`π_{min}` the day's cheapest price: exactly the evaluation's stored-water
correction. So on a day that keeps every limit the undiscounted return is minus the
evaluation's corrected energy (or cost) over S: the return ranks policies as the report
does. There is no run-time term: the start limit is an action mask
(:mod:`simulator.decisions`).

``e*`` comes as a table (``refill_levels_m``, ``refill_kwh_m3``, interpolated linearly),
filled from the pump table by whoever builds the configuration
(``policies.objective.objective_config``); this package knows no pump model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.choices import OBJECTIVE_KINDS
from simulator.constraints import OperatingLimits, pumps_on_from_actions, step_flags
from simulator.errors import InputError, known_fields
from simulator.network import TankConfig
from simulator.tariff import Tariff

__all__ = [
    "OBJECTIVE_KINDS",
    "ObjectiveConfig",
    "ObjectiveKind",
    "day_end_reward",
    "is_objective",
    "objective_rewards",
]

ObjectiveKind = Literal["energy", "cost"]


def is_objective(kind: str) -> bool:
    """``kind`` names an objective reward (``energy``, ``cost``), not one of the paper's."""
    return kind in OBJECTIVE_KINDS


def _tank() -> TankConfig:
    return TankConfig()


@dataclass(frozen=True)
class ObjectiveConfig:
    """The objective reward's constants (module doc).

    Parameters
    ----------
    kind
        ``energy`` (−kWh) or ``cost`` (−€; needs ``tariff``).
    energy_scale_kwh
        S: the kWh of one reward unit (60).
    low_margin_m, high_margin_m
        The band is [safety + low, max − high] (0.3 m and 1.0 m: [3.3, 9.0] m for the
        reference). The top margin is wider: a pump that fills the tank costs no more
        energy than one that stops, so only the band tells the learner to stop in time.
    band_penalty
        :math:`c_{band}` per minute outside the band (1.0: 60 kWh a minute, more than any
        pump uses in an hour).
    violation_penalty
        :math:`c_{viol}` per minute below the safety level or overflowing, on top (1.0).
    quality_penalty
        :math:`c_{qual}` for a day whose level never fell below the quality level (20.0:
        1,200 kWh, a third of a day's energy).
    terminal_value
        Add the stored water's value at the day's end (True).
    refill_levels_m, refill_kwh_m3
        The table of :math:`e^*(h)`: ascending levels (m) and the cheapest specific
        energy there (kWh/m³); required when ``terminal_value``.
    tariff
        Prices of ``cost``; ignored by ``energy``.
    tank_area_m2, max_level_m
        The tank's area (m²) and maximum level (m).
    limits
        Safety and quality levels, overflow margin of logged data.
    """

    kind: str = "energy"
    energy_scale_kwh: float = 60.0
    low_margin_m: float = 0.3
    high_margin_m: float = 1.0
    band_penalty: float = 1.0
    violation_penalty: float = 1.0
    quality_penalty: float = 20.0
    terminal_value: bool = True
    refill_levels_m: tuple[float, ...] = ()
    refill_kwh_m3: tuple[float, ...] = ()
    tariff: Tariff | None = None
    tank_area_m2: float = field(default_factory=lambda: _tank().area_m2)
    max_level_m: float = field(default_factory=lambda: _tank().max_level_m)
    limits: OperatingLimits = field(default_factory=OperatingLimits)

    def __post_init__(self) -> None:
        if self.kind not in OBJECTIVE_KINDS:
            raise InputError(
                f"objective reward {self.kind!r}: expected one of {', '.join(OBJECTIVE_KINDS)}"
            )
        if self.kind == "cost" and self.tariff is None:
            raise InputError("the cost reward needs a tariff (--tariff)")
        for name in ("energy_scale_kwh", "tank_area_m2", "max_level_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"objective {name} is {value!r}: it must be positive")
        for name in (
            "low_margin_m", "high_margin_m", "band_penalty", "violation_penalty",
            "quality_penalty",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"objective {name} is {value!r}: it must be >= 0")
        low, high = self.band_m
        if not low < high:
            raise InputError(
                f"objective band [{low:g}, {high:g}] m is empty: the margins "
                f"({self.low_margin_m:g} m above the safety level, {self.high_margin_m:g} m "
                f"below the maximum {self.max_level_m:g} m) must leave a band"
            )
        object.__setattr__(self, "refill_levels_m", tuple(float(v) for v in self.refill_levels_m))
        object.__setattr__(self, "refill_kwh_m3", tuple(float(v) for v in self.refill_kwh_m3))
        levels, prices = np.asarray(self.refill_levels_m), np.asarray(self.refill_kwh_m3)
        if len(levels) != len(prices) or (self.terminal_value and len(levels) < 2):
            raise InputError(
                "objective refill table: give as many levels as prices (at least two) for "
                "the stored water's value"
            )
        if len(levels) and (np.diff(levels) <= 0).any():
            raise InputError("objective refill_levels_m must be strictly ascending")
        if len(prices) and not (np.isfinite(prices).all() and (prices > 0).all()):
            raise InputError("objective refill_kwh_m3 must be positive kWh/m³")

    @property
    def band_m(self) -> tuple[float, float]:
        """The band [h_safe + m_l, h_max − m_h] (m) outside which each minute pays c_band."""
        return (
            self.limits.safety_level_m + self.low_margin_m,
            self.max_level_m - self.high_margin_m,
        )

    @classmethod
    def band_margins(
        cls, low_m: float, high_m: float, max_level_m: float, limits: OperatingLimits | None = None
    ) -> dict[str, float]:
        """The margins (m) of the band [low_m, high_m]: ``low_margin_m`` = low − h_safe,
        ``high_margin_m`` = h_max − high; an error names a band outside the limits."""
        limits = limits or OperatingLimits()
        safety = limits.safety_level_m
        finite = bool(np.isfinite(low_m) and np.isfinite(high_m))
        if not (finite and safety <= low_m < high_m <= max_level_m):
            raise InputError(
                f"band {low_m:g},{high_m:g} m: give LOW,HIGH with {safety:g} m (the safety "
                f"level) <= LOW < HIGH <= {max_level_m:g} m (the tank's maximum)"
            )
        return {"low_margin_m": low_m - safety, "high_margin_m": max_level_m - high_m}

    @property
    def price_scale(self) -> float:
        """:math:`\\bar π` (€/kWh): the tariff's mean price for ``cost``, else 1."""
        if self.kind == "cost" and self.tariff is not None:
            return float(self.tariff.mean_eur_kwh)
        return 1.0

    def prices(self, dates: pd.DatetimeIndex, steps: int, step_seconds: int) -> NDArray[np.float64]:
        """``(D, steps)`` price of every step (€/kWh; ones for ``energy``)."""
        if self.kind != "cost" or self.tariff is None:
            return np.ones((len(dates), steps))
        offsets = pd.to_timedelta(np.arange(steps) * step_seconds, unit="s")
        return np.stack([self.tariff.prices_eur_kwh(d + offsets) for d in dates])

    def refill_kwh_per_m3(self, level_m: ArrayLike) -> NDArray[np.float64]:
        """:math:`e^*` (kWh/m³) at ``level_m``, interpolated in the table."""
        result: NDArray[np.float64] = np.interp(
            np.asarray(level_m, dtype=np.float64), self.refill_levels_m, self.refill_kwh_m3
        )
        return result

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        data = asdict(replace(self, tariff=None))
        data["tariff"] = None if self.tariff is None else self.tariff.as_dict()
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObjectiveConfig:
        """The configuration written by :meth:`to_dict`."""
        values = known_fields(cls, data, "objective reward configuration")
        if "limits" in values:
            values["limits"] = OperatingLimits(**dict(values["limits"]))
        if values.get("tariff") is not None:
            values["tariff"] = Tariff.from_dict(values["tariff"])
        return cls(**values)


def objective_rewards(
    energy_kwh: ArrayLike,
    level_m: ArrayLike,
    level_end_m: ArrayLike,
    action: ArrayLike,
    previous_action: ArrayLike,
    recorded_end_level_m: ArrayLike,
    config: ObjectiveConfig,
    *,
    prices_eur_kwh: ArrayLike | None = None,
    overflow: ArrayLike | None = None,
    step_seconds: int = 60,
    day_end: bool = True,
) -> NDArray[np.float64]:
    """``(D, T)`` the reward of every minute step of D whole days (module doc).

    Parameters
    ----------
    energy_kwh, level_m, level_end_m, action
        ``(D, T)`` energy (kWh), start and end level (m) and action of every step.
    previous_action
        ``(D,)`` the action before each day's first step.
    recorded_end_level_m
        ``(D,)`` the recorded level at the next 00:00 (m).
    config
        The constants and the refill table.
    prices_eur_kwh
        ``(D, T)`` price of each step (``cost``; default :meth:`ObjectiveConfig.prices`
        cannot be used without dates, so give it).
    overflow
        ``(D, T)`` the simulator's overflow flags; without them (logged data) a level within
        the overflow margin of the maximum is one.
    step_seconds
        Δt (s).
    day_end
        The steps end the day: the last column gets :func:`day_end_reward` (False: steps
        of a day still running, e.g. an environment's decision interval).
    """
    energy = np.asarray(energy_kwh, dtype=np.float64)
    level = np.asarray(level_m, dtype=np.float64)
    end = np.asarray(level_end_m, dtype=np.float64)
    acts = np.asarray(action, dtype=np.int64)
    shape = energy.shape
    if len(shape) != 2 or level.shape != shape or end.shape != shape or acts.shape != shape:
        raise InputError("objective rewards: energy, levels and actions must be (days, steps)")
    n_days = shape[0]
    recorded_end = np.asarray(recorded_end_level_m, dtype=np.float64).reshape(-1)
    previous = np.asarray(previous_action, dtype=np.int64).reshape(-1)
    if recorded_end.shape != (n_days,) or previous.shape != (n_days,):
        raise InputError("objective rewards: one recorded end level and previous action a day")
    if config.kind == "cost":
        if prices_eur_kwh is None:
            raise InputError("the cost reward needs the price of every step")
        prices = np.asarray(prices_eur_kwh, dtype=np.float64)
    else:
        prices = np.ones(shape)
    if prices.shape != shape:
        raise InputError(f"prices have shape {prices.shape}: expected {shape}")
    scale = config.energy_scale_kwh * config.price_scale
    minutes = step_seconds / 60.0

    pumps = int(max(acts.max(initial=0), previous.max(initial=0), 1))
    on = pumps_on_from_actions(acts.reshape(-1), pumps)
    before = np.concatenate((previous[:, None], acts[:, :-1]), axis=1).reshape(-1)
    flags = step_flags(
        level.reshape(-1),
        on,
        pumps_on_from_actions(before, pumps),
        config.max_level_m,
        config.limits,
        level_end_m=end.reshape(-1),
        overflow=None if overflow is None else np.asarray(overflow, dtype=bool).reshape(-1),
    )
    low, high = flags.low_m.reshape(shape), flags.high_m.reshape(shape)
    band_low, band_high = config.band_m
    outside = (low < band_low) | (high > band_high)
    violation = (flags.below_safety | flags.overflow).reshape(shape)
    reward = -energy * prices / scale
    reward -= config.band_penalty * minutes * outside
    reward -= config.violation_penalty * minutes * violation

    if day_end:
        quality = flags.quality.reshape(shape).any(axis=1)
        reward[:, -1] += day_end_reward(
            quality, end[:, -1], recorded_end, prices.min(axis=1), config
        )
    return reward


def day_end_reward(
    quality_met: ArrayLike,
    end_level_m: ArrayLike,
    recorded_end_level_m: ArrayLike,
    cheapest_price_eur_kwh: ArrayLike,
    config: ObjectiveConfig,
) -> NDArray[np.float64]:
    """``(D,)`` what midnight adds to a day's last step: :math:`-c_{qual}` if the quality
    level was never reached, and the stored water's value
    :math:`-(h^{rec}_{end} - h_{end}) A e^*(h_{end}) π_{min} / (S \\bar π)`."""
    quality = np.asarray(quality_met, dtype=bool).reshape(-1)
    end = np.asarray(end_level_m, dtype=np.float64).reshape(-1)
    reward = -config.quality_penalty * ~quality
    if config.terminal_value:
        stored_m3 = (np.asarray(recorded_end_level_m, dtype=np.float64) - end) * config.tank_area_m2
        cheapest = np.asarray(cheapest_price_eur_kwh, dtype=np.float64)
        scale = config.energy_scale_kwh * config.price_scale
        reward = reward - stored_m3 * config.refill_kwh_per_m3(end) * cheapest / scale
    result: NDArray[np.float64] = reward
    return result
