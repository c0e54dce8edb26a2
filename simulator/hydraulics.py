"""Step-wise hydraulic engine: one control step at a time on the EPANET 2.2 toolkit.

The engine opens the network once (``ENopenH``), and each :meth:`HydraulicEngine.step`
sets the pumps and the demand, then advances the hydraulic clock by exactly one control
step (``ENrunH``/``ENnextH``) from where it stands; it never re-solves from t = 0.

Conventions (see docs/engine.md):

* A step covers [t, t + Δt). ``tank_level_m`` is the level at its start (what an operator
  or a policy sees when deciding), ``tank_level_end_m`` the level at its end, which is the
  next step's start level. Flows, power and head are time means over the step; energy is
  the integral of the running pump's EPANET power (EN_ENERGY, kW) over the step (kWh).
* Levels are metres above the tank bottom, read as EN_HEAD − elevation (EN_TANKLEVEL reads
  back the initial level only). Flows and demands are m³/h: the working file is written
  in CMH units.
* EPANET may cut a step short when the tank fills or empties; the engine then keeps
  solving until the step's end, so a step always lasts Δt and the means stay exact.
* At most one pump runs: an action is an index, 0 = ``NOP``, i = the i-th pump.

Several engines can run side by side: each owns its own EPANET project.
"""

from __future__ import annotations

import gc
import itertools
import math
import os
import tempfile
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import cffi
import numpy as np
import pandas as pd
import wntr
from numpy.typing import NDArray
from wntr.epanet import toolkit
from wntr.epanet.toolkit import ENepanet
from wntr.network import WaterNetworkModel

from simulator.errors import HydraulicError, InputError
from simulator.network import INP_FLOW_UNITS, NetworkConfig, PlantLayout, build_network

__all__ = ["EngineConfig", "HydraulicEngine", "StepResult", "Trace"]

# EPANET 2.2 toolkit codes.
_EN_TANKLEVEL = 8
_EN_HEAD = 10
_EN_FLOW = 8
_EN_STATUS = 11
_EN_ENERGY = 13
_EN_DURATION = 0
_EN_HYDSTEP = 1
_EN_PATTERNSTEP = 3
_EN_PATTERNSTART = 4
_EN_REPORTSTEP = 5
_EN_REPORTSTART = 6
_EN_DEMANDMULT = 4  # option code
_EN_INIT_FLOWS = 10  # ENinitH flag: re-initialise flows, save nothing

_FFI = cffi.FFI()
_FFI.cdef(
    """
    int EN_runH(void *ph, long *currentTime);
    int EN_nextH(void *ph, long *tStep);
    int EN_getnodevalue(void *ph, int index, int property, double *value);
    int EN_getlinkvalue(void *ph, int index, int property, double *value);
    int EN_setnodevalue(void *ph, int index, int property, double value);
    int EN_setlinkvalue(void *ph, int index, int property, double value);
    int EN_geterror(int errcode, char *errmsg, int maxLen);
    int EN_getnumdemands(void *ph, int nodeIndex, int *numDemands);
    int EN_setbasedemand(void *ph, int nodeIndex, int demandIndex, double baseDemand);
    int EN_setoption(void *ph, int option, double value);
    int EN_setdemandpattern(void *ph, int nodeIndex, int demandIndex, int patIndex);
    int EN_addpattern(void *ph, char *id);
    int EN_getpatternindex(void *ph, char *id, int *index);
    int EN_setpattern(void *ph, int index, double *values, int len);
    int EN_setpatternvalue(void *ph, int index, int period, double value);
    """
)
_CLOSED = 0.0
_OPEN = 1.0
#: EPANET gives a node cut off from every source a head of about −9·10⁸ m.
_CUT_OFF_HEAD_M = -1e4
#: The project's own demand pattern (EPANET IDs have at most 31 characters).
_DEMAND_PATTERN = b"PUMPSCHED_DEMAND"


@dataclass(frozen=True)
class EngineConfig:
    """How the engine steps.

    Parameters
    ----------
    step_seconds
        Control step Δt (s); 60 s is the SCADA data's resolution.
    full_tolerance_m
        A level within this distance (m) of the tank's maximum counts as full
        (overflow), within it of the minimum as empty.
    horizon_days
        EPANET's simulation duration: the longest run between two resets (days).
    """

    step_seconds: int = 60
    full_tolerance_m: float = 1e-3
    horizon_days: int = 3660


@dataclass(frozen=True)
class StepResult:
    """One control step [t, t + Δt).

    Attributes
    ----------
    tank_level_m, tank_level_end_m
        Level above the tank bottom (m) at the start and at the end of the step.
    flow_m3h
        Mean flow of the running pump (m³/h); 0 for NOP.
    demand_m3h
        Demand asked of the network (m³/h); it is not met while the tank is empty.
    power_kw
        Mean electric power of the running pump (kW).
    energy_kwh
        Electric energy of the step (kWh).
    head_m
        Mean hydraulic head at the demand node (m); NaN when the node was cut off
        (empty tank).
    overflow
        The tank reached its maximum level during the step.
    empty
        The tank reached its minimum level during the step.
    warning
        The largest EPANET warning code of the step (0: none; 6: negative pressures …).
    """

    tank_level_m: float
    tank_level_end_m: float
    flow_m3h: float
    demand_m3h: float
    power_kw: float
    energy_kwh: float
    head_m: float
    overflow: bool
    empty: bool
    warning: int


@dataclass(frozen=True)
class Trace:
    """A run of consecutive steps, one array element per step (units as :class:`StepResult`)."""

    action: NDArray[np.int64]
    tank_level_m: NDArray[np.float64]
    tank_level_end_m: NDArray[np.float64]
    flow_m3h: NDArray[np.float64]
    demand_m3h: NDArray[np.float64]
    power_kw: NDArray[np.float64]
    energy_kwh: NDArray[np.float64]
    head_m: NDArray[np.float64]
    overflow: NDArray[np.bool_]
    empty: NDArray[np.bool_]
    warning: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.action)

    def to_frame(self, timestamps: pd.DatetimeIndex, actions: Sequence[str]) -> pd.DataFrame:
        """One row per step: ``timestamp`` (step start), ``pump`` name, then the arrays."""
        if len(timestamps) != len(self):
            raise ValueError(f"{len(timestamps)} timestamps for {len(self)} steps")
        columns: dict[str, object] = {
            "timestamp": timestamps,
            "pump": np.asarray(actions, dtype=object)[self.action],
        }
        for f in fields(self):
            if f.name != "action":
                columns[f.name] = getattr(self, f.name)
        return pd.DataFrame(columns)


class HydraulicEngine:
    """Advance a network one control step at a time with the EPANET 2.2 toolkit.

    Parameters
    ----------
    network
        A WNTR model, a :class:`NetworkConfig`, or ``None`` for the Worms reference.
        It must pass :meth:`PlantLayout.from_network`.
    config
        Step length and tolerances.

    Examples
    --------
    >>> with HydraulicEngine() as engine:
    ...     start = engine.reset(initial_level_m=5.0)
    ...     result = engine.step("NP2", demand_m3h=800.0)
    """

    def __init__(
        self,
        network: WaterNetworkModel | NetworkConfig | None = None,
        config: EngineConfig | None = None,
    ) -> None:
        self.config = config or EngineConfig()
        if self.config.step_seconds <= 0:
            raise InputError(f"step of {self.config.step_seconds} s: it must be positive")
        if not isinstance(network, WaterNetworkModel):
            network = build_network(network)
        self.layout = PlantLayout.from_network(network)
        self.actions = self.layout.actions
        self._action_index = {name: i for i, name in enumerate(self.actions)}
        # The demand pattern holds one day of steps; ``run`` fills it a day at a time.
        self._pattern_steps = max(1, 86_400 // self.config.step_seconds)
        self._en = self._open(network)
        self._finalizer = weakref.finalize(self, _close_project, self._en)
        self._bind()
        self._level_m = math.nan
        self._action = 0
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _open(self, network: WaterNetworkModel) -> ENepanet:
        with tempfile.TemporaryDirectory(prefix="pumpsched-") as tmp:
            inp = Path(tmp) / "network.inp"
            wntr.network.write_inpfile(network, str(inp), units=INP_FLOW_UNITS)
            en = ENepanet()
            # The report file must be a real path: with none, EPANET prints warnings to stdout.
            en.ENopen(str(inp), os.devnull, "")
        dt = self.config.step_seconds
        en.ENsettimeparam(_EN_DURATION, self.config.horizon_days * 86_400)
        en.ENsettimeparam(_EN_HYDSTEP, dt)
        # Report times also end EPANET steps: align them with the control steps.
        en.ENsettimeparam(_EN_REPORTSTEP, dt)
        en.ENsettimeparam(_EN_REPORTSTART, 0)
        # The caller's demand series replaces every pattern and extra demand category:
        # each demand junction's first category gets its weight as base demand and the
        # project's own pattern, whose multiplier of the current step is the demand (m³/h).
        en.ENsettimeparam(_EN_PATTERNSTEP, dt)
        en.ENsettimeparam(_EN_PATTERNSTART, 0)
        lib, ph = _epanet_library(), _FFI.cast("void *", en._project.value)
        _raise_on_error(lib.EN_setoption(ph, _EN_DEMANDMULT, 1.0))
        pattern = _FFI.new("int *")
        _raise_on_error(lib.EN_addpattern(ph, _DEMAND_PATTERN))
        _raise_on_error(lib.EN_getpatternindex(ph, _DEMAND_PATTERN, pattern))
        self._pattern = pattern[0]
        zeros = _FFI.new("double[]", self._pattern_steps)
        _raise_on_error(lib.EN_setpattern(ph, self._pattern, zeros, self._pattern_steps))
        categories = _FFI.new("int *")
        for node, weight in self.layout.demand_weights:
            index = en.ENgetnodeindex(node)
            _raise_on_error(lib.EN_getnumdemands(ph, index, categories))
            _raise_on_error(lib.EN_setbasedemand(ph, index, 1, weight))
            _raise_on_error(lib.EN_setdemandpattern(ph, index, 1, self._pattern))
            for category in range(2, categories[0] + 1):
                _raise_on_error(lib.EN_setbasedemand(ph, index, category, 0.0))
        en.ENopenH()
        return en

    def _bind(self) -> None:
        """Prepare the direct library calls of the hot loop (cffi; no per-call wrapper)."""
        en = self._en
        self._lib = _epanet_library()
        self._ph = _FFI.cast("void *", en._project.value)
        self._time = _FFI.new("long *")
        self._tstep = _FFI.new("long *")
        self._value = _FFI.new("double *")
        self._tank = en.ENgetnodeindex(self.layout.tank_name)
        self._demand_node = en.ENgetnodeindex(self.layout.demand_node)
        # Index 0 (NOP) has no link; pumps are 1..n as in ``actions``.
        self._pumps = (None, *(en.ENgetlinkindex(p) for p in self.layout.pump_names))
        self._elevation = self.layout.tank_elevation_m
        tol = self.config.full_tolerance_m
        lib = self._lib
        self._hot = (
            self._ph, lib.EN_runH, lib.EN_nextH, lib.EN_getlinkvalue, lib.EN_getnodevalue,
            self._time, self._tstep, self._value, self._tank, self._demand_node, self._pumps,
            self.config.step_seconds,
            self._elevation, self._elevation + self.layout.tank_max_level_m - tol,
            self._elevation + self.layout.tank_min_level_m + tol,
        )  # fmt: skip

    def _check(self, code: int) -> None:
        """Raise on an EPANET error (≥ 100); warnings (< 100) are reported per step."""
        _raise_on_error(code, f" at t = {self._time[0]} s")

    def _set_demand(self, demand_m3h: float) -> None:
        """The demand (m³/h) of the step that starts now: its slot of the demand pattern."""
        slot = self.time_s // self.config.step_seconds % self._pattern_steps
        self._check(self._lib.EN_setpatternvalue(self._ph, self._pattern, slot + 1, demand_m3h))

    # ------------------------------------------------------------------ public API
    @property
    def tank_level_m(self) -> float:
        """Current tank level above the bottom (m)."""
        return self._level_m

    @property
    def time_s(self) -> int:
        """Seconds simulated since the last reset."""
        # The end of EPANET's last step: its start time plus its length.
        return int(self._time[0] + self._tstep[0])

    @property
    def step_seconds(self) -> int:
        """The control step Δt (s)."""
        return self.config.step_seconds

    def action_index(self, action: int | str) -> int:
        """The index of ``action`` (a name such as ``"NP2"`` or an index); checked."""
        if isinstance(action, str):
            try:
                return self._action_index[action]
            except KeyError:
                raise InputError(
                    f"unknown pump {action!r}: expected one of {', '.join(self.actions)}"
                ) from None
        if isinstance(action, bool) or not 0 <= int(action) < len(self.actions):
            raise InputError(f"action {action!r} out of range 0..{len(self.actions) - 1}")
        return int(action)

    def check_level(self, level_m: float) -> float:
        """``level_m`` as a float if it is a possible tank level, else :class:`InputError`."""
        low, high = self.layout.tank_min_level_m, self.layout.tank_max_level_m
        level = float(level_m)
        if not math.isfinite(level) or not low <= level <= high:
            raise InputError(
                f"initial tank level {level_m!r} m is impossible: it must lie in "
                f"[{low:g}, {high:g}] m"
            )
        return level

    def reset(self, initial_level_m: float | None = None) -> float:
        """Restart the clock at t = 0 with all pumps off and the tank at ``initial_level_m``.

        ``None`` keeps the network's initial level. Returns the level (m). A reset engine
        behaves exactly as a newly built one.
        """
        en = self._en
        tank = self._tank
        if initial_level_m is not None:
            level = self.check_level(initial_level_m)
            en.ENsetnodevalue(tank, _EN_TANKLEVEL, level)
        en.ENinitH(_EN_INIT_FLOWS)
        for pump in self._pumps[1:]:
            self._check(self._lib.EN_setlinkvalue(self._ph, pump, _EN_STATUS, _CLOSED))
        self._action = 0
        self._time[0] = self._tstep[0] = 0
        self._level_m = en.ENgetnodevalue(tank, _EN_HEAD) - self._elevation
        return self._level_m

    def step(self, action: int | str, demand_m3h: float) -> StepResult:
        """Run ``action`` for one step against ``demand_m3h`` (m³/h, ≥ 0)."""
        demand = float(demand_m3h)
        if not math.isfinite(demand) or demand < 0:
            raise InputError(f"demand {demand_m3h!r} m³/h: it must be a finite number >= 0")
        index = self.action_index(action)
        self._set_demand(demand)
        return StepResult(*self._advance(index, demand))

    def run(
        self,
        actions: Sequence[int] | NDArray[np.integer],
        demand_m3h: Sequence[float] | NDArray[np.floating],
        progress: Callable[[int], object] | None = None,
    ) -> Trace:
        """Run one step per element of ``actions`` (indices) and ``demand_m3h`` (m³/h).

        ``progress``, if given, is called with the number of steps done since its last
        call, about once per simulated day.
        """
        action_arr = np.asarray(actions)
        demand_arr = np.asarray(demand_m3h, dtype=float)
        if action_arr.ndim != 1 or action_arr.shape != demand_arr.shape:
            raise InputError(
                f"{action_arr.shape} actions for {demand_arr.shape} demands: give one of each "
                "per step"
            )
        if len(action_arr) and (
            not np.issubdtype(action_arr.dtype, np.integer)
            or action_arr.min() < 0
            or action_arr.max() >= len(self.actions)
        ):
            raise InputError(f"actions must be indices 0..{len(self.actions) - 1}")
        bad = ~np.isfinite(demand_arr) | (demand_arr < 0)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(
                f"demand at step {k} is {demand_arr[k]!r} m³/h: it must be a finite number >= 0"
            )
        n = len(action_arr)
        chunk = self._pattern_steps
        dt = self.config.step_seconds
        rows: list[tuple[float, float, float, float, float, float, float, bool, bool, int]] = []
        advance = self._advance
        # The rows are plain tuples of numbers: the cyclic collector only slows their
        # creation down (by about a quarter), so it pauses while they pile up.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            for start in range(0, n, chunk):
                stop = min(n, start + chunk)
                # This chunk's demands into their slots of the pattern, in one call.
                values = np.zeros(chunk)
                values[(self.time_s // dt + np.arange(stop - start)) % chunk] = demand_arr[
                    start:stop
                ]
                self._check(
                    self._lib.EN_setpattern(
                        self._ph, self._pattern, _FFI.from_buffer("double[]", values), chunk
                    )
                )
                rows.extend(
                    map(advance, action_arr[start:stop].tolist(), demand_arr[start:stop].tolist())
                )
                if progress is not None:
                    progress(stop - start)
            flat = itertools.chain.from_iterable(rows)
            table = np.fromiter(flat, dtype=np.float64, count=10 * n).reshape(n, 10)
        finally:
            if gc_was_enabled:
                gc.enable()
        column = [table[:, i].copy() for i in range(10)]  # in StepResult's order
        return Trace(
            action=action_arr.astype(np.int64),
            tank_level_m=column[0],
            tank_level_end_m=column[1],
            flow_m3h=column[2],
            demand_m3h=column[3],
            power_kw=column[4],
            energy_kwh=column[5],
            head_m=column[6],
            overflow=column[7] != 0,
            empty=column[8] != 0,
            warning=column[9].astype(np.int64),
        )

    def operating_point(
        self, level_m: float, action: int | str, demand_m3h: float = 0.0
    ) -> tuple[float, float]:
        """Flow (m³/h) and power (kW) of ``action`` with the tank at ``level_m``.

        A snapshot solve at t = 0; the engine is reset afterwards (level as before).
        """
        index = self.action_index(action)
        previous = self._level_m
        self.reset(level_m)
        flow = power = 0.0
        try:
            self._switch(index)
            lib, ph, value = self._lib, self._ph, self._value
            self._set_demand(demand_m3h)
            self._check(lib.EN_runH(ph, self._time))
            pump = self._pumps[index]
            if pump is not None:
                lib.EN_getlinkvalue(ph, pump, _EN_FLOW, value)
                flow = value[0]
                lib.EN_getlinkvalue(ph, pump, _EN_ENERGY, value)
                power = value[0]
        finally:
            self.reset(previous)
        return flow, power

    def close(self) -> None:
        """Free the EPANET project (also done when the engine is garbage-collected)."""
        self._finalizer()

    def __enter__(self) -> HydraulicEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ hot path
    def _bad_step(self, tstep: int, remaining: int) -> None:
        if tstep == 0:
            raise HydraulicError(
                f"engine reached its horizon of {self.config.horizon_days} days: call reset()"
            )
        raise HydraulicError(f"EPANET stepped {tstep} s with {remaining} s of the step left")

    def _switch(self, action: int) -> None:
        """Close the running pump and open the pump of ``action`` (none for NOP)."""
        if action != self._action:
            set_link, ph = self._lib.EN_setlinkvalue, self._ph
            if self._action:
                self._check(set_link(ph, self._pumps[self._action], _EN_STATUS, _CLOSED))
            if action:
                self._check(set_link(ph, self._pumps[action], _EN_STATUS, _OPEN))
            self._action = action

    def _advance(
        self, action: int, demand: float
    ) -> tuple[float, float, float, float, float, float, float, bool, bool, int]:
        """One control step with the demand already in its pattern slot; returns the fields
        of :class:`StepResult` in order (``demand`` only goes into the result).

        Hot path, about 4 µs: everything it touches is unpacked from one prepared tuple,
        and the usual step (one EPANET step of exactly Δt, no warning) is finished inline;
        any other goes to :meth:`_finish_step`.
        """
        # fmt: off
        (ph, run_h, next_h, getlink, getnode, time, tstep_ptr, value, tank, demand_node,
         pumps, dt, elevation, full_head, empty_head) = self._hot
        # fmt: on
        if action != self._action:
            self._switch(action)
        pump = pumps[action]
        start_level = self._level_m
        # --- one EPANET step: solve at t, read, integrate the tank to t + tstep
        run_code = run_h(ph, time)
        if pump is not None:
            getlink(ph, pump, _EN_FLOW, value)
            flow = value[0]
            getlink(ph, pump, _EN_ENERGY, value)
            power = value[0]
        else:
            flow = power = 0.0
        getnode(ph, demand_node, _EN_HEAD, value)
        head = value[0]
        next_code = next_h(ph, tstep_ptr)
        getnode(ph, tank, _EN_HEAD, value)
        tank_head = value[0]
        # ---
        if run_code or next_code or tstep_ptr[0] != dt or head < _CUT_OFF_HEAD_M:
            return self._finish_step(
                action, demand, start_level, flow, power, head, tank_head, run_code, next_code
            )
        level = self._level_m = tank_head - elevation
        start_head = start_level + elevation
        return (
            start_level, level, flow, demand, power, power * dt / 3600.0, head,
            tank_head >= full_head or start_head >= full_head,
            tank_head <= empty_head or start_head <= empty_head,
            0,
        )  # fmt: skip

    def _finish_step(
        self,
        action: int,
        demand: float,
        start_level: float,
        flow: float,
        power: float,
        head: float,
        tank_head: float,
        run_code: int,
        next_code: int,
    ) -> tuple[float, float, float, float, float, float, float, bool, bool, int]:
        """The rest of a step that EPANET cut short or flagged (tank full or empty).

        Takes the values of the first EPANET step, runs the further ones up to Δt and
        returns the time means, as :meth:`_advance` does.
        """
        # fmt: off
        (ph, run_h, next_h, getlink, getnode, time, tstep_ptr, value, tank, demand_node,
         pumps, dt, elevation, full_head, empty_head) = self._hot
        # fmt: on
        pump = pumps[action]
        overflow = start_level + elevation >= full_head
        empty = start_level + elevation <= empty_head
        remaining = dt
        volume = energy = head_sum = 0.0
        cut_off = False
        warning = 0
        while True:
            for code in (run_code, next_code):
                if code:
                    self._check(code)
                    warning = max(warning, code)
            tstep = tstep_ptr[0]
            if not 0 < tstep <= remaining:
                self._bad_step(tstep, remaining)
            volume += flow * tstep
            energy += power * tstep
            head_sum += head * tstep
            cut_off = cut_off or head < _CUT_OFF_HEAD_M
            overflow = overflow or tank_head >= full_head
            empty = empty or tank_head <= empty_head
            remaining -= tstep
            if remaining == 0:
                break
            # The same reads as in _advance, for the next EPANET step within this one.
            run_code = run_h(ph, time)
            if pump is not None:
                getlink(ph, pump, _EN_FLOW, value)
                flow = value[0]
                getlink(ph, pump, _EN_ENERGY, value)
                power = value[0]
            getnode(ph, demand_node, _EN_HEAD, value)
            head = value[0]
            next_code = next_h(ph, tstep_ptr)
            getnode(ph, tank, _EN_HEAD, value)
            tank_head = value[0]
        level = self._level_m = tank_head - elevation
        return (
            start_level,
            level,
            volume / dt,
            demand,
            energy / dt,
            energy / 3600.0,
            # EPANET's head of a node cut off from every source is meaningless.
            math.nan if cut_off else head_sum / dt,
            overflow,
            empty,
            warning,
        )


def _raise_on_error(code: int, where: str = "") -> None:
    """:class:`HydraulicError` for an EPANET error code (≥ 100); warnings pass."""
    if code >= 100:
        buffer = _FFI.new("char[]", 256)
        _epanet_library().EN_geterror(code, buffer, 255)
        message = _FFI.string(buffer).decode("latin-1").strip()
        raise HydraulicError(f"EPANET error {code}{where}: {message}")


@cache
def _epanet_library() -> Any:  # noqa: ANN401 - a cffi library object has no static type
    """The EPANET 2.2 library that WNTR ships, opened through cffi.

    It is the library ``ENepanet`` already loaded, so the project handles it creates are
    valid here; cffi calls cost about a third less than ctypes calls, which matters in a
    loop of seven calls per step.
    """
    return _FFI.dlopen(str(files("wntr.epanet").joinpath(toolkit.libepanet)))


def _close_project(en: ENepanet) -> None:
    try:
        en.ENcloseH()
        en.ENclose()
    except Exception:
        pass
