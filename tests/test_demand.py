import numpy as np
import pandas as pd
import pytest
from wntr.library import DemandPatternLibrary

from simulator.demand import DemandCurveConfig, default_demand_m3h, hourly_multipliers


def test_hourly_multipliers_are_the_documented_blend_of_wntr_patterns():
    library = DemandPatternLibrary()
    expected = np.zeros(24)
    for name, weight in DemandCurveConfig().blend:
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
