"""The simulator's wandering attitude-estimate error (sensing.attitude_error_std_deg,
sim_bridge.simulate.AttitudeError): a first-order Gauss-Markov process per axis, with
known answers for its stationary std and its autocorrelation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.frames import R_WB_to_euler
from sim_bridge.simulate import AttitudeError
from sim_bridge.world_config import SensingParams


def test_the_error_has_its_std_and_correlation_time() -> None:
    """std (0.8, 0.5, 0) deg, tau 2 s, stepped at 10 ms for 2000 s (1000 correlation
    times): the sample std is within 10 % of the configured one (the estimate's
    relative error is about sqrt(tau / T) = 3 %, 3x that allowed), the lag-tau
    autocorrelation within 0.1 of exp(-1) = 0.37, the yaw axis exactly zero."""
    sens = SensingParams(attitude_error_std_deg=(0.8, 0.5, 0.0), attitude_error_tau_s=2.0)
    err = AttitudeError(sens, dt_s=0.01, seed=3)
    x = np.degrees(np.array([R_WB_to_euler(err.step()) for _ in range(200_000)]))
    assert x[:, 0].std() == pytest.approx(0.8, rel=0.1)
    assert x[:, 1].std() == pytest.approx(0.5, rel=0.1)
    assert np.all(np.abs(x[:, 2]) < 1e-9)
    lag = 200  # tau / dt
    r = np.corrcoef(x[:-lag, 0], x[lag:, 0])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.1)


def test_no_error_is_off_and_bad_values_are_refused() -> None:
    assert AttitudeError(SensingParams(), dt_s=0.001, seed=0).off
    for bad in ({"attitude_error_std_deg": (-1.0, 0.0, 0.0)},
                {"attitude_error_std_deg": (0.0, 11.0, 0.0)},
                {"attitude_error_tau_s": 0.0}):
        with pytest.raises(ValueError, match="attitude_error"):
            SensingParams(**bad)
