"""A rule-based emulation of the Worms operators, the stand-in for the real operation logs.

What the operators do (docs/engine.md, "The reference plant"; docs/data.md), as rules
with human variability:

* **Night fill with the main pump** (NP2, the most efficient): started in the evening (a
  time drawn each day, or earlier when the level falls low), it runs through the night,
  while demand is low, until the tank reaches the day's fill target (8.6–9.4 m) before
  the morning peak. The block crosses midnight, so NP2 starts about once a day.
* **Water exchange**: no pump while the level falls below the day's quality target
  (4.4–4.95 m), so that the level goes below half (5 m) once per operating day.
* **Top-up** with the other pumps during the afternoon, each about once a day, in a
  random order: NP3 and NP4, and NP1 (the largest) on days of high demand. When the
  top-up starts the operators work out the water still needed until the evening (their
  guess of the demand left, from the day's expected volume and the usual daily curve,
  minus what the tank holds above the evening level they aim at) and share it among the
  pumps by fixed weights; each block stops early if the level gets high.
* **Safety**: whatever the plan, a pump starts when the level falls to the alarm level
  (3.8 m), the largest pump takes over if the level still falls to 3.3 m (either runs at
  least 30 min and until the level is back above 4.8 m), and every pump stops at the stop
  level (9.6 m): the tank never overflows and stays above the 3 m safety level.
* **Human variability**: switches made late (minutes to half an hour), now and then the
  wrong pump started, and rare "lazy" days on which the level is kept high all day so
  that the water-quality condition is missed.

The parameters were calibrated (see the README) so that over the generated data set the
action shares match the paper's real-world operation, NOP 30.47 %, NP1 8.30 %,
NP2 43.42 %, NP3 8.31 %, NP4 9.50 % (docs/data.md), within ±3 percentage points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from simulator.errors import InputError

__all__ = ["OperatorConfig", "OperatorEmulation"]

# Phases of an operating day, in order; the night fill carries over midnight.
_EXCHANGE, _TOPUP, _WAIT, _FILL, _DONE = "exchange", "topup", "wait", "fill", "done"


@dataclass(frozen=True)
class OperatorConfig:
    """The operators' habits. Levels in m above the tank bottom, times in hours of the day.

    Parameters
    ----------
    main_pump
        Pump of the night fill (the operators' first choice).
    large_pump
        Pump added to the top-up on days of high demand.
    small_pumps
        Pumps of the daily top-up.
    fill_target_m
        Range of the day's fill target (drawn uniformly each day).
    fill_latest_h
        The night fill ends at this time at the latest, target reached or not.
    night_end_h
        Before this time a low level starts the night fill (not a top-up).
    quality_target_m
        Range of the level the tank is let to fall to before the top-up starts.
    evening_start_h
        Range of the time the night fill starts.
    evening_low_level_m
        After the top-up, the night fill starts early when the level falls to this.
    topup_high_level_m
        A top-up block stops early at this level.
    alarm_level_m
        A pump starts at once when the level falls to this (whatever the plan).
    boost_level_m
        If the level still falls to this with a pump running, the large pump takes over
        at once (hot days, when the main pump cannot keep up).
    stop_level_m
        Every pump stops at once at this level.
    safety_min_run_minutes, safety_release_m
        A pump started by the alarm or boost rule runs at least this long (min) and until
        the level is this far above the alarm level (m) before the plan takes over again.
    evening_level_m
        Range of the level the top-up aims at for the start of the night fill.
    evening_level_per_excess_m
        On a day expected above the mean volume, that aim is raised by this many metres
        per unit of relative excess (a day of 1.25 × the mean volume: + 0.25 × this).
    topup_weights
        Share of the top-up volume each pump delivers, relative to the others of the day
        (the block durations follow from these and the pumps' flows).
    duration_jitter
        Relative half-width of the uniform variation of a block's duration.
    pause_minutes
        Range of the pause (min) after a top-up block.
    large_pump_volume_m3
        ``(v0, v1)``: the large pump joins the top-up with probability rising linearly
        from 0 at an expected daily volume ``v0`` to 1 at ``v1`` (m³).
    mean_daily_volume_m3
        The volume (m³) the operators expect before they know better.
    forecast_error_std
        Relative error of the operators' guess of the day's volume.
    late_switch_probability, late_switch_minutes
        Chance that a planned switch is made late, and the range of the delay (min).
    wrong_pump_probability
        Chance that a top-up block starts another (unused) top-up pump than planned.
    lazy_day_probability
        Chance of a day on which the level is not let fall to the quality target.
    """

    main_pump: str = "NP2"
    large_pump: str = "NP1"
    small_pumps: tuple[str, ...] = ("NP3", "NP4")
    fill_target_m: tuple[float, float] = (8.6, 9.4)
    fill_latest_h: float = 9.0
    night_end_h: float = 6.0
    quality_target_m: tuple[float, float] = (4.4, 4.95)
    evening_start_h: tuple[float, float] = (20.75, 22.25)
    evening_low_level_m: float = 4.0
    topup_high_level_m: float = 8.5
    alarm_level_m: float = 3.8
    boost_level_m: float = 3.3
    stop_level_m: float = 9.6
    safety_min_run_minutes: float = 30.0
    safety_release_m: float = 1.0
    evening_level_m: tuple[float, float] = (5.3, 6.3)
    evening_level_per_excess_m: float = 4.0
    topup_weights: dict[str, float] = field(
        default_factory=lambda: {"NP1": 2.3, "NP3": 1.2, "NP4": 1.05}
    )
    duration_jitter: float = 0.2
    pause_minutes: tuple[float, float] = (0.0, 20.0)
    large_pump_volume_m3: tuple[float, float] = (14_500.0, 20_500.0)
    mean_daily_volume_m3: float = 20_000.0
    forecast_error_std: float = 0.05
    late_switch_probability: float = 0.15
    late_switch_minutes: tuple[float, float] = (3.0, 30.0)
    wrong_pump_probability: float = 0.03
    lazy_day_probability: float = 0.02


class OperatorEmulation:
    """The operators as a policy: call :meth:`start_day` at 00:00, then :meth:`act` each step.

    Parameters
    ----------
    actions
        Action names, ``NOP`` first (as :attr:`PlantLayout.actions`).
    config
        The habits; the default is the calibrated Worms operation.
    pump_flow_m3h
        The flow (m³/h) the operators reckon with for each pump (a mid-level operating
        point).
    tank_area_m2
        Surface of the tank (m²).
    daily_shape
        The usual demand of each step of a day, relative (any scale): the operators'
        idea of when the day's water is drawn.
    seed
        Seed of the human variability (an int or a sequence of ints, as numpy takes).
    step_seconds
        Δt (s) of the steps :meth:`act` is called for.
    """

    def __init__(
        self,
        actions: Sequence[str],
        pump_flow_m3h: dict[str, float],
        tank_area_m2: float,
        daily_shape: NDArray[np.floating],
        config: OperatorConfig | None = None,
        seed: int | Sequence[int] = 0,
        step_seconds: int = 60,
    ) -> None:
        self.config = config or OperatorConfig()
        self.actions = tuple(actions)
        self._index = {name: i for i, name in enumerate(self.actions)}
        c = self.config
        for pump in (c.main_pump, c.large_pump, *c.small_pumps):
            if pump not in self._index or pump == self.actions[0]:
                raise InputError(
                    f"operator pump {pump!r} is not a pump of the network "
                    f"({', '.join(self.actions[1:])})"
                )
        topup = (c.large_pump, *c.small_pumps)
        missing = [p for p in topup if p not in c.topup_weights or p not in pump_flow_m3h]
        if missing:
            raise InputError(f"operator top-up weight or flow missing for {', '.join(missing)}")
        self._flow = {self._index[p]: float(pump_flow_m3h[p]) for p in topup}
        self._large = self._index[c.large_pump]
        self._area = float(tank_area_m2)
        self._step_minutes = step_seconds / 60.0
        shape = np.asarray(daily_shape, dtype=float)
        if shape.shape != (round(1440 / self._step_minutes),) or not (shape >= 0).all():
            raise InputError("operator daily demand shape: one non-negative value per step")
        # Fraction of a day's volume drawn before each minute (minute 0 … 1440).
        cumulative = np.concatenate(([0.0], np.cumsum(shape))) / shape.sum()
        self._drawn_before = np.interp(
            np.arange(1441), np.arange(len(cumulative)) * self._step_minutes, cumulative
        )
        self._rng = np.random.default_rng(seed)
        self.action = 0
        self._phase = _EXCHANGE
        self._pending: tuple[int, float] | None = None
        self._hold: tuple[int, float, float] | None = None
        self._minute = 0.0
        self.start_day(c.mean_daily_volume_m3)

    # ------------------------------------------------------------------ planning
    def start_day(self, expected_volume_m3: float) -> None:
        """Plan the operating day that starts now; ``expected_volume_m3`` is its volume (m³).

        The operators' guess of the volume adds :attr:`OperatorConfig.forecast_error_std`.
        """
        c, rng = self.config, self._rng
        guess = expected_volume_m3 * (1.0 + c.forecast_error_std * rng.standard_normal())
        self._fill_target = rng.uniform(*c.fill_target_m)
        self._quality_target = rng.uniform(*c.quality_target_m)
        if rng.random() < c.lazy_day_probability:
            self._quality_target = c.topup_high_level_m - 1.0  # kept high all day
        self._evening_minute = 60.0 * rng.uniform(*c.evening_start_h)
        # On days of high demand the evening peak is higher: aim higher before it.
        excess = max(0.0, guess / c.mean_daily_volume_m3 - 1.0)
        self._evening_level = (
            rng.uniform(*c.evening_level_m) + c.evening_level_per_excess_m * excess
        )
        self._guess = guess
        v0, v1 = c.large_pump_volume_m3
        pumps = list(c.small_pumps)
        if rng.random() < (guess - v0) / (v1 - v0):
            pumps.append(c.large_pump)
        order = [pumps[i] for i in rng.permutation(len(pumps))]
        # (pump, weight, jitter of the duration, pause); durations come when it starts.
        self._plan = [
            (
                self._index[pump],
                c.topup_weights[pump],
                rng.uniform(1 - c.duration_jitter, 1 + c.duration_jitter),
                rng.uniform(*c.pause_minutes),
            )
            for pump in order
        ]
        self._blocks: list[tuple[int, float, float]] = []
        self._used: set[int] = {self.action} if self.action else set()
        self._block = 0
        self._block_state = "start"
        self._block_pump = 0
        self._block_end = 0.0
        if self._hold is not None:  # a safety hold carried over midnight: today's clock
            pump, until, release = self._hold
            self._hold = (pump, until - self._minute, release)
        self._minute = 0.0
        # A night fill still running at midnight goes on (and ends in the morning at the
        # latest); otherwise the day starts with the water exchange.
        self._fill_carried = self._phase == _FILL
        if not self._fill_carried:
            self._phase = _EXCHANGE

    # ------------------------------------------------------------------ deciding
    def act(self, level_m: float) -> int:
        """The action index for the step starting now, given the logged level (m)."""
        c = self.config
        minute = self._minute
        self._minute += self._step_minutes
        # Safety first, at once: never overflow, never run low.
        if level_m >= c.stop_level_m and self.action:
            self._hold = None
            return self._switch(0, minute, now=True)
        if level_m <= c.alarm_level_m and not self.action:
            return self._safety(self._rescue_pump(), minute)
        if level_m <= c.boost_level_m and self.action != self._large:
            return self._safety(self._large, minute)  # still falling: the largest pump
        if self._hold is not None:
            pump, until, release = self._hold
            evening = self._phase in (_TOPUP, _WAIT) and minute >= self._evening_minute
            if self.action == pump and (minute < until or level_m < release) and not evening:
                return pump  # a pump started for safety runs until the level has recovered
            self._hold = None
        return self._switch(self._planned(level_m, minute), minute)

    def _safety(self, pump: int, minute: float) -> int:
        """Start ``pump`` at once and keep it on for a while (no flapping with the plan)."""
        c = self.config
        self._hold = (pump, minute + c.safety_min_run_minutes, c.alarm_level_m + c.safety_release_m)
        return self._switch(pump, minute, now=True)

    def _planned(self, level: float, minute: float) -> int:
        """The action the day's plan asks for now (before safety and human delays)."""
        c = self.config
        main = self._index[c.main_pump]
        if self._phase == _FILL:
            # The night fill ends at the day's target; one carried over midnight also in
            # the morning at the latest. A fill started early (a low level in the
            # afternoon) that reaches the target before the evening waits for the evening.
            late = self._fill_carried and minute >= 60.0 * c.fill_latest_h
            if level >= self._fill_target or late:
                if self._fill_carried:
                    self._phase = _EXCHANGE
                else:
                    self._phase = _WAIT if minute < self._evening_minute else _DONE
                self._fill_carried = False
                return 0
            return main
        if self._phase == _EXCHANGE:
            if level > self._quality_target and minute < self._evening_minute - 120.0:
                return 0
            if minute < 60.0 * c.night_end_h:  # low at night: the night fill, not a top-up
                self._phase, self._fill_carried = _FILL, True
                return main
            self._phase = _TOPUP
            self._plan_topup(level, minute)
        if self._phase == _TOPUP:
            if minute >= self._evening_minute:
                self._phase = _FILL
                return main
            action = self._topup(level, minute)
            if action is not None:
                return action
            self._phase = _WAIT
        if self._phase == _WAIT and (
            minute >= self._evening_minute or level <= c.evening_low_level_m
        ):
            self._phase = _FILL
            return main
        return 0  # _WAIT before the evening, or _DONE: filled for the night already

    def _plan_topup(self, level: float, minute: float) -> None:
        """Durations of the top-up blocks: the water needed until the evening, shared out."""
        now, evening = min(1440, round(minute)), min(1440, round(self._evening_minute))
        to_draw = self._guess * max(0.0, self._drawn_before[evening] - self._drawn_before[now])
        needed = to_draw - (level - self._evening_level) * self._area  # m³
        pumps = [p for p in self._plan if p[0] not in self._used]
        weights = sum(w for _, w, _, _ in pumps)
        self._blocks = []
        if needed <= 0 or not pumps:
            return
        for pump, weight, jitter, pause in pumps:
            volume = needed * weight / weights
            self._blocks.append((pump, 60.0 * volume / self._flow[pump] * jitter, pause))

    def _topup(self, level: float, minute: float) -> int | None:
        """The action of the top-up blocks now; ``None`` when they are all done."""
        high = self.config.topup_high_level_m
        while self._block < len(self._blocks):
            pump, duration, pause = self._blocks[self._block]
            if self._block_state == "start":
                if pump in self._used:  # started already today (a rescue, a mistake)
                    self._block += 1
                    continue
                self._block_pump = self._maybe_wrong(pump)
                self._block_end = minute + duration
                self._block_state = "run"
            if self._block_state == "run":
                if minute < self._block_end and level < high:
                    return self._block_pump
                self._block_state = "pause"
                self._block_end = minute + pause
            if minute < self._block_end:
                return 0
            self._block += 1
            self._block_state = "start"
        return None

    def _maybe_wrong(self, pump: int) -> int:
        c = self.config
        if self._rng.random() < self.config.wrong_pump_probability:
            others = [
                self._index[p]
                for p in (c.large_pump, *c.small_pumps)
                if self._index[p] != pump and self._index[p] not in self._used
            ]
            if others:
                return int(self._rng.choice(others))
        return pump

    def _rescue_pump(self) -> int:
        """The pump to start at the alarm level: the next unused top-up pump during the
        day; in the evening, at night or with every top-up pump used, the night fill's."""
        daytime = 60.0 * self.config.night_end_h <= self._minute < self._evening_minute - 180.0
        if daytime and self._phase in (_EXCHANGE, _TOPUP):
            for pump, _, _, _ in self._plan:
                if pump not in self._used:
                    return pump
        self._phase = _FILL
        return self._index[self.config.main_pump]

    def _switch(self, action: int, minute: float, now: bool = False) -> int:
        """Carry out ``action``, possibly late as people are; returns the action in force."""
        if action == self.action:
            self._pending = None
            return action
        if not now:
            if self._pending is None or self._pending[0] != action:
                c = self.config
                late = self._rng.random() < c.late_switch_probability
                delay = self._rng.uniform(*c.late_switch_minutes) if late else 0.0
                self._pending = (action, minute + delay)
            if minute < self._pending[1]:
                return self.action
        self._pending = None
        self.action = action
        if action:
            self._used.add(action)
        return action
