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


def test_the_rate_loop_flies_by_the_erred_rate() -> None:
    """``sensing.rate_error_std_rad_s`` with a correlation time of 1e4 s (constant over the
    20 s run, its first draw e0, rebuilt from the same seed and stream; seed 0: e0 =
    (-0.0056, 0.0103, 0.0123) rad/s): the law's gyro reads true + e0 and the vehicle flies
    the sent rate - e0, so the mean of true - sent over the run is -e0, to 1e-3 rad/s
    (the rate loop's lag on the changing commands: 2.2e-4 without the error)."""
    from dataclasses import replace

    from sim_bridge.scenes import Scene, scenario_dict
    from sim_bridge.simulate import GaussMarkov, load_scenario, run

    std = (0.02, 0.02, 0.02)
    sc = scenario_dict(Scene("realistic"))
    sc["sensing"].update(rate_error_std_rad_s=list(std), rate_error_tau_s=1e4)
    sc.setdefault("daemon", {})["attitude_tracking"] = False
    sc["simulation"]["seed"] = 0
    s = load_scenario(sc)
    e0 = GaussMarkov(np.array(std), 1e4, s.world.sensing.physics_dt_s, 0, 3).x
    r = run(s, duration_s=20.0)
    d = (r.omega_B_rad_s - r.omega_sp_B_rad_s)[50:].mean(axis=0)
    assert np.min(np.abs(e0)) > 5e-3  # a draw that tells the sign apart
    assert np.all(np.abs(d + e0) < 1e-3), (d, e0)
    clean = run(replace(s, world=replace(s.world, sensing=replace(
        s.world.sensing, rate_error_std_rad_s=(0.0, 0.0, 0.0)))), duration_s=20.0)
    dc = (clean.omega_B_rad_s - clean.omega_sp_B_rad_s)[50:].mean(axis=0)
    assert np.all(np.abs(dc) < 5e-4)  # the lag alone (measured 2.2e-4)
    with pytest.raises(ValueError, match="rate_error_std_rad_s"):
        SensingParams(rate_error_std_rad_s=(0.6, 0.0, 0.0))
