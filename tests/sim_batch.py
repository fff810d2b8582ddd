"""Several runs of one ideal-sensing scenario flown at once (test helper).

The runs share the scenario's controller and differ only in the law's initial estimates
(``a^0``, ``rho^0`` scales). The daemon's tick (``companion.daemon.lawrun``) runs once
per tick on the batch, as ``sim-bridge basin`` runs it, on the vectorised ideal plant
(``plant.step_ideal_batch``, as the basin) and each vehicle is recorded by
``sim_bridge.simulate._record``, so that every series of a :class:`SimResult`, the
Lyapunov function (41) included, is computed as ``run`` computes it. One tick of a batch
of a few costs about one tick of a single run.

The plant: with the ideal rate loop the attitude over a tick (rates held) is exact, and
position and velocity take RK4 on 5 ms sub-steps (``run``: RKMK4 on 1 ms steps); the
translational motion is smooth at the scale of a tick (rates below 0.1 rad/s), so the
integrator's error is far below the law's (a 200 Hz instead of 1 kHz plant moved the
paper's run by 7e-9 m over 20 s, measured).

What differs from ``run``: the batch keeps the autopilot's yaw for the features' frame
(the compass-free heading fix is per vehicle), which on ideal sensing is the true yaw
that the heading estimate converges to. ``tests/test_sim_scenarios.py`` checks a nominal
row against ``run``. Only the ideal sensing of ``configs/paper.yaml`` is
modelled (camera at the law's rate, no latency, noise or attitude bias, calm air).
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.daemon import lawrun
from companion.daemon.failsafe import FailsafeBatch
from companion.frames import R_WB_to_euler, euler_to_R_WB
from companion.ibvs.features import (
    bearings_from_points,
    derotate_bearings,
    features_valid,
    image_length_scale,
)
from companion.ibvs.observer import FilterState
from sim_bridge import plant
from sim_bridge.simulate import Scenario, SimResult, _record, sim_hover_throttle
from sim_bridge.wind import wind_at

N_SUB = 4  # RK4 sub-steps of the plant per law tick (5 ms at 50 Hz)


def run_estimate_batch(sc: Scenario, a_hat0_scales: list[float],
                       rho_hat0_scales: list[float], duration_s: float) -> list[SimResult]:
    """Fly ``sc`` once per pair of initial-estimate scales, all in one batch."""
    w, c, sens = sc.world, sc.controller, sc.world.sensing
    vp = w.vehicle
    assert (sens.camera_rate_hz == c.rate_hz and sens.camera_latency_s == 0.0
            and sens.feature_noise_rad == 0.0 and sens.gyro_noise_rad_s == 0.0
            and not np.any(sens.attitude_bias_deg) and not np.any(sens.gyro_bias_rad_s)
            and np.all(wind_at(0.0, w.wind) == 0.0) and w.vehicle.motor_tau_s == 0.0
            and sc.simulation.hover_thrust_error == 0.0 and vp.rate_loop == "ideal"
            and sc.controller.rate_hz == 50.0), "the ideal sensing and plant of paper.yaml only"
    B = len(a_hat0_scales)
    marks = w.target.marks_W_m
    l_true = image_length_scale(marks)
    a_true = 1.0 / (vp.mass_kg * l_true)
    sp = sc.session_params()
    hover_thr = sim_hover_throttle(vp)
    p = np.broadcast_to(np.asarray(w.initial.p_W_m, dtype=float), (B, 3)).copy()
    v = np.broadcast_to(np.asarray(w.initial.v_W_m_s, dtype=float), (B, 3)).copy()
    R = np.broadcast_to(w.initial.R_WB, (B, 3, 3)).copy()
    om = np.zeros((B, 3))  # the ideal rate loop: the body rates are the held setpoint
    T_sp = np.full(B, c.hover_thrust_N)
    recs: list[dict[str, list[Any]]] = [{k: [] for k in SimResult.__dataclass_fields__}
                                        for _ in range(B)]
    sess: lawrun.Session | None = None
    n = round(duration_s * c.rate_hz)
    dt = 1.0 / c.rate_hz
    for k in range(n + 1):
        t = k * dt
        rpy = lawrun.f32(np.stack(R_WB_to_euler(R), axis=-1))
        p_B = lawrun.f32(derotate_bearings(bearings_from_points(marks, p, R), R,
                                           euler_to_R_WB(*rpy.T)))
        inp = lawrun.TickInput(lawrun.tick_time_s(t), tuple(rpy.T), lawrun.f32(om), p_B,
                               hover_thr, sess is None)
        f = lawrun.features(inp, sp, sess, check=False)
        assert features_valid(f).all(), f"t={t:.2f} s: degenerate image"
        if sess is None:
            sess = lawrun.start(sp, inp, f)
            sess = replace(sess, law=sess.law.updated(
                rho_hat=sess.law.rho_hat * np.asarray(rho_hat0_scales),
                a_hat=sess.law.a_hat * np.asarray(a_hat0_scales)))
        out, err, sess = lawrun.step(sp, sess, inp, f)
        assert out is not None, err
        sess, sent = lawrun.command(sp, sess, inp, out)
        T_before, T_sp = T_sp, plant.throttle_to_thrust_N(sent.throttle, vp)
        st, tm = out.state, out.terms
        for i in range(B):
            row_ps = SimpleNamespace(p_W_m=p[i], v_W_m_s=v[i], R_WB=R[i],
                                     omega_B_rad_s=om[i])
            row_out = SimpleNamespace(
                terms=SimpleNamespace(delta1=tm.delta1[i], delta2=tm.delta2[i],
                                      delta3=tm.delta3[i]),
                state=SimpleNamespace(filt=FilterState(st.filt.x[i]),
                                      a_hat=float(st.a_hat[i]), rho_hat=float(st.rho_hat[i])),
                saturated=bool(np.asarray(out.saturated)[i]))
            row_f = SimpleNamespace(q=f.q[i], lambda_min_Q=float(f.lambda_min_Q[i]))
            row_cmd = SimpleNamespace(omega_sp_B_rad_s=sent.omega_sent_B_rad_s[i],
                                      thrust_sp_N=float(T_sp[i]))
            _record(recs[i], row_ps, vp, w, t, row_cmd, row_out, row_f, a_true, l_true,
                    sp.law, c, float(T_before[i]))
            recs[i]["tracking_corr_B_rad_s"].append(sent.tracking_corr_B_rad_s[i])
        om = np.asarray(sent.omega_sent_B_rad_s, dtype=float)
        if k < n:
            p, v, R = plant.step_ideal_batch(p, v, R, om, T_sp, dt, vp, n_sub=N_SUB)
    assert sess is not None
    fs = sess.fs
    assert isinstance(fs, FailsafeBatch)
    xs = np.asarray(c.desired.xi_star_W_m, dtype=float)
    return [SimResult(**{k: np.asarray(v, dtype=float) for k, v in rec.items() if v},
                      xi_star_W_m=xs, a_true=a_true,
                      failsafe_cause=None if fs.code[i] == 0 else f"monitor {fs.code[i]}",
                      failsafe_t_s=None if fs.code[i] == 0 else float(fs.tripped_at_s[i]),
                      fault=None)
            for i, rec in enumerate(recs)]
