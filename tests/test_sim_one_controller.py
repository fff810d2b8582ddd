"""`sim-bridge simulate` runs the daemon's own tick (companion.daemon.lawrun): its
attitude tracking is on, and a failsafe ends the run as it ends a flight, with
metrics.json saying when, which monitor and its value. Short runs (2 s simulated)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml

from companion.daemon import lawrun
from companion.frames import euler_to_R_WB
from companion.ibvs.features import bearings_from_points
from sim_bridge.sim_metrics import compute_metrics
from sim_bridge.simulate import load_scenario, run, simulate_to_dir

REAL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs",
                    "realistic.yaml")


def realistic(**daemon) -> dict:
    with open(REAL, encoding="utf-8") as fh:
        d = yaml.safe_load(fh)
    d["simulation"]["duration_s"] = 2.0
    if daemon:
        d["daemon"] = daemon
    return d


def test_attitude_tracking_runs_in_simulation():
    """The daemon's default attitude tracking (on, 2 1/s) acts on the realistic plant (50 ms
    rate loop: the attitude lags the integral of the law's rates)."""
    res = run(load_scenario(realistic()))
    corr = np.linalg.norm(res.tracking_corr_B_rad_s, axis=1)
    assert corr.max() > 1e-4  # measured ~3e-3 rad/s in the first 2 s
    assert res.failsafe_cause is None
    off = run(load_scenario(realistic(attitude_tracking=False)))
    assert np.all(off.tracking_corr_B_rad_s == 0.0)
    # the correction is sent: the flights differ by about its size
    diff = np.linalg.norm(res.omega_sp_B_rad_s - off.omega_sp_B_rad_s, axis=1)
    assert diff.max() > 0.3 * corr.max()


def test_a_failsafe_ends_the_run_and_metrics_say_when_and_why(tmp_path):
    """sigma_min 0.5 above the start's lambda_min(Q) (0.18): the Q > sigma I monitor
    trips q_low_max_s = 0.5 s after the first tick (0.04 s: the first frame arrives after
    the camera's 30 ms latency), and the run stops there."""
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump(realistic(failsafe={"sigma_min": 0.5})))
    m = simulate_to_dir(str(cfg), str(tmp_path / "out"), plots=False)
    js = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert js["ended_by"] == "failsafe" and js["failsafe_monitor"] == "q_low"
    assert js["failsafe_t_s"] == pytest.approx(0.04 + 0.5, abs=1e-9)
    assert 0.0 < js["failsafe_value"] < 0.5 and "lambda_min" in js["failsafe"]  # < sigma_min
    assert js["duration_s"] == pytest.approx(js["failsafe_t_s"]) and not m.converged


def test_image_error_monitor_ends_the_run_at_once():
    res = run(load_scenario(realistic(failsafe={"delta1_max": 0.5})))
    m = compute_metrics(res)
    assert m.ended_by == "failsafe" and m.failsafe_monitor == "delta1"
    assert m.failsafe_t_s == pytest.approx(0.04) and len(res.t_s) == 1  # the first tick
    assert m.failsafe_value == pytest.approx(np.linalg.norm(res.delta1[0]))


def test_the_sink_monitor_ends_a_run_whose_thrust_is_20_percent_short():
    """Without the in-flight hover estimate (``daemon.hover_adapt.enabled: false``), the
    controller's hover thrust 20 % above the vehicle's (the real thrust 0.8 x the
    commanded one: 1.96 m/s^2 down at the first tick, 0.04 s): the daemon's sink monitor,
    fed the true vertical speed at 20 Hz, has its first window at 0.15 s (samples at 0.05,
    0.10, 0.15 s: half a window, all of it in the fault: 1.96 m/s^2 > 1.5, the sink past
    0.2 m/s) and trips then, when the vehicle has sunk less than 5 cm (0.5 x 1.96 x
    0.11^2 = 1.2 cm). Without the monitor the same run sinks on: 0.87 m in its first
    second, 2.34 m in two."""
    d = realistic(hover_adapt={"enabled": False})
    d["simulation"]["hover_thrust_error"] = -0.2
    res = run(load_scenario(d))
    m = compute_metrics(res)
    assert m.ended_by == "failsafe" and m.failsafe_monitor == "sink"
    assert m.failsafe_t_s == pytest.approx(0.15)
    assert "thrust below the model" in res.failsafe_cause
    assert res.p_W_m[-1, 2] - res.p_W_m[0, 2] < 0.05  # NED: down is +z
    d["daemon"]["sink"] = {"enabled": False}
    off = run(load_scenario(d))
    assert off.failsafe_cause is None and off.p_W_m[-1, 2] - off.p_W_m[0, 2] > 0.3


def test_the_hover_estimate_absorbs_a_thrust_20_percent_short():
    """The same thrust 20 % short with the shipped in-flight hover estimate
    (companion.daemon.hover_adapt, 6 rad/s at the engage), 6 s flown: no failsafe, and
    the hover throttle the thrust map uses is the vehicle's (1 / 0.8 = 1.25 x the engage
    value) within 2 % over 4-6 s (the law's own vertical motion moves its proportional
    part; measured mean 1.252). Bound written before the run: the vehicle never goes
    more than 0.10 m below the lower of its start and its set point (measured 0), and
    sinks slower than the sink monitor's 1.0 m/s backstop with a 20 % margin (measured
    0.33 m/s)."""
    d = realistic()
    d["simulation"].update(hover_thrust_error=-0.2, duration_s=6.0)
    res = run(load_scenario(d))
    assert res.failsafe_cause is None and res.fault is None
    h = res.hover_throttle
    assert h[res.t_s >= 4.0].mean() / h[0] == pytest.approx(1.25, rel=0.02)
    z = res.p_W_m[:, 2]  # NED: down is +z; the law descends to its set point 1 m below
    assert z.max() - max(z[0], float(res.xi_star_W_m[2])) < 0.10
    assert res.v_W_m_s[:, 2].max() < 0.8


@pytest.mark.parametrize("error", [-0.40, -0.45])
def test_the_sink_monitor_trips_on_a_deficit_beyond_the_estimate(error: float):
    """A thrust 40 / 45 % short needs 1.67 / 1.82 x the engage hover throttle, beyond the
    estimate's +35 % (``max_change``): against the bound's model the deficit is
    g (1 - 1.35 / 1.67) = 1.9 / 2.5 m/s^2 once the estimate is at its bound, and 3.9 /
    4.4 m/s^2 before, beyond ``estimate_deficit_m_s2`` (0.8) from the first sample, so
    the monitor trips at its first window (0.15 s) as it does without the estimate,
    within 5 cm of the start. (With the 1.5 m/s^2 of the estimate-off monitor, -40 %
    tripped only at 0.3 s, sinking at 0.89 m/s.)"""
    d = realistic()
    d["simulation"]["hover_thrust_error"] = error
    res = run(load_scenario(d))
    m = compute_metrics(res)
    assert m.failsafe_monitor == "sink" and "thrust below the model" in res.failsafe_cause
    assert m.failsafe_t_s == pytest.approx(0.15)
    assert res.p_W_m[-1, 2] - res.p_W_m[0, 2] < 0.05


def test_old_simulation_failsafe_key_is_refused_with_its_new_place():
    d = realistic()
    d["simulation"]["failsafe"] = {"sigma_min": 0.1}
    with pytest.raises(ValueError, match=r"daemon\.failsafe"):
        load_scenario(d)


def test_lawrun_batch_equals_one_vehicle_ticks():
    """The batch form of the daemon's tick (basin) gives, entry by entry, the commands and
    monitor states of the one-vehicle form (daemon, simulate). The law is the same
    kernel per entry (law_kernels.step_batch_k loops step_k), so the tolerance, 1e-12
    relative, is only the rounding of the rest of the tick (the attitude tracker's
    rotations: numpy over the batch, floats for one vehicle). Both forms take the
    autopilot's yaw (a batch has no per-vehicle heading fix)."""
    d = realistic()
    d["controller"]["heading"] = {"source": "autopilot"}
    sc = load_scenario(d)
    sp = sc.session_params()
    marks = sc.world.target.marks_W_m
    xi = np.array([[-4.5, -2.0, -4.0], [-6.0, 1.0, -3.0], [-2.0, 2.9, -3.0]])
    rpy = np.array([[0.02, -0.01, 0.1], [0.0, 0.03, -0.2], [0.01, 0.0, 0.0]])
    R = np.stack([euler_to_R_WB(*r) for r in rpy])
    om = np.array([[0.01, 0.02, -0.01], [0.0, 0.0, 0.0], [-0.02, 0.01, 0.0]])
    singles, batch = [None] * 3, None
    for k in range(30):
        t = k * 0.02
        pb = bearings_from_points(marks, xi + 0.01 * k, R)
        binp = lawrun.TickInput(t, tuple(rpy.T), om, pb, 0.49, k == 0)
        bf = lawrun.features(binp, sp, batch, check=False)
        batch = batch or lawrun.start(sp, binp, bf)
        bout, _, batch = lawrun.step(sp, batch, binp, bf)
        batch, bcmd = lawrun.command(sp, batch, binp, bout)
        for i in range(3):
            inp = lawrun.TickInput(t, tuple(rpy[i]), tuple(om[i]), pb[i], 0.49, k == 0)
            f = lawrun.features(inp, sp, singles[i])
            singles[i] = singles[i] or lawrun.start(sp, inp, f)
            out, _, singles[i] = lawrun.step(sp, singles[i], inp, f)
            singles[i], cmd = lawrun.command(sp, singles[i], inp, out)
            np.testing.assert_allclose(bcmd.omega_sent_B_rad_s[i], cmd.omega_sent_B_rad_s,
                                       rtol=1e-12, atol=1e-15)
            assert bcmd.throttle[i] == pytest.approx(cmd.throttle, rel=1e-12)
    # the third starts 3 m from the set point (|delta1| beyond 2.5): tripped at t = 0
    assert batch.fs.code.tolist() == [0, 0, 1]
    assert [s.fs.monitor for s in singles] == [None, None, "delta1"]
