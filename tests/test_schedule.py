import pandas as pd
import pytest

from simulator.errors import InputError
from simulator.schedule import (
    demand_for_steps,
    read_demand,
    read_schedule,
    schedule_actions,
    step_times,
)

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")


def test_each_row_holds_until_the_next_and_a_step_takes_the_row_at_its_start(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(
        "timestamp,pump\n2026-06-01T00:00,np2\n2026-06-01T00:03:30, NOP\n2026-06-01T00:05,NP4\n"
    )
    times = step_times(pd.Timestamp("2026-06-01T00:01"), 8 / 1440, 60)
    actions = schedule_actions(read_schedule(path, ACTIONS), times)
    # 00:01 00:02 00:03 → NP2; 00:04 → NOP (switched at 00:03:30); 00:05… → NP4
    assert actions.tolist() == [2, 2, 2, 0, 4, 4, 4, 4]


def test_demand_holds_and_must_cover_the_period(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("timestamp,demand_m3h\n2026-06-01T00:00,500\n2026-06-01T01:00,900\n")
    series = read_demand(path, (1850, 1450))
    two_hours = step_times(pd.Timestamp("2026-06-01"), 2 / 24, 60)
    demand = demand_for_steps(series, two_hours)
    assert demand[:60].tolist() == [500.0] * 60 and demand[60:].tolist() == [900.0] * 60
    with pytest.raises(InputError, match="before the last step"):
        demand_for_steps(series, step_times(pd.Timestamp("2026-06-01"), 3 / 24, 60))


def test_time_zones_must_agree(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("timestamp,pump\n2026-06-01T00:00+01:00,NP2\n")
    times = step_times(pd.Timestamp("2026-06-01T00:00"), 1, 60)
    with pytest.raises(InputError, match="carry a time zone but the start does not"):
        schedule_actions(read_schedule(path, ACTIONS), times)


def test_parquet_demand(tmp_path):
    path = tmp_path / "d.parquet"
    frame = pd.DataFrame(
        {
            "timestamp": pd.date_range("2026-06-01", periods=3, freq="1h"),
            "demand_m3h": [1.0, 2.0, 3.0],
        }
    )
    frame.to_parquet(path)
    assert read_demand(path)["demand_m3h"].tolist() == [1.0, 2.0, 3.0]
