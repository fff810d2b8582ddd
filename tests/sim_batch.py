"""Several runs of one ideal-sensing scenario flown at once (test helper).

The runs share the scenario's controller and differ only in the law's initial estimates
(``a^0``, ``rho^0`` scales). The daemon's tick (``companion.daemon.lawrun``) runs once
per tick on the batch, as ``sim-bridge basin`` runs it; each vehicle is integrated by
the very plant of :func:`sim_bridge.simulate.run` (``plant.step`` at the physics rate)
and recorded by its ``_record``, so that every series of a :class:`SimResult`, the
Lyapunov function (41) included, is the one ``run`` would record. One tick of a batch of
a few costs about one tick of a single run, so N runs take about the time of one.

What differs from ``run``: the batch keeps the autopilot's yaw for the features' frame
(the compass-free heading fix is per vehicle), which on ideal sensing is the true yaw
that the heading estimate converges to; :func:`tests.test_sim_scenarios` checks the
nominal row against ``run``. Only the ideal sensing of ``configs/paper.yaml`` is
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


def run_estimate_batch(sc: Scenario, a_hat0_scales: list[float],
                       rho_hat0_scales: list[float], duration_s: float) -> list[SimResult]:
    """Fly ``sc`` once per pair of initial-estimate scales, all in one batch."""
    w, c, sens = sc.world, sc.controller, sc.world.sensing
    assert (sens.camera_rate_hz == c.rate_hz and sens.camera_latency_s == 0.0
            and sens.feature_noise_rad == 0.0 and sens.gyro_noise_rad_s == 0.0
            and not np.any(sens.attitude_bias_deg) and not np.any(sens.gyro_bias_rad_s)
            and np.all(wind_at(0.0, w.wind) == 0.0) and w.vehicle.motor_tau_s == 0.0
            and sc.simulation.hover_thrust_error == 0.0), "ideal sensing only"
    B = len(a_hat0_scales)
    vp = w.vehicle
    marks = w.target.marks_W_m
    l_true = image_length_scale(marks)
    a_true = 1.0 / (vp.mass_kg * l_true)
    sp = sc.session_params()
    hover_thr = sim_hover_throttle(vp)
    dt_p = sens.physics_dt_s
    n_steps = round(duration_s / dt_p)
    ctl_every = max(1, round(1.0 / (c.rate_hz * dt_p)))
    ps = [plant.initial_state(np.asarray(w.initial.p_W_m, dtype=float), w.initial.R_WB,
                              np.asarray(w.initial.v_W_m_s), params=vp) for _ in range(B)]
    cmds = [plant.PlantCommand(np.zeros(3), c.hover_thrust_N) for _ in range(B)]
    recs: list[dict[str, list[Any]]] = [{k: [] for k in SimResult.__dataclass_fields__}
                                        for _ in range(B)]
    sess: lawrun.Session | None = None
    zero = np.zeros(3)
    for k in range(n_steps + 1):
        t = k * dt_p
        if k % ctl_every == 0:
            rpy = [tuple(lawrun.f32(R_WB_to_euler(s.R_WB)).tolist()) for s in ps]
            p_B = [lawrun.f32(derotate_bearings(bearings_from_points(marks, s.p_W_m, s.R_WB),
                                                s.R_WB, euler_to_R_WB(*e)))
                   for s, e in zip(ps, rpy, strict=True)]
            inp = lawrun.TickInput(
                lawrun.tick_time_s(t), tuple(np.array(x) for x in zip(*rpy, strict=True)),
                lawrun.f32(np.stack([s.omega_B_rad_s for s in ps])), np.stack(p_B),
                hover_thr, sess is None)
            f = lawrun.features(inp, sp, sess, check=False)
            assert features_valid(f).all(), f"t={t:.2f} s: degenerate image"
            if sess is None:
                sess = lawrun.start(sp, inp, f)
                sess = replace(sess, law=replace(
                    sess.law, rho_hat=sess.law.rho_hat * np.asarray(rho_hat0_scales),
                    a_hat=sess.law.a_hat * np.asarray(a_hat0_scales)))
            out, err, sess = lawrun.step(sp, sess, inp, f)
            assert out is not None, err
            sess, sent = lawrun.command(sp, sess, inp, out)
            T_sp = plant.throttle_to_thrust_N(sent.throttle, vp)
            st, tm = out.state, out.terms
            for i in range(B):
                T_before = cmds[i].thrust_sp_N
                cmds[i] = plant.PlantCommand(sent.omega_sent_B_rad_s[i], float(T_sp[i]))
                row_out = SimpleNamespace(
                    terms=SimpleNamespace(delta1=tm.delta1[i], delta2=tm.delta2[i],
                                          delta3=tm.delta3[i]),
                    state=SimpleNamespace(filt=FilterState(st.filt.x[i]),
                                          a_hat=float(st.a_hat[i]),
                                          rho_hat=float(st.rho_hat[i])),
                    saturated=bool(np.asarray(out.saturated)[i]))
                row_f = SimpleNamespace(q=f.q[i], lambda_min_Q=float(f.lambda_min_Q[i]))
                _record(recs[i], ps[i], vp, w, t, cmds[i], row_out, row_f, a_true, l_true,
                        sp.law, c, T_before)
                recs[i]["tracking_corr_B_rad_s"].append(sent.tracking_corr_B_rad_s[i])
        if k < n_steps:
            ps = [plant.step(s, cmd, dt_p, vp, zero) for s, cmd in zip(ps, cmds, strict=True)]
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
