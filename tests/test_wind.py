"""Wind: deterministic, pure in t, statistics as parametrised, scripted gusts."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.wind import GustEvent, WindParams, gust_at, wind_at


def test_calm_and_mean() -> None:
    assert np.array_equal(wind_at(3.0, WindParams()), np.zeros(3))
    assert np.array_equal(wind_at(3.0, WindParams(mean_W_m_s=(2.0, -1.0, 0.5))),
                          [2.0, -1.0, 0.5])


def test_pure_deterministic_and_order_independent() -> None:
    p = WindParams(mean_W_m_s=(1.0, 0.0, 0.0), gust_amplitude_m_s=2.0, gust_period_s=8.0,
                   turbulence_std_m_s=0.5, seed=3)
    ts = np.linspace(0.0, 100.0, 501)
    a = np.array([wind_at(t, p) for t in ts])
    b = np.array([wind_at(t, p) for t in ts[::-1]])[::-1]
    assert np.array_equal(a, b)
    c = np.array([wind_at(t, WindParams(**{**p.__dict__, "seed": 4})) for t in ts])
    assert np.max(np.abs(a - c)) > 0.1  # the seed matters


def test_turbulence_std_and_band_limit() -> None:
    p = WindParams(turbulence_std_m_s=0.7, seed=11)
    dt = 0.05
    W = np.array([wind_at(t, p) for t in np.arange(0.0, 4000.0, dt)])
    assert np.allclose(W.mean(axis=0), 0.0, atol=0.1)
    assert np.allclose(W.std(axis=0), 0.7, rtol=0.1)
    # band limited at 2 Hz: |dW/dt| bounded by sum_i a_i w_i
    assert np.max(np.abs(np.diff(W, axis=0))) / dt < 0.7 * np.sqrt(2) * 2 * np.pi * 2.0 * 4


def test_periodic_one_minus_cos_gusts() -> None:
    p = WindParams(gust_amplitude_m_s=3.0, gust_period_s=10.0, seed=1)
    assert np.allclose(wind_at(0.0, p), 0.0)
    peak = wind_at(2.5, p)  # mid-gust: P/4
    assert np.linalg.norm(peak) == pytest.approx(3.0, rel=1e-12)
    assert peak[2] == 0.0  # horizontal
    assert np.allclose(wind_at(7.0, p), 0.0)  # calm second half
    q = wind_at(1.25, p)
    assert np.linalg.norm(q) == pytest.approx(1.5, rel=1e-12)  # 1-cos half-height
    # each gust has its own seeded direction
    d0 = peak / 3.0
    d1 = wind_at(12.5, p) / 3.0
    assert abs(float(d0 @ d1)) < 0.9999


def test_scripted_gust_event() -> None:
    ev = GustEvent(start_s=10.0, duration_s=2.0, amplitude_W_m_s=(0.0, 3.0, 0.0))
    assert np.array_equal(gust_at(9.999, ev), np.zeros(3))
    assert np.array_equal(gust_at(10.0, ev), [0.0, 3.0, 0.0])
    assert np.array_equal(gust_at(11.9, ev), [0.0, 3.0, 0.0])
    assert np.array_equal(gust_at(12.0, ev), np.zeros(3))
    smooth = GustEvent(10.0, 2.0, (3.0, 0.0, 0.0), shape="1-cos")
    assert gust_at(11.0, smooth)[0] == pytest.approx(3.0)
    assert gust_at(10.5, smooth)[0] == pytest.approx(1.5)
    p = WindParams(mean_W_m_s=(1.0, 0.0, 0.0))
    assert np.allclose(wind_at(11.0, p, (ev, smooth)), [4.0, 3.0, 0.0])


def test_bad_wind_params() -> None:
    with pytest.raises(ValueError, match="gust_period_s"):
        WindParams(gust_period_s=0.0)
    with pytest.raises(ValueError, match="seed"):
        WindParams(seed=-1)
    with pytest.raises(ValueError, match="mean_W_m_s"):
        WindParams(mean_W_m_s=(1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="duration_s"):
        GustEvent(0.0, 0.0, (1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="shape"):
        GustEvent(0.0, 1.0, (1.0, 0.0, 0.0), shape="square")
    with pytest.raises(ValueError, match="t_s"):
        wind_at(float("nan"), WindParams())
