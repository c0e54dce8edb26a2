"""Import of SCADA logs (simulator/scada.py): resampling, validation, repair, derivation."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pandas as pd
import pytest

from simulator.dataset import COLUMNS, read_dataset
from simulator.errors import InputError
from simulator.scada import ImportConfig, import_scada

HEADER = "timestamp,tank_level_m,demand_m3h,pump"


def write(path, header, rows):
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def minutes(start, n, level=5.0, pump="NP2", demand=800.0):
    """``n`` clean one-minute rows from ``start`` (ISO text) for HEADER."""
    t0 = pd.Timestamp(start)
    return [
        f"{(t0 + pd.Timedelta(minutes=i)).isoformat()},{level + 0.01 * i:.2f},{demand:g},{pump}"
        for i in range(n)
    ]


def only_source_left(tmp_path, name="log.csv"):
    return sorted(p.name for p in tmp_path.iterdir()) == [name]


# --------------------------------------------------------------------------- resampling
def test_a_clean_one_minute_log_round_trips_with_splits_and_hash(tmp_path):
    log = write(
        tmp_path / "log.csv",
        "Timestamp , TANK_LEVEL_M,demand_m3h,flow_m3h,pump,power_kw",
        [
            "2025-12-31T23:58:00,5.00,700,1276.9,NP2,228.8",
            "2025-12-31T23:59:00,5.01,710,1276.8,np2,228.8",
            "2026-01-01T00:00:00,5.02,720,0,NOP,0",
            "2026-01-01T00:01:00,5.00,730,899.8,NP4,166.9",
        ],
    )
    out = tmp_path / "set"
    report = import_scada(log, out, split_start=pd.Timestamp("2025-01-01"))
    frame = read_dataset(out).frame
    assert tuple(frame.columns) == COLUMNS
    assert frame["timestamp"].tolist() == list(
        pd.date_range("2025-12-31T23:58", periods=4, freq="1min")
    )
    assert frame["tank_level_m"].tolist() == [5.0, 5.01, 5.02, 5.0]
    assert frame["demand_m3h"].tolist() == [700.0, 710.0, 720.0, 730.0]
    assert frame["flow_m3h"].tolist() == [1276.9, 1276.8, 0.0, 899.8]
    assert frame["pump"].tolist() == ["NP2", "NP2", "NOP", "NP4"]
    assert frame["energy_kwh"].tolist() == pytest.approx([228.8 / 60, 228.8 / 60, 0, 166.9 / 60])
    assert frame["split"].tolist() == ["train", "train", "eval", "eval"]
    manifest = report.dataset.manifest
    assert manifest["origin_sha256"] == hashlib.sha256(log.read_bytes()).hexdigest()
    assert manifest["source"] == "imported" and manifest["origin"] == "log.csv"
    assert manifest["repair"] is False and manifest["rows_read"] == 4
    assert manifest["import_config"]["max_gap_minutes"] == 15.0
    assert manifest["rows_per_split"] == {"train": 2, "eval": 2, "test": 0}
    assert (report.rows_read, report.rows_dropped, report.minutes_interpolated) == (4, 0, 0)
    assert report.problems == () and report.derived == ("energy_kwh = power_kw · 60 s / 3600",)


def test_a_five_minute_log_gets_a_level_ramp_and_held_states(tmp_path):
    log = write(
        tmp_path / "log.csv",
        HEADER,
        [
            "2026-06-01T00:00,5.0,800,NP2",
            "2026-06-01T00:05,5.5,900,NOP",
            "2026-06-01T00:10,5.2,700,NP1",
        ],
    )
    frame = import_scada(log, tmp_path / "set").dataset.frame
    assert len(frame) == 11
    # 00:02 lies 2/5 of the way from 5.0 to 5.5; 00:07 2/5 of the way from 5.5 to 5.2.
    assert frame["tank_level_m"].iloc[2] == pytest.approx(5.0 + 0.5 * 2 / 5)
    assert frame["tank_level_m"].iloc[7] == pytest.approx(5.5 - 0.3 * 2 / 5)
    assert frame["pump"].tolist() == ["NP2"] * 5 + ["NOP"] * 5 + ["NP1"]
    assert frame["demand_m3h"].tolist() == [800.0] * 5 + [900.0] * 5 + [700.0]
    # No flow logged: NOP minutes get 0, NP2 minutes its operating point.
    assert (frame["flow_m3h"].iloc[5:10] == 0).all() and (frame["flow_m3h"].iloc[:5] > 1000).all()


def test_a_ten_second_log_is_sampled_at_each_minute_mark(tmp_path):
    t0 = pd.Timestamp("2026-06-01T00:00:20")
    rows = []
    for k in range(24):  # 00:00:20 … 00:04:10, every 10 s
        t = t0 + pd.Timedelta(seconds=10 * k)
        pump = "NP3" if t < pd.Timestamp("2026-06-01T00:02:10") else "NOP"
        rows.append(f"{t.isoformat()},{4.0 + 0.001 * k:.3f},{600 + k},{pump}")
    frame = import_scada(write(tmp_path / "log.csv", HEADER, rows), tmp_path / "set").dataset.frame
    assert frame["timestamp"].tolist() == list(
        pd.date_range("2026-06-01T00:00", periods=5, freq="1min")
    )
    # 00:00 precedes the first row (00:00:20) and takes it; 00:01 is row 4 (k = 4) …
    assert frame["tank_level_m"].tolist() == pytest.approx([4.0, 4.004, 4.01, 4.016, 4.022])
    assert frame["demand_m3h"].tolist() == [600.0, 604.0, 610.0, 616.0, 622.0]
    # The switch at 00:02:10 shows from the minute after it.
    assert frame["pump"].tolist() == ["NP3", "NP3", "NP3", "NOP", "NOP"]


# --------------------------------------------------------------------------- bad rows
BAD_ROWS = [
    ("yesterday,5.0,800,NP2", r"line 4: cannot parse timestamp 'yesterday' \(expected ISO 8601"),
    (",5.0,800,NP2", "line 4: no timestamp"),
    ("2026-06-01T00:02,nan,800,NP2", "line 4: tank_level_m 'nan' is not a finite number"),
    ("2026-06-01T00:02,5.0,,NP2", "line 4: demand_m3h is empty"),
    ("2026-06-01T00:02,5.0,8oo,NP2", "line 4: demand_m3h '8oo' is not a finite number"),
    ("2026-06-01T00:02,5.0,800,NP7", "line 4: unknown pump 'NP7'; expected one of NOP, NP1"),
    ("2026-06-01T00:02,5.0,800,", "line 4: no pump given"),
    (
        "2026-06-01T00:02,10.5,800,NP2",
        r"line 4: tank_level_m 10.5 m is outside the tank's \[0, 10\]",
    ),
    (
        "2026-06-01T00:02,-0.2,800,NP2",
        r"line 4: tank_level_m -0.2 m is outside the tank's \[0, 10\]",
    ),
    ("2026-06-01T00:02,5.0,-5,NP2", "line 4: demand_m3h -5 m³/h is negative"),
    ("2026-06-01T00:02,5.0,80000,NP2", "line 4: demand_m3h 80,000 m³/h is implausible"),
    ("2026-06-01T00:01,5.0,800,NP2", "line 4: timestamp 2026-06-01 00:01:00 duplicates line 3"),
    (
        "2026-06-01T00:00:30,5.0,800,NP2",
        r"line 4: timestamp 2026-06-01 00:00:30 is out of place, earlier than the rows in "
        r"order around it \(line 3 at 2026-06-01 00:01:00, line 5 at 2026-06-01 00:03:00\)",
    ),
    ("2026-06-01T00:02,inf,800,NP2", "line 4: tank_level_m 'inf' is not a finite number"),
    ("2026-06-01T00:02,5.0,-inf,NP2", "line 4: demand_m3h '-inf' is not a finite number"),
    ("2026-06-01T00:02,5.0,inf,NP2", "line 4: demand_m3h 'inf' is not a finite number"),
]


@pytest.mark.parametrize(("row", "message"), BAD_ROWS)
def test_each_bad_row_is_reported_with_its_line_and_nothing_is_written(tmp_path, row, message):
    rows = minutes("2026-06-01T00:00", 5)
    rows[2] = row  # line 4 (header = line 1)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError, match=message) as caught:
        import_scada(log, tmp_path / "set")
    text = str(caught.value)
    assert text.startswith(f"SCADA log {log}: 1 problem (") and "\n" not in text
    assert text.endswith("nothing written (--repair drops the bad rows and fills the gaps)")
    assert only_source_left(tmp_path)


def test_a_gap_names_both_lines_and_its_length(tmp_path):
    rows = minutes("2026-06-01T00:00", 3) + minutes("2026-06-01T00:22", 2)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(
        InputError, match=r"lines 4 and 5: gap of 20 min \(2026-06-01 00:02:00 → 2026-06-01 00:22"
    ):
        import_scada(log, tmp_path / "set")
    assert only_source_left(tmp_path)
    # A gap is longer than the limit: 20 min passes a limit of 20 min.
    report = import_scada(log, tmp_path / "set", config=ImportConfig(max_gap_minutes=20))
    assert len(report.dataset.frame) == 24 and report.problems == ()


def test_blank_lines_are_skipped_but_keep_the_line_numbers(tmp_path):
    rows = minutes("2026-06-01T00:00", 4)
    rows.insert(1, "")
    rows[3] = "2026-06-01T00:02,5.0,800,XX"  # file line 5
    with pytest.raises(InputError, match=r"1 problem .*: line 5: unknown pump 'XX'"):
        import_scada(write(tmp_path / "log.csv", HEADER, rows), tmp_path / "set")


def test_the_message_lists_at_most_max_listed_problems(tmp_path):
    rows = minutes("2026-06-01T00:00", 40)
    for i in range(5, 35):
        rows[i] = rows[i].replace("NP2", "NP9")
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError) as caught:
        import_scada(log, tmp_path / "set", config=ImportConfig(max_listed=4))
    text = str(caught.value)
    # The 30 dropped rows also leave a 31-minute hole between valid rows: a gap.
    assert "31 problems (30 unknown pump states, 1 gap)" in text
    assert "line 7: unknown pump 'NP9'" in text and "line 10: unknown pump" in text
    assert "line 11:" not in text and "… and 27 more" in text


# --------------------------------------------------------------------------- repair
def test_repair_drops_bad_rows_keeps_first_duplicates_and_fills_gaps(tmp_path):
    rows = [
        "2026-06-01T00:00,5.00,800,NP2",  # line 2
        "2026-06-01T00:01,5.01,800,NP2",  # 3
        "2026-06-01T00:01,9.99,999,NOP",  # 4 duplicate of line 3: dropped
        "2026-06-01T00:02,nan,800,NP2",  # 5 NaN: dropped
        "2026-06-01T00:00:30,5.0,800,NP2",  # 6 earlier than line 3: dropped
        "2026-06-01T00:03,5.03,800,NOP",  # 7
        "2026-06-01T00:43,4.63,820,NP1",  # 8: 40 min after line 7, a gap
        "2026-06-01T00:44,4.64,820,NP1",  # 9
    ]
    log = write(tmp_path / "log.csv", HEADER, rows)
    report = import_scada(log, tmp_path / "set", repair=True)
    assert (report.rows_read, report.rows_dropped, report.minutes_interpolated) == (8, 3, 39)
    assert report.minutes_bridged == 1  # 00:02, between lines 3 and 7
    assert dict(report.problem_counts) == {"number": 1, "duplicate": 1, "unordered": 1, "gap": 1}
    assert [p.split(":")[0] for p in report.problems] == [
        "line 4",
        "line 5",
        "line 6",
        "lines 7 and 8",
    ]
    frame = report.dataset.frame
    assert len(frame) == 45
    assert frame["tank_level_m"].iloc[1] == pytest.approx(5.01)  # the first of the duplicates
    assert frame["tank_level_m"].iloc[2] == pytest.approx(5.02)  # bridged over the NaN row
    # Inside the gap the level runs linearly from 5.03 (00:03) to 4.63 (00:43) …
    assert frame["tank_level_m"].iloc[23] == pytest.approx(5.03 - 0.4 * 20 / 40)
    # … and the pump and the demand hold from line 7.
    assert set(frame["pump"].iloc[3:43]) == {"NOP"} and frame["pump"].iloc[43] == "NP1"
    assert set(frame["demand_m3h"].iloc[3:43]) == {800.0}
    manifest = report.dataset.manifest
    assert manifest["repair"] is True
    assert (manifest["rows_dropped"], manifest["minutes_interpolated"]) == (3, 39)
    assert manifest["minutes_bridged"] == 1
    assert "repaired: dropped 3 rows, interpolated 39 minutes inside gaps" in report.lines()


def test_a_mistyped_year_does_not_fill_decades(tmp_path):
    rows = minutes("2026-06-01T00:00", 3) + minutes("2062-06-01T00:00", 1)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError, match=r"spans 13,149 days .* more than the 3660 days"):
        config = ImportConfig(max_fill_minutes=1e8)  # past the guard of the gap length
        import_scada(log, tmp_path / "set", repair=True, config=config)
    assert only_source_left(tmp_path)


def plant_rows(start, n):
    """``n`` clean one-minute rows from ``start`` with levels inside the tank."""
    times = pd.date_range(start, periods=n, freq="1min").strftime("%Y-%m-%dT%H:%M:%S")
    level = 5.0 + 2.0 * np.sin(np.arange(n) / 97.0)
    return [
        f"{t},{lv:.4f},{800 + i % 50},NP2"
        for i, (t, lv) in enumerate(zip(times, level, strict=True))
    ]


def test_a_mistyped_year_mid_file_is_the_one_row_out_of_place(tmp_path):
    rows = plant_rows("2019-01-01", 2 * 1440)
    rows[999] = rows[999].replace("2019-01-01", "2020-01-01", 1)  # line 1001 (16:39)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError) as caught:
        import_scada(log, tmp_path / "set")
    text = str(caught.value)
    assert "1 problem (1 unordered timestamp): line 1001: timestamp 2020-01-01 16:39:00 is " in text
    assert (
        "out of place, later than the rows in order around it (line 1000 at 2019-01-01 "
        "16:38:00, line 1002 at 2019-01-01 16:40:00); rows must be in time order" in text
    )
    assert only_source_left(tmp_path)
    report = import_scada(log, tmp_path / "set", repair=True)
    assert (report.rows_read, report.rows_dropped, report.minutes_interpolated) == (2880, 1, 0)
    assert report.minutes_bridged == 1  # 16:39, between lines 1000 and 1002
    assert dict(report.problem_counts) == {"unordered": 1}
    frame = report.dataset.frame
    assert frame["timestamp"].tolist() == list(
        pd.date_range("2019-01-01", periods=2880, freq="1min")
    )
    level = 5.0 + 2.0 * np.sin(np.arange(2880) / 97.0)
    assert frame["tank_level_m"].iloc[999] == pytest.approx(
        (level[998] + level[1000]) / 2, abs=1e-4
    )


def test_a_year_typo_in_the_first_row_or_a_swap_keeps_the_rest(tmp_path):
    rows = plant_rows("2019-01-01", 60)
    rows[0] = rows[0].replace("2019", "2091", 1)  # line 2: later than everything after it
    rows[30], rows[31] = rows[31], rows[30]  # lines 32/33 swapped: the later line goes
    report = import_scada(write(tmp_path / "log.csv", HEADER, rows), tmp_path / "set", repair=True)
    assert [p.split(": timestamp")[0] for p in report.problems] == ["line 2", "line 33"]
    assert (
        "later than the rows in order around it (line 3 at 2019-01-01 00:01:00)"
        in (report.problems[0])
    )
    assert (report.rows_dropped, len(report.dataset.frame)) == (2, 59)


def test_rows_kept_are_the_longest_ordered_subsequence_earliest_first():
    from simulator.scada import _in_order

    def brute(t):
        """O(n²) longest non-decreasing subsequence, lexicographically first indices."""
        n = len(t)
        after = [1] * n  # the longest such subsequence starting at i
        for i in range(n - 1, -1, -1):
            after[i] = 1 + max((after[j] for j in range(i + 1, n) if t[j] >= t[i]), default=0)
        keep, need, last = [], max(after), -math.inf
        for i in range(n):
            if need and after[i] == need and t[i] >= last:
                keep.append(i)
                need, last = need - 1, t[i]
        return keep

    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        t = np.sort(rng.integers(0, 30, n)).astype(np.int64)
        for k in rng.integers(0, n, int(rng.integers(0, 5))):  # a few rows moved at random
            t[k] = rng.integers(-5, 35)
        assert np.flatnonzero(_in_order(t)).tolist() == brute(t.tolist())


def test_a_gap_longer_than_max_fill_minutes_is_never_filled(tmp_path):
    rows = plant_rows("2026-06-01T00:00", 3) + plant_rows("2026-06-01T07:00", 2)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError) as caught:
        import_scada(log, tmp_path / "set", repair=True)
    text = str(caught.value)
    assert text.startswith(
        f"SCADA log {log}: lines 4 and 5: gap of 418 min (2026-06-01 00:02:00 → 2026-06-01 "
        "07:00:00), longer than the 360 min that --repair fills"
    )
    assert "split the log" in text and text.endswith("nothing written")
    assert only_source_left(tmp_path)
    with pytest.raises(InputError, match=r"longer than 15 min; too long for --repair \(360 min"):
        import_scada(log, tmp_path / "set")
    assert only_source_left(tmp_path)
    config = ImportConfig(max_fill_minutes=418)
    report = import_scada(log, tmp_path / "set", repair=True, config=config)
    assert (report.minutes_interpolated, len(report.dataset.frame)) == (417, 422)
    assert report.dataset.manifest["import_config"]["max_fill_minutes"] == 418
    # Two such gaps are both named.
    rows = rows + plant_rows("2026-06-02T00:00", 2)
    log = write(tmp_path / "log.csv", HEADER, rows)
    with pytest.raises(InputError) as caught:
        import_scada(log, tmp_path / "two", repair=True)
    assert str(caught.value).startswith(
        f"SCADA log {log}: 2 gaps longer than the 360 min that --repair fills "
        "(ImportConfig.max_fill_minutes): lines 4 and 5: gap of 418 min"
    )
    assert "; lines 6 and 7: gap of 1,019 min (" in str(caught.value)


def test_short_holes_are_bridged_and_counted(tmp_path):
    # Rows 00:00 … 00:05 and 00:15 … 00:20: a 10-minute hole, within max_gap_minutes (15).
    rows = plant_rows("2026-06-01T00:00", 6) + plant_rows("2026-06-01T00:15", 6)
    report = import_scada(write(tmp_path / "log.csv", HEADER, rows), tmp_path / "set")
    assert report.problems == () and len(report.dataset.frame) == 21
    # 00:06 … 00:14 lie inside the hole: 9 minutes without a row of their own.
    assert (report.minutes_bridged, report.minutes_interpolated) == (9, 0)
    assert report.dataset.manifest["minutes_bridged"] == 9
    assert report.as_dict()["minutes_bridged"] == 9
    lines = report.lines()
    assert lines[1] == "no problems found"
    assert lines[2] == (
        "bridged 9 minutes inside holes of up to 15 min (level interpolated, the rest held)"
    )
    # A 5-minute log: 4 of every 5 minutes are bridged.
    five = [f"2026-06-01T00:{m:02d},5.0,800,NP2" for m in range(0, 25, 5)]
    report = import_scada(write(tmp_path / "five.csv", HEADER, five), tmp_path / "five")
    assert report.minutes_bridged == 16 and len(report.dataset.frame) == 21


@pytest.mark.parametrize(
    ("cell", "header"),
    [
        ("2026-06-01T00:02,inf,800,NP2", HEADER),
        ("2026-06-01T00:02,-inf,800,NP2", HEADER),
        ("2026-06-01T00:02,5.0,-inf,NP2", HEADER),
        ("2026-06-01T00:02,5.0,inf,NP2", HEADER),
        ("2026-06-01T00:02,5.0,800,NP2,inf", HEADER + ",power_kw"),
        ("2026-06-01T00:02,5.0,800,NP2,-inf", HEADER + ",power_kw"),
    ],
)
def test_an_infinite_cell_is_one_problem(tmp_path, cell, header):
    extra = ",200" if header.endswith("power_kw") else ""
    rows = [r + extra for r in minutes("2026-06-01T00:00", 5)]
    rows[2] = cell
    log = write(tmp_path / "log.csv", header, rows)
    report = import_scada(log, tmp_path / "set", repair=True)
    assert dict(report.problem_counts) == {"number": 1} and len(report.problems) == 1
    assert report.problems[0].startswith("line 4: ") and "not a finite number" in report.problems[0]


def test_a_crlf_log_imports_with_the_right_line_numbers(tmp_path):
    rows = minutes("2026-06-01T00:00", 6)
    rows.insert(2, "")  # file line 4 is blank
    rows[4] = rows[4].replace("NP2", "NP9")  # file line 6
    log = tmp_path / "log.csv"
    log.write_bytes(("\r\n".join([HEADER, *rows]) + "\r\n").encode())
    with pytest.raises(
        InputError, match=r"1 problem \(1 unknown pump state\): line 6: unknown pump 'NP9'"
    ):
        import_scada(log, tmp_path / "set")
    report = import_scada(log, tmp_path / "set", repair=True)
    frame = report.dataset.frame
    assert report.rows_read == 6 and report.rows_dropped == 1 and len(frame) == 6
    assert frame["pump"].tolist() == ["NP2"] * 6  # no stray carriage return in the last column
    assert frame["demand_m3h"].tolist() == [800.0] * 6
    assert frame["tank_level_m"].iloc[:3].tolist() == pytest.approx([5.0, 5.01, 5.02])


def test_repair_with_no_valid_row_fails(tmp_path):
    log = write(tmp_path / "log.csv", HEADER, ["2026-06-01T00:00,11,800,NP2", "x,5,800,NP2"])
    with pytest.raises(InputError, match="no valid row left after dropping 2 bad rows"):
        import_scada(log, tmp_path / "set", repair=True)
    assert only_source_left(tmp_path)


# --------------------------------------------------------------------------- pump columns
def test_one_on_off_column_per_pump(tmp_path):
    rows = [
        "2026-06-01T00:00,5.0,800,1,0,0,0",
        "2026-06-01T00:01,5.0,800,false,true,FALSE,false",
        "2026-06-01T00:02,5.0,800,off,off,off,on",
        "2026-06-01T00:03,5.0,800,0,0,0,0",
    ]
    header = "timestamp,tank_level_m,demand_m3h,NP1,np2,NP3,NP4"
    frame = import_scada(write(tmp_path / "log.csv", header, rows), tmp_path / "set").dataset.frame
    assert frame["pump"].tolist() == ["NP1", "NP2", "NP4", "NOP"]


def test_two_pumps_at_once_and_unknown_states_are_bad_rows(tmp_path):
    rows = [
        "2026-06-01T00:00,5.0,800,1,0,0,0",
        "2026-06-01T00:01,5.0,800,1,0,1,0",
        "2026-06-01T00:02,5.0,800,0,maybe,0,0",
        "2026-06-01T00:03,5.0,800,1,1,1,0",
    ]
    header = "timestamp,tank_level_m,demand_m3h,NP1,NP2,NP3,NP4"
    log = write(tmp_path / "log.csv", header, rows)
    with pytest.raises(InputError) as caught:
        import_scada(log, tmp_path / "set")
    text = str(caught.value)
    assert "line 3: two pumps at once (NP1, NP3); the plant runs one pump at a time" in text
    assert "line 4: NP2 state 'maybe' is not on/off (1/0, true/false, on/off)" in text
    assert "line 5: 3 pumps at once (NP1, NP2, NP3)" in text
    assert only_source_left(tmp_path)


def test_pump_and_on_off_columns_together_are_refused(tmp_path):
    header = "timestamp,tank_level_m,demand_m3h,pump,NP1"
    log = write(tmp_path / "log.csv", header, ["2026-06-01T00:00,5.0,800,NP1,1"])
    with pytest.raises(InputError, match="both a pump column and on/off columns"):
        import_scada(log, tmp_path / "set")


# --------------------------------------------------------------------------- derived columns
def test_derived_flow_and_power_are_the_engines_operating_points(tmp_path, engine):
    levels = [0.4, 3.37, 6.13, 9.1, 9.995, 5.0]
    pumps = ["NP1", "NP2", "NP3", "NP4", "NP1", "NOP"]
    t0 = pd.Timestamp("2026-06-01")
    rows = [  # one row per hour: the level at the hour marks is the logged one
        f"{(t0 + pd.Timedelta(hours=i)).isoformat()},{lv},800,{p}"
        for i, (lv, p) in enumerate(zip(levels, pumps, strict=True))
    ]
    log = write(tmp_path / "log.csv", HEADER, rows)
    report = import_scada(log, tmp_path / "set", config=ImportConfig(max_gap_minutes=60))
    frame = report.dataset.frame.iloc[::60]
    for (_, row), level, pump in zip(frame.iterrows(), levels, pumps, strict=True):
        flow, power = engine.operating_point(level, pump)
        assert row["tank_level_m"] == pytest.approx(level)
        assert row["flow_m3h"] == pytest.approx(flow, rel=0.005, abs=1e-9)
        assert row["power_kw"] == pytest.approx(power, rel=0.005, abs=1e-9)
        assert row["energy_kwh"] == pytest.approx(row["power_kw"] / 60)
    assert frame["flow_m3h"].iloc[-1] == 0.0 and frame["power_kw"].iloc[-1] == 0.0
    assert [d.split()[0] for d in report.derived] == ["flow_m3h", "power_kw", "energy_kwh"]


def test_derived_demand_from_the_mass_balance_matches_a_simulated_log(tmp_path, engine):
    steps = 6 * 60
    t = np.arange(steps)
    demand = 900.0 + 300.0 * np.sin(2 * np.pi * t / steps)
    actions = np.where((t // 45) % 2 == 0, 2, 0)  # NP2 for 45 min, then 45 min off …
    engine.reset(5.0)
    trace = engine.run(actions, demand)
    times = pd.date_range("2026-06-01", periods=steps, freq="1min")
    log = pd.DataFrame(
        {
            "timestamp": times.strftime("%Y-%m-%dT%H:%M"),
            "tank_level_m": trace.tank_level_m,
            "flow_m3h": trace.flow_m3h,
            "pump": np.asarray(engine.actions)[actions],
            "power_kw": trace.power_kw,
        }
    )
    log.to_csv(tmp_path / "log.csv", index=False, float_format="%.9g")
    report = import_scada(tmp_path / "log.csv", tmp_path / "set")
    derived = report.dataset.frame["demand_m3h"].to_numpy()
    assert report.derived[0].startswith("demand_m3h from the tank's mass balance")
    inner = slice(10, steps - 10)  # the ends: a half window and a backward difference
    error = np.abs(derived[inner] - demand[inner]) / demand[inner]
    assert error.max() < 0.005
    assert derived.mean() == pytest.approx(demand.mean(), rel=0.01)


# --------------------------------------------------------------------------- time zones, files
def test_timestamps_with_an_offset_are_converted_to_plant_standard_time(tmp_path):
    rows = [
        "2026-06-01T01:00:00+02:00,5.0,800,NP2",  # summer time: 00:00 at +01:00
        "2026-05-31T23:01:00Z,5.0,800,NP2",  # UTC: 00:01
        "2026-06-01T00:02:00,5.0,800,NP2",  # naive: plant time as it is
        "2026-06-01T00:03:00+0100,5.0,800,NP2",
    ]
    log = write(tmp_path / "log.csv", HEADER, rows)
    frame = import_scada(log, tmp_path / "set").dataset.frame
    assert frame["timestamp"].tolist() == list(pd.date_range("2026-06-01", periods=4, freq="1min"))
    assert pd.DatetimeIndex(frame["timestamp"]).tz is None
    aware = write(tmp_path / "aware.csv", HEADER, rows[:2])
    utc = import_scada(aware, tmp_path / "utc", config=ImportConfig(utc_offset_hours=0))
    assert utc.dataset.frame["timestamp"].tolist() == [
        pd.Timestamp("2026-05-31T23:00"),
        pd.Timestamp("2026-05-31T23:01"),
    ]


def test_a_parquet_log_with_aware_timestamps_names_rows(tmp_path):
    times = pd.date_range("2026-06-01T01:00", periods=4, freq="1min", tz="Europe/Berlin")
    frame = pd.DataFrame(
        {
            "timestamp": times,
            "tank_level_m": [5.0, 5.1, 5.2, 5.3],
            "demand_m3h": [800.0, 810.0, 820.0, 830.0],
            "pump": pd.Categorical(["NP1", "NP1", "NOP", "NOP"]),
        }
    )
    frame.to_parquet(tmp_path / "log.parquet")
    result = import_scada(tmp_path / "log.parquet", tmp_path / "set").dataset.frame
    # 01:00 summer time in Berlin (+02:00) is 00:00 plant time (+01:00).
    assert result["timestamp"].iloc[0] == pd.Timestamp("2026-06-01T00:00")
    assert result["demand_m3h"].tolist() == [800.0, 810.0, 820.0, 830.0]
    frame.loc[2, "tank_level_m"] = np.nan
    frame.to_parquet(tmp_path / "bad.parquet")
    with pytest.raises(InputError, match="row 3: tank_level_m is empty"):
        import_scada(tmp_path / "bad.parquet", tmp_path / "bad")


def test_a_parquet_log_with_a_time_index_and_boolean_pump_columns(tmp_path):
    frame = pd.DataFrame(
        {
            "tank_level_m": [5.0, 5.1, 5.2],
            "flow_m3h": [1576.0, 0.0, 826.0],
            **{name: [False] * 3 for name in ("NP1", "NP2", "NP3", "NP4")},
        },
        index=pd.Index(pd.date_range("2026-06-01", periods=3, freq="1min"), name="Timestamp"),
    )
    frame.loc[frame.index[0], "NP1"] = True
    frame.loc[frame.index[2], "NP4"] = True
    frame.to_parquet(tmp_path / "log.parquet")
    report = import_scada(tmp_path / "log.parquet", tmp_path / "set")
    assert report.dataset.frame["pump"].tolist() == ["NP1", "NOP", "NP4"]
    assert report.derived[1].startswith("demand_m3h from the tank's mass balance")


def test_semicolons_and_decimal_commas(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text(
        "\ufefftimestamp;tank_level_m;demand_m3h;pump\n"
        "2026-06-01 00:00;5,25;812,5;NP1\n2026-06-01 00:01;5,5;800;off\n"
    )
    frame = import_scada(log, tmp_path / "set").dataset.frame
    assert frame["tank_level_m"].tolist() == [5.25, 5.5]
    assert frame["demand_m3h"].tolist() == [812.5, 800.0]
    assert frame["pump"].tolist() == ["NP1", "NOP"]


@pytest.mark.parametrize(
    ("header", "missing"),
    [
        ("timestamp,demand_m3h,pump", "tank_level_m"),
        ("timestamp,tank_level_m,pump", "demand_m3h or flow_m3h"),
        ("timestamp,tank_level_m,demand_m3h", r"pump \(or NP1, NP2, NP3, NP4\)"),
        ("timestamp,tank_level_m,demand_m3h,NP1,NP2", r"NP3, NP4 \(an on/off column for every"),
    ],
)
def test_a_missing_column_is_named_with_the_expected_header(tmp_path, header, missing):
    log = write(tmp_path / "log.csv", header, ["2026-06-01T00:00,5,800"])
    with pytest.raises(InputError, match=f"missing column\\(s\\) {missing}") as caught:
        import_scada(log, tmp_path / "set")
    assert "expected a header timestamp,tank_level_m,demand_m3h and/or flow_m3h,pump" in str(
        caught.value
    )
    assert only_source_left(tmp_path)


def test_unreadable_empty_and_absent_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        import_scada(tmp_path / "absent.csv", tmp_path / "set")
    with pytest.raises(InputError, match="is empty"):
        import_scada(write(tmp_path / "empty.csv", HEADER, []), tmp_path / "set")
    bad = write(tmp_path / "bad.csv", HEADER, ["2026-06-01T00:00,5,800,NP1,extra,fields"])
    with pytest.raises(InputError, match="line 2: more fields than the header's 4"):
        import_scada(bad, tmp_path / "set")
    later = write(tmp_path / "later.csv", HEADER, ["2026-06-01T00:00,5,800,NP1", "1,2,3,4,5"])
    with pytest.raises(InputError, match=r"cannot be read \(.*Expected 4 fields in line 3"):
        import_scada(later, tmp_path / "set")


def test_an_existing_set_is_replaced_only_with_overwrite(tmp_path):
    log = write(tmp_path / "log.csv", HEADER, minutes("2026-06-01T00:00", 3))
    import_scada(log, tmp_path / "set")
    with pytest.raises(InputError, match="not empty"):
        import_scada(log, tmp_path / "set")
    write(tmp_path / "log.csv", HEADER, minutes("2026-06-01T00:00", 5))
    assert len(import_scada(log, tmp_path / "set", overwrite=True).dataset.frame) == 5


def test_report_lines_and_json(tmp_path):
    rows = minutes("2026-06-01T00:00", 5)
    rows[1] = rows[1].replace("NP2", "NP5")
    log = write(tmp_path / "log.csv", HEADER, rows)
    report = import_scada(log, tmp_path / "set", repair=True)
    lines = report.lines()
    assert lines[0] == (
        "read log.csv: 5 rows, every 1 min (median) → 5 steps of 60 s from "
        "2026-06-01 00:00:00 to 2026-06-01 00:04:00"
    )
    assert lines[1] == "1 problem: 1 unknown pump state"
    assert lines[2] == "  line 3: unknown pump 'NP5'; expected one of NOP, NP1, NP2, NP3, NP4"
    assert lines[-1].startswith(f"wrote {tmp_path / 'set'}: train 5, eval 0, test 0 rows")
    data = json.loads(json.dumps(report.as_dict()))
    assert data["rows_dropped"] == 1 and data["problems"] == list(report.problems)
    assert data["sha256"] == report.dataset.sha256 and data["rows"] == 5


def test_config_is_checked():
    with pytest.raises(InputError, match="max gap 0 min"):
        ImportConfig(max_gap_minutes=0)
    with pytest.raises(InputError, match="UTC offset"):
        ImportConfig(utc_offset_hours=math.inf)
    with pytest.raises(InputError, match="max fill 0 min"):
        ImportConfig(max_fill_minutes=0)
    with pytest.raises(InputError, match="max fill"):
        ImportConfig(max_fill_minutes=math.inf)
