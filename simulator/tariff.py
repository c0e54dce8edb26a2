"""Electricity tariffs: what one kWh drawn by the pumps costs at each moment.

One configuration concept, :class:`Tariff`, of three kinds (:data:`TARIFF_KINDS`):

* ``flat`` — one price (€/kWh) at every hour;
* ``tou`` — time of use: a price (€/kWh) per hour of day, either the same every day (24
  values) or per weekday and hour (7 × 24 values, Monday first). The documented default,
  :meth:`Tariff.default_time_of_use`, is a German two-rate tariff: the peak rate (HT,
  0.32 €/kWh) Monday–Friday 06:00–22:00, the off-peak rate (NT, 0.20 €/kWh) at every other
  hour (nights and the whole weekend); its figures live once, in
  :class:`TimeOfUseDefaults`;
* ``series`` — an hourly price series as a day-ahead market publishes it, in €/MWh, on
  naive timestamps (the plant runs on local standard time, without daylight saving). It
  is converted to €/kWh (÷ 1000) wherever a price is looked up; a time outside the series
  is an error, never an extrapolation.

The price in force at a timestamp is that of the clock hour containing it (10:37 pays the
10:00–11:00 price). Prices are checked when a tariff is made: flat and time-of-use prices
must be finite, ≥ 0 and at most :data:`MAX_EUR_KWH` (10 €/kWh — a larger figure is almost
always €/MWh given where €/kWh was meant); series prices must be finite and within the
harmonised limits of the European day-ahead market, :data:`SERIES_MIN_EUR_MWH` …
:data:`SERIES_MAX_EUR_MWH` (−500 … 4000 €/MWh; negative prices do occur).

Price-series CSV (:meth:`Tariff.read_csv`)::

    timestamp,price_eur_mwh
    2024-01-01T00:00,78.5
    2024-01-01T01:00,-3.2
    ...

exactly these two columns, one row per hour, ISO timestamps (``2024-01-01T00:00`` or
``2024-01-01 00:00``, seconds allowed, no UTC offset), strictly increasing without gaps.
Every error names the file and the line (1-based, the header is line 1) of the first bad
row; blank lines at the end are ignored.

Spec strings (:func:`parse_tariff`, the command line's ``--tariff`` and the API):

* ``flat:0.25`` — flat, €/kWh;
* ``tou`` — the default time-of-use tariff;
* ``tou:P0,...,P23`` — 24 prices (€/kWh) per hour of day, every day; ``tou:`` followed by
  168 prices is a week, Monday 00:00–01:00 first;
* ``series:PATH`` — a price-series CSV file as above;
* ``P0,...,P23`` — a bare list of 24 prices (€/kWh), the same as ``tou:P0,...,P23`` (the
  older form of ``--tariff``).
"""

from __future__ import annotations

import csv
import datetime as dt
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.errors import InputError

__all__ = [
    "CSV_COLUMNS",
    "MAX_EUR_KWH",
    "SERIES_MAX_EUR_MWH",
    "SERIES_MIN_EUR_MWH",
    "TARIFF_KINDS",
    "TIME_OF_USE_DEFAULTS",
    "Tariff",
    "TimeOfUseDefaults",
    "parse_tariff",
]

TARIFF_KINDS = ("flat", "tou", "series")
MAX_EUR_KWH = 10.0
"""Sanity bound of flat and time-of-use prices (€/kWh): above it, €/MWh was likely meant."""
SERIES_MIN_EUR_MWH = -500.0
"""Lowest price of the harmonised European day-ahead market (€/MWh)."""
SERIES_MAX_EUR_MWH = 4000.0
"""Highest price of the harmonised European day-ahead market (€/MWh)."""
CSV_COLUMNS = ("timestamp", "price_eur_mwh")
"""The header of a price-series CSV file, exactly."""

_DAYS = 7
_HOURS = 24
_SECONDS_PER_HOUR = 3600
_KWH_PER_MWH = 1000.0
_WEEKDAYS = ("Monday", "Tuesday", "Wednesday", "Thursday", "Friday", "Saturday", "Sunday")
_ACCEPTED_SPECS = (
    "flat:PRICE (€/kWh), tou (the default time-of-use tariff), "
    "tou:P0,...,P23 (24 prices in €/kWh, every day), tou:P0,...,P167 (168 prices, "
    "Monday 00h first), series:PATH (CSV timestamp,price_eur_mwh) or a bare list of "
    "24 prices P0,...,P23 (€/kWh)"
)


@dataclass(frozen=True)
class TimeOfUseDefaults:
    """The default two-rate (HT/NT) time-of-use tariff.

    Parameters
    ----------
    peak_eur_kwh
        Peak rate (HT, €/kWh), Monday–Friday from ``peak_start_hour`` to ``peak_end_hour``.
    offpeak_eur_kwh
        Off-peak rate (NT, €/kWh): every other hour, Saturdays and Sundays all day.
    peak_start_hour, peak_end_hour
        The peak runs from ``peak_start_hour``:00 up to (not including) ``peak_end_hour``:00.
    """

    peak_eur_kwh: float = 0.32
    offpeak_eur_kwh: float = 0.20
    peak_start_hour: int = 6
    peak_end_hour: int = 22

    def week_table(self) -> NDArray[np.float64]:
        """The (7, 24) price table (€/kWh), Monday first, hour 0 = 00:00–01:00."""
        if not 0 <= self.peak_start_hour <= self.peak_end_hour <= _HOURS:
            raise InputError(
                f"time-of-use defaults: peak hours {self.peak_start_hour}–{self.peak_end_hour}"
                f" must satisfy 0 <= start <= end <= 24"
            )
        table = np.full((_DAYS, _HOURS), float(self.offpeak_eur_kwh))
        table[:5, self.peak_start_hour : self.peak_end_hour] = float(self.peak_eur_kwh)  # Mon–Fri
        return table


TIME_OF_USE_DEFAULTS = TimeOfUseDefaults()


# --------------------------------------------------------------------------- small helpers
def _fmt_time(ts: pd.Timestamp | dt.datetime) -> str:
    """``2024-01-01 10:37`` (seconds only when there are any)."""
    if ts.second or ts.microsecond:
        return ts.isoformat(sep=" ")
    return ts.strftime("%Y-%m-%d %H:%M")


def _number(value: object, what: str) -> float:
    """``value`` as a float, or :class:`InputError` naming ``what``."""
    if isinstance(value, bool):
        raise InputError(f"{what}: {value!r} is not a number")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{what}: {value!r} is not a number") from None


def _eur_kwh_problem(price: float) -> str | None:
    """What is wrong with a flat or time-of-use price (€/kWh), or ``None``."""
    if not math.isfinite(price):
        return f"price {price} is not finite"
    if price < 0:
        return f"price {price:g} €/kWh is negative (give prices >= 0)"
    if price > MAX_EUR_KWH:
        return (
            f"price {price:g} €/kWh is above the sanity bound of {MAX_EUR_KWH:g} €/kWh — "
            f"did you give €/MWh? (divide by 1000)"
        )
    return None


def _eur_mwh_problem(price: float) -> str | None:
    """What is wrong with a series price (€/MWh), or ``None``."""
    if not math.isfinite(price):
        return f"price {price} is not finite"
    if not SERIES_MIN_EUR_MWH <= price <= SERIES_MAX_EUR_MWH:
        return (
            f"price {price:g} €/MWh is outside the day-ahead market's harmonised limits "
            f"{SERIES_MIN_EUR_MWH:g} … {SERIES_MAX_EUR_MWH:g} €/MWh"
        )
    return None


def _order_problem(previous: pd.Timestamp, current: pd.Timestamp) -> str | None:
    """What is wrong with ``current`` following ``previous`` in an hourly series, or ``None``."""
    step = pd.Timedelta(hours=1)
    if current == previous:
        return f"duplicate timestamp {_fmt_time(current)}"
    if current < previous:
        return (
            f"timestamp {_fmt_time(current)} is before the previous one, "
            f"{_fmt_time(previous)} (timestamps must be strictly increasing)"
        )
    if current - previous != step:
        missing = previous + step
        count = int((current - previous) / step) - 1
        return (
            f"gap: the hour {_fmt_time(missing)} is missing ({count} hour(s) missing "
            f"between {_fmt_time(previous)} and {_fmt_time(current)})"
        )
    return None


def _hour_problem(ts: pd.Timestamp) -> str | None:
    if ts != ts.floor("h"):
        return f"timestamp {_fmt_time(ts)} is not on the hour (give one row per hour, at :00)"
    return None


_TZ_HINT = (
    "the plant runs on naive local standard time: convert and drop the zone, e.g. "
    "tz_convert('Etc/GMT-1').tz_localize(None)"
)


def _parse_timestamp(text: str) -> pd.Timestamp:
    """An ISO timestamp without offset, or :class:`ValueError` saying what is wrong."""
    stripped = text.strip()
    if not stripped:
        raise ValueError("empty timestamp")
    try:
        parsed = dt.datetime.fromisoformat(stripped)
    except ValueError:
        raise ValueError(
            f"cannot parse timestamp {stripped!r} (give ISO, e.g. 2024-01-01T00:00)"
        ) from None
    if parsed.tzinfo is not None:
        raise ValueError(f"timestamp {stripped!r} has a UTC offset; {_TZ_HINT}")
    return pd.Timestamp(parsed)


def _hour_numbers(times: pd.DatetimeIndex) -> NDArray[np.int64]:
    """Whole hours since 1970-01-01 00:00 of the clock hour containing each time."""
    seconds = times.floor("h").as_unit("s").asi8
    hours: NDArray[np.int64] = np.asarray(seconds, dtype=np.int64) // _SECONDS_PER_HOUR
    return hours


def _week_table(table_eur_kwh: ArrayLike, what: str) -> NDArray[np.float64]:
    """A validated, read-only (7, 24) table from 24, 168 or 7 × 24 prices (€/kWh)."""
    try:
        array = np.array(table_eur_kwh, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what}: the prices are not all numbers (€/kWh)") from None
    if array.shape == (_HOURS,):
        array = np.tile(array, (_DAYS, 1))
    elif array.shape == (_DAYS * _HOURS,):
        array = array.reshape(_DAYS, _HOURS)
    elif array.shape != (_DAYS, _HOURS):
        raise InputError(
            f"{what}: give 24 prices per hour of day (every day) or a 7 × 24 table "
            f"(Monday first) in €/kWh; got shape {array.shape}"
        )
    for day in range(_DAYS):
        for hour in range(_HOURS):
            problem = _eur_kwh_problem(float(array[day, hour]))
            if problem is not None:
                raise InputError(f"{what}: {_WEEKDAYS[day]} {hour:02d}:00: {problem}")
    array.setflags(write=False)
    return array


def _check_series(prices_eur_mwh: object, what: str) -> pd.Series[float]:
    """A validated float copy of an hourly, naive, gap-free €/MWh series."""
    if not isinstance(prices_eur_mwh, pd.Series):
        raise InputError(
            f"{what}: give a pandas Series of €/MWh on an hourly DatetimeIndex "
            f"(got {type(prices_eur_mwh).__name__})"
        )
    index = prices_eur_mwh.index
    if not isinstance(index, pd.DatetimeIndex):
        raise InputError(
            f"{what}: the index must be a DatetimeIndex of hours (got {type(index).__name__})"
        )
    if index.tz is not None:
        raise InputError(f"{what}: the timestamps carry the time zone {index.tz}; {_TZ_HINT}")
    if len(index) == 0:
        raise InputError(f"{what}: the series is empty (give at least one hour)")
    if index.hasnans:
        position = int(np.flatnonzero(index.isna())[0])
        raise InputError(f"{what}: timestamp at position {position} is missing (NaT)")
    try:
        values = np.asarray(prices_eur_mwh.to_numpy(), dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what}: the prices are not all numbers (€/MWh)") from None
    off_hour = np.flatnonzero(index != index.floor("h"))
    if off_hour.size:
        raise InputError(f"{what}: {_hour_problem(index[int(off_hour[0])])}")
    hours = _hour_numbers(index)
    bad_step = np.flatnonzero(np.diff(hours) != 1)
    if bad_step.size:
        position = int(bad_step[0]) + 1
        problem = _order_problem(index[position - 1], index[position])
        raise InputError(f"{what}: at position {position}: {problem}")
    finite = np.isfinite(values)
    bad_price = np.flatnonzero(
        ~finite | (values < SERIES_MIN_EUR_MWH) | (values > SERIES_MAX_EUR_MWH)
    )
    if bad_price.size:
        position = int(bad_price[0])
        problem = _eur_mwh_problem(float(values[position]))
        raise InputError(f"{what}: at {_fmt_time(index[position])}: {problem}")
    return pd.Series(values, index=index.copy(), name="price_eur_mwh", dtype=float)


# --------------------------------------------------------------------------- the tariff
@dataclass(frozen=True, eq=False)
class Tariff:
    """An electricity tariff: the price (€/kWh) in force at any timestamp it covers.

    Make one with :meth:`flat`, :meth:`time_of_use`, :meth:`default_time_of_use`,
    :meth:`series`, :meth:`read_csv`, :meth:`from_dict` or :func:`parse_tariff`; every
    one is validated.

    Parameters
    ----------
    kind
        ``"flat"``, ``"tou"`` or ``"series"`` (:data:`TARIFF_KINDS`).
    name
        Label for tables and reports, e.g. ``"flat 0.25 €/kWh"``, ``"tou"``,
        ``"series prices.csv"``.
    week_eur_kwh
        Flat and time of use: the (7, 24) price table (€/kWh), Monday first, hour 0 =
        00:00–01:00 (read-only; every entry equal for ``flat``). ``None`` for a series.
    series_eur_mwh
        Series: the hourly prices (€/MWh) on a naive, gap-free hourly DatetimeIndex.
        ``None`` otherwise.
    """

    kind: str
    name: str
    week_eur_kwh: NDArray[np.float64] | None = field(default=None, repr=False)
    series_eur_mwh: pd.Series[float] | None = field(default=None, repr=False)
    _first_hour: int = field(init=False, repr=False, default=0)
    _series_eur_kwh: NDArray[np.float64] | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        if self.kind not in TARIFF_KINDS:
            raise InputError(f"tariff kind {self.kind!r}: known are {', '.join(TARIFF_KINDS)}")
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"tariff name {self.name!r}: give a non-empty label")
        what = f"tariff {self.name!r}"
        if self.kind == "series":
            if self.week_eur_kwh is not None or self.series_eur_mwh is None:
                raise InputError(f"{what}: a series tariff takes series_eur_mwh only")
            prices = _check_series(self.series_eur_mwh, what)
            per_kwh = prices.to_numpy(dtype=float) / _KWH_PER_MWH
            per_kwh.setflags(write=False)
            object.__setattr__(self, "series_eur_mwh", prices)
            object.__setattr__(self, "_series_eur_kwh", per_kwh)
            first_hour = int(_hour_numbers(pd.DatetimeIndex(prices.index[:1]))[0])
            object.__setattr__(self, "_first_hour", first_hour)
            return
        if self.series_eur_mwh is not None or self.week_eur_kwh is None:
            raise InputError(f"{what}: a {self.kind} tariff takes week_eur_kwh only")
        table = _week_table(self.week_eur_kwh, what)
        if self.kind == "flat" and not (table == table[0, 0]).all():
            raise InputError(f"{what}: a flat tariff has the same price at every hour")
        object.__setattr__(self, "week_eur_kwh", table)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def flat(cls, eur_kwh: float, name: str | None = None) -> Tariff:
        """One price ``eur_kwh`` (€/kWh) at every hour; named ``"flat 0.25 €/kWh"``."""
        price = _number(eur_kwh, "flat tariff")
        problem = _eur_kwh_problem(price)
        if problem is not None:
            raise InputError(f"flat tariff: {problem}")
        label = name if name is not None else f"flat {price:g} €/kWh"
        return cls("flat", label, week_eur_kwh=np.full((_DAYS, _HOURS), price))

    @classmethod
    def time_of_use(cls, table_eur_kwh: ArrayLike, name: str | None = None) -> Tariff:
        """A time-of-use tariff from prices (€/kWh) per hour of day.

        Parameters
        ----------
        table_eur_kwh
            24 prices (hour 0 = 00:00–01:00), the same every day; or a (7, 24) table by
            weekday, Monday first (168 values in a row, Monday 00h first, are taken too).
        name
            Label; ``"tou custom"`` by default.
        """
        label = name if name is not None else "tou custom"
        return cls("tou", label, week_eur_kwh=_week_table(table_eur_kwh, f"tariff {label!r}"))

    @classmethod
    def default_time_of_use(cls) -> Tariff:
        """The documented HT/NT tariff of :data:`TIME_OF_USE_DEFAULTS`, named ``"tou"``.

        0.32 €/kWh Monday–Friday 06:00–22:00, 0.20 €/kWh at all other hours.
        """
        return cls.time_of_use(TIME_OF_USE_DEFAULTS.week_table(), name="tou")

    @classmethod
    def series(cls, prices_eur_mwh: pd.Series[float], name: str | None = None) -> Tariff:
        """An hourly price series (€/MWh) on a naive DatetimeIndex, as a day-ahead market.

        The index must be on the hour, strictly increasing without gaps and hold at least
        one hour; every price finite within −500 … 4000 €/MWh. Named ``"series"`` by
        default.
        """
        return cls("series", name if name is not None else "series", series_eur_mwh=prices_eur_mwh)

    @classmethod
    def read_csv(cls, path: str | Path) -> Tariff:
        """The price series of a CSV file ``timestamp,price_eur_mwh`` (module docstring).

        Named ``"series FILENAME"``. Every error names the file and the 1-based line of the
        first bad row (the header is line 1).
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except FileNotFoundError:
            raise InputError(f"{path}: no such price-series file") from None
        except (OSError, UnicodeDecodeError) as error:
            raise InputError(f"{path}: cannot read the price series ({error})") from None
        lines = text.splitlines()
        while lines and not lines[-1].strip():
            lines.pop()
        expected = ",".join(CSV_COLUMNS)
        if not lines:
            raise InputError(
                f"{path}: empty file; expected the header {expected!r} and one row per hour"
            )
        header = [cell.strip() for cell in next(csv.reader([lines[0]]))]
        if header != list(CSV_COLUMNS):
            extra = [cell for cell in header if cell not in CSV_COLUMNS]
            detail = f" (extra columns: {', '.join(extra)})" if extra and len(header) > 2 else ""
            raise InputError(
                f"{path}: line 1: the header must be exactly {expected!r}, "
                f"got {lines[0].strip()!r}{detail}"
            )
        if len(lines) == 1:
            raise InputError(f"{path}: no price rows after the header (give at least one hour)")
        times: list[pd.Timestamp] = []
        prices: list[float] = []
        for number, line in enumerate(lines[1:], start=2):
            where = f"{path}: line {number}"
            if not line.strip():
                raise InputError(f"{where}: empty line (one row per hour, no blank lines)")
            cells = next(csv.reader([line]))
            if len(cells) != 2:
                hint = " (decimal comma? use a point)" if len(cells) == 3 else ""
                raise InputError(
                    f"{where}: expected 2 fields {expected}, got {len(cells)}{hint}: {line!r}"
                )
            try:
                ts = _parse_timestamp(cells[0])
            except ValueError as error:
                raise InputError(f"{where}: {error}") from None
            problem = _hour_problem(ts)
            if problem is None and times:
                problem = _order_problem(times[-1], ts)
            if problem is not None:
                raise InputError(f"{where}: {problem}")
            raw = cells[1].strip()
            if not raw:
                raise InputError(f"{where}: empty price (give €/MWh)")
            try:
                price = float(raw)
            except ValueError:
                raise InputError(f"{where}: price {raw!r} is not a number (€/MWh)") from None
            problem = _eur_mwh_problem(price)
            if problem is not None:
                raise InputError(f"{where}: {problem}")
            times.append(ts)
            prices.append(price)
        series = pd.Series(prices, index=pd.DatetimeIndex(times), dtype=float)
        return cls.series(series, name=f"series {path.name}")

    # ---------------------------------------------------------------- prices
    def prices_eur_kwh(self, times: pd.DatetimeIndex) -> NDArray[np.float64]:
        """The price (€/kWh) in force at each of ``times``: that of the hour containing it.

        Raises
        ------
        InputError
            ``times`` carry a time zone or NaT, or (series) a time lies outside the series:
            the message names the first such time and the hours the series covers.
        """
        index = pd.DatetimeIndex(times)
        if index.tz is not None:
            raise InputError(
                f"tariff {self.name!r}: times carry the time zone {index.tz}; {_TZ_HINT}"
            )
        if index.hasnans:
            raise InputError(f"tariff {self.name!r}: times contain NaT")
        if self.week_eur_kwh is not None:
            days = np.asarray(index.day_of_week, dtype=np.int64)
            hours = np.asarray(index.hour, dtype=np.int64)
            result: NDArray[np.float64] = np.array(self.week_eur_kwh[days, hours], dtype=float)
            return result
        assert self._series_eur_kwh is not None and self.series_eur_mwh is not None
        positions = _hour_numbers(index) - self._first_hour
        outside = np.flatnonzero((positions < 0) | (positions >= len(self._series_eur_kwh)))
        if outside.size:
            covered = self.series_eur_mwh.index
            first = index[int(outside[0])]
            end = covered[-1] + pd.Timedelta(hours=1)
            raise InputError(
                f"tariff {self.name!r}: no price for {_fmt_time(first)} "
                f"({outside.size} of {len(index)} times uncovered); the series covers "
                f"{_fmt_time(covered[0])} up to {_fmt_time(end)} "
                f"(hours {_fmt_time(covered[0])} … {_fmt_time(covered[-1])})"
            )
        found: NDArray[np.float64] = np.array(self._series_eur_kwh[positions], dtype=float)
        return found

    def hourly_eur_kwh(self, day: pd.Timestamp) -> NDArray[np.float64]:
        """The 24 prices (€/kWh) of the calendar day containing ``day``, 00:00 first."""
        midnight = pd.Timestamp(day).normalize()
        return self.prices_eur_kwh(pd.date_range(midnight, periods=_HOURS, freq="h"))

    @property
    def min_eur_kwh(self) -> float:
        """The cheapest price (€/kWh) anywhere in the tariff (negative for some series)."""
        if self.week_eur_kwh is not None:
            return float(self.week_eur_kwh.min())
        assert self._series_eur_kwh is not None
        return float(self._series_eur_kwh.min())

    @property
    def mean_eur_kwh(self) -> float:
        """The mean price (€/kWh): over the week's 168 hours, or over the series' hours."""
        if self.week_eur_kwh is not None:
            return float(self.week_eur_kwh.mean())
        assert self._series_eur_kwh is not None
        return float(self._series_eur_kwh.mean())

    # ---------------------------------------------------------------- serialisation
    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict, the inverse of :meth:`from_dict`.

        ``{"kind": "flat", "name", "eur_kwh"}``; ``{"kind": "tou", "name",
        "table_eur_kwh"}`` with 24 prices when every day is the same, else 7 × 24;
        ``{"kind": "series", "name", "prices_eur_mwh": [[ISO timestamp, €/MWh], …]}``.
        """
        data: dict[str, Any] = {"kind": self.kind, "name": self.name}
        if self.kind == "series":
            assert self.series_eur_mwh is not None
            index = pd.DatetimeIndex(self.series_eur_mwh.index)
            values = self.series_eur_mwh.to_numpy(dtype=float)
            data["prices_eur_mwh"] = [
                [ts.isoformat(), float(price)] for ts, price in zip(index, values, strict=True)
            ]
            return data
        assert self.week_eur_kwh is not None
        table = self.week_eur_kwh
        if self.kind == "flat":
            data["eur_kwh"] = float(table[0, 0])
        elif (table == table[0]).all():
            data["table_eur_kwh"] = [float(p) for p in table[0]]
        else:
            data["table_eur_kwh"] = [[float(p) for p in row] for row in table]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Tariff:
        """A tariff from :meth:`as_dict`'s form; unknown or missing keys are an InputError."""
        if not isinstance(data, Mapping):
            raise InputError(f"tariff: give a mapping with a 'kind' (got {type(data).__name__})")
        kind = data.get("kind")
        if kind not in TARIFF_KINDS:
            raise InputError(
                f"tariff: 'kind' must be one of {', '.join(TARIFF_KINDS)} (got {kind!r})"
            )
        value_key = {"flat": "eur_kwh", "tou": "table_eur_kwh", "series": "prices_eur_mwh"}[kind]
        known = {"kind", "name", value_key}
        unknown = set(data) - known
        if unknown:
            raise InputError(
                f"tariff ({kind}): unknown keys {', '.join(sorted(map(str, unknown)))}; "
                f"known: {', '.join(sorted(known))}"
            )
        if value_key not in data:
            raise InputError(f"tariff ({kind}): missing key {value_key!r}")
        name = data.get("name")
        if name is not None and not isinstance(name, str):
            raise InputError(f"tariff ({kind}): 'name' must be a string (got {name!r})")
        value = data[value_key]
        if kind == "flat":
            return cls.flat(_number(value, "tariff (flat): eur_kwh"), name=name)
        if kind == "tou":
            return cls.time_of_use(value, name=name)
        return cls.series(_series_from_pairs(value), name=name)

    def describe(self) -> str:
        """One line for people, e.g. ``flat tariff 'flat 0.25 €/kWh': 0.25 €/kWh at all hours``."""
        if self.kind == "series":
            assert self.series_eur_mwh is not None
            prices = self.series_eur_mwh
            return (
                f"price series {self.name!r}: {len(prices)} hour(s) "
                f"{_fmt_time(prices.index[0])} … {_fmt_time(prices.index[-1])}, "
                f"{prices.min():g} … {prices.max():g} €/MWh (mean {prices.mean():.2f} €/MWh)"
            )
        assert self.week_eur_kwh is not None
        table = self.week_eur_kwh
        if self.kind == "flat":
            return f"flat tariff {self.name!r}: {table[0, 0]:g} €/kWh at all hours"
        days = "the same every day" if (table == table[0]).all() else "by weekday"
        return (
            f"time-of-use tariff {self.name!r}: {table.min():g} … {table.max():g} €/kWh "
            f"per hour of day, {days} (mean {table.mean():.4f} €/kWh)"
        )


def _series_from_pairs(pairs: object) -> pd.Series[float]:
    """The series of :meth:`Tariff.as_dict`'s ``[[ISO timestamp, €/MWh], …]``."""
    what = "tariff (series): prices_eur_mwh"
    if not isinstance(pairs, Sequence) or isinstance(pairs, str):
        raise InputError(f"{what}: give a list of [ISO timestamp, €/MWh] pairs")
    times: list[pd.Timestamp] = []
    prices: list[float] = []
    for position, pair in enumerate(pairs):
        if not isinstance(pair, Sequence) or isinstance(pair, str) or len(pair) != 2:
            raise InputError(
                f"{what}[{position}]: give a pair [ISO timestamp, €/MWh], got {pair!r}"
            )
        if not isinstance(pair[0], str):
            raise InputError(f"{what}[{position}]: the timestamp must be an ISO string")
        try:
            times.append(_parse_timestamp(pair[0]))
        except ValueError as error:
            raise InputError(f"{what}[{position}]: {error}") from None
        prices.append(_number(pair[1], f"{what}[{position}]"))
    return pd.Series(prices, index=pd.DatetimeIndex(times), dtype=float)


def parse_tariff(spec: str) -> Tariff:
    """The tariff of a spec string (module docstring): ``flat:0.25``, ``tou``, ``tou:…``,
    ``series:PATH`` or a bare list of 24 prices (€/kWh).

    Raises
    ------
    InputError
        The text is none of these forms (the message lists them), or its prices are bad.
    """
    text = spec.strip()
    kind, colon, rest = text.partition(":")
    kind = kind.strip().lower()
    if colon and kind == "flat":
        return Tariff.flat(_number(rest.strip(), f"tariff {spec!r}"))
    if not colon and kind == "tou":
        return Tariff.default_time_of_use()
    if colon and kind == "tou":
        values = _prices(rest)
        if values is None or len(values) not in (_HOURS, _DAYS * _HOURS):
            count = "non-numeric" if values is None else str(len(values))
            raise InputError(
                f"tariff {spec!r}: tou: takes 24 prices (every day) or 168 (Monday 00h "
                f"first) in €/kWh, comma-separated; got {count} values"
            )
        return Tariff.time_of_use(values)
    if colon and kind == "series":
        if not rest.strip():
            raise InputError(f"tariff {spec!r}: give the CSV file after series:")
        return Tariff.read_csv(rest.strip())
    if "," in text and not colon:
        values = _prices(text)
        if values is not None:
            if len(values) != _HOURS:
                raise InputError(
                    f"tariff {spec!r}: a bare list takes 24 prices per hour of day (€/kWh), "
                    f"got {len(values)}; accepted forms: {_ACCEPTED_SPECS}"
                )
            return Tariff.time_of_use(values)
    raise InputError(f"tariff {spec!r} not understood; accepted forms: {_ACCEPTED_SPECS}")


def _prices(text: str) -> list[float] | None:
    """Comma-separated numbers, or ``None`` when one is not a number."""
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        return None
