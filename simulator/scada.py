"""Real SCADA logs imported into the operation data-set layout (``pumpsched data import``).

A log is a CSV file (comma, semicolon or tab separated; UTF-8, a byte-order mark is
ignored) or a Parquet file with one row per logged instant. Headers are matched
case-insensitively after stripping white space; other columns are ignored. A log of
more than :data:`MAX_COLUMNS` columns is refused before its rows are read.

============== ====== ====================================================================
column         unit   meaning
============== ====== ====================================================================
timestamp      —      ISO 8601 (``2026-06-01T06:30``, ``2026-06-01 06:30:10``,
                      ``2026-06-01T05:30Z``, ``2026-06-01T07:30+02:00``). Naive values are
                      plant standard time; values with an offset are converted to
                      :attr:`ImportConfig.utc_offset_hours` (+01:00, no DST) and made naive.
tank_level_m   m      tank level above the bottom, within the tank's [min, max] level
demand_m3h     m³/h   consumption (outflow of the tank to the city)        ┐ at least
flow_m3h       m³/h   flow of the running pump (0 with NOP)                ┘ one of them
pump           —      the pump running: ``NOP`` (also ``OFF``/``NONE``), ``NP1`` … or the
                      pump names of the network, case-insensitive; an empty cell is a bad
                      row. *Or*, instead of ``pump``, one on/off column per pump named like
                      the pump (``NP1`` … ``NP4``) holding ``1``/``0``, ``true``/``false``
                      or ``on``/``off``.
power_kw       kW     electric power of the running pump (optional)
============== ====== ====================================================================

With a semicolon or tab separator, a decimal comma (``5,23``) is accepted as well.

Validation
    Every data row is checked and every problem names its CSV line (the header is line 1,
    the first data row line 2; a Parquet row is named ``row N``, the first being row 1).
    Blank lines are skipped; line numbers assume one record per line (no quoted field
    spanning lines). A line with more fields than the header makes the file unreadable
    (an error even with repair). A row is bad
    when its timestamp is missing or not ISO 8601; a number is missing, unparsable or not
    finite; its pump is unknown or two pumps are on at once (the plant runs one at a
    time); its level lies outside the tank; a flow, demand or power is negative; a demand
    or flow exceeds ten times the pumps' combined largest flow, or a power ten times the
    largest pump power (a units mistake, as in :mod:`simulator.schedule`); a cell that is
    not finite is one problem (a number), not also a range problem. Of the remaining rows
    the longest subsequence in time order (timestamps non-decreasing, in file order) is
    kept — of several, the one whose rows come first — and every other row is *unordered*
    (named with the rows in order around it), so one mistyped timestamp costs one row,
    not every row after it; this is worked out only when the rows are not in order
    (patience sorting, O(n log n)). Of kept rows with equal timestamps the first stays and
    the others are *duplicated* (both lines named). A hole longer than
    :attr:`ImportConfig.max_gap_minutes` between two consecutive kept rows is a *gap* (both
    lines and its length named) — also where bad rows were dropped. Naive and offset
    timestamps may be mixed; a log spanning more than :data:`MAX_SPAN_DAYS` days is
    refused.

Without repair, any problem raises :class:`~simulator.errors.InputError` listing them
(at most :attr:`ImportConfig.max_listed`, then a count) and nothing is written. With
``repair=True``, bad rows are dropped, the first of duplicated rows is kept, unordered rows
are dropped, and gaps are filled like any other interval (below); the report says how many
rows were dropped and how many minutes lie inside the filled gaps. A gap longer than
:attr:`ImportConfig.max_fill_minutes` (6 h) is never filled: the import fails naming it
(split the log there) and nothing is written. Holes longer than one step and up to
``max_gap_minutes`` are no problem: they are bridged the same way with or without repair,
and the steps inside them are counted apart (:attr:`ImportReport.minutes_bridged`).

Resampling
    The grid runs from the first kept timestamp floored to the step (1 min) to the last
    kept timestamp, every step. A grid point takes the pump state, demand, flow and power
    of the row in force at its instant (each row holds until the next one: as-of; a grid
    point before the first row takes the first row), and the level linearly interpolated
    in time between the rows around it. A 5-minute log thus gets a level ramp and held
    states; a 10-second log is sampled at each minute mark.

Derived columns
    Without ``flow_m3h`` (or ``power_kw``), the running pump's flow (power) is read off a
    table of EPANET operating points (:meth:`HydraulicEngine.operating_point`, no demand)
    every :attr:`ImportConfig.table_step_m` of level, interpolated at the step's level;
    0 with NOP. The top of the table is taken 1 mm below the maximum level, where EPANET
    would close a full tank. Without ``demand_m3h``, the demand is the mass balance
    flow − area·Δlevel/Δt (m³/h, forward difference over the step) clipped at 0 and
    smoothed by a centred mean over :attr:`ImportConfig.demand_smoothing_minutes`; it is
    wrong while the tank overflows. ``energy_kwh`` is power_kw·Δt/3600, and ``split`` comes
    from :func:`simulator.dataset.split_by_year`.
"""

from __future__ import annotations

import bisect
import math
import warnings
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from wntr.network import WaterNetworkModel

from simulator.choices import IMPORT_MAX_FILL_MINUTES, IMPORT_MAX_GAP_MINUTES
from simulator.dataset import SPLITS, Dataset, split_by_year, write_dataset
from simulator.errors import InputError
from simulator.files import file_sha256
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.network import PlantLayout, build_network
from simulator.schedule import IMPLAUSIBLE_DEMAND_FACTOR

__all__ = [
    "MAX_COLUMNS",
    "MAX_SPAN_DAYS",
    "PROBLEM_KINDS",
    "ImportConfig",
    "ImportReport",
    "import_scada",
]

#: The kinds of problem, in the order they are checked, with their singular and plural
#: labels; :attr:`ImportReport.problem_counts` is keyed by these names.
PROBLEM_KINDS: dict[str, tuple[str, str]] = {
    "timestamp": ("unparsable timestamp", "unparsable timestamps"),
    "number": ("missing or unparsable number", "missing or unparsable numbers"),
    "pump": ("unknown pump state", "unknown pump states"),
    "simultaneous": ("row with two pumps at once", "rows with two pumps at once"),
    "level": ("level outside the tank", "levels outside the tank"),
    "negative": ("negative rate", "negative rates"),
    "implausible": ("implausible value", "implausible values"),
    "duplicate": ("duplicated timestamp", "duplicated timestamps"),
    "unordered": ("unordered timestamp", "unordered timestamps"),
    "gap": ("gap", "gaps"),
}
_KIND_ORDER = {kind: i for i, kind in enumerate(PROBLEM_KINDS)}
_RATES = ("demand_m3h", "flow_m3h", "power_kw")
_NOP_ALIASES = ("OFF", "NONE")
_ON = frozenset({"1", "1.0", "true", "on"})
_OFF = frozenset({"0", "0.0", "false", "off"})
_NS = 1_000_000_000
#: The longest span imported (days): a guard against a mistyped year filling decades.
MAX_SPAN_DAYS = 3660
#: The most columns a log may have: a plant log needs a handful, and reading a very wide
#: one costs seconds per thousand columns (100,000 took minutes).
MAX_COLUMNS = 4096


@dataclass(frozen=True)
class ImportConfig:
    """How a SCADA log is imported.

    Parameters
    ----------
    step_seconds
        Step Δt of the data set (s).
    max_gap_minutes
        A hole between two consecutive kept rows longer than this (min) is a gap; shorter
        holes are bridged by the resampling (and counted).
    max_fill_minutes
        The repair never fills a gap longer than this (min): the import fails instead and
        the log is to be split at the gap.
    utc_offset_hours
        Timestamps with an offset are converted to this fixed offset (h; plant standard
        time, no DST) and made naive.
    max_listed
        At most this many problems are listed in an error message (then "… and N more").
    table_step_m
        Level spacing (m) of the table of EPANET operating points for derived flow/power.
    demand_smoothing_minutes
        Width (min) of the centred mean smoothing a derived demand; ≤ 1 min: none.
    """

    step_seconds: int = 60
    max_gap_minutes: float = IMPORT_MAX_GAP_MINUTES
    max_fill_minutes: float = IMPORT_MAX_FILL_MINUTES
    utc_offset_hours: float = 1.0
    max_listed: int = 20
    table_step_m: float = 0.25
    demand_smoothing_minutes: float = 15.0

    def __post_init__(self) -> None:
        if isinstance(self.step_seconds, bool) or not (
            isinstance(self.step_seconds, int) and self.step_seconds > 0
        ):
            raise InputError(f"import step {self.step_seconds!r} s: it must be a positive integer")
        checks = (
            ("max gap", self.max_gap_minutes, "min", 0.0, math.inf, False),
            ("max fill", self.max_fill_minutes, "min", 0.0, math.inf, False),
            ("UTC offset", self.utc_offset_hours, "h", -14.0, 14.0, True),
            ("table step", self.table_step_m, "m", 0.0, math.inf, False),
            ("demand smoothing", self.demand_smoothing_minutes, "min", 0.0, math.inf, True),
        )
        for name, value, unit, low, high, closed in checks:
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and (low <= value if closed else low < value)):
                bound = f"{'>=' if closed else '>'} {low:g}"
                raise InputError(f"import {name} {value!r} {unit}: it must be a number {bound}")
            if value > high:
                raise InputError(f"import {name} {value!r} {unit}: it must be at most {high:g}")
        if isinstance(self.max_listed, bool) or not (
            isinstance(self.max_listed, int) and self.max_listed >= 0
        ):
            raise InputError(f"import max_listed {self.max_listed!r}: it must be an integer >= 0")


@dataclass(frozen=True)
class ImportReport:
    """What :func:`import_scada` read, repaired, derived and wrote.

    Attributes
    ----------
    dataset
        The data set as written (frame, manifest with the output hash, path).
    rows_read
        Data rows of the log (blank lines not counted).
    rows_dropped
        Rows dropped by the repair: bad, duplicated or unordered.
    minutes_interpolated
        Steps filled inside gaps by the repair (min with the default 60 s step).
    problems
        Every problem found, each naming its line(s), in line order.
    derived
        The columns that were not in the log and how they were made.
    problem_counts
        The number of problems of each kind of :data:`PROBLEM_KINDS` found.
    minutes_bridged
        Steps inside holes of up to ``max_gap_minutes`` (longer than one step) between kept
        rows, with or without repair: steps without a row of their own, resampled from
        the rows around them (min with the default 60 s step).
    """

    dataset: Dataset
    rows_read: int
    rows_dropped: int
    minutes_interpolated: int
    problems: tuple[str, ...]
    derived: tuple[str, ...]
    problem_counts: Mapping[str, int] = field(default_factory=dict)
    minutes_bridged: int = 0

    def lines(self) -> list[str]:
        """The human summary the command line prints, one string per line."""
        manifest = self.dataset.manifest
        frame = self.dataset.frame
        config = manifest.get("import_config", {})
        step = int(manifest.get("step_seconds", 60))
        interval = manifest.get("input_median_interval_s")
        every = f"every {_duration(float(interval))} (median)" if interval else "one instant"
        out = [
            f"read {manifest.get('origin')}: {self.rows_read:,} rows, {every} → "
            f"{len(frame):,} steps of {step} s from {frame['timestamp'].iloc[0]} to "
            f"{frame['timestamp'].iloc[-1]}"
        ]
        if self.problems:
            summary = _count_summary(self.problem_counts)
            out.append(f"{_plural(len(self.problems), 'problem')}: {summary}")
            listed = int(config.get("max_listed", 20))
            out.extend(f"  {problem}" for problem in self.problems[:listed])
            if len(self.problems) > listed:
                out.append(f"  … and {len(self.problems) - listed:,} more")
        else:
            out.append("no problems found")
        unit = "minute" if step == 60 else "step"
        if self.minutes_bridged:
            max_gap = float(config.get("max_gap_minutes", 15.0))
            out.append(
                f"bridged {_plural(self.minutes_bridged, unit)} inside holes of up to "
                f"{max_gap:g} min (level interpolated, the rest held)"
            )
        if manifest.get("repair"):
            out.append(
                f"repaired: dropped {_plural(self.rows_dropped, 'row')}, interpolated "
                f"{_plural(self.minutes_interpolated, unit)} inside gaps"
            )
        out.extend(f"derived {what}" for what in self.derived)
        counts = manifest.get("rows_per_split", {})
        per_split = ", ".join(f"{name} {int(counts.get(name, 0)):,}" for name in SPLITS)
        out.append(
            f"wrote {self.dataset.path}: {per_split} rows (sha256 {self.dataset.sha256[:12]}…)"
        )
        return out

    def as_dict(self) -> dict[str, object]:
        """Plain data for JSON (``--json``)."""
        manifest = self.dataset.manifest
        return {
            "path": str(self.dataset.path),
            "origin": manifest.get("origin"),
            "origin_sha256": manifest.get("origin_sha256"),
            "repair": manifest.get("repair"),
            "rows_read": self.rows_read,
            "rows_dropped": self.rows_dropped,
            "minutes_interpolated": self.minutes_interpolated,
            "minutes_bridged": self.minutes_bridged,
            "rows": len(self.dataset.frame),
            "rows_per_split": manifest.get("rows_per_split"),
            "first_timestamp": manifest.get("first_timestamp"),
            "last_timestamp": manifest.get("last_timestamp"),
            "sha256": self.dataset.sha256,
            "derived": list(self.derived),
            "problem_counts": dict(self.problem_counts),
            "problems": list(self.problems),
        }


def _plural(n: int, word: str) -> str:
    return f"{n:,} {word}{'' if n == 1 else 's'}"


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:g} s"
    if seconds < 3600:
        return f"{seconds / 60:g} min"
    return f"{seconds / 3600:g} h"


def _count_summary(counts: Mapping[str, int]) -> str:
    parts = []
    for kind, (one, many) in PROBLEM_KINDS.items():
        n = counts.get(kind, 0)
        if n:
            parts.append(f"{n:,} {one if n == 1 else many}")
    return ", ".join(parts)


# --------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class _Table:
    """A log as read: columns by lower-case header, and the line of each row."""

    frame: pd.DataFrame
    lines: NDArray[np.int64]
    unit: str  # "line" (CSV) or "row" (Parquet)
    decimal_comma: bool


def _separator(path: Path) -> str:
    """The header's separator; :class:`InputError` for more than :data:`MAX_COLUMNS` fields."""
    with path.open(encoding="utf-8-sig", errors="replace") as handle:
        header = handle.readline()
    counts = {sep: header.count(sep) for sep in (",", ";", "\t")}
    best = max(counts, key=lambda sep: counts[sep])
    _check_width(path, counts[best] + 1)
    return best if counts[best] else ","


def _check_width(path: Path, columns: int) -> None:
    if columns > MAX_COLUMNS:
        raise InputError(
            f"SCADA log {path}: {columns:,} columns in the header, at most {MAX_COLUMNS:,} "
            "are read; keep the columns of the plant (timestamp, tank_level_m, pump, …)"
        )


def _read_table(path: Path) -> _Table:
    if not path.is_file():
        raise InputError(f"SCADA log {path}: no such file")
    parquet = path.suffix.lower() == ".parquet"
    sep = ","
    try:
        if parquet:
            import pyarrow.parquet as pq

            _check_width(path, len(pq.read_schema(path).names))
            frame = pd.read_parquet(path)
            if any(name is not None for name in frame.index.names):
                frame = frame.reset_index()  # a named index (timestamp, say) is a column
        else:
            sep = _separator(path)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", pd.errors.ParserWarning)
                # index_col=False: extra fields are an error, never a silent index.
                frame = pd.read_csv(
                    path,
                    sep=sep,
                    dtype=str,
                    na_filter=False,
                    skipinitialspace=True,
                    skip_blank_lines=False,
                    encoding="utf-8-sig",
                    index_col=False,
                )
            if any(issubclass(w.category, pd.errors.ParserWarning) for w in caught):
                # pandas drops the extra fields of the first data row with only a warning.
                raise InputError(
                    f"SCADA log {path} line 2: more fields than the header's {len(frame.columns)}"
                )
    except InputError:
        raise
    except Exception as exc:  # pandas/pyarrow raise many kinds for a broken file
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"SCADA log {path}: cannot be read ({detail})") from exc
    frame.columns = [str(c).strip().lower() for c in frame.columns]
    seen = Counter(frame.columns)
    repeated = sorted(name for name, times in seen.items() if times > 1)
    if repeated:
        raise InputError(f"SCADA log {path}: column(s) {', '.join(repeated)} appear twice")
    lines = np.arange(len(frame), dtype=np.int64) + (1 if parquet else 2)
    if not parquet and len(frame.columns):
        # Blank lines (kept by skip_blank_lines=False so that rows keep their line numbers).
        blank = (frame == "").all(axis=1).to_numpy(dtype=bool)
        if blank.any():
            frame = frame.loc[~blank].reset_index(drop=True)
            lines = lines[~blank]
    if frame.empty:
        raise InputError(f"SCADA log {path} is empty: it needs at least one row under the header")
    return _Table(frame, lines, "row" if parquet else "line", sep != ",")


@dataclass(frozen=True)
class _Columns:
    """Which columns of the log hold what (lower-case header names)."""

    rates: tuple[str, ...]  # of _RATES, those present
    pump: str | None  # the ``pump`` column, or
    flags: tuple[str, ...]  # one on/off column per pump, in pump order


def _expected_header(layout: PlantLayout) -> str:
    return (
        "timestamp,tank_level_m,demand_m3h and/or flow_m3h,pump (or one on/off column per "
        f"pump: {','.join(layout.pump_names)}), optionally power_kw"
    )


def _resolve_columns(table: _Table, layout: PlantLayout, path: Path) -> _Columns:
    present = set(table.frame.columns)
    missing = [c for c in ("timestamp", "tank_level_m") if c not in present]
    if not {"demand_m3h", "flow_m3h"} & present:
        missing.append("demand_m3h or flow_m3h")
    flags = tuple(name.lower() for name in layout.pump_names)
    have_flags = [f for f in flags if f in present]
    if "pump" in present and have_flags:
        raise InputError(
            f"SCADA log {path}: both a pump column and on/off columns "
            f"({', '.join(have_flags)}); give one of the two"
        )
    if "pump" not in present:
        if not have_flags:
            missing.append(f"pump (or {', '.join(layout.pump_names)})")
        elif len(have_flags) < len(flags):
            lacking = [p for p, f in zip(layout.pump_names, flags, strict=True) if f not in present]
            missing.append(f"{', '.join(lacking)} (an on/off column for every pump)")
    if missing:
        found = ", ".join(table.frame.columns) or "nothing"
        raise InputError(
            f"SCADA log {path}: missing column(s) {'; '.join(missing)}; expected a header "
            f"{_expected_header(layout)} (found {found})"
        )
    return _Columns(
        rates=tuple(c for c in _RATES if c in present),
        pump="pump" if "pump" in present else None,
        flags=() if "pump" in present else flags,
    )


# --------------------------------------------------------------------------- parsing
class _Problems:
    """Problems found, each with its line for sorting and its kind for counting."""

    def __init__(self, unit: str, lines: NDArray[np.int64]) -> None:
        self.unit = unit
        self.lines = lines
        self.items: list[tuple[int, int, str]] = []
        self.counts: Counter[str] = Counter()

    def rows(self, kind: str, mask: NDArray[np.bool_], text: Callable[[int], str]) -> None:
        """One problem per row ``i`` where ``mask``: "line N: " + ``text(i)``."""
        order = _KIND_ORDER[kind]
        for i in np.flatnonzero(mask).tolist():
            line = int(self.lines[i])
            self.items.append((line, order, f"{self.unit} {line}: {text(i)}"))
        count = int(np.count_nonzero(mask))
        if count:
            self.counts[kind] += count

    def pair(self, kind: str, first: int, second: int, text: str) -> None:
        """A problem between rows ``first`` and ``second``: "lines N and M: " + ``text``."""
        a, b = int(self.lines[first]), int(self.lines[second])
        self.items.append((b, _KIND_ORDER[kind], f"{self.unit}s {a} and {b}: {text}"))
        self.counts[kind] += 1

    def sorted(self) -> tuple[str, ...]:
        return tuple(message for _, _, message in sorted(self.items, key=lambda p: p[:2]))


def _timestamps(series: pd.Series, offset_ns: int) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Plant-time nanoseconds since the epoch of every cell, and which cells are bad."""
    dtype = series.dtype
    if isinstance(dtype, pd.DatetimeTZDtype):
        parsed = pd.DatetimeIndex(series)
        aware = np.ones(len(series), dtype=bool)
    elif pd.api.types.is_datetime64_dtype(dtype):
        parsed = pd.DatetimeIndex(series)
        aware = np.zeros(len(series), dtype=bool)
    else:
        text = series.astype(str).str.strip()
        # Naive cells parse as UTC wall time, offset cells are converted to UTC.
        parsed = pd.DatetimeIndex(pd.to_datetime(text, format="ISO8601", errors="coerce", utc=True))
        # An offset or Z follows the date (10 characters in extended ISO 8601).
        aware = text.str[10:].str.contains(r"[-+Zz]", regex=True, na=False).to_numpy(dtype=bool)
    micro = parsed.as_unit("us").asi8
    bad = np.asarray(parsed.isna(), dtype=bool) | (np.abs(micro) > 9_000_000_000_000_000)
    ns = np.where(bad, 0, micro) * 1000 + np.where(aware & ~bad, offset_ns, 0)
    return ns.astype(np.int64), bad


def _numbers(series: pd.Series, decimal_comma: bool) -> NDArray[np.float64]:
    """The cells as floats; NaN where missing or unparsable."""
    if pd.api.types.is_numeric_dtype(series.dtype) and not pd.api.types.is_bool_dtype(series.dtype):
        numeric: NDArray[np.float64] = series.to_numpy(dtype=float, na_value=np.nan)
        return numeric
    text = series.astype(str)
    if decimal_comma:
        text = text.str.replace(",", ".", regex=False)
    try:
        values = text.astype("float64")
    except (ValueError, TypeError):  # some cell is not a number: parse cell by cell
        values = pd.Series(pd.to_numeric(text.str.strip(), errors="coerce"), dtype="float64")
    result = np.asarray(values, dtype=np.float64)
    return result


def _is_blank(value: object) -> bool:
    """A missing or white-space cell."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return True
    return not str(value).strip()


def _pump_actions(
    series: pd.Series, actions: tuple[str, ...]
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The action index of every cell of a ``pump`` column; ``-1`` and bad where unknown."""
    lookup = {name.upper(): i for i, name in enumerate(actions)}
    for alias in _NOP_ALIASES:
        lookup.setdefault(alias, 0)
    codes, uniques = pd.factorize(series, use_na_sentinel=True)
    mapped = np.array(
        [-1 if _is_blank(u) else lookup.get(str(u).strip().upper(), -1) for u in uniques] + [-1],
        dtype=np.int64,
    )
    action: NDArray[np.int64] = mapped[codes]  # code -1 (missing) takes the trailing -1
    return action, action < 0


def _on_off(series: pd.Series) -> NDArray[np.int8]:
    """1 (on), 0 (off) or -1 (neither) for every cell of an on/off column."""

    def state(value: object) -> int:
        if isinstance(value, bool | np.bool_):
            return int(value)
        if isinstance(value, int | float | np.integer | np.floating):
            return 1 if value == 1 else 0 if value == 0 else -1
        key = str(value).strip().lower()
        return 1 if key in _ON else 0 if key in _OFF else -1

    codes, uniques = pd.factorize(series, use_na_sentinel=True)
    mapped = np.array([state(u) for u in uniques] + [-1], dtype=np.int8)
    result: NDArray[np.int8] = mapped[codes]
    return result


@dataclass(frozen=True)
class _OperatingTable:
    """Flow (m³/h) and power (kW) of each action on a grid of tank levels (m)."""

    levels_m: NDArray[np.float64]
    flow_m3h: NDArray[np.float64]  # (actions, levels); row 0 (NOP) is zero
    power_kw: NDArray[np.float64]

    @classmethod
    def build(
        cls, network: WaterNetworkModel, layout: PlantLayout, step_m: float
    ) -> _OperatingTable:
        low, high = layout.tank_min_level_m, layout.tank_max_level_m
        n = max(2, math.ceil((high - low) / step_m - 1e-9) + 1)
        # EPANET closes the inlet of a full tank: the top point sits just below the maximum.
        levels = np.minimum(np.linspace(low, high, n), high - EngineConfig().full_tolerance_m)
        flow = np.zeros((len(layout.actions), n))
        power = np.zeros((len(layout.actions), n))
        with HydraulicEngine(network) as engine:
            for action in range(1, len(layout.actions)):
                for j, level in enumerate(levels.tolist()):
                    flow[action, j], power[action, j] = engine.operating_point(level, action)
        return cls(levels, flow, power)

    @staticmethod
    def at(
        table: NDArray[np.float64],
        levels_m: NDArray[np.float64],
        action: NDArray[np.int64],
        level_m: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The value of ``table`` for each (action, level), linear in the level."""
        out = np.zeros(len(action))
        for a in range(1, table.shape[0]):
            on = action == a
            if on.any():
                out[on] = np.interp(level_m[on], levels_m, table[a])
        return out


class _Gap(NamedTuple):
    """A hole longer than ``max_gap_minutes`` between two consecutive kept rows."""

    start_ns: int
    end_ns: int
    where: str  # "lines N and M: gap of … min (start → end)"

    @property
    def minutes(self) -> float:
        return (self.end_ns - self.start_ns) / 60 / _NS


@dataclass(frozen=True)
class _Log:
    """The kept rows of a log, ordered, and what was found on the way."""

    time_ns: NDArray[np.int64]
    level_m: NDArray[np.float64]
    rates: dict[str, NDArray[np.float64]]
    action: NDArray[np.int64]
    rows_read: int
    gaps: tuple[_Gap, ...]
    problems: tuple[str, ...]
    counts: dict[str, int]


def _fmt_time(ns: int) -> str:
    return str(pd.Timestamp(ns))


def _cell_text(cells: pd.Series, empty: str, bad: str) -> Callable[[int], str]:
    """The message of cell ``i``: ``empty`` if it is blank, else ``bad`` with its repr.

    The cells are copied out of the frame once, at the first message.
    """
    raw: list[NDArray[np.object_]] = []

    def text(i: int) -> str:
        if not raw:
            raw.append(cells.to_numpy(dtype=object))
        value = raw[0][i]
        return empty if _is_blank(value) else bad.format(value=repr(value))

    return text


def _value_text(values: NDArray[np.float64], template: str) -> Callable[[int], str]:
    """The message of value ``i``: ``template`` with the number."""

    def text(i: int) -> str:
        return template.format(value=float(values[i]))

    return text


def _check_timestamps(
    frame: pd.DataFrame, problems: _Problems, offset_ns: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    time_ns, bad = _timestamps(frame["timestamp"], offset_ns)
    problems.rows(
        "timestamp",
        bad,
        _cell_text(
            frame["timestamp"],
            "no timestamp",
            "cannot parse timestamp {value} (expected ISO 8601, e.g. 2026-06-01T06:30)",
        ),
    )
    return time_ns, bad


def _check_numbers(
    frame: pd.DataFrame, names: tuple[str, ...], problems: _Problems, decimal_comma: bool
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.bool_]]:
    numbers: dict[str, NDArray[np.float64]] = {}
    bad = np.zeros(len(frame), dtype=bool)
    for column in names:
        values = _numbers(frame[column], decimal_comma)
        missing = ~np.isfinite(values)
        problems.rows(
            "number",
            missing,
            _cell_text(
                frame[column],
                f"{column} is empty",
                f"{column} {{value}} is not a finite number",
            ),
        )
        bad |= missing
        numbers[column] = values
    return numbers, bad


def _check_pumps(
    frame: pd.DataFrame, columns: _Columns, layout: PlantLayout, problems: _Problems
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    if columns.pump is not None:
        action, bad = _pump_actions(frame[columns.pump], layout.actions)
        expected = ", ".join(layout.actions)
        problems.rows(
            "pump",
            bad,
            _cell_text(
                frame[columns.pump],
                f"no pump given; expected one of {expected}",
                f"unknown pump {{value}}; expected one of {expected}",
            ),
        )
        return action, bad
    states = np.column_stack([_on_off(frame[c]) for c in columns.flags])
    for k, (name, flag) in enumerate(zip(layout.pump_names, columns.flags, strict=True)):
        problems.rows(
            "pump",
            states[:, k] < 0,
            _cell_text(
                frame[flag],
                f"{name} state is empty",
                f"{name} state {{value}} is not on/off (1/0, true/false, on/off)",
            ),
        )
    unknown = (states < 0).any(axis=1)
    on = states == 1
    n_on = on.sum(axis=1)
    several = ~unknown & (n_on > 1)
    names = np.asarray(layout.pump_names, dtype=object)
    problems.rows(
        "simultaneous",
        several,
        lambda i: (
            f"{'two' if n_on[i] == 2 else int(n_on[i])} pumps at once "
            f"({', '.join(names[on[i]])}); the plant runs one pump at a time"
        ),
    )
    action = np.where(n_on == 1, np.argmax(on, axis=1) + 1, 0).astype(np.int64)
    return action, unknown | several


def _check_ranges(
    numbers: dict[str, NDArray[np.float64]],
    layout: PlantLayout,
    max_power_kw: float,
    problems: _Problems,
) -> NDArray[np.bool_]:
    """Levels within the tank; rates ≥ 0 and not beyond what the plant can do."""
    level = numbers["tank_level_m"]
    low, high = layout.tank_min_level_m, layout.tank_max_level_m
    # A value that is not finite is already a "number" problem: one problem per cell.
    with np.errstate(invalid="ignore"):
        bad = np.isfinite(level) & ((level < low) | (level > high))
    problems.rows(
        "level",
        bad,
        _value_text(
            level, f"tank_level_m {{value:g}} m is outside the tank's [{low:g}, {high:g}] m"
        ),
    )
    capacity = sum(layout.pump_max_flow_m3h)
    flows = (
        IMPLAUSIBLE_DEMAND_FACTOR * capacity,
        "m³/h",
        f"its pumps deliver at most {capacity:,.0f} m³/h together); is the column in m³/h?",
    )
    ceilings = {
        "demand_m3h": flows,
        "flow_m3h": flows,
        "power_kw": (
            IMPLAUSIBLE_DEMAND_FACTOR * max_power_kw,
            "kW",
            f"its pumps draw at most {max_power_kw:,.0f} kW); is the column in kW?",
        ),
    }
    for column, (ceiling, unit, why) in ceilings.items():
        if column not in numbers:
            continue
        values = numbers[column]
        finite = np.isfinite(values)
        with np.errstate(invalid="ignore"):
            negative = finite & (values < 0)
            implausible = finite & (values > ceiling) if ceiling > 0 else np.zeros_like(finite)
        problems.rows(
            "negative", negative, _value_text(values, f"{column} {{value:g}} {unit} is negative")
        )
        problems.rows(
            "implausible",
            implausible,
            _value_text(
                values, f"{column} {{value:,.6g}} {unit} is implausible for this network ({why}"
            ),
        )
        bad |= negative | implausible
    return bad


def _longest_ordered(values: list[int]) -> list[int]:
    """Positions of a longest non-decreasing subsequence of ``values``, earliest on ties.

    Patience sorting from the back gives the length of the longest such subsequence
    starting at each position (O(n log n)); a forward pass then takes, at each length, the
    first position that continues the subsequence: of all the longest ones, the one whose
    positions come first (a row that breaks the order is dropped, not the one before it).
    """
    tails: list[int] = []  # tails[k]: the largest start of a subsequence of k + 1 (negated)
    after = [0] * len(values)
    for i in range(len(values) - 1, -1, -1):
        x = -values[i]
        k = bisect.bisect_right(tails, x)
        if k == len(tails):
            tails.append(x)
        else:
            tails[k] = x
        after[i] = k + 1
    chosen: list[int] = []
    need, last = len(tails), None
    for i, value in enumerate(values):
        if after[i] == need and (last is None or value >= last):
            chosen.append(i)
            need, last = need - 1, value
            if not need:
                break
    return chosen


def _in_order(t: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which of the times ``t`` form the longest non-decreasing subsequence (earliest first).

    A time ≥ every earlier one and ≤ every later one belongs to every longest such
    subsequence; those times cut the others into runs solved apart, so the work in Python
    is proportional to the rows out of order and to the runs they disturb.
    """
    n = len(t)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    fits = np.ones(n, dtype=bool)
    fits[1:] &= t[1:] >= np.maximum.accumulate(t)[:-1]
    fits[:-1] &= t[:-1] <= np.minimum.accumulate(t[::-1])[::-1][1:]
    edges = np.flatnonzero(np.diff(np.concatenate(([0], (~fits).view(np.int8), [0]))))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        run = t[a:b]
        inside = np.ones(b - a, dtype=bool)
        if a > 0:
            inside &= run >= t[a - 1]
        if b < n:
            inside &= run <= t[b]
        candidates = np.flatnonzero(inside)
        keep[a:b] = False
        keep[a + candidates[_longest_ordered(run[candidates].tolist())]] = True
    return keep


def _check_order(
    time_ns: NDArray[np.int64], bad: NDArray[np.bool_], problems: _Problems
) -> NDArray[np.int64]:
    """The rows to keep: the longest time-ordered subsequence of the good rows, deduplicated.

    When the good rows are not in time order, the longest non-decreasing subsequence of
    their timestamps stays (of several, the one whose rows come first) and every other row
    is *unordered*, reported with the rows in order around it: one mistyped timestamp
    costs one row, not every row after it. Of rows with equal timestamps the first is kept
    and the others are *duplicates*, reported naming it.
    """
    valid = np.flatnonzero(~bad)
    if len(valid) < 2:
        return valid
    t = time_ns[valid]
    ordered_already = bool((np.diff(t) >= 0).all())  # the common case: no sorting work
    in_order = np.ones(len(t), dtype=bool) if ordered_already else _in_order(t)
    ordered = valid[in_order]  # row indices, non-decreasing in time
    ot = time_ns[ordered]
    repeat = np.concatenate(([False], ot[1:] == ot[:-1]))
    first = ordered[np.maximum.accumulate(np.where(repeat, 0, np.arange(len(ordered))))]
    unit, lines = problems.unit, problems.lines
    earlier = np.zeros(len(bad), dtype=np.int64)  # the first row of a duplicated time
    earlier[ordered] = first
    duplicate = np.zeros(len(bad), dtype=bool)
    duplicate[ordered[repeat]] = True
    problems.rows(
        "duplicate",
        duplicate,
        lambda i: f"timestamp {_fmt_time(int(time_ns[i]))} duplicates {unit} {lines[earlier[i]]}",
    )
    unordered = np.zeros(len(bad), dtype=bool)
    unordered[valid[~in_order]] = True

    def around(i: int) -> str:
        j = int(np.searchsorted(ordered, i))
        near = [int(ordered[k]) for k in (j - 1, j) if 0 <= k < len(ordered)]
        # A row out of place lies before or after both rows in order around it.
        side = "earlier" if time_ns[i] < time_ns[near[0]] else "later"
        named = ", ".join(f"{unit} {lines[k]} at {_fmt_time(int(time_ns[k]))}" for k in near)
        return (
            f"timestamp {_fmt_time(int(time_ns[i]))} is out of place, {side} than the rows in "
            f"order around it ({named}); rows must be in time order"
        )

    problems.rows("unordered", unordered, around)
    kept: NDArray[np.int64] = ordered[~repeat]
    return kept


def _check_gaps(
    time_ns: NDArray[np.int64], kept: NDArray[np.int64], config: ImportConfig, problems: _Problems
) -> tuple[_Gap, ...]:
    """Holes longer than ``max_gap_minutes`` between kept rows."""
    kt = time_ns[kept]
    gaps = []
    max_gap, max_fill = config.max_gap_minutes, config.max_fill_minutes
    unit, lines = problems.unit, problems.lines
    for j in np.flatnonzero(np.diff(kt) > max_gap * 60 * _NS).tolist():
        a, b = int(kt[j]), int(kt[j + 1])
        length = f"gap of {(b - a) / 60 / _NS:,.6g} min ({_fmt_time(a)} → {_fmt_time(b)})"
        gap = _Gap(a, b, f"{unit}s {lines[kept[j]]} and {lines[kept[j + 1]]}: {length}")
        too_long = (
            f"; too long for --repair ({max_fill:g} min at most): split the log"
            if gap.minutes > max_fill
            else ""
        )
        problems.pair(
            "gap",
            int(kept[j]),
            int(kept[j + 1]),
            f"{length}, longer than {max_gap:g} min{too_long}",
        )
        gaps.append(gap)
    return tuple(gaps)


def _check_rows(
    table: _Table,
    columns: _Columns,
    layout: PlantLayout,
    operating: _OperatingTable,
    config: ImportConfig,
) -> _Log:
    """Parse and check every row; returns the rows that pass, ordered, and the problems."""
    frame = table.frame
    problems = _Problems(table.unit, table.lines)
    offset_ns = round(config.utc_offset_hours * 3600 * _NS)
    time_ns, bad = _check_timestamps(frame, problems, offset_ns)
    numbers, bad_number = _check_numbers(
        frame, ("tank_level_m", *columns.rates), problems, table.decimal_comma
    )
    action, bad_pump = _check_pumps(frame, columns, layout, problems)
    bad_range = _check_ranges(numbers, layout, float(operating.power_kw.max()), problems)
    kept = _check_order(time_ns, bad | bad_number | bad_pump | bad_range, problems)
    gaps = _check_gaps(time_ns, kept, config, problems)
    return _Log(
        time_ns=time_ns[kept],
        level_m=numbers["tank_level_m"][kept],
        rates={c: numbers[c][kept] for c in columns.rates},
        action=action[kept],
        rows_read=len(frame),
        gaps=gaps,
        problems=problems.sorted(),
        counts=dict(problems.counts),
    )


def _problem_message(path: Path, log: _Log, config: ImportConfig) -> str:
    shown = list(log.problems[: config.max_listed])
    rest = len(log.problems) - len(shown)
    if rest:
        shown.append(f"… and {rest:,} more")
    return (
        f"SCADA log {path}: {_plural(len(log.problems), 'problem')} "
        f"({_count_summary(log.counts)}): {'; '.join(shown)}; nothing written (--repair drops "
        "the bad rows and fills the gaps)"
    )


def _too_long_message(path: Path, gaps: list[_Gap], config: ImportConfig) -> str:
    limit = f"longer than the {config.max_fill_minutes:g} min that --repair fills"
    if len(gaps) == 1:
        found = f"{gaps[0].where}, {limit} (ImportConfig.max_fill_minutes)"
        where = "the gap"
    else:
        shown = [gap.where for gap in gaps[: max(config.max_listed, 1)]]
        if len(gaps) > len(shown):
            shown.append(f"… and {len(gaps) - len(shown):,} more")
        found = f"{len(gaps):,} gaps {limit} (ImportConfig.max_fill_minutes): {'; '.join(shown)}"
        where = "each of these gaps"
    return (
        f"SCADA log {path}: {found}; split the log at {where} and import the parts "
        "separately; nothing written"
    )


# --------------------------------------------------------------------------- resampling
def _steps_inside(
    grid: NDArray[np.int64], starts: NDArray[np.int64], ends: NDArray[np.int64]
) -> int:
    """The number of grid points strictly between each start and its end, summed."""
    inside = np.searchsorted(grid, ends, side="left") - np.searchsorted(grid, starts, side="right")
    return int(inside.sum())


def _grid(log: _Log, step_ns: int, path: Path) -> NDArray[np.int64]:
    first = int(log.time_ns[0])
    start = first - first % step_ns
    span = int(log.time_ns[-1]) - start
    if span > MAX_SPAN_DAYS * 86_400 * _NS:
        raise InputError(
            f"SCADA log {path}: spans {span / 86_400 / _NS:,.0f} days "
            f"({_fmt_time(first)} → {_fmt_time(int(log.time_ns[-1]))}), more than the "
            f"{MAX_SPAN_DAYS} days imported at once; check the timestamps or split the log"
        )
    # Integer arithmetic: np.arange(start, stop, step) counts in floating point.
    count = span // step_ns + 1
    grid: NDArray[np.int64] = start + step_ns * np.arange(count, dtype=np.int64)
    return grid


def _mass_balance_demand(
    flow_m3h: NDArray[np.float64],
    level_m: NDArray[np.float64],
    area_m2: float,
    step_seconds: int,
    window_steps: int,
) -> NDArray[np.float64]:
    """Demand (m³/h) = flow − area·Δlevel/Δt over each step, clipped at 0, centred mean."""
    rise = np.diff(level_m, append=level_m[-1])
    if len(level_m) > 1:
        rise[-1] = rise[-2]  # the last step has no end level: take the one before
    demand = np.clip(flow_m3h - area_m2 * rise * 3600.0 / step_seconds, 0.0, None)
    if window_steps > 1:
        smoothed = pd.Series(demand).rolling(window_steps, center=True, min_periods=1).mean()
        demand = smoothed.to_numpy(dtype=float)
    return demand


def _to_plant_time(moment: pd.Timestamp, offset_hours: float) -> pd.Timestamp:
    if moment.tzinfo is None:
        return moment
    return (moment.tz_convert("UTC") + pd.Timedelta(hours=offset_hours)).tz_localize(None)


def import_scada(
    source: str | Path,
    out_dir: str | Path,
    *,
    repair: bool = False,
    overwrite: bool = False,
    network: WaterNetworkModel | None = None,
    config: ImportConfig | None = None,
    split_start: pd.Timestamp | None = None,
) -> ImportReport:
    """Import the SCADA log ``source`` into a data set at ``out_dir``.

    Parameters
    ----------
    source
        CSV or Parquet log (columns in the module documentation).
    out_dir
        Directory of the data set; an existing set is replaced only with ``overwrite``.
    repair
        Drop bad, duplicated and unordered rows and fill gaps instead of failing.
    overwrite
        Replace an existing data set in ``out_dir``.
    network
        The network whose tank and pumps the log describes; default the reference.
    config
        Step, gap limit, time zone … (:class:`ImportConfig`).
    split_start
        Start of year 1 (train) for the splits; default the first day of the log.

    Returns
    -------
    ImportReport
        The data set written, the counts of the repair and every problem found.

    Raises
    ------
    InputError
        An unreadable file, a missing column, or — without ``repair`` — any problem;
        nothing is written then.
    """
    config = config or ImportConfig()
    path = Path(source)
    wn = network if network is not None else build_network()
    layout = PlantLayout.from_network(wn)
    table = _read_table(path)
    columns = _resolve_columns(table, layout, path)
    operating = _OperatingTable.build(wn, layout, config.table_step_m)
    log = _check_rows(table, columns, layout, operating, config)
    if log.problems and not repair:
        raise InputError(_problem_message(path, log, config))
    if len(log.time_ns) == 0:
        raise InputError(
            f"SCADA log {path}: no valid row left after dropping {log.rows_read:,} bad rows "
            f"(first problem: {log.problems[0] if log.problems else 'none'})"
        )
    too_long = [gap for gap in log.gaps if gap.minutes > config.max_fill_minutes]
    if too_long:
        raise InputError(_too_long_message(path, too_long, config))

    step = config.step_seconds
    grid = _grid(log, step * _NS, path)
    held = np.maximum(np.searchsorted(log.time_ns, grid, side="right") - 1, 0)
    offset = log.time_ns - log.time_ns[0]
    level = np.interp((grid - log.time_ns[0]) / _NS, offset / _NS, log.level_m)
    action = log.action[held]
    rates = {c: v[held] for c, v in log.rates.items()}
    interpolated = _steps_inside(
        grid,
        np.array([gap.start_ns for gap in log.gaps], dtype=np.int64),
        np.array([gap.end_ns for gap in log.gaps], dtype=np.int64),
    )
    hole = np.diff(log.time_ns)
    short = (hole > step * _NS) & ~(hole > config.max_gap_minutes * 60 * _NS)
    bridged = _steps_inside(grid, log.time_ns[:-1][short], log.time_ns[1:][short])

    derived: list[str] = []
    source_note = (
        "from EPANET operating points of the running pump at the logged level (0 with NOP)"
    )
    if "flow_m3h" not in rates:
        rates["flow_m3h"] = _OperatingTable.at(
            operating.flow_m3h, operating.levels_m, action, level
        )
        derived.append(f"flow_m3h {source_note}")
    if "power_kw" not in rates:
        rates["power_kw"] = _OperatingTable.at(
            operating.power_kw, operating.levels_m, action, level
        )
        derived.append(f"power_kw {source_note}")
    if "demand_m3h" not in rates:
        window = max(1, round(config.demand_smoothing_minutes * 60 / step))
        rates["demand_m3h"] = _mass_balance_demand(
            rates["flow_m3h"], level, layout.tank_area_m2, step, window
        )
        smoothing = f"centred mean over {window * step / 60:g} min" if window > 1 else "unsmoothed"
        derived.append(
            "demand_m3h from the tank's mass balance (flow − area·Δlevel/Δt), clipped at 0, "
            + smoothing
        )
    derived.append(f"energy_kwh = power_kw · {step} s / 3600")

    times = pd.DatetimeIndex(grid.view("datetime64[ns]"))
    start = (
        times[0].floor("D")
        if split_start is None
        else _to_plant_time(pd.Timestamp(split_start), config.utc_offset_hours)
    )
    frame = pd.DataFrame(
        {
            "timestamp": times,
            "tank_level_m": level,
            "demand_m3h": rates["demand_m3h"],
            "flow_m3h": rates["flow_m3h"],
            "pump": np.asarray(layout.actions, dtype=object)[action],
            "power_kw": rates["power_kw"],
            "energy_kwh": rates["power_kw"] * step / 3600.0,
            "split": split_by_year(times, start),
        }
    )
    rows_dropped = log.rows_read - len(log.time_ns)
    intervals = np.diff(log.time_ns)
    manifest: dict[str, object] = {
        "source": "imported",
        "origin": path.name,
        "origin_sha256": file_sha256(path),
        "repair": repair,
        "rows_read": log.rows_read,
        "rows_dropped": rows_dropped,
        "minutes_interpolated": interpolated,
        "minutes_bridged": bridged,
        "derived": derived,
        "problem_counts": log.counts,
        "input_median_interval_s": float(np.median(intervals)) / _NS if len(intervals) else None,
        "split_start": start.isoformat(),
        "import_config": asdict(config),
    }
    dataset = write_dataset(
        out_dir,
        frame,
        manifest,
        actions=layout.actions,
        max_level_m=layout.tank_max_level_m,
        step_seconds=step,
        overwrite=overwrite,
    )
    return ImportReport(
        dataset=dataset,
        rows_read=log.rows_read,
        rows_dropped=rows_dropped,
        minutes_interpolated=interpolated,
        problems=log.problems,
        derived=tuple(derived),
        problem_counts=log.counts,
        minutes_bridged=bridged,
    )
