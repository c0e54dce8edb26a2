"""Generated operation data: demand and the operator emulation run through the simulator.

``pumpsched data generate --years 3 --seed S --out DIR`` calls :func:`generate_dataset`:
the demand generator makes ``years`` years of 1-minute demand, the operator emulation
decides each minute from the *logged* (noisy) tank level, the step-wise EPANET engine
computes what happens, and the log — with sensor noise on level, flow and demand, as a
SCADA system records it — is written in the data-set layout of :mod:`simulator.dataset`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from simulator.choices import GENERATE_INITIAL_LEVEL_M, GENERATE_START
from simulator.dataset import Dataset, check_output_directory, split_by_year, write_dataset
from simulator.demand import DemandConfig, default_demand_m3h, generate_demand
from simulator.errors import InputError
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.network import NetworkConfig, PlantLayout, build_network
from simulator.operator import OperatorConfig, OperatorEmulation
from simulator.schedule import parse_timestamp

__all__ = [
    "GenerateConfig",
    "SensorNoiseConfig",
    "generate_dataset",
    "generate_operation",
    "operator_for",
]

#: The operators reckon with each pump's flow at a half-full tank (m).
OPERATOR_REFERENCE_LEVEL_M = 5.0


@dataclass(frozen=True)
class SensorNoiseConfig:
    """Noise of the logged signals (the simulation itself is exact).

    Parameters
    ----------
    level_std_m
        Standard deviation of the level transmitter's error (m); about 0.1 % of its
        10 m range plus surface waves.
    flow_relative_std
        Relative standard deviation of the pump flow meter (magnetic-inductive, ±0.5 %).
    demand_relative_std
        Relative standard deviation of the logged consumption (city main meter).
    """

    level_std_m: float = 0.01
    flow_relative_std: float = 0.005
    demand_relative_std: float = 0.01


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that makes a generated data set; stored in its manifest.

    Parameters
    ----------
    years
        Length in years of 365 days (+1 day per leap day): year 1 trains, 2 evaluates,
        3 is held out.
    seed
        Seed of the demand, the operators' variability and the sensor noise.
    start
        First day (00:00) of the set.
    initial_level_m
        Tank level at the start (m).
    days
        Length in days instead of years (``None``: whole years).
    demand, operator, noise, engine, network
        The parts' own configurations.
    """

    years: int = 3
    seed: int = 0
    start: str = GENERATE_START
    initial_level_m: float = GENERATE_INITIAL_LEVEL_M
    days: int | None = None
    demand: DemandConfig = field(default_factory=DemandConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    noise: SensorNoiseConfig = field(default_factory=SensorNoiseConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)

    def __post_init__(self) -> None:
        parse_timestamp(self.start, "start")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed {self.seed!r}: it must be a whole number >= 0")
        if not 0.0 <= self.initial_level_m <= self.network.tank.max_level_m:
            raise InputError(
                f"initial tank level {self.initial_level_m!r} m is impossible: it must lie in "
                f"[0, {self.network.tank.max_level_m:g}] m"
            )

    def n_days(self) -> int:
        """Days covered: ``days`` if given, else the calendar length of ``years`` years."""
        if self.days is not None:
            if self.days < 1:
                raise InputError(f"--days {self.days}: give at least one day")
            return self.days
        if self.years < 1:
            raise InputError(f"--years {self.years}: give at least one year")
        first = pd.Timestamp(self.start).normalize()
        return int((first + pd.DateOffset(years=self.years) - first).days)


def operator_for(
    engine: HydraulicEngine,
    daily_shape: NDArray[np.floating],
    config: OperatorConfig | None = None,
    seed: int | Sequence[int] = 0,
) -> OperatorEmulation:
    """The operator emulation for ``engine``'s plant.

    The operators reckon with each pump's flow at :data:`OPERATOR_REFERENCE_LEVEL_M`
    (measured on the engine), the tank's area, and ``daily_shape`` (the usual demand of
    each step of a day, any scale) for when the water is drawn.
    """
    layout = engine.layout
    return OperatorEmulation(
        engine.actions,
        pump_flow_m3h={
            p: engine.operating_point(OPERATOR_REFERENCE_LEVEL_M, p)[0] for p in layout.pump_names
        },
        tank_area_m2=layout.tank_area_m2,
        daily_shape=daily_shape,
        config=config,
        seed=seed,
        step_seconds=engine.config.step_seconds,
    )


def generate_operation(
    config: GenerateConfig, progress: Callable[[int], object] | None = None
) -> pd.DataFrame:
    """The operation log of ``config`` as a frame in the data-set layout.

    ``progress`` is called with the number of days done since its last call.
    """
    start = pd.Timestamp(config.start)
    days = config.n_days()
    dt = config.engine.step_seconds
    demand_frame = generate_demand(start, days, config.seed, dt, config.demand)
    demand = demand_frame["demand_m3h"].to_numpy()
    per_day = len(demand) // days
    timestamps = pd.DatetimeIndex(demand_frame["timestamp"])
    rng = np.random.default_rng([config.seed, 1])
    level_noise = config.noise.level_std_m * rng.standard_normal(len(demand))

    engine = HydraulicEngine(build_network(config.network), config.engine)
    layout = engine.layout
    operator = operator_for(
        engine,
        default_demand_m3h(timestamps[:per_day], dt, config.demand),
        config.operator,
        seed=(config.seed, 2),  # its own stream: not the demand generator's
    )
    level_max = layout.tank_max_level_m
    n = len(demand)
    action = np.zeros(n, dtype=np.int64)
    level = np.empty(n)
    flow = np.empty(n)
    power = np.empty(n)
    engine.reset(config.initial_level_m)
    step = engine.step
    act = operator.act
    true_level = engine.tank_level_m
    hours = dt / 3600.0
    for d in range(days):
        day = slice(d * per_day, (d + 1) * per_day)
        operator.start_day(float(demand[day].sum() * hours))
        for k in range(day.start, day.stop):
            logged = min(level_max, max(0.0, true_level + level_noise[k]))
            a = act(logged)
            result = step(a, demand[k])
            action[k] = a
            level[k] = result.tank_level_m
            flow[k] = result.flow_m3h
            power[k] = result.power_kw
            true_level = result.tank_level_end_m
        if progress is not None:
            progress(1)
    engine.close()

    noise = config.noise
    logged_level = np.clip(level + level_noise, 0.0, level_max)
    logged_flow = flow * (1.0 + noise.flow_relative_std * rng.standard_normal(n))
    logged_demand = demand * (1.0 + noise.demand_relative_std * rng.standard_normal(n))
    return pd.DataFrame(
        {
            "timestamp": timestamps,
            "tank_level_m": logged_level,
            "demand_m3h": np.clip(logged_demand, 0.0, None),
            "flow_m3h": np.clip(logged_flow, 0.0, None),
            "pump": np.asarray(engine.actions, dtype=object)[action],
            "power_kw": power,
            "energy_kwh": power * hours,
            "split": split_by_year(timestamps, start.normalize()),
        }
    )


def generate_dataset(
    out_dir: str | Path,
    config: GenerateConfig,
    overwrite: bool = False,
    progress: Callable[[int], object] | None = None,
) -> Dataset:
    """Generate the operation log of ``config`` and write it as a data set in ``out_dir``
    (checked first: a directory that may not be written is refused before any day is
    generated)."""
    check_output_directory(out_dir, overwrite)
    t0 = time.perf_counter()
    frame = generate_operation(config, progress)
    seconds = time.perf_counter() - t0
    layout = PlantLayout.from_network(build_network(config.network))
    manifest: dict[str, Any] = {
        "source": "generated",
        "seed": config.seed,
        "config": asdict(config),
        "generation_seconds": round(seconds, 2),
    }
    return write_dataset(
        out_dir,
        frame,
        manifest,
        actions=layout.actions,
        max_level_m=layout.tank_max_level_m,
        step_seconds=config.engine.step_seconds,
        overwrite=overwrite,
    )
