r"""The perfect-foresight optimum: the cheapest pump schedule that keeps every constraint.

Given the demand of a horizon (a day for the evaluation, a window of up to 7 days for
the multi-day optimum :func:`optimum_windows`, up to 48 h for the REST API's
``POST /v1/schedules`` with policy ``optimum``) and the plant's state at its start, the
schedule of least energy — or least cost under a time-of-use tariff — that keeps

* the level at or above the safety level (3 m) and below the tank's maximum (no overflow),
* the water-quality condition: once per operating day the level falls below 5 m,
* each pump at most once per operating day, one pump at a time,
* and ends the horizon at least at a terminal level (for a day of the evaluation: the
  recorded end level, docs/evaluation.md),

is found by dynamic programming on the tabulated pump model (:mod:`policies.pump_model`),
then re-simulated through the step-wise EPANET engine, which gives its real energy,
levels and constraint check (:func:`simulator.constraints.daily_constraints`).

Decision blocks
---------------
The pump is chosen per block of ``decision_minutes`` (15 min by default, aligned with the
clock so that every midnight is a block boundary) and held within the block; the tank
itself is integrated per engine step (1 min) inside the block. 15 min blocks give 96
stages a day, a pump run a multiple of 15 min (as operators switch) before the polish
below trims the runs to the minute, and a day solves in a fraction of a second. Over a summer
week 5 min blocks find schedules only ≈ 0.1 % cheaper at 2–3 × the time
(``benchmarks/bench_optimum.py`` measures it in every run); finer blocks are a
configuration value.

The dynamic programme
---------------------
State at the start of block k: :math:`x = (h, p, S, q)` — tank level h on a grid over the
whole tank (every ``level_step_m`` = 0.02 m), the running action p (0 = NOP), the set S of
pumps started this operating day (a bit set, 2⁴ = 16 values; a pump running on over
midnight was started the day before, so it may still be stopped and started once on the
new day, as :func:`simulator.constraints.day_problems` counts starts) and the quality flag q
(the level has been below the quality level today). An action a (0 = NOP, i = pump i) is
allowed iff :math:`a = 0 \lor a = p \lor a \notin S` (each pump once a day; going on with
the running pump is no new start). Over the block's steps t the model gives

.. math::

    h_{t+1} = h_t + (Q_a(h_t) - d_t)\,\Delta t / A, \qquad
    c_k(h, a) = \sum_t \pi_t P_a(h_t)\,\Delta t + M \sum_t v_t,

with :math:`\pi_t` the tariff of step t's hour (1 without a tariff: energy), :math:`v_t =
1` when the step leaves :math:`[h_{safe} + m_s, h_{max} - m_o]` (the limits shrunk by
safety margins against model error) and a penalty M (``penalty``) per such step. The
block ends in :math:`h' = \Phi_k(h, a)`, :math:`q' = q \lor [\min_t h_t < h_{qual} - m_q]`,
:math:`S' = S \cup \{a\} \setminus \{0\}` for a start (:math:`a \ne p`), else
:math:`S' = S`, and :math:`p' = a`. The recursion is

.. math::

    V_k(h, p, S, q) = \min_{a \text{ allowed}}
        \left[ c_k(h, a) + \tilde V_{k+1}(\Phi_k(h, a), a, S', q') \right],

    \tilde V_{k+1}(h, p, S, q) = \begin{cases}
        V_{k+1}(h, p, \emptyset, 0) + M [q = 0] & \text{block } k \text{ ends at midnight} \\
        V_{k+1}(h, p, S, q) & \text{otherwise,} \end{cases}

    V_K(h, \cdot) = 100\,M \max(0, h_{end} - h)\ (\text{M per cm short}),

with :math:`\tilde V` interpolated linearly in h between grid points. At midnight the
new operating day starts with no pump used and the flag down; the day that ends must have
met the quality condition (also at the end of the horizon if it ends at midnight). The
constraints are penalties, not infinities, so that a state from which no schedule keeps
them all (a start below 3 m, a demand beyond every pump) still gets the least-violating
schedule; with M = 10⁶ far above a day's energy (≈ 4·10³ kWh) a schedule without
violations always wins. How it is computed fast is in *Speed* below.

The schedule is then extracted by a forward pass from the true start level (off the
grid), choosing at each block the allowed action of least :math:`c_k + \tilde V_{k+1}`
with the model's continuous level. A local search at the engine's step (the *polish*)
then shortens pump runs at either end, a minute at a time, while the model keeps every
constraint: it removes what the 15 min blocks and the grid overshoot (about 0.3 % of a
day's energy; the end level then lies within millimetres of the terminal level). It only
removes pumping, so it never starts a pump.

Finally the schedule is re-simulated in EPANET (:meth:`HydraulicEngine.run` from the
start level) and checked day by day. If the re-simulation breaks a limit the model kept
(it has not happened with the default margins: model and engine agree to < 1 mm over a
day), the margins are doubled and the horizon solved again (``repair_attempts``); what is
still broken is reported in :attr:`OptimumSchedule.violations`.

Tariff: with ``tariff_per_kwh`` (a :class:`~simulator.tariff.Tariff`: flat, time of use or
a day-ahead price series; or 24 prices per kWh, one per clock hour) :math:`\pi_t` is
the price of step t's hour and the DP minimises cost; without it, energy. The penalty M
is then in currency; keep it far above a day's cost.

Speed
-----
The answers are those of the plain recursion bit for bit — the same operations on the
same doubles in the same order (tests: recorded answers, and the kernels and the backward
pass against step-by-step references); what is fast is how they are computed
(docs/benchmarks.md, *The optimum*):

* the block transitions :math:`\Phi_k, c_k, v_t, q'` from every grid level
  (:func:`_grid_transitions`) run per action on chunks of 32 blocks × L levels written in
  place, with the table's slopes precomputed and its top column folded (:class:`_Table`),
  NOP (a zero row) by a third of the work, and the band check by point flags
  :math:`o_t \lor o_{t+1}` when the band is flat. A block's transitions depend only on
  its demand, prices and band per step, the limits, the grid and the table: the last
  :data:`TRANSITION_CACHE_BLOCKS` blocks are kept, keyed by exactly those bytes, so a
  schedule over demand already seen (the service's demand model for the same hours, a
  repair with the same limits, another start level) reads them
  (:func:`clear_transition_cache` forgets them);
* the backward pass (:func:`_backward`) is two gathers of :math:`\tilde V_{k+1}` per block
  for all states, the pump starts P in-place minima over strided views of the bit sets S,
  and before the first midnight only the states reachable from the start;
* the forward pass runs in Python floats (:func:`_forward`), and the polish integrates its
  candidates only from their first trimmed step (:func:`_integrate_rows`).

A 24 h schedule from 00:00 or mid-day, with the re-simulation, took 0.79–0.94 s p50 before
and 0.21 s after (3.7–4.5×; 0.12–0.17 s with its blocks cached) on a 2-core machine loaded
by training runs (load average 6–7); the issue's 0.39 s quiet suggests ≈ 0.1 s on a quiet
one. ``level_step_m = 0.04`` is about 0.65× the time at +0.04–0.08 % energy (measured;
an option, not the default).
"""

from __future__ import annotations

import hashlib
import math
import struct
import threading
import time as clock
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from wntr.network import WaterNetworkModel

from policies.pump_model import (
    CheckedState,
    NetworkSource,
    PlantState,
    PumpModel,
    check_level,
    pump_model,
)
from simulator.constraints import (
    OperatingLimits,
    daily_constraints,
    day_problems,
    pumps_on_from_actions,
)
from simulator.dataset import Dataset
from simulator.env import DayEpisodes
from simulator.errors import InputError
from simulator.hydraulics import EngineConfig, HydraulicEngine, Trace
from simulator.network import build_network
from simulator.problem import ProblemConfig, as_float_array
from simulator.tariff import Tariff

__all__ = [
    "MAX_WINDOW_DAYS",
    "TRANSITION_CACHE_BLOCKS",
    "Band",
    "DayOptimum",
    "OptimumConfig",
    "OptimumSchedule",
    "Plan",
    "ScheduleBlock",
    "TariffLike",
    "WindowOptimum",
    "check_tariff",
    "check_window_days",
    "clear_transition_cache",
    "day_windows",
    "optimum_days",
    "optimum_schedule",
    "optimum_windows",
    "plan_schedule",
    "schedule_policy",
    "step_prices",
]

_HOURS_PER_DAY = 24
_SECONDS_PER_DAY = 86_400


@dataclass(frozen=True)
class OptimumConfig:
    """How the optimum is solved.

    Parameters
    ----------
    decision_minutes
        Length of a decision block (min); it must divide a day and be a whole number of
        engine steps. 15 min: see the module docstring.
    level_step_m
        Spacing of the DP's level grid over the whole tank (m). 0.04 m is the coarser
        option: +0.04 % energy over 49 generated days (+0.08 % over the benchmark's 7
        summer days, −0.3 … +0.4 % per day) at about 0.65× the time; 0.05 m costs 0.11 %.
    safety_margin_m, overflow_margin_m, quality_margin_m
        The DP keeps the level ``safety_margin_m`` above the safety level,
        ``overflow_margin_m`` below the tank's maximum and, for the quality condition,
        takes the level ``quality_margin_m`` below the quality level (m): headroom for
        the model's error and the grid.
    terminal_margin_m
        The DP aims this much above the terminal level (m).
    penalty
        M: the cost (kWh, or currency with a tariff) of each step outside the limits, of
        each operating day that misses the quality condition and of each cm of terminal
        shortfall.
    repair_attempts
        Re-solves with doubled margins when the re-simulation breaks a limit.
    polish_rounds
        Rounds of the local search that shortens pump runs at the engine's step after
        the DP (0: none); each round cuts up to one block.
    max_horizon_hours
        The longest horizon accepted (h).
    limits
        The operating limits (safety and quality levels).
    """

    decision_minutes: int = 15
    level_step_m: float = 0.02
    safety_margin_m: float = 0.05
    overflow_margin_m: float = 0.10
    quality_margin_m: float = 0.05
    terminal_margin_m: float = 0.0
    penalty: float = 1e6
    repair_attempts: int = 2
    polish_rounds: int = 8
    max_horizon_hours: float = 48.0
    limits: OperatingLimits = field(default_factory=OperatingLimits)

    def __post_init__(self) -> None:
        minutes = self.decision_minutes
        if isinstance(minutes, bool) or not isinstance(minutes, int) or minutes < 1:
            raise InputError(f"decision_minutes {minutes!r}: it must be a positive integer")
        if 1440 % minutes:
            raise InputError(f"decision_minutes {minutes}: it must divide a day (1,440 min)")
        for name in (
            "level_step_m",
            "safety_margin_m",
            "overflow_margin_m",
            "quality_margin_m",
            "terminal_margin_m",
            "penalty",
            "max_horizon_hours",
        ):
            value = getattr(self, name)
            positive = name in ("level_step_m", "penalty", "max_horizon_hours")
            if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
                bound = "> 0" if positive else ">= 0"
                raise InputError(f"{name} {value!r}: it must be a finite number {bound}")
        for name in ("repair_attempts", "polish_rounds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"{name} {value!r}: it must be a whole number >= 0")

    def widened(self, factor: float) -> OptimumConfig:
        """This configuration with every margin multiplied by ``factor`` (the terminal
        margin, 0 by default, becomes at least 1 cm)."""
        return replace(
            self,
            safety_margin_m=self.safety_margin_m * factor,
            overflow_margin_m=self.overflow_margin_m * factor,
            quality_margin_m=self.quality_margin_m * factor,
            terminal_margin_m=max(self.terminal_margin_m * factor, 0.01),
        )


#: A tariff as the optimum takes it: a :class:`~simulator.tariff.Tariff`, or 24 prices per
#: kWh (one per clock hour, every day), or ``None`` (minimise energy).
TariffLike = Tariff | ArrayLike | None
#: A checked tariff: a Tariff, 24 hourly prices or None.
_Prices = Tariff | NDArray[np.float64] | None


def check_tariff(tariff_per_kwh: TariffLike) -> _Prices:
    """A tariff: a :class:`~simulator.tariff.Tariff` as it is, or 24 prices per kWh (any
    currency), one per hour of the day, checked."""
    if tariff_per_kwh is None or isinstance(tariff_per_kwh, Tariff):
        return tariff_per_kwh
    prices = as_float_array(tariff_per_kwh, "tariff_per_kwh")
    if len(prices) != _HOURS_PER_DAY or (prices < 0).any():
        raise InputError(
            f"tariff_per_kwh: give {_HOURS_PER_DAY} prices >= 0, one per hour of the day "
            f"(got {len(prices)})"
        )
    return prices


# ---------------------------------------------------------------------- the horizon
def step_prices(times: pd.DatetimeIndex, tariff: _Prices) -> NDArray[Any]:
    """The price of each step: the tariff's price at its start (1 without a tariff)."""
    if tariff is None:
        return np.ones(len(times))
    if isinstance(tariff, Tariff):
        return tariff.prices_eur_kwh(times)
    prices: NDArray[Any] = tariff[np.asarray(times.hour)]
    return prices


@dataclass(frozen=True)
class _Horizon:
    """The steps of a horizon cut into clock-aligned decision blocks.

    ``edges`` (K + 1,) are the step indices of the block boundaries; ``day_end`` marks
    the boundaries that are a midnight (not the start); ``demand``, ``price`` and
    ``valid`` are ``(K, T)`` per step of each block, padded to the longest block; so are
    ``raise_m`` and ``lower_m``, the band's per-step raise of the lower and lowering of the
    upper limit (m), which ``step_raise_m`` and ``step_lower_m`` hold per step ``(n,)``.
    """

    times: pd.DatetimeIndex
    edges: NDArray[np.int64]
    day_end: NDArray[np.bool_]
    demand: NDArray[np.float64]
    price: NDArray[np.float64]
    valid: NDArray[np.float64]
    step_price: NDArray[np.float64]
    raise_m: NDArray[np.float64]
    lower_m: NDArray[np.float64]
    step_raise_m: NDArray[np.float64]
    step_lower_m: NDArray[np.float64]

    @property
    def blocks(self) -> int:
        return len(self.edges) - 1


def _horizon(
    start: pd.Timestamp,
    demand: NDArray[np.float64],
    step_seconds: int,
    config: OptimumConfig,
    tariff: _Prices,
    band: Band | None = None,
) -> _Horizon:
    n = len(demand)
    since_midnight = (start - start.normalize()).total_seconds()
    if since_midnight % step_seconds:
        raise InputError(f"time {start}: it must fall on the {step_seconds} s step grid of the day")
    if (config.decision_minutes * 60) % step_seconds:
        raise InputError(
            f"decision_minutes {config.decision_minutes}: not a whole number of "
            f"{step_seconds} s steps"
        )
    offset = int(since_midnight // step_seconds)
    per_block = config.decision_minutes * 60 // step_seconds
    per_day = _SECONDS_PER_DAY // step_seconds
    clock_index = offset + np.arange(n + 1)
    inner = np.flatnonzero(clock_index[1:n] % per_block == 0) + 1
    edges = np.concatenate(([0], inner, [n])).astype(np.int64)
    day_end = (clock_index[edges] % per_day == 0) & (edges > 0)
    times = pd.date_range(start, periods=n, freq=pd.Timedelta(seconds=step_seconds))
    step_price = step_prices(times, tariff)
    lengths = np.diff(edges)
    width = int(lengths.max())
    k = len(lengths)
    step_raise = np.zeros(n) if band is None else band.raise_m
    step_lower = np.zeros(n) if band is None else band.lower_m
    padded = {name: np.zeros((k, width)) for name in ("valid", "demand", "price", "up", "down")}
    for b in range(k):
        span = slice(int(edges[b]), int(edges[b + 1]))
        m = int(lengths[b])
        padded["valid"][b, :m] = 1.0
        padded["demand"][b, :m] = demand[span]
        padded["price"][b, :m] = step_price[span]
        padded["up"][b, :m] = step_raise[span]
        padded["down"][b, :m] = step_lower[span]
    return _Horizon(
        times, edges, day_end, padded["demand"], padded["price"], padded["valid"], step_price,
        padded["up"], padded["down"], step_raise, step_lower,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Band:
    r"""A per-step narrowing of the DP's level limits (m, each ``(n,)`` per engine step, ≥ 0).

    Step t must keep :math:`h_t \ge h_{safe} + m_s + r_t` and
    :math:`h_t \le h_{max} - m_o - l_t`, with :math:`r_t` = ``raise_m[t]`` and
    :math:`l_t` = ``lower_m[t]``. The receding-horizon planner sets them to what the tank
    would lose (or gain) more than planned if the demand came at its high (low) quantile
    instead of the median (:mod:`policies.mpc`). Without a band both are 0.
    """

    raise_m: NDArray[np.float64]
    lower_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("raise_m", "lower_m"):
            values = as_float_array(getattr(self, name), name)
            if values.ndim != 1 or (values < 0).any():
                raise InputError(f"band {name}: a one-dimensional array of finite values >= 0 (m)")
            object.__setattr__(self, name, values)
        if len(self.raise_m) != len(self.lower_m):
            raise InputError(
                f"band: raise_m has {len(self.raise_m)} values, lower_m {len(self.lower_m)}"
            )


# ---------------------------------------------------------------------- block transitions
@dataclass(frozen=True)
class _Limits:
    """The DP's level band (m): kept within [low, high], quality reached below ``quality_m``."""

    low_m: float
    high_m: float
    quality_m: float

    @classmethod
    def of(cls, model: PumpModel, config: OptimumConfig) -> _Limits:
        limits = config.limits
        return cls(
            low_m=limits.safety_level_m + config.safety_margin_m,
            high_m=model.max_level_m - config.overflow_margin_m,
            quality_m=limits.quality_level_m - config.quality_margin_m,
        )


@dataclass(frozen=True, eq=False)
class _Table:
    r"""The pump model's table as the DP's kernels read it: :meth:`PumpModel.lookup`
    operation by operation (the same bits) with fewer operations.

    :meth:`PumpModel.lookup` takes :math:`p = \mathrm{clip}((h - h_0)/\Delta h, 0, n - 1)`,
    :math:`j = \min(\lfloor p \rfloor, n - 2)`, :math:`w = p - j` and
    :math:`Q = Q_j + w\,(Q_{j+1} - Q_j)`. Here ``flow_slope`` and ``power_slope``
    ``(A, n)`` hold :math:`Q_{j+1} - Q_j` per column, and the last column of ``flow`` and
    ``power`` holds what the look-up gives at the top, :math:`Q_{n-2} + 1 \cdot (Q_{n-1} -
    Q_{n-2})`, with slope 0: then :math:`j = \lfloor p \rfloor` needs no ``min`` (at
    :math:`p = n - 1` it reads that value plus :math:`0 \cdot 0`). The position clip is a
    no-op (rounding is monotone) when the grid covers the tank, as the levels stay in
    :math:`[h_{min}, h_{max}]`; ``clip_position`` says whether it is needed. ``key``
    identifies the content (table, tank, step) for the transition cache.
    """

    flow: NDArray[np.float64]
    flow_slope: NDArray[np.float64]
    power: NDArray[np.float64]
    power_slope: NDArray[np.float64]
    start: float
    step: float
    top: float
    scale: float
    hours: float
    low: float
    high: float
    idle_nop: bool
    clip_position: bool
    key: bytes

    @classmethod
    def of(cls, model: PumpModel) -> _Table:
        columns: list[NDArray[np.float64]] = []
        for table in (model.flow_m3h, model.power_kw):
            slope = np.zeros_like(table)
            slope[:, :-1] = table[:, 1:] - table[:, :-1]
            value = table.copy()
            value[:, -1] = table[:, -2] + 1.0 * slope[:, -2]  # the look-up at p = n - 1
            slope[:, -1] = 0.0
            columns += [value, slope]
        n = model.flow_m3h.shape[1]
        start, step = float(model.level_m[0]), model.level_step_m
        low, high = float(model.min_level_m), float(model.max_level_m)
        clip_position = not (start <= low and (high - start) / step <= n - 1.0)
        digest = hashlib.blake2b(digest_size=20)
        for array in (model.level_m, model.flow_m3h, model.power_kw):
            digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        digest.update(struct.pack("<3dq", model.tank_area_m2, low, high, model.step_seconds))
        return cls(
            flow=columns[0], flow_slope=columns[1], power=columns[2], power_slope=columns[3],
            start=start, step=step, top=n - 1.0,
            scale=model.step_seconds / (3600.0 * model.tank_area_m2),
            hours=model.step_seconds / 3600.0, low=low, high=high,
            idle_nop=not (model.flow_m3h[0].any() or model.power_kw[0].any()),
            clip_position=clip_position, key=digest.digest(),
        )  # fmt: skip

    def position(self, level: NDArray[np.float64], out: NDArray[np.float64]) -> None:
        """``out`` = p, the level's position on the table's grid (see above)."""
        if self.start:
            np.subtract(level, self.start, out=out)
            np.divide(out, self.step, out=out)
        else:  # h - 0.0 is h
            np.divide(level, self.step, out=out)
        if self.clip_position:
            np.maximum(out, 0.0, out=out)
            np.minimum(out, self.top, out=out)


#: Blocks whose transitions from the level grid are kept between calls (least recently
#: used first out): 384 blocks of 15 min are four 24 h horizons, ≈ 48 kB each on the
#: reference network's 501-level grid.
TRANSITION_CACHE_BLOCKS = 384
_TRANSITIONS: OrderedDict[bytes, tuple[NDArray[Any], ...]] = OrderedDict()
_TRANSITIONS_LOCK = threading.Lock()


def clear_transition_cache() -> None:
    """Forget the block transitions kept between calls (see :func:`plan_schedule`)."""
    with _TRANSITIONS_LOCK:
        _TRANSITIONS.clear()


def _pump_block(
    table: _Table,
    action: int,
    level_m: NDArray[np.float64],
    demand: NDArray[np.float64],
    priced_hours: NDArray[np.float64],
    floor: NDArray[np.float64],
    ceiling: NDArray[np.float64],
    quality_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[Any], NDArray[np.bool_]]:
    r"""One action held over blocks of ``m`` steps from every level of ``level_m`` ``(L,)``.

    ``demand`` (m³/h), ``priced_hours`` (:math:`\pi_t \Delta t`, h), ``floor`` and
    ``ceiling`` (m) are ``(B, m)`` per block and step. Per step, on ``(B, L)`` arrays
    written in place,

    .. math::

        h_{t+1} = \mathrm{clip}\bigl(h_t + (Q_a(h_t) - d_t)\,\Delta t / A,\ h_{min}, h_{max}\bigr),
        \quad c \mathrel{+}= \pi_t \Delta t\, P_a(h_t),

    with :math:`Q_a, P_a` looked up as :class:`_Table` says (:math:`\lfloor p \rfloor` by
    ``trunc``, so that :math:`w = p - \lfloor p \rfloor` is a difference of doubles, as in
    :meth:`PumpModel.lookup`). Step t is outside if :math:`\min(h_t, h_{t+1})` < floor or
    :math:`\max(h_t, h_{t+1})` > ceiling; with the same floor and ceiling at every step
    (no band) that is :math:`o_t \lor o_{t+1}` for the point flags
    :math:`o_t = [h_t < \text{floor}] \lor [h_t > \text{ceiling}]`. The quality level is
    reached iff :math:`\min_t h_t < h_{qual}`. Returns the end level, the priced energy,
    the steps outside and the quality flag, each ``(B, L)``.
    """
    blocks, steps = demand.shape
    shape = (blocks, len(level_m))
    h = np.empty(shape)
    h[...] = level_m
    after, position, whole, f0, slope, p0 = (np.empty(shape) for _ in range(6))
    small = np.empty(shape, dtype=np.int32)
    left = np.empty(shape, dtype=np.int64)
    cost = np.zeros(shape)
    outside = np.zeros(shape, dtype=np.uint8 if steps < 256 else np.uint16)
    lowest = h.copy()
    flags, step_out, scratch = (np.empty(shape, dtype=bool) for _ in range(3))
    flat_band = floor.min() == floor.max() and ceiling.min() == ceiling.max()
    if flat_band:
        bottom, top = float(floor[0, 0]), float(ceiling[0, 0])
        np.less(h, bottom, out=flags)
        np.greater(h, top, out=scratch)
        np.logical_or(flags, scratch, out=flags)  # o_0
    else:
        low, high = np.empty(shape), np.empty(shape)
    flow, flow_slope = table.flow[action], table.flow_slope[action]
    power, power_slope = table.power[action], table.power_slope[action]
    for t in range(steps):
        # Q_a(h), P_a(h): PumpModel.lookup
        table.position(h, position)
        np.trunc(position, out=whole)  # ⌊p⌋ (p ≥ 0)
        small[...] = whole  # to int32 and on (a faster conversion than to int64)
        left[...] = small
        np.subtract(position, whole, out=position)  # w
        flow.take(left, out=f0, mode="clip")  # in range: "clip" only skips the check
        flow_slope.take(left, out=slope, mode="clip")
        np.multiply(position, slope, out=slope)
        np.add(f0, slope, out=f0)
        power.take(left, out=p0, mode="clip")
        power_slope.take(left, out=slope, mode="clip")
        np.multiply(position, slope, out=slope)
        np.add(p0, slope, out=p0)
        # the step
        np.subtract(f0, demand[:, t, None], out=f0)
        np.multiply(f0, table.scale, out=f0)
        np.add(h, f0, out=after)
        np.maximum(after, table.low, out=after)
        np.minimum(after, table.high, out=after)
        np.multiply(p0, priced_hours[:, t, None], out=p0)
        np.add(cost, p0, out=cost)
        # outside and quality
        if flat_band:
            np.less(after, bottom, out=step_out)
            np.greater(after, top, out=scratch)
            np.logical_or(step_out, scratch, out=scratch)  # o_{t+1}
            np.logical_or(flags, scratch, out=step_out)
            flags, scratch = scratch, flags
        else:
            np.minimum(h, after, out=low)
            np.maximum(h, after, out=high)
            np.less(low, floor[:, t, None], out=step_out)
            np.greater(high, ceiling[:, t, None], out=scratch)
            np.logical_or(step_out, scratch, out=step_out)
        np.add(outside, step_out.view(np.uint8), out=outside)
        np.minimum(lowest, after, out=lowest)
        h, after = after, h
    return h, cost, outside, lowest < quality_m


def _idle_block(
    table: _Table,
    level_m: NDArray[np.float64],
    demand: NDArray[np.float64],
    floor: NDArray[np.float64],
    ceiling: NDArray[np.float64],
    quality_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[Any], NDArray[np.bool_]]:
    r""":func:`_pump_block` for NOP when the table's NOP row is zero (no flow, no power).

    Then :math:`Q_0 = P_0 = 0` exactly, the energy is 0, and with a demand ≥ 0 the level
    only falls: :math:`h_{t+1} = \max(h_t + (0 - d_t)\,\Delta t / A, h_{min}) \le h_t`, so a
    step's lowest level is :math:`h_{t+1}`, its highest :math:`h_t`, and the quality level is
    reached iff the block ends below it — the same values with a third of the work.
    """
    blocks, steps = demand.shape
    shape = (blocks, len(level_m))
    h = np.empty(shape)
    h[...] = level_m
    fall = (0.0 - demand) * table.scale  # (B, m): Q = 0 exactly
    outside = np.zeros(shape, dtype=np.uint8 if steps < 256 else np.uint16)
    below, above = np.empty(shape, dtype=bool), np.empty(shape, dtype=bool)
    flat_band = floor.min() == floor.max() and ceiling.min() == ceiling.max()
    for t in range(steps):
        np.greater(h, ceiling[0, 0] if flat_band else ceiling[:, t, None], out=above)
        np.add(h, fall[:, t, None], out=h)
        np.maximum(h, table.low, out=h)
        np.less(h, floor[0, 0] if flat_band else floor[:, t, None], out=below)
        np.logical_or(below, above, out=below)
        np.add(outside, below.view(np.uint8), out=outside)
    return h, np.zeros(shape), outside, h < quality_m


#: Blocks per kernel call: (32, 501) arrays (128 kB) stay in the processor's cache.
_CHUNK_BLOCKS = 32


def _grid_transitions(
    table: _Table,
    grid: NDArray[np.float64],
    horizon: _Horizon,
    limits: _Limits,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Every action over every block from every level of ``grid`` ``(L,)``.

    Returns the end level (m), the priced energy (kWh × tariff), the steps outside the
    limits and whether the level fell below the quality level, each ``(K, A, L)`` — the
    values of the step-by-step recursion of :func:`_pump_block`, bit for bit. A block's
    result depends only on its demand, prices and band per step, the limits, the grid and
    the table: it is looked up in, or added to, a cache of the last
    :data:`TRANSITION_CACHE_BLOCKS` blocks, keyed by exactly those bytes.
    """
    k_blocks = horizon.blocks
    n_actions = table.flow.shape[0]
    shape = (k_blocks, n_actions, len(grid))
    end, cost = np.empty(shape), np.empty(shape)
    outside, quality = np.empty(shape), np.empty(shape, dtype=bool)
    lengths = np.diff(horizon.edges)
    floor = limits.low_m + horizon.raise_m
    ceiling = limits.high_m - horizon.lower_m
    priced_hours = horizon.price * table.hours
    head = table.key + struct.pack(
        "<3d3dq", float(grid[0]), float(grid[-1]), float(len(grid)),
        limits.low_m, limits.high_m, limits.quality_m, n_actions,
    )  # fmt: skip
    keys: list[bytes] = []
    missing: dict[int, list[int]] = {}
    with _TRANSITIONS_LOCK:
        for k in range(k_blocks):
            m = int(lengths[k])
            key = b"".join(
                (head, struct.pack("<q", m), horizon.demand[k, :m].tobytes(),
                 horizon.price[k, :m].tobytes(), horizon.raise_m[k, :m].tobytes(),
                 horizon.lower_m[k, :m].tobytes())
            )  # fmt: skip
            keys.append(key)
            hit = _TRANSITIONS.get(key)
            if hit is None:
                missing.setdefault(m, []).append(k)
                continue
            _TRANSITIONS.move_to_end(key)
            end[k], cost[k], outside[k], quality[k] = hit
    for m, chosen in missing.items():
        for first in range(0, len(chosen), _CHUNK_BLOCKS):
            rows = np.array(chosen[first : first + _CHUNK_BLOCKS])
            inputs = (horizon.demand[rows, :m], floor[rows, :m], ceiling[rows, :m])
            for a in range(n_actions):
                if a == 0 and table.idle_nop:
                    result = _idle_block(table, grid, *inputs, limits.quality_m)
                else:
                    result = _pump_block(
                        table, a, grid, inputs[0], priced_hours[rows, :m], inputs[1],
                        inputs[2], limits.quality_m,
                    )  # fmt: skip
                end[rows, a], cost[rows, a], outside[rows, a], quality[rows, a] = result
    if missing:
        with _TRANSITIONS_LOCK:
            for chosen in missing.values():
                for k in chosen:
                    entry = (end[k].copy(), cost[k].copy(), outside[k].astype(np.uint16),
                             quality[k].copy())  # fmt: skip
                    for array in entry:
                        array.setflags(write=False)
                    _TRANSITIONS[keys[k]] = entry
                    _TRANSITIONS.move_to_end(keys[k])
            while len(_TRANSITIONS) > TRANSITION_CACHE_BLOCKS:
                _TRANSITIONS.popitem(last=False)
    return end, cost, outside, quality


# ---------------------------------------------------------------------- the DP
def _interp_index(
    grid_start: float, grid_step: float, n: int, level: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    r"""The left grid point j and the weight w of the right one for ``level`` (m):
    :math:`p = \mathrm{clip}((h - h_0)/\Delta h, 0, n - 1)`, :math:`j = \min(\lfloor p
    \rfloor, n - 2)`, :math:`w = p - j` (``trunc`` and an int32 conversion: the same
    values, fewer cycles)."""
    pos = np.clip((level - grid_start) / grid_step, 0.0, n - 1.0)
    whole = np.trunc(pos)
    np.minimum(whole, n - 2.0, out=whole)
    np.subtract(pos, whole, out=pos)
    left = whole.astype(np.int32).astype(np.int64)
    return left, pos


def _masks(model: PumpModel) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """``union[a, S]`` = S ∪ {a} as bit sets; ``allowed[a, p, S]``: a may follow p given S."""
    pumps = model.n_actions - 1
    sets = np.arange(1 << pumps)
    bits = np.concatenate(([0], 1 << np.arange(pumps)))
    union = sets[None, :] | bits[:, None]
    fresh = (sets[None, :] & bits[:, None]) == 0  # (a, S): a has not run today
    same = np.arange(model.n_actions)[:, None] == np.arange(model.n_actions)[None, :]
    allowed = fresh[:, None, :] | same[:, :, None]
    allowed[0] = True
    return union.astype(np.int64), allowed


def _after_block(value: NDArray[np.float64], midnight: bool, penalty: float) -> NDArray[np.float64]:
    """Ṽ: the value at a block's end; at midnight the day's sets reset (see module doc)."""
    if not midnight:
        return value
    reset = value[:, :1, :1, :]  # (A, 1, 1, L): S = ∅, q = 0
    missed = np.array([penalty, 0.0])[None, None, :, None]
    result: NDArray[np.float64] = np.broadcast_to(reset, value.shape) + missed
    return result


@dataclass(frozen=True)
class _States:
    """The (S, q) states of the backward pass at a block: the sets ``S = fixed ∪ T`` for
    every T over the ``free`` bits (pump a is bit a − 1), and the quality flags ``flags``.

    :meth:`view` shows them in a ``(A, 2^P, 2, L)`` array as a strided view
    ``(A, 2, …, 2, len(flags), L)``, one axis of 2 per free bit (the highest first), so
    that the sets without and with a free pump are two views of it.
    """

    fixed: int
    free: tuple[int, ...]
    flags: tuple[int, ...]

    @classmethod
    def of(cls, pumps: int, fixed: int = 0, quality_met: bool = False) -> _States:
        free = tuple(b for b in range(pumps) if not fixed >> b & 1)
        return cls(fixed, free, (1,) if quality_met else (0, 1))

    def sets(self) -> NDArray[np.int64]:
        """The sets in the order of the view's axes (C order)."""
        result = np.full(1 << len(self.free), self.fixed, dtype=np.int64)
        for r, b in enumerate(self.free):  # free bit r of the index is pump bit b
            result |= ((np.arange(len(result)) >> r) & 1) << b
        return result

    def view(self, value: NDArray[np.float64], pumps: int) -> NDArray[np.float64]:
        n_actions, count = value.shape[0], value.shape[-1]
        bits = value.reshape((n_actions,) + (2,) * pumps + (2, count))
        select: list[int | slice] = [slice(None)]
        select += [slice(None) if b in self.free else 1 for b in range(pumps - 1, -1, -1)]
        select += [slice(self.flags[0], None), slice(None)]
        result: NDArray[np.float64] = bits[tuple(select)]
        return result

    def axis(self, pump_bit: int) -> int:
        """The axis of a free pump bit in :meth:`view` (without the action axis)."""
        return len(self.free) - 1 - self.free.index(pump_bit)


def _backward(
    terminal: NDArray[np.float64],
    cost: NDArray[np.float64],
    left: NDArray[np.int64],
    weight: NDArray[np.float64],
    quality: NDArray[np.bool_],
    day_end: NDArray[np.bool_],
    penalty: float,
    first_day: _States | None = None,
) -> list[NDArray[np.float64]]:
    r"""The backward pass: :math:`\tilde V_{k+1}` ``(A, 2^P, 2, L)`` of every block k.

    ``terminal`` ``(L,)`` is :math:`V_K` on the grid; ``cost`` (penalties included),
    ``left``, ``weight`` and ``quality`` ``(K, A, L)`` are the block transitions from the
    grid (the end level's left grid point j and the weight w of the right one). With
    :math:`q' = q \lor` ``quality[k, a, i]`` and

    .. math::

        H_k(a, S, q, i) = \bigl(c_k(h_i, a) + \tilde V_{k+1}(h_j, a, S, q')\bigr)
            + w \bigl(\tilde V_{k+1}(h_{j+1}, a, S, q') - \tilde V_{k+1}(h_j, a, S, q')\bigr),

    going on with p is :math:`H_k(p, S, q, i)` and starting a is
    :math:`H_k(a, S \cup \{a\}, q, i)`, so that

    .. math::

        F_k(S, q, i) = \min\Bigl(H_k(0, S, q, i),
            \min_{a \notin S} H_k(a, S \cup \{a\}, q, i)\Bigr), \qquad
        V_k(0, \cdot) = F_k, \quad V_k(p, \cdot) = \min(F_k, H_k(p, \cdot)).

    :math:`H_k` is two gathers (``np.take``) of the flattened :math:`\tilde V_{k+1}` for
    all (a, S, q, i) at once, the same sums in the same order as a state-by-state
    evaluation (the same bits). Pump a is bit a − 1 of S: with the set axis seen as P axes
    of 2, the sets without pump a and the sets with it are two strided views, so the
    minimum over the pumps that may start is P in-place minima without a gather.

    Until the first midnight only the states reachable from the start are computed:
    ``first_day`` (the sets that contain the pumps used so far, and q = 1 once the
    quality condition is met); they need no others, and the forward pass reads no others
    (the rest of those blocks' arrays is left unset). After it, every state.
    """
    k_blocks, n_actions, count = cost.shape
    pumps = n_actions - 1
    n_sets = 1 << pumps
    shape = (n_actions, n_sets, 2, count)
    midnights = np.flatnonzero(day_end[1:]) + 1
    first_blocks = int(midnights[0]) if len(midnights) else k_blocks
    every = _States.of(pumps)
    # V_K..V_1 in one array (≥ 4 MB: numpy asks the kernel for huge pages); V_0 is not
    # needed, the forward pass starts from Ṽ_1.
    values = np.empty((k_blocks, *shape))
    values[-1] = terminal
    after: list[NDArray[np.float64]] = [values[-1]] * k_blocks
    plans: dict[_States, tuple[Any, ...]] = {}

    def plan(states: _States) -> tuple[Any, ...]:
        """Index bases, bit views and buffers of a set of states."""
        if states not in plans:
            sets = states.sets()
            flags = np.array(states.flags)
            rows = np.arange(n_actions)[:, None] * n_sets + sets[None, :]  # (A, S)
            base = (rows * (2 * count))[:, :, None, None]  # (A, S, 1, 1)
            sub = (n_actions, len(sets), len(flags), count)
            bit_shape = (2,) * len(states.free) + (len(flags), count)
            starts = []
            for a in range(1, n_actions):
                if a - 1 in states.free:
                    axis = states.axis(a - 1)
                    no = (slice(None),) * axis + (0,)
                    starts.append((a, no, (slice(None),) * axis + (1,)))
            buffers = (np.empty(sub), np.empty(sub), np.empty(sub, dtype=np.int64))
            plans[states] = (base, flags[None, :, None], bit_shape, starts, buffers)
        return plans[states]

    for k in range(k_blocks - 1, -1, -1):
        # values[k] holds V_{k+1}
        nxt = np.ascontiguousarray(_after_block(values[k], bool(day_end[k + 1]), penalty))
        after[k] = nxt
        if k == 0:
            break
        states = first_day if first_day is not None and k < first_blocks else every
        base, flags, bit_shape, starts, (v0, v1, index) = plan(states)
        offset = (flags | quality[k][:, None, :]) * count + left[k][:, None, :]  # (A, q, L)
        np.add(base, offset[:, None], out=index)
        flat = nxt.reshape(-1)
        flat.take(index, out=v0, mode="clip")  # in range: "clip" only skips the check
        flat[1:].take(index, out=v1, mode="clip")  # the right neighbour j + 1
        np.subtract(v1, v0, out=v1)
        np.multiply(v1, weight[k][:, None, None, :], out=v1)
        np.add(v0, cost[k][:, None, None, :], out=v0)
        np.add(v0, v1, out=v0)  # H (A, S, q, i)
        held = v0.reshape((n_actions, *bit_shape))
        value = states.view(values[k - 1], pumps)  # V_k on these states
        fresh = value[0]
        fresh[...] = held[0]  # NOP: S stays
        for a, without, with_pump in starts:
            np.minimum(fresh[without], held[a][with_pump], out=fresh[without])
        np.minimum(fresh[None], held[1:], out=value[1:])
    return after


@dataclass(frozen=True, eq=False)
class Plan:
    """The DP's schedule on the tabulated model (before EPANET).

    Attributes
    ----------
    times
        Step starts of the horizon.
    actions
        ``(n,)`` action index of every step.
    block_edges
        ``(K + 1,)`` step indices of the decision blocks.
    level_m
        ``(n + 1,)`` model levels at the step boundaries (m).
    energy_kwh
        The model's energy of the schedule (kWh).
    cost
        The model's cost under the tariff (``None`` without one).
    objective
        The DP's value of the start state (kWh or cost, penalties included), before the
        polish.
    outside_steps
        Model steps outside the DP's level band.
    quality_missed_days
        Operating days that end in the horizon without the quality condition (model).
    shortfall_m
        Model end level below the terminal level (m, ≥ 0).
    terminal_level_m
        The level the horizon must end at or above (m).
    solve_seconds
        Wall time of the backward and forward passes and the polish (s).
    """

    times: pd.DatetimeIndex
    actions: NDArray[np.int64]
    block_edges: NDArray[np.int64]
    level_m: NDArray[np.float64]
    energy_kwh: float
    cost: float | None
    objective: float
    outside_steps: int
    quality_missed_days: int
    shortfall_m: float
    terminal_level_m: float
    solve_seconds: float

    @property
    def feasible(self) -> bool:
        """The model's schedule keeps every constraint (margins included)."""
        return self.outside_steps == 0 and self.quality_missed_days == 0 and self.shortfall_m < 1e-6


def _prepare_demand(
    demand_m3h: ArrayLike, step_seconds: int, demand_step_seconds: int | None
) -> NDArray[np.float64]:
    demand = as_float_array(demand_m3h, "demand_m3h")
    if len(demand) == 0:
        raise InputError("demand_m3h is empty: give the demand of every step of the horizon")
    if (demand < 0).any():
        k = int(np.argmax(demand < 0))
        raise InputError(f"demand_m3h is {demand[k]:g} at step {k}: it must be >= 0 (m³/h)")
    if demand_step_seconds is not None and demand_step_seconds != step_seconds:
        if demand_step_seconds <= 0 or demand_step_seconds % step_seconds:
            raise InputError(
                f"demand_step_seconds {demand_step_seconds}: it must be a positive multiple "
                f"of the {step_seconds} s engine step"
            )
        demand = np.repeat(demand, demand_step_seconds // step_seconds)
    return demand


def _inputs(
    model: PumpModel,
    state: PlantState | CheckedState,
    demand_m3h: ArrayLike,
    terminal_level_m: float | None,
    tariff_per_kwh: TariffLike,
    demand_step_seconds: int | None,
    config: OptimumConfig,
) -> tuple[CheckedState, NDArray[np.float64], float, _Prices]:
    """The checked state, demand per engine step, terminal level (m) and tariff."""
    checked = state if isinstance(state, CheckedState) else state.checked(model)
    demand = _prepare_demand(demand_m3h, model.step_seconds, demand_step_seconds)
    hours = len(demand) * model.step_seconds / 3600.0
    if hours > config.max_horizon_hours + 1e-9:
        raise InputError(
            f"horizon of {hours:g} h ({len(demand)} demand values of {model.step_seconds} s): "
            f"it must be at most {config.max_horizon_hours:g} h"
        )
    tariff = check_tariff(tariff_per_kwh)
    terminal = (
        checked.level_m
        if terminal_level_m is None
        else check_level(model, terminal_level_m, "terminal_level_m")
    )
    return checked, demand, terminal, tariff


def plan_schedule(
    model: PumpModel,
    state: PlantState | CheckedState,
    demand_m3h: ArrayLike,
    *,
    terminal_level_m: float | None = None,
    tariff_per_kwh: TariffLike = None,
    demand_step_seconds: int | None = None,
    config: OptimumConfig | None = None,
    band: Band | None = None,
) -> Plan:
    """The DP's optimal schedule on the tabulated ``model`` (no EPANET run).

    Parameters
    ----------
    model
        The tabulated pump model (any network; a hand-made one in the tests).
    state
        The plant at the horizon's start (:class:`~policies.pump_model.PlantState`, or a
        :class:`~policies.pump_model.CheckedState` as it is, e.g. whose running pump was
        started the day before and so is not among the pumps started today).
    demand_m3h
        Demand forecast (m³/h), one value per engine step (``model.step_seconds``) or per
        ``demand_step_seconds``; its length sets the horizon (≤ ``max_horizon_hours``).
    terminal_level_m
        The horizon ends at or above this level (m); default: the start level.
    tariff_per_kwh
        Optional tariff (a :class:`~simulator.tariff.Tariff` or 24 hourly prices per kWh):
        the objective becomes cost, not energy.
    demand_step_seconds
        Spacing of ``demand_m3h`` (s) if it is not the engine step (e.g. 3600 for an
        hourly forecast; each value holds for its interval).
    config
        The DP's settings.
    band
        Optional per-engine-step narrowing of the level limits (:class:`Band`), e.g. the
        receding-horizon planner's allowance for forecast error (:mod:`policies.mpc`).
    """
    config = config or OptimumConfig()
    checked, demand, terminal, tariff = _inputs(
        model, state, demand_m3h, terminal_level_m, tariff_per_kwh, demand_step_seconds, config
    )
    if band is not None and len(band.raise_m) != len(demand):
        raise InputError(f"band: {len(band.raise_m)} values for a horizon of {len(demand)} steps")
    return _solve(model, checked, demand, terminal, tariff, config, band)


def _solve(
    model: PumpModel,
    state: CheckedState,
    demand: NDArray[np.float64],
    terminal_m: float,
    tariff: _Prices,
    config: OptimumConfig,
    band: Band | None = None,
) -> Plan:
    t0 = clock.perf_counter()
    horizon = _horizon(state.time, demand, model.step_seconds, config, tariff, band)
    limits = _Limits.of(model, config)
    low, high = model.min_level_m, model.max_level_m
    count = max(2, round((high - low) / config.level_step_m) + 1)
    grid = np.linspace(low, high, count)
    step = float(grid[1] - grid[0])
    union, allowed = _masks(model)
    penalty = config.penalty

    table = _Table.of(model)

    # --- block transitions from every grid level, all blocks at once (cached)
    end, cost, outside, quality = _grid_transitions(table, grid, horizon, limits)
    np.multiply(outside, penalty, out=outside)
    np.add(cost, outside, out=cost)  # c + M·o
    left, weight = _interp_index(float(grid[0]), step, count, end)

    # --- backward pass: V[p, S, q, i]
    target = terminal_m + config.terminal_margin_m
    terminal = 100.0 * penalty * np.maximum(0.0, target - grid)
    first_day = _States.of(model.n_actions - 1, state.used_mask, state.quality_met)
    after = _backward(terminal, cost, left, weight, quality, horizon.day_end, penalty, first_day)

    # --- forward pass from the true start level, then the polish
    actions, objective, outside_steps, missed = _forward(
        table, state, horizon, limits, after, grid, union, allowed, penalty
    )
    del after
    trajectory: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    if config.polish_rounds and outside_steps == 0 and missed == 0:
        actions, *polished = _polish(
            model, table, state, actions, demand, horizon, limits, target, config
        )
        trajectory = (polished[0], polished[1])
    solve_seconds = clock.perf_counter() - t0

    if trajectory is None:
        trajectory = model.integrate(state.level_m, actions, demand, per_step=True)
    levels, power = trajectory
    energy = power * (model.step_seconds / 3600.0)
    return Plan(
        times=horizon.times,
        actions=actions,
        block_edges=horizon.edges,
        level_m=levels,
        energy_kwh=float(energy.sum()),
        cost=None if tariff is None else float((energy * horizon.step_price).sum()),
        objective=objective,
        outside_steps=outside_steps,
        quality_missed_days=missed,
        shortfall_m=max(0.0, terminal_m - float(levels[-1])),
        terminal_level_m=terminal_m,
        solve_seconds=solve_seconds,
    )


def _forward(
    table: _Table,
    state: CheckedState,
    horizon: _Horizon,
    limits: _Limits,
    after: list[NDArray[np.float64]],
    grid: NDArray[np.float64],
    union: NDArray[np.int64],
    allowed: NDArray[np.bool_],
    penalty: float,
) -> tuple[NDArray[np.int64], float, int, int]:
    r"""The forward pass from the true start level (off the grid).

    At each block every action is integrated from the model's continuous level with
    :func:`_pump_block`'s operations in Python floats (IEEE doubles: the same bits, without
    numpy's per-call cost on five values), and the allowed action of least
    :math:`(c_k + M\,o_k + \tilde V_0) + w\,(\tilde V_1 - \tilde V_0)` is taken (the first on
    a tie). Returns the actions per step, the start state's value, the steps outside the
    band and the operating days that miss the quality condition.
    """
    n_actions = table.flow.shape[0]
    flows, flow_slopes = table.flow.tolist(), table.flow_slope.tolist()
    powers, power_slopes = table.power.tolist(), table.power_slope.tolist()
    start, step, top = table.start, table.step, table.top
    scale, lowest, highest = table.scale, table.low, table.high
    grid_start, grid_step = float(grid[0]), float(grid[1] - grid[0])
    grid_top, grid_last = len(grid) - 1.0, len(grid) - 2
    quality_m = limits.quality_m
    unions, allowed_list = union.tolist(), allowed.tolist()
    lengths = np.diff(horizon.edges).tolist()
    h, p, used, met = state.level_m, state.previous, state.used_mask, state.quality_met
    actions = np.zeros(int(horizon.edges[-1]), dtype=np.int64)
    objective = 0.0
    outside_steps = missed = 0
    for k in range(horizon.blocks):
        m = lengths[k]
        demand = horizon.demand[k, :m].tolist()
        priced = (horizon.price[k, :m] * table.hours).tolist()
        floor = (limits.low_m + horizon.raise_m[k, :m]).tolist()
        ceiling = (limits.high_m - horizon.lower_m[k, :m]).tolist()
        nxt = after[k]
        best, best_score = -1, math.inf
        best_end, best_quality, best_outside = h, False, 0
        for a in range(n_actions):
            if not allowed_list[a][p][used]:
                continue
            flow, flow_slope = flows[a], flow_slopes[a]
            power, power_slope = powers[a], power_slopes[a]
            level, cost, outside, quality = h, 0.0, 0, False
            for t in range(m):
                position = (level - start) / step
                if position < 0.0:
                    position = 0.0
                elif position > top:
                    position = top
                j = int(position)  # no min: see _Table
                position -= j
                q = flow[j] + position * flow_slope[j]
                watts = power[j] + position * power_slope[j]
                end = level + (q - demand[t]) * scale
                if end < lowest:
                    end = lowest
                elif end > highest:
                    end = highest
                cost += priced[t] * watts
                low, high = (level, end) if level <= end else (end, level)
                if low < floor[t] or high > ceiling[t]:
                    outside += 1
                if low < quality_m:
                    quality = True
                level = end
            # Ṽ at the end level, interpolated (_interp_index)
            position = (level - grid_start) / grid_step
            if position < 0.0:
                position = 0.0
            elif position > grid_top:
                position = grid_top
            j = int(position)
            if j > grid_last:
                j = grid_last
            weight = position - j
            s = used if a == p else unions[a][used]  # going on is no new start
            flag = 1 if quality else int(met)
            v0 = float(nxt[a, s, flag, j])
            v1 = float(nxt[a, s, flag, j + 1])
            score = ((cost + penalty * float(outside)) + v0) + weight * (v1 - v0)
            if score < best_score:
                best, best_score = a, score
                best_end, best_quality, best_outside = level, quality, outside
        if k == 0:
            objective = best_score
        actions[horizon.edges[k] : horizon.edges[k + 1]] = best
        outside_steps += best_outside
        used = used if best == p else unions[best][used]
        h, met, p = best_end, met or best_quality, best
        if horizon.day_end[k + 1]:
            missed += not met
            used, met = 0, False
    return actions, objective, outside_steps, missed


def _model_feasible(
    levels: NDArray[np.float64],
    state: CheckedState,
    horizon: _Horizon,
    limits: _Limits,
    target_m: float,
) -> NDArray[np.bool_]:
    """``(C,)``: the model trajectories ``levels`` (C, n + 1) keep every constraint."""
    low = np.minimum(levels[:, :-1], levels[:, 1:])
    high = np.maximum(levels[:, :-1], levels[:, 1:])
    floor = limits.low_m + horizon.step_raise_m
    ceiling = limits.high_m - horizon.step_lower_m
    ok = np.asarray((low >= floor).all(axis=1) & (high <= ceiling).all(axis=1))
    ok &= levels[:, -1] >= target_m
    # every operating day that ends in the horizon must have gone below the quality level
    ends = horizon.edges[horizon.day_end].tolist()
    starts = [0, *ends[:-1]] if ends else []
    for day, (first, last) in enumerate(zip(starts, ends, strict=True)):
        met = low[:, first:last].min(axis=1) < limits.quality_m
        ok &= met | (day == 0 and state.quality_met)
    result: NDArray[np.bool_] = ok
    return result


def _integrate_rows(
    table: _Table,
    level_m: float,
    actions: NDArray[np.int64],
    demand: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r""":meth:`PumpModel.integrate` of the schedules ``actions`` ``(C, T)`` from one level
    (per step), the same operations: levels ``(C, T + 1)`` (m) and power ``(C, T)`` (kW).

    Only the flow enters the recursion :math:`h_{t+1} = \mathrm{clip}(h_t + (Q_{a_t}(h_t)
    - d_t)\,\Delta t / A, h_{min}, h_{max})`, so the loop over the steps looks up the flow
    alone; the power :math:`P_{a_t}(h_t)` of all steps is looked up afterwards at once.
    The loop first runs without the clip: if no level left :math:`[h_{min}, h_{max}]`
    the clip would have changed nothing (the polish's candidates keep the tank well
    inside); else it runs again with it.
    """
    rows, steps = actions.shape
    n = table.flow.shape[1]
    offsets = np.ascontiguousarray(actions.T) * n  # (T, C): a·n, the row of the flat table
    flow, flow_slope = table.flow.ravel(), table.flow_slope.ravel()
    levels = np.empty((steps + 1, rows))
    levels[0] = level_m
    position, f0, slope = np.empty(rows), np.empty(rows), np.empty(rows)
    left = np.empty(rows, dtype=np.int64)
    for clip in (False, True):
        for t in range(steps):
            h, after = levels[t], levels[t + 1]
            table.position(h, position)
            left[...] = position
            np.subtract(position, left, out=position)
            np.add(left, offsets[t], out=left)
            flow.take(left, out=f0, mode="clip")  # in range: "clip" only skips the check
            flow_slope.take(left, out=slope, mode="clip")
            np.multiply(position, slope, out=slope)
            np.add(f0, slope, out=f0)
            np.subtract(f0, demand[t], out=f0)
            np.multiply(f0, table.scale, out=f0)
            np.add(h, f0, out=after)
            if clip:
                np.maximum(after, table.low, out=after)
                np.minimum(after, table.high, out=after)
        if clip or (levels.min() >= table.low and levels.max() <= table.high):
            break
    # P_{a_t}(h_t) for every step at once
    position_all = np.empty((steps, rows))
    table.position(levels[:-1], position_all)
    index = position_all.astype(np.int64)
    np.subtract(position_all, index, out=position_all)
    index += offsets
    power = table.power.ravel().take(index, mode="clip")
    power += position_all * table.power_slope.ravel().take(index, mode="clip")
    return levels.T, power.T


def _polish(
    model: PumpModel,
    table: _Table,
    state: CheckedState,
    actions: NDArray[np.int64],
    demand: NDArray[np.float64],
    horizon: _Horizon,
    limits: _Limits,
    target_m: float,
    config: OptimumConfig,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Shorten pump runs at either end, one engine step at a time, while the model keeps
    every constraint: a local search at the engine's resolution after the block DP.

    Each round tries every trim of up to one decision block at the start or the end of
    each pump run and keeps the cheapest feasible one (the first of equals). Trimming only
    removes pumping, so it starts no pump and the objective only falls; the running pump at
    the horizon's start is not cut at its start (that would make its later start a second
    one). A candidate equals the schedule before its first trimmed step, so the candidates
    are integrated together (:func:`_integrate_rows`) from the earliest of those steps on,
    the schedule's own levels and power before it. Returns the schedule with its model
    levels ``(n + 1,)`` and power ``(n,)``.
    """
    per_block = config.decision_minutes * 60 // model.step_seconds
    hours = model.step_seconds / 3600.0
    n = len(actions)
    levels, power = model.integrate(state.level_m, actions, demand, per_step=True)
    for _ in range(config.polish_rounds):
        change = np.flatnonzero(np.diff(actions)) + 1
        starts = np.concatenate(([0], change))
        stops = np.concatenate((change, [n]))
        candidates = []
        first = n
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            if actions[a] == 0:
                continue
            for m in range(1, min(per_block, b - a) + 1):
                end_cut = actions.copy()
                end_cut[b - m : b] = 0
                candidates.append(end_cut)
                first = min(first, b - m)
                if m < b - a and not (a == 0 and actions[0] == state.previous):
                    start_cut = actions.copy()
                    start_cut[a : a + m] = 0
                    candidates.append(start_cut)
                    first = min(first, a)
        if not candidates:
            break
        batch = np.stack(candidates)
        tail_levels, tail_power = _integrate_rows(
            table, float(levels[first]), batch[:, first:], demand[first:]
        )
        all_levels = np.empty((len(batch), n + 1))
        all_levels[:, :first] = levels[:first]
        all_levels[:, first:] = tail_levels
        all_power = np.empty((len(batch), n))
        all_power[:, :first] = power[:first]
        all_power[:, first:] = tail_power
        value = (all_power * horizon.step_price).sum(axis=1) * hours
        value[~_model_feasible(all_levels, state, horizon, limits, target_m)] = np.inf
        best = int(np.argmin(value))
        if not np.isfinite(value[best]):
            break
        actions, levels, power = batch[best], all_levels[best], all_power[best]
    return actions, levels, power


# ---------------------------------------------------------------------- re-simulation
@dataclass(frozen=True)
class ScheduleBlock:
    """A run of one action: ``[start, end)`` with the pump (``NOP`` for none)."""

    start: pd.Timestamp
    end: pd.Timestamp
    pump: str
    energy_kwh: float
    start_level_m: float
    end_level_m: float

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "start": self.start.isoformat(),
            "end": self.end.isoformat(),
            "pump": self.pump,
            "energy_kwh": round(self.energy_kwh, 3),
            "start_level_m": round(self.start_level_m, 4),
            "end_level_m": round(self.end_level_m, 4),
        }


@dataclass(frozen=True, eq=False)
class OptimumSchedule:
    """The optimal schedule of a horizon, re-simulated through the step-wise EPANET engine.

    Attributes
    ----------
    plan
        The DP's result on the tabulated model.
    trace
        The engine's run of ``plan.actions`` from the start level (per step).
    actions
        Action names (``NOP`` first).
    days
        :func:`~simulator.constraints.daily_constraints` of the run, one row per
        operating day touched by the horizon.
    energy_kwh, cost
        The run's energy (kWh) and its cost under the tariff (``None`` without).
    end_level_m, terminal_level_m
        The run's end level and the level it had to reach (m).
    feasible
        The run keeps every constraint (:attr:`violations` is empty).
    violations
        What the run breaks, one sentence each.
    attempts
        DP solves it took (> 1 after a repair with wider margins).
    solve_seconds, resimulate_seconds
        Wall time of the DP (all attempts) and of the engine runs and checks (s).
    step_seconds
        Δt of the run (s).
    """

    plan: Plan
    trace: Trace
    actions: tuple[str, ...]
    days: pd.DataFrame
    energy_kwh: float
    cost: float | None
    end_level_m: float
    terminal_level_m: float
    feasible: bool
    violations: tuple[str, ...]
    attempts: int
    solve_seconds: float
    resimulate_seconds: float
    step_seconds: int

    @property
    def times(self) -> pd.DatetimeIndex:
        """Step starts."""
        return self.plan.times

    def blocks(self) -> list[ScheduleBlock]:
        """The schedule as runs of one action (consecutive equal actions merged)."""
        acts = self.plan.actions
        n = len(acts)
        change = np.flatnonzero(np.diff(acts)) + 1
        starts = np.concatenate(([0], change))
        stops = np.concatenate((change, [n]))
        step = pd.Timedelta(seconds=self.step_seconds)
        result = []
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            result.append(
                ScheduleBlock(
                    start=self.times[a],
                    end=self.times[b - 1] + step,
                    pump=self.actions[int(acts[a])],
                    energy_kwh=float(self.trace.energy_kwh[a:b].sum()),
                    start_level_m=float(self.trace.tank_level_m[a]),
                    end_level_m=float(self.trace.tank_level_end_m[b - 1]),
                )
            )
        return result

    def summary(self) -> dict[str, Any]:
        """The figures (no per-step arrays) as plain data for JSON."""
        return {
            "start": self.times[0].isoformat(),
            "hours": len(self.times) * self.step_seconds / 3600.0,
            "energy_kwh": self.energy_kwh,
            "cost": self.cost,
            "model_energy_kwh": self.plan.energy_kwh,
            "start_level_m": float(self.trace.tank_level_m[0]),
            "end_level_m": self.end_level_m,
            "terminal_level_m": self.terminal_level_m,
            "min_level_m": float(self.days["min_level_m"].min()),
            "max_level_m": float(self.days["max_level_m"].max()),
            "feasible": self.feasible,
            "violations": list(self.violations),
            "pump_starts": int(self.days["pump_starts"].sum()),
            "attempts": self.attempts,
            "solve_seconds": self.solve_seconds,
            "resimulate_seconds": self.resimulate_seconds,
            "blocks": [b.as_dict() for b in self.blocks()],
        }


def _violations(
    trace: Trace,
    times: pd.DatetimeIndex,
    state: CheckedState,
    engine: HydraulicEngine,
    terminal_m: float,
    limits: OperatingLimits,
) -> tuple[pd.DataFrame, list[str]]:
    """The daily check of a run and the list of what it breaks."""
    pumps = engine.layout.pump_names
    n_pumps = len(pumps)
    on = pumps_on_from_actions(trace.action, n_pumps)
    before = pumps_on_from_actions(np.array([state.previous]), n_pumps)[0]
    days = daily_constraints(
        times,
        trace.tank_level_m,
        on,
        pumps,
        engine.layout.tank_max_level_m,
        engine.step_seconds,
        limits,
        level_end_m=trace.tank_level_end_m,
        overflow=trace.overflow,
        previous_on=before,
    )
    end_time = times[-1] + pd.Timedelta(seconds=engine.step_seconds)
    # pumps that ran today before the start, other than the one running now
    used_before = [
        name for i, name in enumerate(pumps) if state.used_mask >> i & 1 and state.previous != i + 1
    ]
    problems = day_problems(days, pumps, end_time, limits, state.quality_met, used_before)
    end = float(trace.tank_level_end_m[-1])
    if end < terminal_m - 1e-3:
        problems.append(f"ends at {end:.3f} m, below the terminal level {terminal_m:.3f} m")
    return days, problems


def _resimulate(
    plan: Plan,
    state: CheckedState,
    demand: NDArray[np.float64],
    engine: HydraulicEngine,
    limits: OperatingLimits,
    tariff: _Prices,
    step_price: NDArray[np.float64],
) -> tuple[Trace, pd.DataFrame, list[str], float | None]:
    engine.reset(state.level_m)
    trace = engine.run(plan.actions, demand)
    days, problems = _violations(trace, plan.times, state, engine, plan.terminal_level_m, limits)
    cost = None if tariff is None else float((trace.energy_kwh * step_price).sum())
    return trace, days, problems, cost


def _optimum(
    model: PumpModel,
    state: CheckedState,
    demand: NDArray[np.float64],
    terminal_m: float,
    tariff: _Prices,
    config: OptimumConfig,
    engine: HydraulicEngine,
) -> OptimumSchedule:
    solve_seconds = resim_seconds = 0.0
    attempt_config = config
    attempts = 0
    while True:
        attempts += 1
        plan = _solve(model, state, demand, terminal_m, tariff, attempt_config)
        solve_seconds += plan.solve_seconds
        t0 = clock.perf_counter()
        trace, days, problems, cost = _resimulate(
            plan, state, demand, engine, config.limits, tariff, step_prices(plan.times, tariff)
        )
        resim_seconds += clock.perf_counter() - t0
        # Repair only what the model thought it kept: an infeasible instance stays so.
        if not problems or not plan.feasible or attempts > config.repair_attempts:
            break
        attempt_config = attempt_config.widened(2.0)
    return OptimumSchedule(
        plan=plan,
        trace=trace,
        actions=model.actions,
        days=days,
        energy_kwh=float(trace.energy_kwh.sum()),
        cost=cost,
        end_level_m=float(trace.tank_level_end_m[-1]),
        terminal_level_m=terminal_m,
        feasible=not problems,
        violations=tuple(problems),
        attempts=attempts,
        solve_seconds=solve_seconds,
        resimulate_seconds=resim_seconds,
        step_seconds=engine.step_seconds,
    )


def optimum_schedule(
    state: PlantState,
    demand_m3h: ArrayLike,
    *,
    terminal_level_m: float | None = None,
    tariff_per_kwh: TariffLike = None,
    demand_step_seconds: int | None = None,
    config: OptimumConfig | None = None,
    network: NetworkSource = None,
    engine_config: EngineConfig | None = None,
    model: PumpModel | None = None,
    engine: HydraulicEngine | None = None,
) -> OptimumSchedule:
    """The optimal schedule for a horizon from a plant state, re-simulated in EPANET.

    This is what ``POST /v1/schedules`` with policy ``optimum`` calls.

    Parameters
    ----------
    state
        The plant now: time, tank level, running action, pumps used today, quality flag.
    demand_m3h
        Demand forecast (m³/h) per engine step (or per ``demand_step_seconds``), at most
        ``config.max_horizon_hours`` (48 h) long.
    terminal_level_m
        End the horizon at or above this level (m); default: the start level.
    tariff_per_kwh
        Optional tariff (a Tariff or 24 hourly prices per kWh); the schedule then minimises
        cost.
    demand_step_seconds
        Spacing of ``demand_m3h`` if it is not the engine step.
    config
        The DP's settings.
    network, engine_config
        The network (default: the Worms reference) and engine settings.
    model
        The tabulated pump model (default: :func:`~policies.pump_model.pump_model` of the
        network, cached).
    engine
        An engine to re-simulate with (reused, reset here); default: a new one.
    """
    config = config or OptimumConfig()
    own_engine = engine is None
    wn = network if isinstance(network, WaterNetworkModel) else build_network(network)
    model = model or pump_model(wn, engine_config)
    checked, demand, terminal, tariff = _inputs(
        model, state, demand_m3h, terminal_level_m, tariff_per_kwh, demand_step_seconds, config
    )
    runner = engine if engine is not None else HydraulicEngine(wn, engine_config)
    try:
        return _optimum(model, checked, demand, terminal, tariff, config, runner)
    finally:
        if own_engine:
            runner.close()


# ---------------------------------------------------------------------- days of a data set
@dataclass(frozen=True, eq=False)
class DayOptimum:
    """The optimum of one operating day of a data set, beside what the operators did.

    Attributes
    ----------
    date, day
        The day (ISO date) and its episode index in the split.
    initial_level_m
        The recorded level at 00:00 (m): the start of both.
    recorded_end_level_m
        The recorded level at the next 00:00 (m): the optimum's terminal level.
    recorded_energy_kwh
        The operators' logged energy of the day (kWh).
    energy_kwh, cost
        The optimum's energy (kWh), re-simulated in EPANET, and its tariff cost.
    end_level_m
        The optimum's end level (m).
    corrected_energy_kwh
        Energy with the stored-water correction of docs/evaluation.md (kWh); ≤ ``energy_kwh``
        since the optimum ends at least as high as the record.
    saving_pct
        (recorded − optimum) / recorded · 100: what the optimum saves (%).
    recorded_gap_pct
        (recorded − optimum) / optimum · 100: the record's gap to the optimum (%).
    schedule
        The full result (plan, trace, daily check).
    """

    date: str
    day: int
    initial_level_m: float
    recorded_end_level_m: float
    recorded_energy_kwh: float
    energy_kwh: float
    cost: float | None
    end_level_m: float
    corrected_energy_kwh: float
    saving_pct: float
    recorded_gap_pct: float
    schedule: OptimumSchedule

    @property
    def feasible(self) -> bool:
        """The re-simulated schedule keeps every constraint."""
        return self.schedule.feasible

    def as_dict(self) -> dict[str, Any]:
        """The figures as plain data for JSON (no per-step arrays)."""
        days = self.schedule.days
        return {
            "date": self.date,
            "day": self.day,
            "initial_level_m": self.initial_level_m,
            "recorded_end_level_m": self.recorded_end_level_m,
            "recorded_energy_kwh": self.recorded_energy_kwh,
            "energy_kwh": self.energy_kwh,
            "cost": self.cost,
            "end_level_m": self.end_level_m,
            "corrected_energy_kwh": self.corrected_energy_kwh,
            "saving_pct": self.saving_pct,
            "recorded_gap_pct": self.recorded_gap_pct,
            "feasible": self.feasible,
            "violations": list(self.schedule.violations),
            "minutes_below_safety": float(days["minutes_below_safety"].sum()),
            "minutes_overflow": float(days["minutes_overflow"].sum()),
            "quality_met": bool(days["quality_met"].all()),
            "pump_starts": int(days["pump_starts"].sum()),
            "solve_seconds": self.schedule.solve_seconds,
            "resimulate_seconds": self.schedule.resimulate_seconds,
        }


def optimum_days(
    dataset: Dataset,
    split: str | None = "eval",
    days: Sequence[int | str] | None = None,
    *,
    config: OptimumConfig | None = None,
    tariff_per_kwh: TariffLike = None,
    network: NetworkSource = None,
    engine_config: EngineConfig | None = None,
    problem: ProblemConfig | None = None,
    model: PumpModel | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[DayOptimum]:
    """The optimum of every chosen day of ``split``, as the evaluation's episodes are made.

    Each day starts at its recorded 00:00 level with all pumps off, no pump used and the
    quality flag down, faces its recorded demand, and must end at or above its recorded
    end level (the level at the next 00:00; the day's last logged level for the last day
    of the set), as docs/evaluation.md prescribes.

    Parameters
    ----------
    dataset
        The operation data set.
    split
        Its split (``None``: every complete day).
    days
        Episode indices or dates within the split (default: all).
    config, tariff_per_kwh
        The DP's settings and an optional hourly tariff.
    network, engine_config, problem
        The network, engine and problem (step, day length) the data set was made with.
    model
        The tabulated pump model (default: cached from the network).
    progress
        Called with 1 after each day.
    """
    config = config or OptimumConfig()
    problem = problem or ProblemConfig()
    episodes = DayEpisodes(dataset.frame, split, problem)
    chosen = range(len(episodes)) if days is None else [episodes.index_of(d) for d in days]
    tariff = check_tariff(tariff_per_kwh)
    wn = network if isinstance(network, WaterNetworkModel) else build_network(network)
    model = model or pump_model(wn, engine_config)
    levels = dataset.frame["tank_level_m"].to_numpy(dtype=float)
    energy = dataset.frame["energy_kwh"].to_numpy(dtype=float)
    per_day = problem.episode_steps
    results: list[DayOptimum] = []
    with HydraulicEngine(wn, engine_config) as engine:
        for i in chosen:
            start = int(episodes.starts[i])
            stop = start + per_day
            end_level = float(levels[stop] if stop < len(levels) else levels[stop - 1])
            state = PlantState(episodes.dates[i], episodes.initial_level(i))
            checked = state.checked(model)
            terminal = check_level(model, end_level, "recorded end level")
            schedule = _optimum(
                model, checked, episodes.demand(i), terminal, tariff, config, engine
            )
            recorded = float(energy[start:stop].sum())
            stored = (end_level - schedule.end_level_m) * model.tank_area_m2  # m³, ≤ 0 here
            refill = float(model.cheapest_specific_energy_kwh_m3(schedule.end_level_m))
            results.append(
                DayOptimum(
                    date=str(episodes.dates[i].date()),
                    day=i,
                    initial_level_m=checked.level_m,
                    recorded_end_level_m=end_level,
                    recorded_energy_kwh=recorded,
                    energy_kwh=schedule.energy_kwh,
                    cost=schedule.cost,
                    end_level_m=schedule.end_level_m,
                    corrected_energy_kwh=schedule.energy_kwh + stored * refill,
                    saving_pct=100.0 * (recorded - schedule.energy_kwh) / recorded
                    if recorded
                    else math.nan,
                    recorded_gap_pct=100.0 * (recorded - schedule.energy_kwh) / schedule.energy_kwh
                    if schedule.energy_kwh
                    else math.nan,
                    schedule=schedule,
                )
            )
            if progress is not None:
                progress(1)
    return results


# ---------------------------------------------------------------------- windows of days
#: The longest window of the multi-day optimum (days).
MAX_WINDOW_DAYS = 7


def check_window_days(horizon_days: object) -> int:
    """``horizon_days`` as a whole number of days in 1 … :data:`MAX_WINDOW_DAYS`;
    ``InputError`` naming it otherwise."""
    if isinstance(horizon_days, bool) or not isinstance(horizon_days, int | np.integer):
        raise InputError(f"horizon_days {horizon_days!r}: give a whole number of days")
    if not 1 <= int(horizon_days) <= MAX_WINDOW_DAYS:
        raise InputError(
            f"horizon of {horizon_days} days: the multi-day optimum plans 1 to "
            f"{MAX_WINDOW_DAYS} days"
        )
    return int(horizon_days)


def day_windows(
    dates: Sequence[pd.Timestamp], chosen: Sequence[int], horizon_days: int
) -> list[list[int]]:
    """``chosen`` (episode indices, in their order) cut into windows of up to
    ``horizon_days`` consecutive calendar days: a window ends after ``horizon_days`` days
    or before a day that does not follow the one before (a gap in the data, or days not
    in order). The last window of a period may be shorter."""
    windows: list[list[int]] = []
    one_day = pd.Timedelta(days=1)
    for i in chosen:
        last = windows[-1] if windows else None
        if last and len(last) < horizon_days and dates[i] == dates[last[-1]] + one_day:
            last.append(i)
        else:
            windows.append([i])
    return windows


@dataclass(frozen=True, eq=False)
class WindowOptimum:
    """The optimum of a window of consecutive operating days, beside the record.

    Attributes
    ----------
    days, dates
        The window's episode indices and ISO dates.
    initial_level_m, initial_action
        The recorded level at the first day's 00:00 (m) and the action the record ran
        before it (0 = NOP; 0 if the window starts with all pumps off).
    recorded_end_level_m
        The recorded level at the 00:00 after the last day (m): the terminal level.
    recorded_energy_kwh
        The operators' logged energy of the window (kWh).
    schedule
        The window's optimum re-simulated in EPANET over the whole window; its
        :attr:`~OptimumSchedule.days` hold one row per day.
    steps_per_day
        Engine steps in a day.
    """

    days: tuple[int, ...]
    dates: tuple[str, ...]
    initial_level_m: float
    initial_action: int
    recorded_end_level_m: float
    recorded_energy_kwh: float
    schedule: OptimumSchedule
    steps_per_day: int

    def day_actions(self) -> NDArray[np.int64]:
        """``(days, steps)``: the schedule cut into its days."""
        return self.schedule.plan.actions.reshape(len(self.days), self.steps_per_day)

    def day_starts(self) -> list[tuple[float, int]]:
        """Per day: the re-simulated level at its 00:00 (m) and the action running just
        before it (the first day: the window's start)."""
        trace, n = self.schedule.trace, self.steps_per_day
        result = [(self.initial_level_m, self.initial_action)]
        for d in range(1, len(self.days)):
            result.append((float(trace.tank_level_end_m[d * n - 1]), int(trace.action[d * n - 1])))
        return result


def optimum_windows(
    dataset: Dataset,
    split: str | None = "eval",
    days: Sequence[int | str] | None = None,
    *,
    horizon_days: int = MAX_WINDOW_DAYS,
    recorded_running_pump: bool = True,
    config: OptimumConfig | None = None,
    tariff_per_kwh: TariffLike = None,
    network: NetworkSource = None,
    engine_config: EngineConfig | None = None,
    problem: ProblemConfig | None = None,
    model: PumpModel | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[WindowOptimum]:
    r"""The multi-day optimum: the chosen days cut into windows of ``horizon_days``
    consecutive days (:func:`day_windows`), each solved as one horizon by the same DP.

    A window starts at its first day's recorded 00:00 level with the action the record
    ran just before it (``recorded_running_pump``; else all pumps off, as
    :func:`optimum_days` starts a day), no pump started and the quality flag down, faces
    the recorded demand of its days and must end at or above the recorded level at the
    00:00 after its last day (the terminal penalty of the module docstring,
    :math:`V_K(h) = 100\,M \max(0, h_{end} - h)`: 10⁸ per m short, far above the value of
    stored water — ≈ 0.2 kWh/m³ · 1,600 m² ≈ 300 kWh per m — so it binds as a
    constraint; the polish then trims the end to within millimetres of it). The levels
    at the midnights inside a window are free; at each midnight the set of pumps started
    today and the quality flag reset, so each pump starts at most once per day and every
    day must dip below the quality level. ``horizon_days = 1`` with
    ``recorded_running_pump = False`` is :func:`optimum_days` (the same schedules).

    Bad input is refused before any solve: ``horizon_days`` outside 1 …
    :data:`MAX_WINDOW_DAYS`, or a period with fewer days than ``horizon_days``. Parameters
    as :func:`optimum_days`; ``progress`` is called with the days of each window solved.
    """
    horizon_days = check_window_days(horizon_days)
    config = config or OptimumConfig()
    problem = problem or ProblemConfig()
    episodes = DayEpisodes(dataset.frame, split, problem)
    chosen = list(range(len(episodes))) if days is None else [episodes.index_of(d) for d in days]
    if len(chosen) < horizon_days:
        raise InputError(
            f"the period has {len(chosen)} days, fewer than the multi-day optimum's horizon "
            f"of {horizon_days} days: give at least {horizon_days} days or a shorter horizon"
        )
    windows = day_windows(episodes.dates, chosen, horizon_days)
    tariff = check_tariff(tariff_per_kwh)
    wn = network if isinstance(network, WaterNetworkModel) else build_network(network)
    model = model or pump_model(wn, engine_config)
    energy = dataset.frame["energy_kwh"].to_numpy(dtype=float)
    per_day = problem.episode_steps
    window_config = replace(config, max_horizon_hours=24.0 * horizon_days)
    results: list[WindowOptimum] = []
    with HydraulicEngine(wn, engine_config) as engine:
        for window in windows:
            first, last = window[0], window[-1]
            history = episodes.history(first)[0]
            running = int(history[-1]) if recorded_running_pump and len(history) else 0
            state = CheckedState(
                episodes.dates[first], check_level(model, episodes.initial_level(first),
                "recorded start level"), running, 0, False,
            )  # fmt: skip
            terminal = check_level(model, episodes.recorded_end_level(last), "recorded end level")
            demand = np.concatenate([episodes.demand(i) for i in window])
            schedule = _optimum(model, state, demand, terminal, tariff, window_config, engine)
            start = int(episodes.starts[first])
            results.append(
                WindowOptimum(
                    days=tuple(window),
                    dates=tuple(str(episodes.dates[i].date()) for i in window),
                    initial_level_m=state.level_m,
                    initial_action=running,
                    recorded_end_level_m=terminal,
                    recorded_energy_kwh=float(energy[start : start + per_day * len(window)].sum()),
                    schedule=schedule,
                    steps_per_day=per_day,
                )
            )
            if progress is not None:
                progress(len(window))
    return results


# ---------------------------------------------------------------------- as a policy
def schedule_policy(
    actions: ArrayLike, problem: ProblemConfig | None = None
) -> Callable[[NDArray[np.float32]], NDArray[np.int64]]:
    """A batched policy that replays fixed day schedules, e.g. the optimum's, in a rollout.

    ``actions`` is ``(B, steps)``: row b is the schedule of episode b (in the order of
    the rollout's days). The step is read from the observation's time-of-day feature
    (:mod:`simulator.problem`), so the policy holds no counter; it needs ``step_seconds``
    to be a whole number of minutes.

    Examples
    --------
    >>> results = optimum_days(dataset, "eval", days)
    >>> policy = schedule_policy([r.schedule.plan.actions for r in results])
    >>> rollout(policy, dataset, EnvConfig(split="eval"), days)  # doctest: +SKIP
    """
    problem = problem or ProblemConfig()
    table = np.asarray(actions, dtype=np.int64)
    if table.ndim != 2:
        raise InputError(f"actions must be (episodes, steps), got shape {table.shape}")
    if problem.step_seconds % 60:
        raise InputError("schedule_policy needs a step of whole minutes")
    column = problem.feature_names.index("time_of_day")
    low, high = problem.time_of_day_bounds_min
    rows = np.arange(len(table))
    minutes_per_step = problem.step_seconds // 60

    def policy(obs: NDArray[np.float32]) -> NDArray[np.int64]:
        if len(obs) != len(table):
            raise InputError(f"{len(obs)} observations for {len(table)} schedules")
        minute = np.rint(low + obs[:, -1, column].astype(np.float64) * (high - low))
        step = np.minimum(minute.astype(np.int64) // minutes_per_step, table.shape[1] - 1)
        result: NDArray[np.int64] = table[rows, step]
        return result

    return policy
