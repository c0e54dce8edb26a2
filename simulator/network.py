"""The water network: the Worms reference model built in code, or a utility's own file.

The reference (docs/engine.md) is built with WNTR from one :class:`NetworkConfig`, in SI
units: reservoir ``R`` (head 0 m) → suction junction ``S`` → four parallel fixed-speed
pumps NP1–NP4 → discharge junction ``D`` → transmission main (4,000 m, DN 800) → tank
``T`` (bottom 47 m, 10 m high, 1,600 m²) → city main (3,000 m, DN 900) → demand
junction ``C`` (5 m). Pump curves are three-point head curves (flow m³/h, head m), which
EPANET fits as h = A − B·qᶜ; each pump has a constant wire-to-water efficiency.

Any other network can be used if it has exactly one tank, at least one pump and at least
one junction with a base demand; :class:`PlantLayout` checks that and says what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import wntr
from wntr.network import WaterNetworkModel

from simulator.demand import DemandConfig, hourly_multipliers
from simulator.errors import NetworkError
from simulator.files import write_atomically

__all__ = [
    "NOP",
    "JunctionConfig",
    "NetworkConfig",
    "PipeConfig",
    "PlantLayout",
    "PumpConfig",
    "TankConfig",
    "build_network",
    "load_network",
    "network_signature",
    "resolve_network",
    "write_network",
]

#: The action "no pump runs"; pump actions are named after the pumps.
NOP = "NOP"

#: EPANET flow units of every file the project writes: m³/h, so that toolkit flows,
#: base demands and curve points are in m³/h, heads in m and pump energy in kW.
INP_FLOW_UNITS = "CMH"

_DEMAND_PATTERN = "DAILY"


@dataclass(frozen=True)
class PumpConfig:
    """A fixed-speed pump.

    Parameters
    ----------
    name
        Link ID, also the action name (``NP1`` …).
    head_curve_m3h_m
        Three ``(flow m³/h, head m)`` points: shut-off, design point, maximum flow.
    efficiency
        Constant wire-to-water efficiency, 0–1 (EPANET takes it in percent).
    start_node, end_node
        Suction and discharge junctions.
    """

    name: str
    head_curve_m3h_m: tuple[tuple[float, float], ...]
    efficiency: float
    start_node: str = "S"
    end_node: str = "D"

    @property
    def max_flow_m3h(self) -> float:
        """The largest flow of the head curve (m³/h)."""
        return max(flow for flow, _ in self.head_curve_m3h_m)


@dataclass(frozen=True)
class JunctionConfig:
    """A junction at ``elevation_m`` (m) with a base demand (m³/h, 0 for none)."""

    name: str
    elevation_m: float
    base_demand_m3h: float = 0.0


@dataclass(frozen=True)
class PipeConfig:
    """A pipe: length (m), inner diameter (m), Hazen–Williams roughness coefficient C."""

    name: str
    start_node: str
    end_node: str
    length_m: float
    diameter_m: float
    hazen_williams_c: float = 120.0


@dataclass(frozen=True)
class TankConfig:
    """A cylindrical storage tank; levels (m) are measured above its bottom."""

    name: str = "T"
    elevation_m: float = 47.0
    initial_level_m: float = 5.0
    min_level_m: float = 0.0
    max_level_m: float = 10.0
    diameter_m: float = 45.135

    @property
    def area_m2(self) -> float:
        """Cross-section (m²): 1,600 m² for the reference."""
        return math.pi * self.diameter_m**2 / 4.0


def _reference_pumps() -> tuple[PumpConfig, ...]:
    return (
        PumpConfig("NP1", ((0.0, 88.0), (1300.0, 66.0), (1850.0, 44.0)), 0.74),
        PumpConfig("NP2", ((0.0, 84.0), (1050.0, 65.0), (1450.0, 45.0)), 0.83),
        PumpConfig("NP3", ((0.0, 82.0), (850.0, 64.0), (1200.0, 46.0)), 0.79),
        PumpConfig("NP4", ((0.0, 80.0), (650.0, 63.0), (920.0, 47.0)), 0.71),
    )


def _reference_junctions() -> tuple[JunctionConfig, ...]:
    return (
        JunctionConfig("S", 0.0),
        JunctionConfig("D", 0.0),
        JunctionConfig("C", 5.0, DemandConfig().mean_demand_m3h),
    )


def _reference_pipes() -> tuple[PipeConfig, ...]:
    return (
        PipeConfig("RS", "R", "S", 10.0, 1.0),  # short suction pipe, negligible loss
        PipeConfig("DT", "D", "T", 4000.0, 0.8),  # transmission main DN 800
        PipeConfig("TC", "T", "C", 3000.0, 0.9),  # city main DN 900
    )


@dataclass(frozen=True)
class NetworkConfig:
    """Everything that defines the reference network (docs/engine.md), SI units.

    The defaults are the Worms reference; the demand junction's base demand is the mean
    of the default demand curve and the exported file carries that curve as an hourly
    pattern, so that EPANET users who open the file see a sensible day.
    """

    reservoir_name: str = "R"
    reservoir_head_m: float = 0.0
    junctions: tuple[JunctionConfig, ...] = field(default_factory=_reference_junctions)
    tank: TankConfig = field(default_factory=TankConfig)
    pipes: tuple[PipeConfig, ...] = field(default_factory=_reference_pipes)
    pumps: tuple[PumpConfig, ...] = field(default_factory=_reference_pumps)
    demand: DemandConfig = field(default_factory=DemandConfig)


def build_network(config: NetworkConfig | None = None) -> WaterNetworkModel:
    """Build the WNTR model of ``config`` (the Worms reference by default).

    Pumps start closed: the simulator decides which one runs.
    """
    config = config or NetworkConfig()
    wn = WaterNetworkModel()
    wn.add_pattern(_DEMAND_PATTERN, list(hourly_multipliers(config.demand)))
    wn.add_reservoir(config.reservoir_name, base_head=config.reservoir_head_m)
    for junction in config.junctions:
        wn.add_junction(
            junction.name,
            base_demand=junction.base_demand_m3h / 3600.0,
            demand_pattern=_DEMAND_PATTERN if junction.base_demand_m3h > 0 else None,
            elevation=junction.elevation_m,
        )
    tank = config.tank
    wn.add_tank(
        tank.name,
        elevation=tank.elevation_m,
        init_level=tank.initial_level_m,
        min_level=tank.min_level_m,
        max_level=tank.max_level_m,
        diameter=tank.diameter_m,
    )
    for pipe in config.pipes:
        wn.add_pipe(
            pipe.name,
            pipe.start_node,
            pipe.end_node,
            length=pipe.length_m,
            diameter=pipe.diameter_m,
            roughness=pipe.hazen_williams_c,
        )
    design_flow_index = 1
    for pump in config.pumps:
        head_curve = f"H_{pump.name}"
        efficiency_curve = f"E_{pump.name}"
        wn.add_curve(
            head_curve, "HEAD", [(flow / 3600.0, head) for flow, head in pump.head_curve_m3h_m]
        )
        # A one-point efficiency curve is a constant efficiency in EPANET (percent).
        design_flow_m3s = pump.head_curve_m3h_m[design_flow_index][0] / 3600.0
        wn.add_curve(efficiency_curve, "EFFICIENCY", [(design_flow_m3s, 100.0 * pump.efficiency)])
        wn.add_pump(
            pump.name,
            pump.start_node,
            pump.end_node,
            pump_type="HEAD",
            pump_parameter=head_curve,
            initial_status="CLOSED",
        )
        wn.get_link(pump.name).efficiency_curve_name = efficiency_curve
    wn.options.hydraulic.inpfile_units = INP_FLOW_UNITS
    wn.options.time.duration = 24 * 3600
    wn.options.time.hydraulic_timestep = 60
    wn.options.time.pattern_timestep = 3600
    wn.options.time.report_timestep = 3600
    return wn


def load_network(path: str | Path) -> WaterNetworkModel:
    """Read an EPANET ``.inp`` file, checked to be drivable (see :class:`PlantLayout`)."""
    path = Path(path)
    if not path.is_file():
        raise NetworkError(f"network file {path}: no such file")
    try:
        wn = wntr.network.WaterNetworkModel(str(path))
    except Exception as exc:  # WNTR raises many kinds for a broken file
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise NetworkError(f"network file {path}: not a readable EPANET file ({detail})") from exc
    PlantLayout.from_network(wn, source=str(path))
    return wn


def resolve_network(path: str | Path | None) -> WaterNetworkModel:
    """The network in use: the file at ``path`` if given, else the reference."""
    return build_network() if path is None else load_network(path)


def write_network(wn: WaterNetworkModel, path: str | Path) -> None:
    """Write ``wn`` as an EPANET 2.2 file in m³/h units, atomically (temp file + rename)."""
    write_atomically(
        path, lambda tmp: wntr.network.write_inpfile(wn, str(tmp), units=INP_FLOW_UNITS)
    )


@dataclass(frozen=True)
class PlantLayout:
    """What the simulator needs to know of a network, read off any WNTR model.

    Attributes
    ----------
    tank_name, tank_elevation_m, tank_min_level_m, tank_max_level_m, tank_area_m2
        The one storage tank (levels above its bottom, m; area m²).
    pump_names
        The pumps in file order; the actions are ``NOP`` followed by these.
    pump_max_flow_m3h
        The largest head-curve flow of each pump (m³/h), for plausibility checks.
    demand_weights
        ``(junction, share)`` of every junction with a base demand; a total demand
        (m³/h) is split among them by these shares, which sum to 1.
    demand_node
        The junction with the largest share: its head is reported each step.
    """

    tank_name: str
    tank_elevation_m: float
    tank_min_level_m: float
    tank_max_level_m: float
    tank_area_m2: float
    pump_names: tuple[str, ...]
    pump_max_flow_m3h: tuple[float, ...]
    demand_weights: tuple[tuple[str, float], ...]
    demand_node: str

    @property
    def actions(self) -> tuple[str, ...]:
        """Action names: index 0 is ``NOP``, index i runs pump i (1-based)."""
        return (NOP, *self.pump_names)

    @classmethod
    def from_network(cls, wn: WaterNetworkModel, source: str = "network") -> PlantLayout:
        """Check that ``wn`` can be driven and describe it; raise :class:`NetworkError`."""
        tanks = list(wn.tank_name_list)
        if not tanks:
            raise NetworkError(f"{source} has no tank: pumpsched needs exactly one storage tank")
        if len(tanks) > 1:
            raise NetworkError(
                f"{source} has {len(tanks)} tanks ({', '.join(tanks)}): pumpsched models one "
                "storage tank; merge them into one"
            )
        pumps = list(wn.pump_name_list)
        if not pumps:
            raise NetworkError(f"{source} has no pump: pumpsched schedules pumps")
        if NOP in pumps:
            raise NetworkError(f"{source} names a pump {NOP!r}, which is reserved for 'no pump'")
        pump_controls = [
            name
            for name, control in wn.controls()
            if any(getattr(obj, "name", None) in pumps for obj in control.requires())
        ]
        if pump_controls:
            raise NetworkError(
                f"{source} has {len(pump_controls)} control(s)/rule(s) acting on pumps "
                f"({', '.join(pump_controls[:5])}): pumpsched switches the pumps itself; "
                "remove them from [CONTROLS]/[RULES]"
            )
        tank = wn.get_node(tanks[0])
        if tank.vol_curve is not None:
            raise NetworkError(
                f"{source}: tank {tank.name} has a volume curve; only cylindrical tanks are "
                "supported"
            )
        if not tank.max_level > tank.min_level >= 0.0:
            raise NetworkError(
                f"{source}: tank {tank.name} needs 0 <= min level < max level, got "
                f"{tank.min_level} and {tank.max_level} m"
            )
        base_demands: list[tuple[str, float]] = []
        for name, junction in wn.junctions():
            total = sum(d.base_value for d in junction.demand_timeseries_list)
            if total < 0:
                raise NetworkError(f"{source}: junction {name} has a negative base demand")
            if total > 0:
                base_demands.append((name, total))
        if not base_demands:
            raise NetworkError(
                f"{source} has no demand junction: give at least one junction a base demand"
            )
        grand_total = sum(value for _, value in base_demands)
        weights = tuple((name, value / grand_total) for name, value in base_demands)
        max_flows = []
        for name in pumps:
            pump = wn.get_link(name)
            curve = getattr(pump, "get_pump_curve", None)
            points = curve().points if curve is not None else []
            max_flows.append(3600.0 * max((q for q, _ in points), default=0.0))
        return cls(
            tank_name=tank.name,
            tank_elevation_m=float(tank.elevation),
            tank_min_level_m=float(tank.min_level),
            tank_max_level_m=float(tank.max_level),
            tank_area_m2=math.pi * float(tank.diameter) ** 2 / 4.0,
            pump_names=tuple(pumps),
            pump_max_flow_m3h=tuple(max_flows),
            demand_weights=weights,
            demand_node=max(weights, key=lambda item: item[1])[0],
        )


def network_signature(wn: WaterNetworkModel, digits: int = 4) -> dict[str, object]:
    """The physical content of ``wn`` as plain data, rounded to ``digits`` significant digits.

    Two models with equal signatures describe the same network: nodes with their type,
    elevation, base demand and tank geometry; links with their ends, pipe dimensions and
    roughness, pump curves and efficiencies. Used to check that an exported file reads back
    to the network it came from.
    """

    def r(value: float) -> float:
        return float(f"{value:.{digits}g}")

    nodes: dict[str, tuple[object, ...]] = {}
    for name, node in wn.nodes():
        if node.node_type == "Junction":
            demand = sum(d.base_value for d in node.demand_timeseries_list)
            nodes[name] = ("Junction", r(node.elevation), r(demand * 3600.0))
        elif node.node_type == "Tank":
            nodes[name] = (
                "Tank",
                r(node.elevation),
                r(node.init_level),
                r(node.min_level),
                r(node.max_level),
                r(node.diameter),
            )
        else:
            nodes[name] = ("Reservoir", r(node.base_head))
    links: dict[str, tuple[object, ...]] = {}
    for name, link in wn.links():
        ends = (link.start_node_name, link.end_node_name)
        if link.link_type == "Pipe":
            links[name] = (
                "Pipe",
                *ends,
                r(link.length),
                r(link.diameter),
                r(link.roughness),
            )
        elif link.link_type == "Pump":
            curve = tuple((r(q * 3600.0), r(h)) for q, h in link.get_pump_curve().points)
            efficiency_curve = link.efficiency_curve
            efficiency = (
                tuple(r(e) for _, e in efficiency_curve.points) if efficiency_curve else None
            )
            links[name] = ("Pump", *ends, curve, efficiency)
        else:
            links[name] = (link.link_type, *ends)
    return {"nodes": nodes, "links": links}
