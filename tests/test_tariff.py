import json

import numpy as np
import pandas as pd
import pytest

from simulator.errors import InputError
from simulator.tariff import (
    TARIFF_KINDS,
    TIME_OF_USE_DEFAULTS,
    Tariff,
    TimeOfUseDefaults,
    parse_tariff,
)

# 2024-01-01 is a Monday, 2024-01-06 a Saturday.
MONDAY = "2024-01-01"


def _times(*texts):
    return pd.DatetimeIndex([pd.Timestamp(t) for t in texts])


def _hourly(values, start="2024-01-01 00:00"):
    return pd.Series(values, index=pd.date_range(start, periods=len(values), freq="h"), dtype=float)


def _csv(tmp_path, text, name="prices.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _message(excinfo):
    return str(excinfo.value)


# --------------------------------------------------------------------------- flat
def test_flat_is_one_price_at_every_hour():
    tariff = Tariff.flat(0.25)
    assert tariff.kind == "flat"
    assert tariff.name == "flat 0.25 €/kWh"
    prices = tariff.prices_eur_kwh(
        _times("2024-01-01 00:00", "2024-03-09 13:45", "2025-12-31 23:59")
    )
    assert prices.tolist() == [0.25, 0.25, 0.25]
    assert tariff.hourly_eur_kwh(pd.Timestamp("2024-05-05")).tolist() == [0.25] * 24
    assert tariff.min_eur_kwh == 0.25
    assert Tariff.flat(0.1, name="cheap").name == "cheap"


@pytest.mark.parametrize(
    ("price", "fragment"),
    [
        (-0.01, "negative"),
        (float("nan"), "not finite"),
        (float("inf"), "not finite"),
        (250.0, "did you give €/MWh?"),
    ],
)
def test_flat_rejects_bad_prices(price, fragment):
    with pytest.raises(InputError) as excinfo:
        Tariff.flat(price)
    assert fragment in _message(excinfo)


def test_flat_accepts_zero_and_the_sanity_bound():
    assert Tariff.flat(0.0).min_eur_kwh == 0.0
    assert Tariff.flat(10.0).min_eur_kwh == 10.0
    with pytest.raises(InputError, match="10 €/kWh"):
        Tariff.flat(10.5)


# --------------------------------------------------------------------------- time of use
def test_default_time_of_use_switches_at_six_on_a_monday_and_is_off_peak_on_saturday():
    tariff = Tariff.default_time_of_use()
    assert tariff.kind == "tou"
    assert tariff.name == "tou"
    prices = tariff.prices_eur_kwh(
        _times(
            "2024-01-01 05:59",  # Monday, before the peak
            "2024-01-01 06:00",  # Monday, peak starts
            "2024-01-01 21:59",  # Monday, last peak minute
            "2024-01-01 22:00",  # Monday, off-peak again
            "2024-01-05 12:00",  # Friday noon
            "2024-01-06 12:00",  # Saturday noon
            "2024-01-07 12:00",  # Sunday noon
        )
    )
    assert prices.tolist() == [0.20, 0.32, 0.32, 0.20, 0.32, 0.20, 0.20]
    assert tariff.min_eur_kwh == 0.20


def test_default_time_of_use_takes_its_figures_from_the_defaults():
    expected = TimeOfUseDefaults(
        peak_eur_kwh=0.32, offpeak_eur_kwh=0.20, peak_start_hour=6, peak_end_hour=22
    )
    assert expected == TIME_OF_USE_DEFAULTS
    monday = Tariff.default_time_of_use().hourly_eur_kwh(pd.Timestamp(MONDAY))
    assert monday.tolist() == [0.20] * 6 + [0.32] * 16 + [0.20] * 2
    saturday = Tariff.default_time_of_use().hourly_eur_kwh(pd.Timestamp("2024-01-06 15:00"))
    assert saturday.tolist() == [0.20] * 24
    table = TimeOfUseDefaults(peak_eur_kwh=0.5, offpeak_eur_kwh=0.1, peak_start_hour=8).week_table()
    assert table.shape == (7, 24)
    assert table[0, 7] == 0.1 and table[0, 8] == 0.5 and table[4, 21] == 0.5
    assert table[0, 22] == 0.1 and (table[5:] == 0.1).all()


def test_time_of_use_with_24_prices_is_the_same_every_day():
    table = [0.1 + 0.01 * h for h in range(24)]
    tariff = Tariff.time_of_use(table)
    prices = tariff.prices_eur_kwh(
        _times("2024-01-01 00:30", "2024-01-03 13:00", "2024-01-07 23:59")
    )
    assert prices == pytest.approx([0.10, 0.23, 0.33])
    assert tariff.min_eur_kwh == pytest.approx(0.10)


def test_time_of_use_week_table_is_monday_first():
    week = np.full((7, 24), 0.2)
    week[0, 0] = 0.05  # Monday 00h
    week[2, 10] = 0.4  # Wednesday 10h
    week[6, 23] = 0.9  # Sunday 23h
    tariff = Tariff.time_of_use(week)
    prices = tariff.prices_eur_kwh(
        _times("2024-01-01 00:15", "2024-01-03 10:37", "2024-01-07 23:00", "2024-01-08 00:00")
    )
    assert prices.tolist() == [0.05, 0.4, 0.9, 0.05]
    assert tariff.min_eur_kwh == 0.05
    tuesday = tariff.hourly_eur_kwh(pd.Timestamp("2024-01-02"))
    assert tuesday.tolist() == [0.2] * 24


def test_time_of_use_rejects_bad_shapes_and_prices():
    with pytest.raises(InputError, match=r"24 prices .* 7 × 24 .*got shape \(23,\)"):
        Tariff.time_of_use([0.2] * 23)
    table = [0.2] * 24
    table[7] = 180.0
    with pytest.raises(InputError) as excinfo:
        Tariff.time_of_use(table)
    assert "Monday 07:00" in _message(excinfo)
    assert "did you give €/MWh?" in _message(excinfo)
    week = np.full((7, 24), 0.2)
    week[5, 3] = -1.0
    with pytest.raises(InputError, match="Saturday 03:00: price -1 €/kWh is negative"):
        Tariff.time_of_use(week)


def test_time_of_use_table_is_read_only():
    tariff = Tariff.time_of_use([0.2] * 24)
    assert tariff.week_eur_kwh is not None
    with pytest.raises(ValueError):
        tariff.week_eur_kwh[0, 0] = 0.0


# --------------------------------------------------------------------------- series
def test_series_lookup_uses_the_hour_containing_each_time():
    prices = _hourly([80.0, 120.0, -15.0, 60.0], start="2024-01-01 09:00")
    tariff = Tariff.series(prices)
    assert tariff.kind == "series"
    found = tariff.prices_eur_kwh(
        _times("2024-01-01 09:00", "2024-01-01 10:37", "2024-01-01 11:59:59", "2024-01-01 12:00")
    )
    assert found == pytest.approx([0.080, 0.120, -0.015, 0.060])
    assert tariff.min_eur_kwh == pytest.approx(-0.015)


def test_series_hourly_prices_of_a_day():
    prices = _hourly([float(p) for p in range(48)], start="2024-01-01")
    tariff = Tariff.series(prices, name="two days")
    assert tariff.name == "two days"
    assert tariff.hourly_eur_kwh(pd.Timestamp("2024-01-02 17:00")) == pytest.approx(
        [p / 1000 for p in range(24, 48)]
    )


def test_series_uncovered_time_names_the_time_and_the_covered_range():
    tariff = Tariff.series(_hourly([50.0] * 24, start="2024-01-01"), name="series jan.csv")
    with pytest.raises(InputError) as excinfo:
        tariff.prices_eur_kwh(_times("2024-01-01 23:59", "2024-01-02 00:10", "2023-12-31 23:00"))
    message = _message(excinfo)
    assert "'series jan.csv'" in message
    assert "no price for 2024-01-02 00:10" in message
    assert "2 of 3 times uncovered" in message
    assert "2024-01-01 00:00" in message and "2024-01-01 23:00" in message
    with pytest.raises(InputError, match="no price for 2023-12-31 00:00 \\(24 of 24"):
        tariff.hourly_eur_kwh(pd.Timestamp("2023-12-31"))


def test_series_accepts_negative_prices_down_to_the_market_limit():
    tariff = Tariff.series(_hourly([-500.0, -80.0, 4000.0]))
    assert tariff.min_eur_kwh == pytest.approx(-0.5)


@pytest.mark.parametrize("price", [-600.0, 4000.5, float("nan")])
def test_series_rejects_prices_outside_the_market_limits(price):
    with pytest.raises(InputError) as excinfo:
        Tariff.series(_hourly([50.0, price, 50.0]))
    message = _message(excinfo)
    assert "2024-01-01 01:00" in message
    assert ("-500 … 4000 €/MWh" in message) or ("not finite" in message)


def test_series_rejects_time_zones():
    aware = _hourly([50.0, 60.0]).tz_localize("Europe/Berlin")
    with pytest.raises(InputError) as excinfo:
        Tariff.series(aware)
    message = _message(excinfo)
    assert "Europe/Berlin" in message
    assert "naive local standard time" in message
    plain = Tariff.flat(0.2)
    with pytest.raises(InputError, match="time zone"):
        plain.prices_eur_kwh(pd.date_range("2024-01-01", periods=2, freq="h", tz="UTC"))


@pytest.mark.parametrize(
    ("stamps", "fragment"),
    [
        (
            ["2024-01-01 00:00", "2024-01-01 01:00", "2024-01-01 01:00"],
            "duplicate timestamp 2024-01-01 01:00",
        ),
        (["2024-01-01 01:00", "2024-01-01 00:00"], "is before the previous one"),
        (
            ["2024-01-01 00:00", "2024-01-01 03:00"],
            "the hour 2024-01-01 01:00 is missing (2 hour(s)",
        ),
        (["2024-01-01 00:00", "2024-01-01 00:30"], "2024-01-01 00:30 is not on the hour"),
    ],
)
def test_series_must_be_hourly_increasing_and_gap_free(stamps, fragment):
    series = pd.Series([1.0] * len(stamps), index=pd.DatetimeIndex(stamps))
    with pytest.raises(InputError) as excinfo:
        Tariff.series(series)
    assert fragment in _message(excinfo)


def test_series_must_hold_an_hour_and_be_a_series():
    with pytest.raises(InputError, match="empty"):
        Tariff.series(pd.Series([], index=pd.DatetimeIndex([]), dtype=float))
    with pytest.raises(InputError, match="DatetimeIndex"):
        Tariff.series(pd.Series([1.0, 2.0]))
    with pytest.raises(InputError, match="pandas Series"):
        Tariff.series([1.0, 2.0])  # type: ignore[arg-type]


# --------------------------------------------------------------------------- spec strings
def test_parse_flat_and_default_tou():
    flat = parse_tariff("flat:0.25")
    assert flat.kind == "flat" and flat.min_eur_kwh == 0.25
    tou = parse_tariff("tou")
    assert tou.as_dict() == Tariff.default_time_of_use().as_dict()
    assert parse_tariff(" TOU ").name == "tou"


def test_legacy_24_value_spec_equals_the_tou_spec():
    values = [0.2] * 6 + [0.3] * 16 + [0.2] * 2
    text = ",".join(f"{v:g}" for v in values)
    legacy = parse_tariff(text)
    tou = parse_tariff(f"tou:{text}")
    assert legacy.kind == tou.kind == "tou"
    assert legacy.as_dict() == tou.as_dict()
    times = pd.date_range("2024-01-01", periods=24 * 7, freq="h")
    assert legacy.prices_eur_kwh(times).tolist() == tou.prices_eur_kwh(times).tolist()
    assert legacy.hourly_eur_kwh(pd.Timestamp("2024-01-04")).tolist() == values


def test_168_value_spec_is_a_week_monday_first():
    values = [0.1] * 168
    values[0] = 0.05  # Monday 00h
    values[24 + 7] = 0.5  # Tuesday 07h
    values[167] = 0.9  # Sunday 23h
    tariff = parse_tariff("tou:" + ",".join(f"{v:g}" for v in values))
    prices = tariff.prices_eur_kwh(
        _times("2024-01-01 00:00", "2024-01-02 07:45", "2024-01-07 23:30")
    )
    assert prices.tolist() == [0.05, 0.5, 0.9]
    assert tariff.as_dict()["table_eur_kwh"][1][7] == 0.5


def test_series_spec_reads_the_csv(tmp_path):
    path = _csv(tmp_path, "timestamp,price_eur_mwh\n2024-01-01T00:00,90\n2024-01-01T01:00,-5\n")
    tariff = parse_tariff(f"series:{path}")
    assert tariff.name == "series prices.csv"
    assert tariff.prices_eur_kwh(_times("2024-01-01 01:20")) == pytest.approx([-0.005])


@pytest.mark.parametrize("spec", ["", "cheap", "flat", "flat=0.25", "0.25", "tou;0.2", "series"])
def test_parse_tariff_rejects_other_text_listing_the_accepted_forms(spec):
    with pytest.raises(InputError) as excinfo:
        parse_tariff(spec)
    message = _message(excinfo)
    assert f"tariff {spec!r} not understood" in message
    for form in ("flat:PRICE", "tou", "tou:P0,...,P23", "168 prices", "series:PATH", "bare list"):
        assert form in message


def test_parse_tariff_bad_values():
    with pytest.raises(InputError, match="got 3"):
        parse_tariff("0.2,0.3,0.4")
    with pytest.raises(InputError, match="got 25 values"):
        parse_tariff("tou:" + ",".join(["0.2"] * 25))
    with pytest.raises(InputError, match="non-numeric"):
        parse_tariff("tou:" + ",".join(["0.2"] * 23 + ["x"]))
    with pytest.raises(InputError, match="not a number"):
        parse_tariff("flat:abc")
    with pytest.raises(InputError, match=r"did you give €/MWh\?"):
        parse_tariff("flat:250")
    with pytest.raises(InputError, match=r"did you give €/MWh\?"):
        parse_tariff(",".join(["85"] * 24))
    with pytest.raises(InputError, match="no such price-series file"):
        parse_tariff("series:/nonexistent/prices.csv")


# --------------------------------------------------------------------------- as_dict, from_dict
def _week_tariff():
    week = np.arange(168, dtype=float).reshape(7, 24) / 1000.0
    return Tariff.time_of_use(week, name="week")


@pytest.mark.parametrize(
    "make",
    [
        lambda: Tariff.flat(0.25),
        lambda: Tariff.default_time_of_use(),
        lambda: Tariff.time_of_use([0.1] * 12 + [0.3] * 12, name="two rates"),
        _week_tariff,
        lambda: Tariff.series(_hourly([80.5, -3.25, 0.0, 3999.0], start="2024-03-31 00:00"), "da"),
    ],
)
def test_as_dict_from_dict_round_trip(make):
    tariff = make()
    data = tariff.as_dict()
    assert json.loads(json.dumps(data)) == data
    again = Tariff.from_dict(json.loads(json.dumps(data)))
    assert again.kind == tariff.kind and again.name == tariff.name
    assert again.as_dict() == data
    assert again.describe() == tariff.describe()
    assert again.min_eur_kwh == tariff.min_eur_kwh
    start = "2024-03-31" if tariff.kind == "series" else "2024-01-01"
    periods = 4 if tariff.kind == "series" else 168
    times = pd.date_range(start, periods=periods, freq="h") + pd.Timedelta(minutes=37)
    assert again.prices_eur_kwh(times).tolist() == tariff.prices_eur_kwh(times).tolist()


def test_as_dict_forms():
    assert Tariff.flat(0.25).as_dict() == {
        "kind": "flat",
        "name": "flat 0.25 €/kWh",
        "eur_kwh": 0.25,
    }
    assert Tariff.time_of_use([0.2] * 24).as_dict()["table_eur_kwh"] == [0.2] * 24
    assert len(Tariff.default_time_of_use().as_dict()["table_eur_kwh"]) == 7
    series = Tariff.series(_hourly([10.0, 20.0]), name="s").as_dict()
    assert series == {
        "kind": "series",
        "name": "s",
        "prices_eur_mwh": [["2024-01-01T00:00:00", 10.0], ["2024-01-01T01:00:00", 20.0]],
    }


def test_from_dict_validates():
    with pytest.raises(InputError, match=r"unknown keys colour, rate; known: eur_kwh, kind, name"):
        Tariff.from_dict({"kind": "flat", "eur_kwh": 0.2, "rate": 1, "colour": "red"})
    with pytest.raises(InputError, match="unknown keys eur_kwh"):
        Tariff.from_dict({"kind": "tou", "table_eur_kwh": [0.2] * 24, "eur_kwh": 0.2})
    with pytest.raises(InputError, match="'kind' must be one of flat, tou, series"):
        Tariff.from_dict({"eur_kwh": 0.2})
    with pytest.raises(InputError, match="missing key 'table_eur_kwh'"):
        Tariff.from_dict({"kind": "tou"})
    with pytest.raises(InputError, match=r"did you give €/MWh\?"):
        Tariff.from_dict({"kind": "flat", "eur_kwh": 120})
    with pytest.raises(InputError, match=r"prices_eur_mwh\[1\]: cannot parse timestamp 'soon'"):
        Tariff.from_dict(
            {"kind": "series", "prices_eur_mwh": [["2024-01-01T00:00", 1], ["soon", 2]]}
        )
    with pytest.raises(InputError, match="-600 €/MWh is outside"):
        Tariff.from_dict({"kind": "series", "prices_eur_mwh": [["2024-01-01T00:00", -600]]})
    assert Tariff.from_dict({"kind": "flat", "eur_kwh": 0.3}).name == "flat 0.3 €/kWh"


def test_kinds_and_direct_construction_are_checked():
    assert TARIFF_KINDS == ("flat", "tou", "series")
    with pytest.raises(InputError, match="tariff kind 'spot'"):
        Tariff("spot", "x", week_eur_kwh=np.full((7, 24), 0.2))
    with pytest.raises(InputError, match="same price at every hour"):
        Tariff("flat", "x", week_eur_kwh=np.arange(168).reshape(7, 24) / 1000)
    with pytest.raises(InputError, match="takes series_eur_mwh only"):
        Tariff("series", "x", week_eur_kwh=np.full((7, 24), 0.2))


def test_describe():
    assert Tariff.flat(0.25).describe() == "flat tariff 'flat 0.25 €/kWh': 0.25 €/kWh at all hours"
    assert "0.2 … 0.32 €/kWh" in Tariff.default_time_of_use().describe()
    assert "by weekday" in Tariff.default_time_of_use().describe()
    assert "same every day" in Tariff.time_of_use([0.2] * 24).describe()
    text = Tariff.series(_hourly([10.0, -20.0, 40.0]), name="da").describe()
    assert text == (
        "price series 'da': 3 hour(s) 2024-01-01 00:00 … 2024-01-01 02:00, "
        "-20 … 40 €/MWh (mean 10.00 €/MWh)"
    )


# --------------------------------------------------------------------------- CSV
HEADER = "timestamp,price_eur_mwh\n"


def test_read_csv_accepts_both_iso_forms_and_a_trailing_blank_line(tmp_path):
    path = _csv(
        tmp_path,
        HEADER + "2024-01-01T22:00,100\n2024-01-01 23:00,-12.5\n2024-01-02T00:00:00,4000\n\n",
        name="da.csv",
    )
    tariff = Tariff.read_csv(path)
    assert tariff.kind == "series"
    assert tariff.name == "series da.csv"
    prices = tariff.prices_eur_kwh(
        _times("2024-01-01 22:59", "2024-01-01 23:00", "2024-01-02 00:10")
    )
    assert prices == pytest.approx([0.1, -0.0125, 4.0])
    assert Tariff.read_csv(str(path)).as_dict() == tariff.as_dict()


def test_read_csv_accepts_a_bom_and_spaces(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_text("timestamp, price_eur_mwh\n2024-01-01T00:00, 7.5\n", encoding="utf-8-sig")
    assert Tariff.read_csv(path).prices_eur_kwh(_times("2024-01-01 00:00")) == pytest.approx(
        [0.0075]
    )


@pytest.mark.parametrize(
    ("body", "line", "fragment"),
    [
        ("2024-01-01T00:00,10\nyesterday,11\n", 3, "cannot parse timestamp 'yesterday'"),
        ("2024-01-01T00:00,10\n2024-13-01T01:00,11\n", 3, "cannot parse timestamp"),
        ("2024-01-01T00:00,10\n,11\n", 3, "empty timestamp"),
        ("2024-01-01T00:00,abc\n", 2, "price 'abc' is not a number"),
        ("2024-01-01T00:00,10\n2024-01-01T01:00,\n", 3, "empty price"),
        ("2024-01-01T00:00,10\n2024-01-01T01:00,NaN\n", 3, "price nan is not finite"),
        ("2024-01-01T00:00,10\n2024-01-01T01:00,-600\n", 3, "-600 €/MWh is outside"),
        ("2024-01-01T00:00,4001\n", 2, "4001 €/MWh is outside"),
        (
            "2024-01-01T00:00,10\n2024-01-01T01:00,11\n2024-01-01T01:00,12\n",
            4,
            "duplicate timestamp 2024-01-01 01:00",
        ),
        (
            "2024-01-01T00:00,10\n2024-01-01T02:00,11\n",
            3,
            "gap: the hour 2024-01-01 01:00 is missing",
        ),
        (
            "2024-01-01T05:00,10\n2024-01-01T04:00,11\n",
            3,
            "timestamp 2024-01-01 04:00 is before the previous one, 2024-01-01 05:00",
        ),
        ("2024-01-01T00:00,10\n2024-01-01T01:15,11\n", 3, "2024-01-01 01:15 is not on the hour"),
        ("2024-01-01T00:00+01:00,10\n", 2, "has a UTC offset"),
        ("2024-01-01T00:00,10\n2024-01-01T01:00,10,5\n", 3, "got 3 (decimal comma? use a point)"),
        ("2024-01-01T00:00,10\n\n2024-01-01T01:00,11\n", 3, "empty line"),
    ],
)
def test_read_csv_errors_name_the_file_and_line(tmp_path, body, line, fragment):
    path = _csv(tmp_path, HEADER + body)
    with pytest.raises(InputError) as excinfo:
        Tariff.read_csv(path)
    message = _message(excinfo)
    assert message.startswith(f"{path}: line {line}: ")
    assert fragment in message


def test_read_csv_gap_says_how_many_hours_are_missing(tmp_path):
    path = _csv(tmp_path, HEADER + "2024-01-01T00:00,10\n2024-01-01T04:00,11\n")
    with pytest.raises(
        InputError, match=r"line 3: gap: the hour 2024-01-01 01:00 is missing \(3 hour"
    ):
        Tariff.read_csv(path)


@pytest.mark.parametrize(
    ("header", "fragment"),
    [
        ("time,price\n", "got 'time,price'"),
        ("timestamp,price_eur_kwh\n", "got 'timestamp,price_eur_kwh'"),
        ("timestamp,price_eur_mwh,zone\n", "extra columns: zone"),
        ("price_eur_mwh,timestamp\n", "exactly 'timestamp,price_eur_mwh'"),
    ],
)
def test_read_csv_wrong_header_is_line_1(tmp_path, header, fragment):
    path = _csv(tmp_path, header + "2024-01-01T00:00,10\n")
    with pytest.raises(InputError) as excinfo:
        Tariff.read_csv(path)
    message = _message(excinfo)
    assert message.startswith(
        f"{path}: line 1: the header must be exactly 'timestamp,price_eur_mwh'"
    )
    assert fragment in message


def test_read_csv_empty_header_only_and_missing_files(tmp_path):
    empty = _csv(tmp_path, "", name="empty.csv")
    with pytest.raises(InputError, match=r"empty\.csv: empty file"):
        Tariff.read_csv(empty)
    blank = _csv(tmp_path, "\n\n", name="blank.csv")
    with pytest.raises(InputError, match=r"blank\.csv: empty file"):
        Tariff.read_csv(blank)
    header_only = _csv(tmp_path, HEADER, name="header.csv")
    with pytest.raises(InputError, match=r"header\.csv: no price rows after the header"):
        Tariff.read_csv(header_only)
    missing = tmp_path / "missing.csv"
    with pytest.raises(InputError) as excinfo:
        Tariff.read_csv(missing)
    assert _message(excinfo) == f"{missing}: no such price-series file"


def test_the_mean_price_of_each_kind_by_hand():
    assert Tariff.flat(0.25).mean_eur_kwh == pytest.approx(0.25)
    week = (5 * 16 * 0.32 + (168 - 5 * 16) * 0.20) / 168
    assert Tariff.default_time_of_use().mean_eur_kwh == pytest.approx(week)
    hours = pd.date_range("2024-06-03", periods=3, freq="h")
    series = Tariff.series(pd.Series([80.0, -20.0, 120.0], index=hours))
    assert series.mean_eur_kwh == pytest.approx(0.060)
