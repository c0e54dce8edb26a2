"""Pump flow and power of every action as functions of the tank level, tabulated from EPANET.

The optimum (:mod:`policies.optimum`) and the safety shield (:mod:`policies.shield`) look
ahead thousands of times per decision; the step-wise engine is the judge but too slow for
that. Both use this table instead: for each action a and each level h of a uniform grid
over the tank's range (every 0.1 m by default) the engine solves the network with the tank
at h and that pump open (:meth:`~simulator.hydraulics.HydraulicEngine.operating_point`,
the values a step from h reads at its start), and the pump's flow Q_a(h) (m³/h) and
electric power P_a(h) (kW, EPANET's EN_ENERGY) are read off. No curve formula is used:
whatever network the engine drives, the table is what EPANET computes. Row 0 is ``NOP``
(no flow, no power).

The pumps push into the tank, which is a fixed-head node within a step, so the flow of a
pump depends on the tank level only, not on the demand (checked in the tests). Between
grid points the table is interpolated linearly; outside the grid it is held constant.

The tank then follows the same explicit Euler step as EPANET's (per step of Δt seconds,
demand d in m³/h, tank area A in m²)::

    h[t+1] = clip(h[t] + (Q_a(h[t]) − d[t]) · Δt / (3600 · A), h_min, h_max)
    E[t]   = P_a(h[t]) · Δt / 3600                                          (kWh)

(:meth:`PumpModel.integrate`). The tabulated model agrees with the engine to a fraction of
a millimetre over a day (tests).

A model is built once per network (:func:`build_pump_model`, 404 snapshot solves, a few
hundredths of a second) and cached in memory by the network's physical content;
:func:`pump_model` also keeps it as ``pump_model-<signature>.npz`` in a directory, e.g.
next to a data set.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from wntr.network import WaterNetworkModel

from simulator.errors import InputError
from simulator.files import write_atomically
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.network import NOP, NetworkConfig, build_network, network_signature

__all__ = [
    "DEFAULT_LEVEL_STEP_M",
    "CheckedState",
    "NetworkSource",
    "PlantState",
    "PumpModel",
    "build_pump_model",
    "check_level",
    "clear_pump_model_cache",
    "model_signature",
    "pump_model",
]

#: Grid spacing of the table (m): 101 levels over the reference tank's 10 m.
DEFAULT_LEVEL_STEP_M = 0.1
#: The grid's end points are measured this far inside the tank (m): at exactly the maximum
#: level EPANET closes the links filling the tank (flow 0), which is overflow, not a pump
#: characteristic.
_EDGE_M = 1e-3
#: Trajectories up to which :meth:`PumpModel.integrate` steps in Python floats: about
#: 1 µs per trajectory and step against numpy's ~15 µs per step of any small batch.
_SCALAR_TRAJECTORIES = 12
_FORMAT = "pumpsched-pump-model"
_FORMAT_VERSION = 1

_CACHE: dict[str, PumpModel] = {}


@dataclass(frozen=True, eq=False)
class PumpModel:
    """Flow and power of each action on a uniform tank-level grid, with the tank's geometry.

    Attributes
    ----------
    actions
        Action names, ``NOP`` first then the pumps (as :attr:`PlantLayout.actions`).
    level_m
        ``(L,)`` uniform grid of tank levels above the bottom (m), ascending.
    flow_m3h
        ``(A, L)`` mean flow of the running pump (m³/h); row 0 (NOP) is 0.
    power_kw
        ``(A, L)`` electric power of the running pump (kW); row 0 (NOP) is 0.
    tank_area_m2
        Tank cross-section (m²).
    min_level_m, max_level_m
        The tank's level range (m).
    step_seconds
        Δt (s) of the engine the table was measured with and of :meth:`integrate`.
    signature
        Hash of the network's physical content and the step (:func:`model_signature`);
        empty for a hand-made model.
    """

    actions: tuple[str, ...]
    level_m: NDArray[np.float64]
    flow_m3h: NDArray[np.float64]
    power_kw: NDArray[np.float64]
    tank_area_m2: float
    min_level_m: float
    max_level_m: float
    step_seconds: int = 60
    signature: str = ""
    _start: float = field(init=False, repr=False)
    _step: float = field(init=False, repr=False)
    _flow_flat: NDArray[np.float64] = field(init=False, repr=False)
    _power_flat: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        grid = np.asarray(self.level_m, dtype=np.float64)
        shape = (len(self.actions), len(grid))
        if len(self.actions) < 2 or grid.ndim != 1 or len(grid) < 2:
            raise InputError("pump model: needs NOP and at least one pump, and >= 2 grid levels")
        steps = np.diff(grid)
        if not (steps > 0).all() or not np.allclose(steps, steps[0], rtol=1e-9, atol=1e-12):
            raise InputError("pump model: level_m must be a uniform ascending grid")
        for name in ("flow_m3h", "power_kw"):
            table = np.asarray(getattr(self, name), dtype=np.float64)
            if table.shape != shape or not np.isfinite(table).all():
                raise InputError(f"pump model: {name} must be finite with shape {shape}")
            object.__setattr__(self, name, table)
        if not (self.tank_area_m2 > 0 and self.max_level_m > self.min_level_m):
            raise InputError("pump model: needs a positive tank area and max level > min level")
        object.__setattr__(self, "level_m", grid)
        object.__setattr__(self, "_start", float(grid[0]))
        object.__setattr__(self, "_step", float(steps[0]))
        object.__setattr__(self, "_flow_flat", self.flow_m3h.ravel())
        object.__setattr__(self, "_power_flat", self.power_kw.ravel())

    # ------------------------------------------------------------------ derived
    @property
    def n_actions(self) -> int:
        """Number of actions (NOP and the pumps)."""
        return len(self.actions)

    @property
    def pump_names(self) -> tuple[str, ...]:
        """The pumps, in action order."""
        return self.actions[1:]

    @property
    def level_step_m(self) -> float:
        """Grid spacing (m)."""
        return self._step

    def action_index(self, action: int | str, field: str = "action") -> int:
        """The index of ``action`` (a name such as ``"NP2"`` or an index); ``InputError``
        naming ``field`` otherwise."""
        if isinstance(action, str):
            if action in self.actions:
                return self.actions.index(action)
            raise InputError(
                f"{field}: unknown pump {action!r}; expected one of {', '.join(self.actions)}"
            )
        if isinstance(action, bool) or not isinstance(action, int | np.integer):
            raise InputError(f"{field}: {action!r} is neither a pump name nor an action index")
        if not 0 <= int(action) < self.n_actions:
            raise InputError(f"{field}: action {action} out of range 0..{self.n_actions - 1}")
        return int(action)

    # ------------------------------------------------------------------ look-up
    def lookup(
        self, level_m: ArrayLike, action: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Flow (m³/h) and power (kW) of ``action`` at ``level_m`` (m), linearly interpolated.

        ``level_m`` and ``action`` (indices) broadcast against each other; levels outside
        the grid take the nearest end's values.
        """
        n = len(self.level_m)
        pos = np.array(level_m, dtype=np.float64)  # a copy, worked on in place
        pos -= self._start
        pos /= self._step
        np.maximum(pos, 0.0, out=pos)
        np.minimum(pos, n - 1.0, out=pos)
        left = pos.astype(np.int64)
        np.minimum(left, n - 2, out=left)
        pos -= left  # the weight of the right neighbour
        flat = np.asarray(action, dtype=np.int64) * n + left
        f0, p0 = self._flow_flat[flat], self._power_flat[flat]
        flat += 1
        flow: NDArray[np.float64] = f0 + pos * (self._flow_flat[flat] - f0)
        power: NDArray[np.float64] = p0 + pos * (self._power_flat[flat] - p0)
        return flow, power

    def flow_at(self, level_m: ArrayLike, action: ArrayLike) -> NDArray[np.float64]:
        """Flow (m³/h) of ``action`` at ``level_m`` (m); see :meth:`lookup`."""
        return self.lookup(level_m, action)[0]

    def power_at(self, level_m: ArrayLike, action: ArrayLike) -> NDArray[np.float64]:
        """Electric power (kW) of ``action`` at ``level_m`` (m); see :meth:`lookup`."""
        return self.lookup(level_m, action)[1]

    def specific_energy_kwh_m3(self, level_m: ArrayLike) -> NDArray[np.float64]:
        """``(n_pumps, ...)`` energy per m³ pumped (kWh/m³) of each pump at ``level_m`` (m)."""
        level = np.asarray(level_m, dtype=np.float64)
        pumps = np.arange(1, self.n_actions).reshape((-1,) + (1,) * level.ndim)
        flow, power = self.lookup(level[None, ...], pumps)
        result: NDArray[np.float64] = power / np.maximum(flow, 1e-9)
        return result

    def cheapest_specific_energy_kwh_m3(self, level_m: ArrayLike) -> NDArray[np.float64]:
        """e*: the lowest specific energy (kWh/m³) of any pump at ``level_m`` (m), the price
        of the cheapest refill in the stored-water correction (docs/evaluation.md)."""
        result: NDArray[np.float64] = self.specific_energy_kwh_m3(level_m).min(axis=0)
        return result

    def integrate(
        self,
        level_m: ArrayLike,
        action: ArrayLike,
        demand_m3h: ArrayLike,
        per_step: bool = False,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Levels and power of running ``action`` against ``demand_m3h`` from ``level_m``.

        Parameters
        ----------
        level_m
            Start level(s) (m).
        action
            Action indices: one per trajectory, held over the steps, or with ``per_step``
            one per step (last axis).
        demand_m3h
            Demand per step (m³/h), steps on the last axis.
        per_step
            ``action``'s last axis is the steps.

        Returns
        -------
        levels, power
            ``S + (T + 1,)`` levels at the step boundaries (m; ``levels[..., 0]`` is the
            start) and ``S + (T,)`` power per step (kW), S the broadcast shape of
            ``level_m``, ``demand_m3h[..., 0]`` and ``action`` (without its step axis);
            energy is ``power · Δt / 3600`` (kWh).
        """
        level = np.asarray(level_m, dtype=np.float64)
        demand = np.asarray(demand_m3h, dtype=np.float64)
        acts = np.asarray(action, dtype=np.int64)
        steps = demand.shape[-1]
        if per_step and acts.shape[-1] != steps:
            raise InputError(f"{acts.shape[-1]} actions per trajectory for {steps} steps")
        shape = np.broadcast_shapes(
            level.shape, demand.shape[:-1], acts.shape[:-1] if per_step else acts.shape
        )
        scale = self.step_seconds / (3600.0 * self.tank_area_m2)
        few = math.prod(shape) <= _SCALAR_TRAJECTORIES
        if few and np.isfinite(level).all() and np.isfinite(demand).all():
            return self._integrate_scalar(level, acts, demand, shape, per_step, scale)
        levels = np.empty((*shape, steps + 1))
        power = np.empty((*shape, steps))
        h = np.broadcast_to(level, shape).astype(np.float64)
        levels[..., 0] = h
        for t in range(steps):
            a = acts[..., t] if per_step else acts
            flow, p = self.lookup(h, a)
            h = np.clip(h + (flow - demand[..., t]) * scale, self.min_level_m, self.max_level_m)
            levels[..., t + 1] = h
            power[..., t] = p
        return levels, power

    def _integrate_scalar(
        self,
        level: NDArray[np.float64],
        acts: NDArray[np.int64],
        demand: NDArray[np.float64],
        shape: tuple[int, ...],
        per_step: bool,
        scale: float,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`integrate` for a few trajectories, in Python floats: the same operations
        in the same order (IEEE doubles, so the same bits) without numpy's per-call cost,
        which dominates a look-ahead of one plant state (the shield's, the service's)."""
        steps = demand.shape[-1]
        count = math.prod(shape)
        starts = np.broadcast_to(level, shape).reshape(count).tolist()
        demands = np.broadcast_to(demand, (*shape, steps)).reshape(count, steps).tolist()
        act_shape = (*shape, steps) if per_step else (*shape, 1)
        actions = np.broadcast_to(acts[..., None] if not per_step else acts, act_shape)
        rows_of = actions.reshape(count, -1).tolist()
        n = len(self.level_m)
        flows, powers = self.flow_m3h.tolist(), self.power_kw.tolist()
        start, step, top, last = self._start, self._step, n - 1.0, n - 2
        low, high = self.min_level_m, self.max_level_m
        levels = np.empty((count, steps + 1))
        power = np.empty((count, steps))
        for row in range(count):
            h, wanted, acting = starts[row], demands[row], rows_of[row]
            flow_row, power_row = flows[acting[0]], powers[acting[0]]
            path, drawn = [h], []
            for t in range(steps):
                if per_step:
                    flow_row, power_row = flows[acting[t]], powers[acting[t]]
                pos = (h - start) / step
                if pos < 0.0:
                    pos = 0.0
                elif pos > top:
                    pos = top
                left = int(pos)
                if left > last:
                    left = last
                weight = pos - left
                f0, p0 = flow_row[left], power_row[left]
                drawn.append(p0 + weight * (power_row[left + 1] - p0))
                h += (f0 + weight * (flow_row[left + 1] - f0) - wanted[t]) * scale
                if h < low:
                    h = low
                elif h > high:
                    h = high
                path.append(h)
            levels[row] = path
            power[row] = drawn
        return levels.reshape(*shape, steps + 1), power.reshape(*shape, steps)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write the model as an ``.npz`` file, atomically."""

        def write(tmp: Path) -> None:
            with tmp.open("wb") as handle:
                np.savez(
                    handle,
                    meta=np.array(
                        json.dumps(
                            {
                                "format": _FORMAT,
                                "version": _FORMAT_VERSION,
                                "actions": list(self.actions),
                                "tank_area_m2": self.tank_area_m2,
                                "min_level_m": self.min_level_m,
                                "max_level_m": self.max_level_m,
                                "step_seconds": self.step_seconds,
                                "signature": self.signature,
                            }
                        )
                    ),
                    level_m=self.level_m,
                    flow_m3h=self.flow_m3h,
                    power_kw=self.power_kw,
                )

        return write_atomically(path, write)

    @classmethod
    def load(cls, path: str | Path) -> PumpModel:
        """Read a model written by :meth:`save`; ``InputError`` for anything else."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {k: np.asarray(data[k]) for k in ("level_m", "flow_m3h", "power_kw")}
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"pump model {path}: not a readable pump model ({exc})") from exc
        if meta.get("format") != _FORMAT or meta.get("version") != _FORMAT_VERSION:
            raise InputError(f"pump model {path}: not a pumpsched pump model of this version")
        return cls(
            actions=tuple(meta["actions"]),
            tank_area_m2=float(meta["tank_area_m2"]),
            min_level_m=float(meta["min_level_m"]),
            max_level_m=float(meta["max_level_m"]),
            step_seconds=int(meta["step_seconds"]),
            signature=str(meta["signature"]),
            **arrays,
        )


#: A network: a WNTR model, a :class:`NetworkConfig`, or ``None`` for the Worms reference.
NetworkSource: TypeAlias = WaterNetworkModel | NetworkConfig | None


def _network(network: NetworkSource) -> WaterNetworkModel:
    return network if isinstance(network, WaterNetworkModel) else build_network(network)


def model_signature(
    network: NetworkSource = None,
    engine: EngineConfig | None = None,
    level_step_m: float = DEFAULT_LEVEL_STEP_M,
) -> str:
    """Hash (16 hex digits) of what a model depends on: the network's physical content
    (:func:`~simulator.network.network_signature`), the engine step and the grid."""
    content = {
        "network": network_signature(_network(network), digits=8),
        "step_seconds": (engine or EngineConfig()).step_seconds,
        "level_step_m": float(level_step_m),
    }
    text = json.dumps(content, sort_keys=True, default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def build_pump_model(
    network: NetworkSource = None,
    engine: EngineConfig | None = None,
    level_step_m: float = DEFAULT_LEVEL_STEP_M,
) -> PumpModel:
    """Measure the table with the step-wise engine (see the module docstring).

    Parameters
    ----------
    network
        A WNTR model, a :class:`NetworkConfig` or ``None`` (the Worms reference).
    engine
        The engine's configuration (its step Δt).
    level_step_m
        Grid spacing (m), > 0 and at most the tank's range.

    Notes
    -----
    At each grid level h (the ends moved 1 mm inside the tank) the engine solves the
    network with the tank at h and one pump open
    (:meth:`~simulator.hydraulics.HydraulicEngine.operating_point`): the flow and power
    EPANET reads at the start of a step from h, which is what a step's mean is unless the
    tank fills within it (near 10 m the step is cut short: that is overflow).
    """
    wn = _network(network)
    with HydraulicEngine(wn, engine) as probe:
        layout = probe.layout
        low, high = layout.tank_min_level_m, layout.tank_max_level_m
        step = float(level_step_m)
        if not (math.isfinite(step) and 0 < step <= high - low):
            raise InputError(f"level_step_m {level_step_m!r}: it must lie in (0, {high - low:g}] m")
        count = round((high - low) / step)
        grid: NDArray[np.float64] = low + step * np.arange(count + 1, dtype=np.float64)
        if grid[-1] < high - 1e-9:  # range not a multiple of the step: one more point
            grid = np.append(grid, grid[-1] + step)
        flow = np.zeros((len(layout.actions), len(grid)))
        power = np.zeros_like(flow)
        measured = np.clip(grid, low + _EDGE_M, high - _EDGE_M)
        for j, level in enumerate(measured.tolist()):
            for a in range(1, len(layout.actions)):
                flow[a, j], power[a, j] = probe.operating_point(level, a)
        return PumpModel(
            actions=layout.actions,
            level_m=grid,
            flow_m3h=flow,
            power_kw=power,
            tank_area_m2=layout.tank_area_m2,
            min_level_m=low,
            max_level_m=high,
            step_seconds=probe.step_seconds,
            signature=model_signature(wn, engine, step),
        )


def pump_model(
    network: NetworkSource = None,
    engine: EngineConfig | None = None,
    level_step_m: float = DEFAULT_LEVEL_STEP_M,
    cache_dir: str | Path | None = None,
) -> PumpModel:
    """The pump model of ``network``: from memory, else from ``cache_dir``, else built.

    A model built here is kept in memory and, with ``cache_dir`` (e.g. a data set's
    directory), written there as ``pump_model-<signature>.npz`` for the next process.
    """
    wn = _network(network)
    signature = model_signature(wn, engine, level_step_m)
    model = _CACHE.get(signature)
    if model is not None:
        return model
    path = None if cache_dir is None else Path(cache_dir) / f"pump_model-{signature}.npz"
    if path is not None and path.is_file():
        loaded = PumpModel.load(path)
        if loaded.signature == signature:
            model = loaded
    if model is None:
        model = build_pump_model(wn, engine, level_step_m)
        if path is not None:
            model.save(path)
    _CACHE[signature] = model
    return model


def clear_pump_model_cache() -> None:
    """Forget the models kept in memory by :func:`pump_model`."""
    _CACHE.clear()


@dataclass(frozen=True)
class PlantState:
    """The plant at a decision time, as the API or an operator states it.

    Parameters
    ----------
    time
        The decision time (naive plant time, ISO 8601 or a timestamp).
    tank_level_m
        The tank level now (m above the bottom).
    previous_action
        The action running until now (``NOP`` or a pump name): going on with it is not a
        new start.
    pumps_used_today
        The pumps that have already run in today's operating day (names).
    quality_met_today
        The level has already been below the quality level (5 m) today.
    """

    time: pd.Timestamp | str
    tank_level_m: float
    previous_action: str = NOP
    pumps_used_today: tuple[str, ...] = ()
    quality_met_today: bool = False

    def checked(self, model: PumpModel) -> CheckedState:
        """The state in the model's terms; ``InputError`` naming the field at fault."""
        try:
            time = pd.Timestamp(self.time)
        except (TypeError, ValueError):
            raise InputError(f"time {self.time!r} is not an ISO 8601 timestamp") from None
        if pd.isna(time) or time.tz is not None:
            raise InputError(f"time {self.time!r}: give a naive plant-time timestamp")
        level = check_level(model, self.tank_level_m, "tank_level_m")
        previous = model.action_index(self.previous_action, "previous_action")
        used = 0
        for name in self.pumps_used_today:
            index = model.action_index(name, "pumps_used_today")
            if index == 0:
                raise InputError(f"pumps_used_today: {name!r} is not a pump")
            used |= 1 << (index - 1)
        if previous:
            used |= 1 << (previous - 1)  # the pump running now has run today
        return CheckedState(time, level, previous, used, bool(self.quality_met_today))


@dataclass(frozen=True)
class CheckedState:
    """A :class:`PlantState` checked against a model.

    Attributes
    ----------
    time
        Decision time (naive).
    level_m
        Tank level (m), within the tank's range.
    previous
        Index of the running action (0 = NOP).
    used_mask
        Pumps that have run today as a bit set: bit i − 1 for the action index i.
    quality_met
        The quality condition is already met today.
    """

    time: pd.Timestamp
    level_m: float
    previous: int
    used_mask: int
    quality_met: bool


def check_level(model: PumpModel, value: object, field: str) -> float:
    """``value`` as a tank level (m) of ``model``; ``InputError`` naming ``field``."""
    try:
        level = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{field} {value!r} is not a number (m)") from None
    if not (math.isfinite(level) and model.min_level_m <= level <= model.max_level_m):
        raise InputError(
            f"{field} {value!r} m lies outside the tank: it must be within "
            f"[{model.min_level_m:g}, {model.max_level_m:g}] m"
        )
    return level
