"""`sim-bridge sweep`: a row that a monitor ends says when, why and how far the vehicle was
from the set point then, whichever monitor it was (the law's, ticked with the law, or the
sink monitor, sampled between ticks)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.sweep import sweep_hover_thrust
from tests.test_sim_one_controller import realistic


def test_a_sink_trip_between_ticks_is_a_row_with_its_time_and_error() -> None:
    """-45 % (beyond the hover estimate's +35 %): the sink monitor trips at 0.15 s, a
    VFR_HUD sample between the ticks at 0.14 and 0.16 s: the row's error is the last
    tick's (the start is 2.69 m away, and 0.11 s of 4.4 m/s^2 moves the vehicle 2.7 cm);
    0 %: no trip in the 2 s run."""
    res = sweep_hover_thrust(realistic(), [-0.45, 0.0], workers=2, progress=False)
    low, zero = res.rows
    assert low.failsafe is not None and "thrust below the model" in low.failsafe
    assert low.failsafe_t_s == pytest.approx(0.15)
    assert low.error_at_failsafe_m == pytest.approx(res.initial_error_m, abs=0.04)
    assert not low.converged and zero.failsafe is None
    assert np.isfinite(low.error_at_failsafe_m)
