import numpy as np
import pandas as pd
import pytest
from wntr.library import DemandPatternLibrary

from simulator.demand import (
    DemandConfig,
    default_demand_m3h,
    generate_demand,
    holidays,
    hourly_multipliers,
)


def test_hourly_multipliers_are_the_documented_blend_of_wntr_patterns():
    library = DemandPatternLibrary()
    expected = np.zeros(24)
    for name, weight in DemandConfig().blend:
        m = np.asarray(library.get_pattern(name)["multipliers"], dtype=float)
        expected += weight * m / m.mean()
    expected /= expected.mean()
    assert hourly_multipliers() == pytest.approx(expected)
    assert hourly_multipliers().mean() == pytest.approx(1.0)


@pytest.mark.parametrize("step_seconds", [60, 300, 900])
def test_every_day_delivers_the_configured_volume(step_seconds):
    times = pd.date_range("2026-03-01", periods=3 * 86_400 // step_seconds, freq=f"{step_seconds}s")
    demand = default_demand_m3h(times, step_seconds)
    daily = demand.reshape(3, -1).sum(axis=1) * step_seconds / 3600.0
    assert daily == pytest.approx([20_000.0] * 3, rel=1e-12)
    # a diurnal shape: night minimum well below the evening peak
    assert demand.min() < 0.6 * demand.mean() < demand.max() / 2


def test_demand_depends_on_time_of_day_only():
    times = pd.date_range("2026-03-01 06:30", periods=10, freq="60s")
    later = times + pd.Timedelta(days=17)
    assert default_demand_m3h(times, 60) == pytest.approx(default_demand_m3h(later, 60))


@pytest.fixture(scope="module")
def three_years():
    frame = generate_demand("2019-01-01", 1096, seed=11)
    return frame.set_index("timestamp")["demand_m3h"]


def test_generated_demand_is_reproducible_and_per_minute():
    a = generate_demand("2019-05-01", 3, seed=5)
    b = generate_demand("2019-05-01", 3, seed=5)
    c = generate_demand("2019-05-01", 3, seed=6)
    assert len(a) == 3 * 1440
    assert (a["timestamp"].diff().dropna() == pd.Timedelta(minutes=1)).all()
    assert a["demand_m3h"].to_numpy() == pytest.approx(b["demand_m3h"].to_numpy(), abs=0)
    assert np.abs(a["demand_m3h"] - c["demand_m3h"]).mean() > 10.0
    assert (a["demand_m3h"] > 0).all()


def test_generated_volumes_match_the_water_works(three_years):
    daily = three_years.resample("D").sum() / 60.0  # m³ per day
    assert daily.mean() == pytest.approx(20_000, rel=0.02)  # the reference plant: ~20,000 m³/day
    assert 27_000 < daily.max() < 36_000  # hot days: ~30,000 m³
    by_month = daily.groupby(daily.index.month).mean()
    assert by_month[[6, 7, 8]].mean() > 1.10 * by_month[[12, 1, 2]].mean()


def test_weekends_and_holidays_draw_less_and_later(three_years):
    daily = three_years.resample("D").sum() / 60.0
    weekday = daily.index.day_of_week
    ordinary = daily[weekday < 5]
    assert daily[weekday == 6].mean() / ordinary.mean() == pytest.approx(0.92, abs=0.02)
    days = holidays(range(2019, 2022))
    on_holidays = daily[[d.date() in days for d in daily.index]]
    assert len(on_holidays) == 33  # 11 holidays a year in Rhineland-Palatinate
    assert on_holidays.mean() < 0.96 * ordinary.mean()
    # the morning rise comes later on Sundays: less water drawn 06:00–08:00
    minute = three_years.index.hour * 60 + three_years.index.minute
    morning = (minute >= 360) & (minute < 480)
    dow = three_years.index.day_of_week
    assert three_years[morning & (dow == 6)].mean() < 0.85 * three_years[morning & (dow < 5)].mean()


def test_minute_noise_is_autocorrelated(three_years):
    one_day = three_years.iloc[: 7 * 1440].to_numpy()
    smooth = pd.Series(one_day).rolling(61, center=True).mean().to_numpy()
    residual = (one_day / smooth - 1.0)[100:-100]
    lag1 = np.corrcoef(residual[:-1], residual[1:])[0, 1]
    assert lag1 > 0.8  # AR(1) with 0.98 per minute, minus what the smoothing takes
    assert 0.01 < residual.std() < 0.06


def test_holiday_calendar():
    days = holidays([2019])
    import datetime as dt

    assert dt.date(2019, 4, 22) in days  # Easter Monday
    assert dt.date(2019, 6, 20) in days  # Corpus Christi (Rhineland-Palatinate)
    assert dt.date(2019, 11, 1) in days  # All Saints' Day
    assert dt.date(2019, 6, 20) not in holidays([2019], region="DE")
    with pytest.raises(ValueError, match="holiday region"):
        holidays([2019], region="XX")
