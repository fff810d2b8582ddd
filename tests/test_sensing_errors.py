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


def test_the_emulator_reports_and_flies_the_erred_rate() -> None:
    """The emulator (PX4 flavour, hovering) with a constant rate error e0 (correlation
    time 1e4 s, its first draw): ATTITUDE's rates read the truth + e0 exactly (no gyro
    noise configured), and the rate loop is commanded the outer loop's rate - e0."""
    from dataclasses import replace

    from sim_bridge.emulator import Emulator
    from sim_bridge.emulator_config import load_emulator
    from sim_bridge.gauss_markov import GaussMarkov
    from sim_bridge.world_config import load_world

    cfg, doc = load_emulator(None, "px4")
    w = load_world(doc, source=cfg.source)
    std = np.array([0.02, 0.01, 0.005])
    w = replace(w, sensing=replace(w.sensing, rate_error_std_rad_s=tuple(std),
                                   rate_error_tau_s=1e4, gyro_noise_rad_s=0.0,
                                   gyro_bias_rad_s=(0.0, 0.0, 0.0)))
    e = Emulator(w, cfg)
    e0 = GaussMarkov(std, 1e4, w.sensing.physics_dt_s, cfg.faults.seed, 4).x
    for _ in range(500):  # 0.5 s
        e.step()
    v = e.view()
    # 500 steps of a 1e4 s process: the first draw moved by about 0.02 sqrt(2 dt / tau
    # x 500) = 2e-4 at most on roll
    assert np.abs(e._e_rate - e0).max() < 1e-3
    assert np.allclose(v.gyro_B_rad_s - e.state.omega_B_rad_s, e._e_rate, atol=1e-12)
    # the rate loop's command is set at the outer loop's last tick, e moved by ~1e-5 since
    assert np.allclose(e.cmd.omega_sp_B_rad_s, e.omega_sp - e._e_rate, atol=1e-4)
    assert not np.allclose(e.cmd.omega_sp_B_rad_s, e.omega_sp, atol=1e-3)  # e0 is in it
    assert np.min(np.abs(e0)) > 1e-3
