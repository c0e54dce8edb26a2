"""Schedules and demand series read from files, checked, and laid onto simulation steps.

A schedule is a CSV with the columns ``timestamp,pump``: each row's pump (``NOP``,
``NP1`` … or the pump names of the network in use, case-insensitive) runs from its
timestamp until the next row's. A demand series is a CSV or Parquet file with the columns
``timestamp,demand_m3h`` (m³/h), each value holding likewise until the next row.
A step takes the row in force at its start.

Every problem raises :class:`~simulator.errors.InputError` naming the file and line.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from simulator.errors import InputError

__all__ = [
    "demand_for_steps",
    "parse_start",
    "parse_timestamp",
    "read_demand",
    "read_schedule",
    "schedule_actions",
    "step_times",
]

#: A demand above this multiple of the pumps' combined largest flow is taken for a units
#: mistake (l/s or m³/day given as m³/h, say) rather than a real demand.
IMPLAUSIBLE_DEMAND_FACTOR = 10.0


_ISO_DATE = re.compile(r"^(\d{4})-(\d{2})-(\d{2})(?:[T ]|$)")


def parse_timestamp(
    text: str, what: str = "start", utc_offset_hours: float | None = None
) -> pd.Timestamp:
    """An ISO 8601 timestamp of plant time, such as ``2026-06-01T00:00`` or
    ``2026-06-01`` (``datetime.fromisoformat``'s grammar: no other order of day and month,
    so ``01/06/2019`` is refused rather than read as 6 January).

    ``what`` names the input in the errors. A well-formed date that the calendar does not
    have (``2026-02-30``) is named as such. A timestamp with a UTC offset (``Z``,
    ``+02:00``) is converted to the plant's clock, naive local standard time at
    ``utc_offset_hours`` from UTC (the callers pass
    :attr:`simulator.scada.ImportConfig.utc_offset_hours`), and refused when that is None.
    """
    stripped = str(text).strip()
    try:
        parsed = dt.datetime.fromisoformat(stripped)
    except ValueError:
        match = _ISO_DATE.match(stripped)
        if match:
            year, month, day = (int(g) for g in match.groups())
            try:
                dt.date(year, month, day)
            except ValueError as exc:
                raise InputError(
                    f"{what} {text!r}: {match.group(0).strip(' T')} is not a date of the "
                    f"calendar ({exc})"
                ) from None
        raise InputError(
            f"{what} {text!r} is not an ISO 8601 timestamp (YYYY-MM-DD or "
            "YYYY-MM-DDTHH:MM, e.g. 2026-06-01T06:30)"
        ) from None
    if parsed.tzinfo is not None and parsed.utcoffset() is not None:
        if utc_offset_hours is None:
            raise InputError(
                f"{what} {text!r} has a UTC offset: give the plant's local standard time "
                "without one"
            )
        plant = dt.timezone(dt.timedelta(hours=utc_offset_hours))
        parsed = parsed.astimezone(plant).replace(tzinfo=None)
    return pd.Timestamp(parsed)


def parse_start(text: str, utc_offset_hours: float | None = None) -> pd.Timestamp:
    """A simulation's ``--start``: :func:`parse_timestamp`."""
    return parse_timestamp(text, "start", utc_offset_hours)


def step_times(start: pd.Timestamp, days: float, step_seconds: int) -> pd.DatetimeIndex:
    """Start times of the steps of ``days`` days from ``start``."""
    if not (isinstance(days, int | float) and math.isfinite(days) and days > 0):
        raise InputError(f"--days {days!r}: it must be a positive number of days")
    n = round(days * 86_400 / step_seconds)
    if n < 1:
        raise InputError(f"--days {days!r} is shorter than one {step_seconds} s step")
    return pd.date_range(start, periods=n, freq=pd.Timedelta(seconds=step_seconds), unit="ns")


def _read_table(path: Path, kind: str, columns: Sequence[str]) -> pd.DataFrame:
    if not path.is_file():
        raise InputError(f"{kind} {path}: no such file")
    try:
        if path.suffix.lower() == ".parquet":
            frame = pd.read_parquet(path)
        else:
            frame = pd.read_csv(path, dtype=str, skipinitialspace=True, keep_default_na=False)
    except Exception as exc:  # pandas/pyarrow raise many kinds for a broken file
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{kind} {path}: cannot be read ({detail})") from exc
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        found = ", ".join(frame.columns) or "nothing"
        raise InputError(
            f"{kind} {path}: missing column(s) {', '.join(missing)}; expected a header "
            f"{','.join(columns)} (found {found})"
        )
    if frame.empty:
        raise InputError(f"{kind} {path} is empty: it needs at least one row under the header")
    return frame


def _line(row: int) -> int:
    """The file line of data row ``row`` (0-based) under a one-line header."""
    return row + 2


def _timestamps(frame: pd.DataFrame, path: Path, kind: str) -> pd.DatetimeIndex:
    raw = frame["timestamp"]
    text = raw.astype(str).str.strip()
    parsed = pd.to_datetime(text, format="ISO8601", errors="coerce")
    bad = parsed.isna().to_numpy()
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(
            f"{kind} {path} line {_line(row)}: cannot parse timestamp {text.iloc[row]!r} "
            "(expected ISO 8601, e.g. 2026-06-01T06:30)"
        )
    index = pd.DatetimeIndex(parsed).as_unit("ns")  # one unit for every comparison below
    if len(index) > 1:
        order = np.diff(index.asi8) <= 0
        if order.any():
            row = int(np.argmax(order)) + 1
            raise InputError(
                f"{kind} {path} line {_line(row)}: timestamp {index[row]} is not after the "
                f"previous row's {index[row - 1]}; rows must be in increasing time order"
            )
    return index


def read_schedule(path: str | Path, actions: Sequence[str]) -> pd.DataFrame:
    """Read a schedule; returns ``timestamp`` and ``action`` (index into ``actions``)."""
    path = Path(path)
    frame = _read_table(path, "schedule", ("timestamp", "pump"))
    timestamps = _timestamps(frame, path, "schedule")
    lookup = {name.upper(): i for i, name in enumerate(actions)}
    codes = []
    for row, value in enumerate(frame["pump"].astype(str).str.strip()):
        code = lookup.get(value.upper())
        if code is None:
            what = f"unknown pump {value!r}" if value else "no pump given"
            raise InputError(
                f"schedule {path} line {_line(row)}: {what}; expected one of {', '.join(actions)}"
            )
        codes.append(code)
    return pd.DataFrame({"timestamp": timestamps, "action": np.asarray(codes, dtype=np.int64)})


def read_demand(path: str | Path, pump_max_flow_m3h: Sequence[float] = ()) -> pd.DataFrame:
    """Read a demand series; returns ``timestamp`` and ``demand_m3h`` (m³/h).

    Values must be finite and ≥ 0; values beyond ``IMPLAUSIBLE_DEMAND_FACTOR`` times the
    pumps' combined largest flow are refused as a likely units mistake.
    """
    path = Path(path)
    frame = _read_table(path, "demand", ("timestamp", "demand_m3h"))
    timestamps = _timestamps(frame, path, "demand")
    raw = frame["demand_m3h"]
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values) | (values < 0)
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(
            f"demand {path} line {_line(row)}: demand_m3h {raw.iloc[row]!r} is not a finite "
            "number >= 0 (m³/h)"
        )
    ceiling = IMPLAUSIBLE_DEMAND_FACTOR * sum(pump_max_flow_m3h)
    if ceiling > 0 and values.max() > ceiling:
        row = int(np.argmax(values))
        raise InputError(
            f"demand {path} line {_line(row)}: {values[row]:g} m³/h is implausible for this "
            f"network (its pumps deliver at most {sum(pump_max_flow_m3h):.0f} m³/h together); "
            "is the column in m³/h?"
        )
    return pd.DataFrame({"timestamp": timestamps, "demand_m3h": values})


def _check_comparable(series: pd.DatetimeIndex, times: pd.DatetimeIndex, what: str) -> None:
    if (series.tz is None) != (times.tz is None):
        raise InputError(
            f"{what} timestamps {'carry' if series.tz is not None else 'lack'} a time zone "
            f"but the start {'does not' if series.tz is not None else 'does'}; give both or "
            "neither"
        )


def _rows_in_force(
    series: pd.DatetimeIndex, times: pd.DatetimeIndex, what: str
) -> NDArray[np.intp]:
    """For each step start, the index of the series row in force (held until the next)."""
    _check_comparable(series, times, what)
    if times[0] < series[0]:
        raise InputError(
            f"{what} starts at {series[0]}, after the simulation start {times[0]}; add a row "
            f"at or before {times[0]}"
        )
    return np.searchsorted(series.as_unit("ns").asi8, times.as_unit("ns").asi8, side="right") - 1


def schedule_actions(schedule: pd.DataFrame, times: pd.DatetimeIndex) -> NDArray[np.int64]:
    """The action index of every step starting at ``times``."""
    rows = _rows_in_force(pd.DatetimeIndex(schedule["timestamp"]), times, "schedule")
    result: NDArray[np.int64] = schedule["action"].to_numpy(dtype=np.int64)[rows]
    return result


def demand_for_steps(demand: pd.DataFrame, times: pd.DatetimeIndex) -> NDArray[np.float64]:
    """The demand (m³/h) of every step starting at ``times``; the series must cover them.

    The last row holds for the series' usual interval (the median gap between rows), so
    an hourly series ending at 23:00 covers the day; a single row holds for ever.
    """
    series = pd.DatetimeIndex(demand["timestamp"])
    rows = _rows_in_force(series, times, "demand")
    if len(series) > 1:
        interval = pd.Timedelta(int(np.median(np.diff(series.as_unit("ns").asi8))), unit="ns")
        if series[-1] + interval <= times[-1]:
            raise InputError(
                f"demand ends at {series[-1]} (+{interval}), before the last step of the "
                f"simulation at {times[-1]}; give demand for the whole period"
            )
    result: NDArray[np.float64] = demand["demand_m3h"].to_numpy(dtype=float)[rows]
    return result
