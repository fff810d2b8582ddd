"""The daemon's failsafe monitors (companion/daemon/failsafe.py), one vehicle and a batch:
each monitor trips at the time its threshold says, names itself and its value, latches,
and the batch form gives the same answer as the one-vehicle form."""

from __future__ import annotations

import numpy as np
import pytest

from companion.daemon import failsafe
from companion.daemon.failsafe import FailsafeBatch, FailsafeParams, FailsafeState

P = FailsafeParams(sigma_min=0.15, q_low_max_s=0.5, saturation_max_s=2.0, delta1_max=2.5)
DT = 0.02  # the daemon's 50 Hz tick
OK = dict(lam=0.4, sat=False, d1=0.3)  # a healthy tick: Q(xi*) ~ 0.40, small image error


def _run(ticks: list[dict[str, float]]) -> tuple[FailsafeState, FailsafeBatch]:
    s, b = FailsafeState(), FailsafeBatch.start((1,))
    for i, tk in enumerate(ticks):
        t = i * DT
        s = failsafe.update(s, P, t, tk["lam"], bool(tk["sat"]), tk["d1"])
        b = failsafe.update_batch(b, P, t, np.array([tk["lam"]]), np.array([bool(tk["sat"])]),
                                  np.array([tk["d1"]]))
    return s, b


def _same(s: FailsafeState, b: FailsafeBatch) -> None:
    code = 0 if s.monitor is None else failsafe.MONITORS.index(s.monitor) + 1
    assert int(b.code[0]) == code
    if code:
        assert float(b.tripped_at_s[0]) == pytest.approx(s.tripped_at_s, abs=1e-12)
        assert float(b.value[0]) == pytest.approx(s.value, abs=1e-12)


def test_healthy_ticks_never_trip() -> None:
    s, b = _run([OK] * 500)  # 10 s
    assert s.tripped is None and s.monitor is None
    _same(s, b)


def test_image_error_trips_at_once() -> None:
    s, b = _run([OK] * 10 + [dict(OK, d1=2.6)] + [OK] * 5)
    assert s.monitor == "delta1" and s.tripped_at_s == pytest.approx(10 * DT)
    assert s.value == pytest.approx(2.6) and "delta1" in s.tripped
    _same(s, b)
    s, _ = _run([dict(OK, d1=2.49)] * 50)  # just inside the bound: no trip
    assert s.tripped is None
    s, _ = _run([dict(OK, d1=float("nan"))])  # a NaN image error is not "inside"
    assert s.monitor == "delta1"


def test_q_low_trips_after_q_low_max_s_and_a_shorter_dip_is_tolerated() -> None:
    low = dict(OK, lam=0.1)
    s, b = _run([OK] * 5 + [low] * 20 + [OK] * 50)  # a 0.4 s dip (< 0.5 s): tolerated
    assert s.tripped is None
    _same(s, b)
    s, b = _run([OK] * 5 + [low] * 40)  # low from t = 0.1 s: trips at 0.6 s
    assert s.monitor == "q_low" and s.tripped_at_s == pytest.approx(5 * DT + 0.5)
    assert s.value == pytest.approx(0.1) and "lambda_min" in s.tripped
    _same(s, b)


def test_saturation_trips_after_saturation_max_s() -> None:
    sat = dict(OK, sat=True)
    s, _ = _run([OK] * 5 + [sat] * 95 + [OK] + [sat] * 95)  # two 1.9 s spells: no trip
    assert s.tripped is None
    s, b = _run([OK] * 5 + [sat] * 120)  # saturated from 0.1 s: trips at 2.1 s
    assert s.monitor == "saturation" and s.tripped_at_s == pytest.approx(5 * DT + 2.0)
    assert s.value == pytest.approx(2.0) and "saturated" in s.tripped
    _same(s, b)


def test_trip_is_latched_and_first_cause_kept() -> None:
    s, b = _run([OK] * 3 + [dict(OK, d1=3.0)] + [dict(OK, lam=0.0, sat=True)] * 200)
    assert s.monitor == "delta1" and s.tripped_at_s == pytest.approx(3 * DT)
    _same(s, b)


def test_batch_entries_are_independent() -> None:
    b = FailsafeBatch.start((3,))
    for i in range(60):
        t = i * DT
        b = failsafe.update_batch(b, P, t, np.array([0.4, 0.1, 0.4]),
                                  np.array([False, False, False]),
                                  np.array([0.3, 0.3, 3.0 if i == 7 else 0.3]))
    assert b.code.tolist() == [0, 2, 1]
    np.testing.assert_allclose(b.tripped_at_s[1:], [0.5, 7 * DT])
    assert np.isnan(b.tripped_at_s[0])
