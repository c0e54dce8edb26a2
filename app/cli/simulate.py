"""``pumpsched simulate``: a pump schedule replayed through the step-wise engine, one CSV
row per step.

The CSV is written column by column, vectorised: floats rounded to 7 significant digits
(what ``%.7g`` shows) and written by pyarrow's CSV writer in their shortest form,
timestamps as ``YYYY-MM-DDTHH:MM:SS``, booleans as ``True``/``False``, a missing value
(NaN) as an empty field — the text pandas' ``to_csv(float_format="%.7g")`` wrote, several
times faster (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.cli.common import NETWORK_HELP, Commands, output_path

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd
    from numpy.typing import NDArray

__all__ = ["CSV_DIGITS", "register", "round_significant", "write_csv"]

#: Significant digits of the floats in the CSV.
CSV_DIGITS = 7


def round_significant(values: NDArray[np.float64], digits: int = CSV_DIGITS) -> NDArray[np.float64]:
    """``values`` rounded to ``digits`` significant digits, vectorised: the double nearest to
    the decimal ``%.{digits}g`` shows, so that its shortest repr is that decimal. NaN, ±inf
    and 0 stay as they are."""
    import numpy as np

    out = np.array(values, dtype=np.float64)
    mask = np.isfinite(out) & (out != 0.0)
    chosen = out[mask]
    decimals = (digits - 1 - np.floor(np.log10(np.abs(chosen)))).astype(np.int64)
    rounded = np.empty_like(chosen)
    up = decimals >= 0  # scale by an exact power of ten; divide to land on the nearest double
    scale = 10.0 ** decimals[up]
    rounded[up] = np.round(chosen[up] * scale) / scale
    scale = 10.0 ** -decimals[~up]
    rounded[~up] = np.round(chosen[~up] / scale) * scale
    out[mask] = rounded
    return out


def _csv_column(series: pd.Series[Any]) -> Any:  # noqa: ANN401 - a pyarrow array
    import numpy as np
    import pandas as pd
    import pyarrow as pa

    if pd.api.types.is_bool_dtype(series):
        return pa.array(np.where(series.to_numpy(dtype=bool), "True", "False"))
    if pd.api.types.is_datetime64_dtype(series):  # naive: the plant's time
        seconds = series.to_numpy().astype("datetime64[s]")
        return pa.array(np.datetime_as_string(seconds))
    if pd.api.types.is_float_dtype(series):
        return pa.array(round_significant(series.to_numpy(dtype=np.float64)), from_pandas=True)
    if pd.api.types.is_integer_dtype(series):
        return pa.array(series.to_numpy())
    return pa.array(series.astype(str).to_numpy())


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    """``frame`` as CSV at ``path``, atomically (module doc: the format). Text values must
    not hold a comma, quote or line break (pyarrow refuses them: none are quoted)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from simulator.files import write_atomically

    table = pa.table({str(name): _csv_column(frame[name]) for name in frame.columns})
    header = ",".join(table.column_names) + "\n"  # pyarrow would quote the names
    options = pacsv.WriteOptions(include_header=False, quoting_style="none")

    def write(tmp: Path) -> None:
        with tmp.open("wb") as sink:
            sink.write(header.encode())
            pacsv.write_csv(table, sink, options)

    write_atomically(path, write)


def _simulate(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from simulator.constraints import OperatingLimits
    from simulator.files import json_safe
    from simulator.hydraulics import HydraulicEngine
    from simulator.network import resolve_network
    from simulator.replay import replay_schedule
    from simulator.scada import ImportConfig
    from simulator.schedule import parse_start, step_times

    start = parse_start(args.start, ImportConfig().utc_offset_hours)
    out = output_path(args.out)
    with HydraulicEngine(resolve_network(args.network)) as engine:
        steps = len(step_times(start, args.days, engine.step_seconds))
        with tqdm(total=steps, unit="step", unit_scale=True, disable=None, file=sys.stderr) as bar:
            replay = replay_schedule(
                engine,
                args.schedule,
                start,
                args.days,
                initial_level_m=args.initial_level,
                demand_path=args.demand,
                limits=OperatingLimits(),
                progress=bar.update,
            )
    write_csv(replay.table, out)
    summary = replay.summary
    if args.json:
        print(json.dumps(json_safe({"out": str(out), **summary.as_dict()}), indent=2))
    else:
        print(f"{summary.line()} | {summary.steps} steps → {out}")


def register(commands: Commands) -> None:
    """Add ``simulate``."""
    sim = commands.add_parser(
        "simulate",
        help="replay a pump schedule through the step-wise EPANET simulator",
        description=(
            "Replay a schedule (CSV timestamp,pump; each row holds until the next) on a "
            "demand series and write one row per step. Without --demand, the default daily "
            "curve of 20,000 m³/day is used."
        ),
    )
    sim.add_argument("--schedule", required=True, metavar="FILE.csv", help="timestamp,pump")
    sim.add_argument("--start", required=True, metavar="ISO", help="e.g. 2026-06-01T00:00")
    sim.add_argument("--days", required=True, type=float, metavar="N", help="days to simulate")
    sim.add_argument("--out", required=True, metavar="FILE.csv", help="per-step results")
    sim.add_argument(
        "--initial-level", type=float, metavar="M",
        help="tank level at the start (m above the bottom; default: the network's)",
    )  # fmt: skip
    sim.add_argument(
        "--demand", metavar="FILE", help="demand series, CSV or Parquet: timestamp,demand_m3h"
    )
    sim.add_argument("--network", metavar="FILE.inp", help=NETWORK_HELP)
    sim.add_argument("--json", action="store_true", help="print the summary as JSON")
    sim.set_defaults(handler=_simulate)
