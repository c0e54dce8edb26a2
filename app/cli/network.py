"""``pumpsched network export|info``: the water network in use."""

from __future__ import annotations

import argparse
import json

from app.cli.common import NETWORK_HELP, Commands, output_path

__all__ = ["register"]


def _network_export(args: argparse.Namespace) -> None:
    from simulator.network import PlantLayout, resolve_network, write_network

    wn = resolve_network(args.network)
    out = output_path(args.out)
    write_network(wn, out)
    layout = PlantLayout.from_network(wn, source=str(out))
    print(
        f"wrote {out}: {wn.num_nodes} nodes, {wn.num_links} links, tank {layout.tank_name}, "
        f"pumps {', '.join(layout.pump_names)} (EPANET 2.2, flow units CMH)"
    )


def _network_info(args: argparse.Namespace) -> None:
    from simulator.files import json_safe
    from simulator.hydraulics import HydraulicEngine
    from simulator.network import resolve_network

    with HydraulicEngine(resolve_network(args.network)) as engine:
        layout = engine.layout
        points = [
            {
                "pump": pump,
                "tank_level_m": level,
                "flow_m3h": flow,
                "power_kw": power,
                "specific_energy_wh_m3": 1000.0 * power / flow if flow > 0 else None,
            }
            for pump in layout.pump_names
            for level in args.levels
            for flow, power in [engine.operating_point(level, pump)]
        ]
    if args.json:
        info = {"layout": {**vars(layout), "actions": layout.actions}, "operating_points": points}
        print(json.dumps(json_safe(info), indent=2))
        return
    print(
        f"tank {layout.tank_name}: bottom {layout.tank_elevation_m:g} m, levels "
        f"{layout.tank_min_level_m:g}–{layout.tank_max_level_m:g} m, "
        f"{layout.tank_area_m2:,.0f} m²; demand at "
        + ", ".join(f"{n} ({w:.0%})" for n, w in layout.demand_weights)
    )
    print(f"{'pump':<6}{'level m':>9}{'flow m³/h':>11}{'power kW':>10}{'Wh/m³':>8}")
    for p in points:
        wh = p["specific_energy_wh_m3"]
        print(
            f"{p['pump']:<6}{p['tank_level_m']:>9g}{p['flow_m3h']:>11.0f}{p['power_kw']:>10.1f}"
            f"{wh if wh is None else format(wh, '.1f'):>8}"
        )


def _levels(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of levels"
        ) from None


def register(commands: Commands) -> None:
    """Add ``network export`` and ``network info``."""
    net = commands.add_parser("network", help="the water network in use")
    net_commands = net.add_subparsers(dest="network_command", required=True, metavar="ACTION")
    export = net_commands.add_parser("export", help="write the network as an EPANET 2.2 file")
    export.add_argument("--out", required=True, metavar="FILE.inp", help="file to write")
    export.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
    export.set_defaults(handler=_network_export)
    info = net_commands.add_parser(
        "info", help="tank, pumps and single-pump operating points from EPANET"
    )
    info.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
    info.add_argument(
        "--levels", type=_levels, default=[3.0, 5.0, 7.0], metavar="M,M,…",
        help="tank levels (m) of the operating points (default 3,5,7)",
    )  # fmt: skip
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(handler=_network_info)
