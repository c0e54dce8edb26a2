"""The quantile demand forecaster: accuracy against the seasonal naive, the band's coverage,
no leakage, the Forecast container, the pinball loss, files and input errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from policies.forecast import (
    DemandForecaster,
    Forecast,
    ForecastConfig,
    evaluate_forecaster,
    pinball_loss,
    seasonal_naive,
)
from simulator.demand import generate_demand
from simulator.errors import InputError

WEEKS = 11  # 8 to train, 3 held out
TRAIN_WEEKS = 8


@pytest.fixture(scope="module")
def demand() -> pd.Series:
    """11 weeks of 1-minute generated demand (m³/h) from Monday 4 March 2019, seed 3."""
    frame = generate_demand("2019-03-04", WEEKS * 7, seed=3)
    return pd.Series(frame["demand_m3h"].to_numpy(), index=pd.DatetimeIndex(frame["timestamp"]))


@pytest.fixture(scope="module")
def split(demand: pd.Series) -> pd.Timestamp:
    return demand.index[0] + pd.Timedelta(weeks=TRAIN_WEEKS)


@pytest.fixture(scope="module")
def forecaster(demand: pd.Series, split: pd.Timestamp) -> DemandForecaster:
    return DemandForecaster.fit(demand, ForecastConfig(), end=split)


@pytest.fixture(scope="module")
def held_out(forecaster: DemandForecaster, demand: pd.Series, split: pd.Timestamp):
    end = demand.index[-1] + pd.Timedelta(minutes=1)
    return evaluate_forecaster(forecaster, demand, split, end, hours=24, origin_every_hours=6)


def test_fit_trains_only_on_targets_before_end(forecaster, split):
    assert pd.Timestamp(forecaster.meta["targets"][1]) <= split
    assert forecaster.meta["rows"] > 10_000
    assert forecaster.meta["calibration"]["held_out_rows"] > 1000


def test_beats_seasonal_naive_on_held_out_weeks(held_out):
    print(held_out.as_dict())
    assert held_out.origins == 4 * 20 + 1  # every 6 h of 3 weeks, each with 24 h before the end
    assert held_out.mape_pct < held_out.naive_mape_pct
    assert held_out.pinball[0.5] < held_out.naive_pinball_50


def test_p10_p90_band_covers_70_to_90_percent(held_out):
    assert 70.0 <= held_out.coverage_pct <= 90.0
    assert held_out.mean_width_m3h > 0


def test_quantiles_monotone_and_shapes(forecaster, demand, split):
    origins = pd.date_range(split, periods=10, freq="7h15min")
    forecast = forecaster.predict(demand, origins, hours=48)
    assert forecast.values.shape == (10, 3, 192)
    assert np.all(np.diff(forecast.values, axis=1) >= 0)
    assert np.all(forecast.values >= 0)
    assert forecast.quantiles == (0.1, 0.5, 0.9)
    assert list(forecast.times(3)[:2]) == [origins[3], origins[3] + pd.Timedelta(minutes=15)]
    with pytest.raises(InputError, match=r"no quantile 0\.25"):
        forecast.quantile(0.25)


def test_batched_equals_one_by_one(forecaster, demand, split):
    origins = pd.DatetimeIndex([split, split + pd.Timedelta(hours=13, minutes=30)])
    both = forecaster.predict(demand, origins, hours=6)
    for b, origin in enumerate(origins):
        one = forecaster.predict(demand, [origin], hours=6)
        np.testing.assert_allclose(one.values[0], both.values[b])


def test_no_leakage_from_history_at_or_after_the_origin(forecaster, demand, split):
    origin = split + pd.Timedelta(days=2, hours=7, minutes=45)
    base = forecaster.predict(demand, [origin], hours=24).values
    after = demand.copy()
    after[after.index >= origin] *= 3.0
    np.testing.assert_array_equal(forecaster.predict(after, [origin], hours=24).values, base)
    truncated = demand[demand.index < origin]
    np.testing.assert_array_equal(forecaster.predict(truncated, [origin], hours=24).values, base)
    np.testing.assert_array_equal(
        seasonal_naive(after, [origin], 24, 15), seasonal_naive(demand, [origin], 24, 15)
    )
    before = demand.copy()
    window = (before.index >= origin - pd.Timedelta(hours=3)) & (before.index < origin)
    before[window] *= 1.5
    assert not np.array_equal(forecaster.predict(before, [origin], hours=24).values, base)


def test_seasonal_naive_is_the_step_one_week_earlier(demand, split):
    naive = seasonal_naive(demand, [split], 2, 15)
    week_ago = demand[split - pd.Timedelta(days=7) : split - pd.Timedelta(days=7, hours=-2)]
    expected = week_ago.iloc[:-1].to_numpy().reshape(8, 15).mean(axis=1)
    np.testing.assert_allclose(naive[0], expected)


def test_per_step_holds_each_value_over_its_step():
    values = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    forecast = Forecast(pd.DatetimeIndex(["2020-01-01", "2020-01-02"]), 15, (0.1, 0.5, 0.9), values)
    fine = forecast.per_step(0.5, 60)
    assert fine.shape == (2, 4 * 15)
    np.testing.assert_array_equal(fine[1, :15], np.full(15, values[1, 1, 0]))
    np.testing.assert_array_equal(fine[0, 15:30], np.full(15, values[0, 1, 1]))
    np.testing.assert_array_equal(forecast.per_step(0.1, 900), values[:, 0, :])
    with pytest.raises(InputError, match="does not divide"):
        forecast.per_step(0.5, 7)


def test_pinball_loss_by_hand():
    # q = 0.9: errors y − ŷ = 2, −1, 0 → 0.9·2, 0.1·1, 0 → mean (1.8 + 0.1 + 0) / 3
    assert pinball_loss([10.0, 5.0, 3.0], [8.0, 6.0, 3.0], 0.9) == pytest.approx(1.9 / 3)
    # q = 0.1: 0.1·2, 0.9·1, 0 → (0.2 + 0.9) / 3
    assert pinball_loss([10.0, 5.0, 3.0], [8.0, 6.0, 3.0], 0.1) == pytest.approx(1.1 / 3)
    with pytest.raises(InputError):
        pinball_loss([1.0], [1.0], 1.0)


def test_save_load_round_trip(forecaster, demand, split, tmp_path):
    path = forecaster.save(tmp_path / "forecaster.joblib")
    manifest = json.loads((tmp_path / "forecaster.joblib.json").read_text())
    assert manifest["format"] == "pumpsched-demand-forecaster" and manifest["version"] == 1
    loaded = DemandForecaster.load(path)
    assert loaded.config == forecaster.config
    assert loaded.factors == forecaster.factors
    origins = pd.date_range(split, periods=5, freq="D")
    np.testing.assert_array_equal(
        loaded.predict(demand, origins).values, forecaster.predict(demand, origins).values
    )


def test_load_rejects_corrupt_and_foreign_files(forecaster, tmp_path):
    path = forecaster.save(tmp_path / "f.joblib")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="hash"):
        DemandForecaster.load(path)
    (tmp_path / "f.joblib.json").write_text('{"format": "pumpsched-simil", "version": 1}')
    with pytest.raises(InputError, match="not a pumpsched demand forecaster"):
        DemandForecaster.load(path)
    (tmp_path / "f.joblib.json").write_text("not json")
    with pytest.raises(InputError, match="not JSON"):
        DemandForecaster.load(path)
    with pytest.raises(InputError, match="no such file"):
        DemandForecaster.load(tmp_path / "missing.joblib")
    other = tmp_path / "other.joblib"
    other.write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match="manifest"):
        DemandForecaster.load(other)


def test_predict_input_errors(forecaster, demand, split):
    early = demand.index[0] + pd.Timedelta(days=6)
    with pytest.raises(InputError, match=f"origin {early}: needs 7 days of history"):
        forecaster.predict(demand, [early])
    with pytest.raises(InputError, match=r"49 h.*horizon of 48 h"):
        forecaster.predict(demand, [split], hours=49)
    with pytest.raises(InputError, match="not on the 15-min step grid"):
        forecaster.predict(demand, [split + pd.Timedelta(minutes=5)])
    with pytest.raises(InputError, match="no demand in the step before it"):
        forecaster.predict(demand[demand.index < split - pd.Timedelta(hours=2)], [split])


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"quantiles": (0.0, 0.5, 0.9)}, "within \\(0, 1\\)"),
        ({"quantiles": (0.1, 0.5, 1.2)}, "within \\(0, 1\\)"),
        ({"quantiles": (0.9, 0.5)}, "strictly increasing"),
        ({"quantiles": (0.1, 0.9)}, "0.5"),
        ({"step_minutes": 7}, "divide 60"),
        ({"horizon_hours": 200.0}, "horizon_hours"),
        ({"calibration_fraction": 0.9}, "calibration_fraction"),
    ],
)
def test_config_rejects(changes, match):
    with pytest.raises(InputError, match=match):
        ForecastConfig(**changes)
