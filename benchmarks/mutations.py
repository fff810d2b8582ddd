"""Mutation check: does a test fail when a term of the law, the observer or the daemon's
tick is deleted or has its sign flipped? Each mutation is a textual patch of one source
line in a temporary copy of the repository; the listed fast tests run against the copy
(stopping at the first failure) and the table says which test caught it, or SURVIVED.

    .venv/bin/python benchmarks/mutations.py [--only SUBSTRING] [--list] [--jobs 2]

Exit status 1 if any mutation survived (or a patch no longer applies: the source moved).
"""

# ruff: noqa: E501  (MUTATIONS is a table of source snippets, one mutation per entry)

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BS = "companion/ibvs/backstepping.py"
OBS = "companion/ibvs/observer.py"
LAW = "companion/ibvs/law.py"
LK = "companion/ibvs/law_kernels.py"  # the law's arithmetic (issue 14)
KN = "companion/ibvs/kernels.py"  # the observer's propagation, eq. (5), Lemma 3
FS = "companion/daemon/failsafe.py"
LR = "companion/daemon/lawrun.py"

STORAGE = "tests/test_ibvs_backstepping.py::test_storage_function_rate_from_the_products_outputs"
# the fastest discriminating tests first (pytest -x stops at the first failure)
T_BS = [STORAGE, "tests/test_ibvs_backstepping.py"]
T_OBS = ["tests/test_ibvs_observer.py::test_filter_derivative_matches_propagation_for_small_dt",
         "tests/test_ibvs_observer.py::test_one_step_propagation_is_fourth_order",
         "tests/test_ibvs_observer.py::test_held_body_input_is_the_mean_of_the_turning_input",
         "tests/test_ibvs_observer.py::test_gains_11_make_16_equal_17",
         "tests/test_ibvs_law_step.py", STORAGE, "tests/test_ibvs_backstepping.py",
         "tests/test_ibvs_observer.py"]
T_LAW = ["tests/test_ibvs_law_step.py", STORAGE, "tests/test_sim_law_behaviour.py"]
T_FS = ["tests/test_failsafe_monitors.py", "tests/test_sim_one_controller.py"]
T_TIMING = ["tests/test_timing.py"]
LOG = "companion/daemon/logmsgs.py"
NORM = "companion/ibvs/normalise.py"
HDG = "companion/ibvs/heading.py"
T_NORM = ["tests/test_normalise.py", "tests/test_scene_defaults.py"]
T_HDG = ["tests/test_heading.py", "tests/test_scene_defaults.py"]
HK = "companion/ibvs/heading_kernels.py"
TILT = "companion/ibvs/tilt.py"
T_TILT = ["tests/test_tilt.py"]
T_TSTART = ["tests/test_tilt_start.py"]
YB = "companion/ibvs/yaw_bias.py"
T_YB = ["tests/test_yaw_bias.py"]
WANDER = "companion/ibvs/wander.py"
T_WANDER = ["tests/test_wander.py"]
T_TRACK = ["tests/test_daemon_states.py"]
T_DAMP = ["tests/test_damping_filter.py"]
T_HK = ["tests/test_heading.py", "tests/test_heading_kernels.py"]
SINK = "companion/daemon/sink.py"
T_SINK = ["tests/test_sink.py"]
HA = "companion/daemon/hover_adapt.py"
T_HA = ["tests/test_hover_adapt.py"]
FM_MINUS20 = "tests/test_fault_matrix.py::test_fault_matrix_row[thrust_model_minus20_not_measured_px4]"
FM_EST_OFF = "tests/test_fault_matrix.py::test_fault_matrix_row[thrust_model_minus20_not_measured_hover_estimate_off_px4]"


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


def _m(name: str, path: str, old: str, new: str, tests: list[str]) -> Mutation:
    return Mutation(name, path, old, new, tuple(tests))


MUTATIONS: list[Mutation] = [
    # --- the delayed frame's prediction (docs/derivation.md section 9)
    _m('prediction deleted', LK,
       '    q = predict_k(kn.get3(m, M_Q), Q, out, ox, a, tau)',
       '    q = kn.get3(m, M_Q)', T_TIMING),
    _m('prediction: W term flipped', LK,
       'kn.sc(tau, kn.get3(x, ix + 6)), kn.sc(tau * a, kn.get3(x, ix + 9))',
       'kn.sc(-tau, kn.get3(x, ix + 6)), kn.sc(-tau * a, kn.get3(x, ix + 9))', T_TIMING),
    _m('prediction: F term dropped', LK,
       'kn.add(kn.sc(-c, kn.get3(x, ix + 12)), kn.sc(-c * a, kn.get3(x, ix + 15)))',
       'kn.add(kn.sc(0.0, kn.get3(x, ix + 12)), kn.sc(0.0, kn.get3(x, ix + 15)))', T_TIMING),
    _m("prediction: horizon not clipped", LK,
       "tau = min(max(age, 0.0), prm[P_MAXPRED])", "tau = max(age, 0.0)", T_TIMING),
    _m("frame age not logged", LOG, "    v[57] = inp.age_s\n", "", T_TIMING),
    # --- the deletions named in issue 11
    _m('(38) delete -k3 delta3', LK,
       '    u = kn.sub(kn.sc(-1.0, delta2), kn.sc(prm[P_K3], delta3))',
       '    u = kn.sc(-1.0, delta2)', T_BS),
    _m('projection removed', LK,
       '        rho = kn.clip(st[S_RHO] + 0.5 * dt * (st[S_RHODOT] + rde), prm[P_RHOMIN],\n                     prm[P_RHOMAX])\n        a = kn.clip(st[S_A] + dt * st[S_ADOT], prm[P_AMIN], prm[P_AMAX])  # (39): Euler',
       '        rho = st[S_RHO] + 0.5 * dt * (st[S_RHODOT] + rde)\n        a = st[S_A] + dt * st[S_ADOT]', T_LAW),
    _m('held_body_input = identity', KN,
       '    return add(v, add(sc(a, pv), sc(b, cross(phi, pv))))',
       '    return v', T_OBS),
    _m('Gamma cut to 2nd order', KN,
       '        f = h / (k0 + j)\n',
       '        f = h / (k0 + j) if k0 == 1 or j == 0 else 0.0\n', T_OBS),
    _m("monitor delta1 disabled", FS, "o.not_(d1 < p.delta1_max)",
       "False", T_FS),
    _m("monitor q_low disabled", FS, "q_for >= p.q_low_max_s", "q_for > np.inf", T_FS),
    _m("monitor saturation disabled", FS, "sat_for >= p.saturation_max_s", "sat_for > np.inf",
       T_FS),
    # --- the sink monitor (companion/daemon/sink.py) and where it is wired
    _m("sink: deficit trip disabled", SINK,
       "if deficit > lim and sink_m_s > p.min_sink_m_s:", "if False:", T_SINK),
    _m("sink: sinking gate dropped", SINK,
       "if deficit > lim and sink_m_s > p.min_sink_m_s:",
       "if deficit > lim:", T_SINK),
    _m("sink: backstop disabled", SINK, "over = s.over + 1 if sink_m_s > p.max_sink_m_s else 0",
       "over = 0", T_SINK),
    _m("sink: model's thrust sign flipped", SINK, "return gravity_m_s2 * (1.0 - throttle",
       "return gravity_m_s2 * (1.0 + throttle", T_SINK),
    _m("sink: model not integrated", SINK, "deficit = (sink_m_s - smp[0][1] - model_dv) / span",
       "deficit = (sink_m_s - smp[0][1]) / span", T_SINK),
    _m("daemon: engage does not wait for VFR_HUD", "companion/daemon/handover.py",
       "        if sk.enabled and (self.climb_t is None or self.last_tick is None",
       "        if False and (self.climb_t is None or self.last_tick is None", T_SINK),
    _m("simulate: sink monitor not run", "sim_bridge/simulate.py",
       "            if sk.tripped is not None and sim.stop_on_failsafe:\n                break\n",
       "", ["tests/test_sim_one_controller.py"]),
    _m("daemon: sink trip not passed to the machine", "companion/daemon/runner.py",
       "(self.sess.fs.tripped or self.sink.tripped)", "(self.sess.fs.tripped)",
       [FM_EST_OFF]),
    # --- the in-flight hover estimate (companion/daemon/hover_adapt.py) and its wiring
    _m("hover estimate: integral sign flipped", HA,
       "h_int = min(hi, max(lo, s.h_int * (1.0 + w * w / g * e * dt)))",
       "h_int = min(hi, max(lo, s.h_int * (1.0 - w * w / g * e * dt)))", T_HA),
    _m("hover estimate: proportional part dropped", HA,
       "h = min(hi, max(lo, h_int * (1.0 + k_p / g * e)))", "h = h_int", T_HA),
    _m("hover estimate: proportional sign flipped", HA,
       "h = min(hi, max(lo, h_int * (1.0 + k_p / g * e)))",
       "h = min(hi, max(lo, h_int * (1.0 - k_p / g * e)))", T_HA),
    _m("hover estimate: the boost threshold not raised by the noise", HA,
       "    thr = max(p.boost_error_m_s, p.boost_over_rms * math.sqrt(s.e_var_m2_s2))",
       "    thr = p.boost_error_m_s", T_HA),
    _m("hover estimate: no boost on a thrust step", HA,
       "    t0 = t_s if abs(e) > thr else s.t0_s", "    t0 = s.t0_s", T_HA),
    _m("hover estimate: no engage schedule", HA,
       "        * math.exp(-max(0.0, since_first_s) / p.engage_decay_s)", "        * 0.0",
       T_HA + ["tests/test_sim_one_controller.py"]),
    _m("hover estimate: bound not kept", HA,
       "min(HOVER_THROTTLE_MAX, s.h_engage * (1.0 + p.max_change)))",
       "min(HOVER_THROTTLE_MAX, s.h_engage * 9.0))", T_HA),
    _m("sink: the estimate's own limit not used", SINK,
       "p.estimate_deficit_m_s2 if hp.enabled", "None if hp.enabled",
       ["tests/test_sim_one_controller.py"]),
    _m("sink: model at the estimate, not its bound", SINK,
       "a = model_accel_down_m_s2(throttle, hover_adapt.bound_hover_throttle(ha, hp), roll_rad,",
       "a = model_accel_down_m_s2(throttle, ha.h, roll_rad,", T_SINK),
    _m("simulate: estimate not used by the thrust map", "sim_bridge/simulate.py",
       "float(lawrun.f32(ha.h)), sess is None,", "hover_thr, sess is None,",
       ["tests/test_sim_one_controller.py"]),
    _m("daemon: estimate not used by the thrust map", "companion/daemon/runner.py",
       "            return float(lawrun.f32(self.hadapt.h))\n",
       "            return self.hover_throttle or 0.0\n", [FM_MINUS20]),
    _m("daemon: estimate not fed the vertical speed", "companion/daemon/inbound.py",
       "        self.sink, self.hadapt = sink.sample(", "        self.sink, _ = sink.sample(",
       [FM_MINUS20]),
    _m("lawrun: monitors not advanced", LR,
       "    return out, None, replace(s, fs=fs, heading=f.heading)\n",
       "    return out, None, replace(s, heading=f.heading)\n", T_FS),
    _m("lawrun: attitude tracking dropped", LR, "    cmd = Command(out, omega_law, omega_law + corr,",
       "    cmd = Command(out, omega_law, omega_law + 0.0 * corr,", T_FS),
    # --- the scene normalisation (docs/derivation.md section 10)
    _m("k1 not normalised", NORM, "    k1 = n.depth_rate_1_s / scales.lambda_min_Q\n",
       "    k1 = n.depth_rate_1_s\n", T_NORM),
    _m("kappa0 not normalised", NORM, "    kappa0 = (n.inner_rate_1_s - n.k3_1_s) / m3_sq\n",
       "    kappa0 = 0.1\n", T_NORM),
    _m("observer speed-up removed", NORM, "    return bandwidth_rad_s * r\n",
       "    return bandwidth_rad_s\n", T_NORM),
    _m("heading gains not scaled by the fix noise", HDG,
       "s = min(1.0, (noise_gain_ref / noise_gain) ** exponent)", "s = 1.0", T_HDG),
    _m("heading k_i scaled as k_p", HDG, "bias_gain_1_s2=self.bias_gain_1_s2 * s * s)",
       "bias_gain_1_s2=self.bias_gain_1_s2 * s)", T_HDG),
    _m("heading start: running mean removed", HDG,
       "min(1.0, max(k_p * dt, 1.0 / n))",
       "min(1.0, k_p * dt)", T_HDG),
    _m("heading fix: the eigenvector's sign not chosen", HK,
       "        sign = -1.0 if tot < 0.0 else 1.0", "        sign = 1.0", T_HK),
    _m("heading fix: the largest eigenvector instead of the smallest", HK,
       "S00 - S11) + 0.5 * math.pi", "S00 - S11)", T_HK),
    _m("heading fix: the misfit not size-free", HK, "        mis = rms / radius",
       "        mis = rms", T_HK),
    _m("heading fix: the prior ignored (the first fit)", HK,
       "            if pick < 0 or dist < dist_best:", "            if pick < 0:", T_HK),
    # --- the frame's roll and pitch from the target (companion.ibvs.tilt)
    _m("tilt: the offsets not used by the frame", HDG,
       "        return euler_to_R_WB(roll_rad + o[0], pitch_rad + o[1], self.yaw_rad)",
       "        return euler_to_R_WB(roll_rad, pitch_rad, self.yaw_rad)", T_TILT),
    _m("tilt: the offset's sign flipped", TILT,
       "    e = (wrap(fix.roll_rad - roll_rad), wrap(fix.pitch_rad - pitch_rad))",
       "    e = (wrap(roll_rad - fix.roll_rad), wrap(pitch_rad - fix.pitch_rad))", T_TILT),
    _m("attitude fix: tau's start not solved", "companion/ibvs/tilt_kernels.py",
       "        tau[u] = (Mu[0] * (Mu[4] * Mu[8] - Mu[5] * Mu[7])",
       "        tau[u] = 0.0 * (Mu[0] * (Mu[4] * Mu[8] - Mu[5] * Mu[7])", T_TILT),
    _m("attitude fix: the rotation's increment flipped", "companion/ibvs/tilt_kernels.py",
       "        K = (0.0, -d2, d1, d2, 0.0, -d0, -d1, d0, 0.0)",
       "        K = (0.0, d2, -d1, -d2, 0.0, d0, d1, -d0, 0.0)", T_TILT),
    _m("tilt: the gain not lowered by the noise", TILT,
       "    return k_max_1_s * min(1.0, noise_ref_rad ** 2 / max(var_rad2, 1e-300))",
       "    return k_max_1_s", T_TILT + T_WANDER),
    # --- the tilt gain raised by the autopilot's measured wander (companion.ibvs.wander)
    _m("wander: the gain not raised", TILT,
       "    return (max(k[0], min(kw[0],", "    return (max(k[0], 0.0 * min(kw[0],",
       T_WANDER),
    _m("wander: the fixes' noise not removed from a sample", WANDER,
       "(((m - lm) ** 2 - r * inv_n) / sep - qa)", "(((m - lm) ** 2) / sep - qa)", T_WANDER),
    _m("wander: the block's separation not corrected for the averaging", WANDER,
       "            sep = centre - self.last_centre_s - (t_s - self.t0_s) / 3.0",
       "            sep = centre - self.last_centre_s", T_WANDER),
    _m("wander: no guard for the average's own noise", WANDER,
       "max(q - SD_GUARD * sd, 0.0)", "max(q, 0.0)", T_WANDER),
    _m("wander: a repeated frame counted", WANDER,
       "        if not new_frame:\n            return self.tick(dt_s)\n",
       "        if False:\n            return self.tick(dt_s)\n", T_WANDER),
    # --- the nonlinear damping's low-passed M3 (docs/derivation.md section 13)
    _m("damping: this step's M3 (no low-pass)", LK,
       "        M3d = kn.lin9(1.0 - w_damp, M3f_prev, w_damp, M3)",
       "        M3d = M3", T_DAMP),
    _m("damping: the filtered M3 not turned with the body", LK,
       "        M3f = kn.mmt(kn.mm(Rrel, kn.get9(st, S_M3F)), Rrel)",
       "        M3f = kn.get9(st, S_M3F)", T_DAMP),
    _m("damping: the filter's weight not the step's dt / tau", LK,
       "        w_damp = min(1.0, max(dt, 0.0) / tau_d)",
       "        w_damp = min(1.0, 0.5 * max(dt, 0.0) / tau_d)", T_DAMP),
    _m("damping: the raw M3 in the damping's outer factor", LK,
       "kn.sc(prm[P_K0], kn.mv(M3d, M3dT_d3))",
       "kn.sc(prm[P_K0], kn.mv(M3, M3dT_d3))", T_DAMP),
    # --- the attitude tracking's integral (docs/derivation.md section 12)
    _m("tracking: the integral not applied", "companion/daemon/attitude.py",
       "        c = self.k_1_s * self.e_B_rad + self.i_B_rad_s",
       "        c = self.k_1_s * self.e_B_rad", T_TRACK),
    _m("tracking: the integral's sign flipped", "companion/daemon/attitude.py",
       "self.i_B_rad_s + self.ki_1_s2 * dt * e", "self.i_B_rad_s - self.ki_1_s2 * dt * e",
       T_TRACK),
    _m("tracking: the integral unbounded", "companion/daemon/attitude.py",
       "        i = _clip_norm(self.i_B_rad_s + self.ki_1_s2 * dt * e, self.max_integral_rad_s)",
       "        i = self.i_B_rad_s + self.ki_1_s2 * dt * e", T_TRACK),
    _m("tilt: the limit on the offset removed", TILT,
       "    if e is None or max(abs(e[0]), abs(e[1])) > p.max_offset_rad:",
       "    if e is None:", T_TILT),
    # --- the tilt filter's information-weighted start (companion.ibvs.tilt)
    _m("tilt start: the prior's weight not taken", TILT,
       "        K = (max(K[0], P[0] / (P[0] + r[0])), max(K[1], P[1] / (P[1] + r[1])))",
       "        K = (K[0], K[1])",
       T_TSTART),
    _m("tilt start: the variance not reduced by the fix", TILT,
       "        P = ((1.0 - K[0]) ** 2 * P[0] + K[0] ** 2 * r[0],",
       "        P = (P[0] + 0.0 * r[0],", T_TSTART),
    _m("tilt start: a frame seen again counted as new information", TILT,
       "    if p.prior_offset_var_rad2 > 0.0 and new_frame:",
       "    if p.prior_offset_var_rad2 > 0.0:", T_TSTART),
    _m("tilt start: the configured prior not passed", "companion/config.py",
       "            wander, math.radians(self.tilt_offset_prior_deg) ** 2))",
       "            wander))", T_TSTART),
    _m("tilt start: an old log replayed with the start on", LR,
       '    hd.setdefault("tilt_offset_prior_deg", 0.0)', "    pass", T_TSTART),
    # --- the gyro's bias from the autopilot's heading (companion.ibvs.yaw_bias, option)
    _m("autopilot bias: not subtracted in the heading's propagation", HDG,
       "    yaw = s.yaw_rad + dt * (gyro - s.gyro_bias_rad_s - ap.bias_rad_s)",
       "    yaw = s.yaw_rad + dt * (gyro - s.gyro_bias_rad_s)", T_YB),
    _m("autopilot bias: its sample's sign flipped", YB,
       "            d = gyro_inc_rad - wrap_pi(yaw_ap_rad - self.yaw_prev_rad)",
       "            d = wrap_pi(yaw_ap_rad - self.yaw_prev_rad) - gyro_inc_rad", T_YB),
    _m("autopilot bias: the gate removed", YB,
       "            if abs(d) > max_bias_rad_s * dt_s + JITTER_RAD:",
       "            if False:", T_YB),
    _m("autopilot bias: the zero prior removed", YB,
       "                w = min(1.0, max(dt_s / time_const_s, dt_s / (t + PRIOR_S)))",
       "                w = min(1.0, max(dt_s / time_const_s, dt_s / t))", T_YB),
    _m("autopilot bias: the low-pass removed (a mean of all time)", YB,
       "                w = min(1.0, max(dt_s / time_const_s, dt_s / (t + PRIOR_S)))",
       "                w = min(1.0, dt_s / (t + PRIOR_S))", T_YB),
    _m("autopilot bias: the anchor kept on a left-out tick", YB,
       "        return AutopilotBias(b, yaw_ap_rad, t, n)",
       "        return AutopilotBias(b, yaw_ap_rad if n == self.left_out else self.yaw_prev_rad,"
       " t, n)", T_YB),
    _m("autopilot bias: the configured time not passed", "companion/config.py",
       "                         autopilot_bias_time_s=self.autopilot_bias_time_s)",
       "                         autopilot_bias_time_s=0.0)", T_YB),
    _m("tilt: the match ignored (marks in the image's order)", LR,
       "np.asarray(inp.p_B)[list(fix.match)]", "np.asarray(inp.p_B)", T_TILT),
    _m("heading: the gains not following the estimated fix noise", HDG,
       "        if noise is None or self.noise_ref_rad <= 0.0:", "        if True:",
       T_TILT + ["tests/test_heading.py"]),
    _m("fix noise: a frame seen again sampled", LR,
       "    new = prev is None or not abs(t_cap - prev.t_cap_s) < SAME_CAPTURE_S",
       "    new = True", T_TILT),
    _m("fix noise: the prior's weight dropped", "companion/ibvs/fix_noise.py",
       "1.0 / (n + PRIOR_DIFFS)", "1.0 / n", T_TILT),
    # --- (38) sign flips
    _m('(38) -delta2 flipped', LK,
       '    u = kn.sub(kn.sc(-1.0, delta2), kn.sc(prm[P_K3], delta3))',
       '    u = kn.sub(kn.sc(1.0, delta2), kn.sc(prm[P_K3], delta3))', T_BS),
    _m('(38) -k3 delta3 flipped', LK,
       '    u = kn.sub(kn.sc(-1.0, delta2), kn.sc(prm[P_K3], delta3))',
       '    u = kn.add(kn.sc(-1.0, delta2), kn.sc(prm[P_K3], delta3))', T_BS),
    _m('(38) -Delta3 flipped', LK,
       '    u = kn.sub(u, Delta3)',
       '    u = kn.add(u, Delta3)', T_BS),
    _m('(38) -M3 W^ flipped', LK,
       '    u = kn.sub(u, kn.mv(M3, kn.add(W1, kn.sc(a, W2))))',
       '    u = kn.add(u, kn.mv(M3, kn.add(W1, kn.sc(a, W2))))', T_BS),
    _m('(38) a^ W2 inside W^ flipped', LK,
       'kn.mv(M3, kn.add(W1, kn.sc(a, W2)))',
       'kn.mv(M3, kn.sub(W1, kn.sc(a, W2)))', T_BS),
    _m('(38) -kappa0 M3 M3^T d3 flipped', LK,
       '    u = kn.sub(u, kn.sc(prm[P_K0], kn.mv(M3d, M3dT_d3)))',
       '    u = kn.add(u, kn.sc(prm[P_K0], kn.mv(M3d, M3dT_d3)))', T_BS),
    _m('(39) a_dot flipped', LK,
       '    out[io + T_ADOT] = prm[P_KA] * kn.dot(M3T_d3, W2)',
       '    out[io + T_ADOT] = -prm[P_KA] * kn.dot(M3T_d3, W2)', T_BS),
    _m('(29) rho_dot flipped', LK,
       '    rho_dot = -kr * s  # (29)',
       '    rho_dot = kr * s  # (29)', T_BS),
    # --- (24), (27), (33), (34)
    _m('(24) eps1 k1 term flipped', LK,
       '    eps1 = kn.sub(W1, kn.sc(k1, kn.sub(q1, q_star)))',
       '    eps1 = kn.add(W1, kn.sc(k1, kn.sub(q1, q_star)))', T_BS),
    _m('(24) eps2 k1 term flipped', LK,
       '    eps2 = kn.sub(W2, kn.sc(k1, q2))',
       '    eps2 = kn.add(W2, kn.sc(k1, q2))', T_BS),
    _m('(27) delta2 rho^ eps1 flipped', LK,
       '    delta2 = kn.add(eps2, kn.sc(rho, eps1))',
       '    delta2 = kn.sub(eps2, kn.sc(rho, eps1))', T_BS),
    _m('(33) F2d -Delta2 flipped', LK,
       '    F2d = kn.sub(kn.sub(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))',
       '    F2d = kn.sub(kn.add(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))', T_BS),
    _m('(33) F2d Q delta1 flipped', LK,
       '    F2d = kn.sub(kn.sub(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))',
       '    F2d = kn.sub(kn.sub(kn.sc(-1.0, kn.mv(Q, delta1)), Delta2), kn.sc(k2, delta2))', T_BS),
    _m('(33) F2d -k2 delta2 flipped', LK,
       '    F2d = kn.sub(kn.sub(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))',
       '    F2d = kn.add(kn.sub(kn.mv(Q, delta1), Delta2), kn.sc(k2, delta2))', T_BS),
    _m('(34) delta3 F2d flipped', LK,
       '    delta3 = kn.sub(F2, F2d)',
       '    delta3 = kn.add(F2, F2d)', T_BS),
    # --- (54) Delta2
    _m('(54) kappa_rho s eps1 flipped', LK,
       'kn.sc(-kr * s, eps1), kn.mv(B, z)',
       'kn.sc(kr * s, eps1), kn.mv(B, z)', T_BS),
    _m('(54) B z flipped', LK,
       'kn.add(kn.sc(-kr * s, eps1), kn.mv(B, z))',
       'kn.sub(kn.sc(-kr * s, eps1), kn.mv(B, z))', T_BS),
    _m('(54) k1 Q w flipped', LK,
       'kn.mv(B, z)), kn.sc(k1, Qw))',
       'kn.mv(B, z)), kn.sc(-k1, Qw))', T_BS),
    _m('(54) rho^ F1 flipped', LK,
       '                   kn.sc(rho, F1))  # (54)',
       '                   kn.sc(-rho, F1))  # (54)', T_BS),
    _m('B = k1 A1 - A2 flipped', LK,
       '    B = kn.lin9(k1, A1, -1.0, A2)',
       '    B = kn.lin9(k1, A1, 1.0, A2)', T_BS),
    _m('z = rho^ e - q2 flipped', LK,
       '    z = kn.sub(kn.sc(rho, e), q2)',
       '    z = kn.add(kn.sc(rho, e), q2)', T_BS),
    _m('w = rho^ W1 + W2 flipped', LK,
       '    w = kn.add(kn.sc(rho, W1), W2)',
       '    w = kn.sub(kn.sc(rho, W1), W2)', T_BS),
    # --- Delta3 (re-derived (56))
    _m('Delta3: y_eps1 B e flipped', LK,
       '    y_eps1 = kn.add(kn.add(kn.mv(B, e), F1),',
       '    y_eps1 = kn.add(kn.sub(F1, kn.mv(B, e)),', T_BS),
    _m('Delta3: y_eps1 F1 flipped', LK,
       '    y_eps1 = kn.add(kn.add(kn.mv(B, e), F1),',
       '    y_eps1 = kn.add(kn.sub(kn.mv(B, e), F1),', T_BS),
    _m('Delta3: y_eps1 k1 Q W1 flipped', LK,
       'F1), kn.sc(k1, kn.mv(Q, W1)))',
       'F1), kn.sc(-k1, kn.mv(Q, W1)))', T_BS),
    _m('Delta3: y_w rho_dot W1 flipped', LK,
       'kn.sub(kn.sc(rho_dot, W1), kn.mv(A2, z))',
       'kn.sub(kn.sc(-rho_dot, W1), kn.mv(A2, z))', T_BS),
    _m('Delta3: y_w A2 z flipped', LK,
       'kn.sub(kn.sc(rho_dot, W1), kn.mv(A2, z))',
       'kn.add(kn.sc(rho_dot, W1), kn.mv(A2, z))', T_BS),
    _m('Delta3: y_w rho^ F1 flipped', LK,
       'kn.mv(A2, z)), kn.sc(rho, F1)), F2)',
       'kn.mv(A2, z)), kn.sc(-rho, F1)), F2)', T_BS),
    _m('Delta3: y_w F2 flipped', LK,
       '    y_w = kn.add(kn.add(kn.sub(',
       '    y_w = kn.sub(kn.add(kn.sub(', T_BS),
    _m("Delta3: kappa_rho (d1'Q y) eps1 flipped", LK,
       '    D0 = kn.sc(-kr * kn.dot(delta1, kn.mv(Q, y_eps1)), eps1)',
       '    D0 = kn.sc(kr * kn.dot(delta1, kn.mv(Q, y_eps1)), eps1)', T_BS),
    _m('Delta3: kappa_rho s y_eps1 flipped', LK,
       '    D0 = kn.sub(D0, kn.sc(kr * s, y_eps1))',
       '    D0 = kn.add(D0, kn.sc(kr * s, y_eps1))', T_BS),
    _m('Delta3: B(...) flipped', LK,
       '    D0 = kn.add(D0, kn.mv(B, kn.add(kn.add(kn.sc(rho_dot, e)',
       '    D0 = kn.sub(D0, kn.mv(B, kn.add(kn.add(kn.sc(rho_dot, e)', T_BS),
    _m('Delta3: k1 Q y_w flipped', LK,
       '    D0 = kn.add(D0, kn.sc(k1, kn.mv(Q, y_w)))',
       '    D0 = kn.sub(D0, kn.sc(k1, kn.mv(Q, y_w)))', T_BS),
    _m('Delta3: rho_dot F1 flipped', LK,
       '    D0 = kn.sub(kn.add(D0, kn.sc(rho_dot, F1)), kn.sc(rho, kn.mv(A3, e)))',
       '    D0 = kn.sub(kn.sub(D0, kn.sc(rho_dot, F1)), kn.sc(rho, kn.mv(A3, e)))', T_BS),
    _m('Delta3: rho^ A3 e flipped', LK,
       '    D0 = kn.sub(kn.add(D0, kn.sc(rho_dot, F1)), kn.sc(rho, kn.mv(A3, e)))',
       '    D0 = kn.add(kn.add(D0, kn.sc(rho_dot, F1)), kn.sc(rho, kn.mv(A3, e)))', T_BS),
    _m('Delta3: A3 q2 flipped', LK,
       '    Delta3 = kn.add(kn.add(kn.mv(A3, q2), D0),',
       '    Delta3 = kn.add(kn.sub(D0, kn.mv(A3, q2)),', T_BS),
    _m('Delta3: D0 flipped', LK,
       '    Delta3 = kn.add(kn.add(kn.mv(A3, q2), D0),',
       '    Delta3 = kn.add(kn.sub(kn.mv(A3, q2), D0),', T_BS),
    _m('Delta3: k2 (Delta2 + F2) flipped', LK,
       'kn.sc(k2, kn.add(Delta2, F2))',
       'kn.sc(-k2, kn.add(Delta2, F2))', T_BS),
    # --- M3 (re-derived (55))
    _m('M3: Q^2 flipped', LK,
       '    M3 = kn.lin9(1.0, QQ, -rho, kn.mm(B, Q))',
       '    M3 = kn.lin9(-1.0, QQ, -rho, kn.mm(B, Q))', T_BS),
    _m('M3: rho^ B Q flipped', LK,
       '    M3 = kn.lin9(1.0, QQ, -rho, kn.mm(B, Q))',
       '    M3 = kn.lin9(1.0, QQ, rho, kn.mm(B, Q))', T_BS),
    _m('M3: M1(alpha2 z + k1 w) flipped', LK,
       'kn.lin9(1.0, M3, 1.0, M1_c), -1.0, M1_d1)',
       'kn.lin9(1.0, M3, -1.0, M1_c), -1.0, M1_d1)', T_BS),
    _m('M3: M1(delta1) flipped', LK,
       'kn.lin9(1.0, M3, 1.0, M1_c), -1.0, M1_d1)',
       'kn.lin9(1.0, M3, 1.0, M1_c), 1.0, M1_d1)', T_BS),
    _m('M3: kappa_rho eps1 row flipped', LK,
       '    M3 = kn.lin9(1.0, M3, -kr, kn.outer(eps1, row))',
       '    M3 = kn.lin9(1.0, M3, kr, kn.outer(eps1, row))', T_BS),
    _m('M3: row Q^2 part flipped', LK,
       '    row = kn.sub(kn.mtv(M1_d1, eps1), kn.mv(QQ, eps1))',
       '    row = kn.add(kn.mtv(M1_d1, eps1), kn.mv(QQ, eps1))', T_BS),
    _m('M3: pole-placement Q^-1 term flipped', LK,
       '        M3 = kn.lin9(1.0, M3, -cB, kn.mm(Qi,',
       '        M3 = kn.lin9(1.0, M3, cB, kn.mm(Qi,', T_BS),
    # --- input mapping (5)
    _m('(5) u1 = -Omega2 T flipped', KN,
       '    return (-om2 * T, om1 * T, -T_dot)',
       '    return (om2 * T, om1 * T, -T_dot)', T_BS),
    _m('(5) u3 = -dT/dt flipped', KN,
       '    return (-om2 * T, om1 * T, -T_dot)',
       '    return (-om2 * T, om1 * T, T_dot)', T_BS),
    _m('(5) inverse Omega2 = -u1/T flipped', KN,
       '    return (u[1] * iT, -u[0] * iT, -u[2])',
       '    return (u[1] * iT, u[0] * iT, -u[2])', T_BS),
    # --- observer (10a-f), its discrete form, and the gains (11)
    *[_m(f"(10{k}) {desc} flipped", OBS, old, new, T_OBS) for k, desc, old, new in [
        ("a", "A1 e", "- mv(A1, e) - mv(Q, W1),  # (10a)", "+ mv(A1, e) - mv(Q, W1),  # (10a)"),
        ("a", "Q W1", "- mv(A1, e) - mv(Q, W1),  # (10a)", "- mv(A1, e) + mv(Q, W1),  # (10a)"),
        ("b", "A1 q2", "+ mv(A1, q2) - mv(Q, W2),  # (10b)", "- mv(A1, q2) - mv(Q, W2),  # (10b)"),
        ("b", "Q W2", "+ mv(A1, q2) - mv(Q, W2),  # (10b)", "+ mv(A1, q2) + mv(Q, W2),  # (10b)"),
        ("c", "A2 e", "- mv(A2, e) + F1,  # (10c)", "+ mv(A2, e) + F1,  # (10c)"),
        ("c", "F1", "- mv(A2, e) + F1,  # (10c)", "- mv(A2, e) - F1,  # (10c)"),
        ("d", "A2 q2", "+ mv(A2, q2) + F2,  # (10d)", "- mv(A2, q2) + F2,  # (10d)"),
        ("d", "F2", "+ mv(A2, q2) + F2,  # (10d)", "+ mv(A2, q2) - F2,  # (10d)"),
        ("e", "A3 e", "- mv(A3, e),  # (10e)", "+ mv(A3, e),  # (10e)"),
        ("f", "A3 q2", "+ mv(A3, q2) + u,  # (10f)", "- mv(A3, q2) + u,  # (10f)"),
        ("f", "u", "+ mv(A3, q2) + u,  # (10f)", "+ mv(A3, q2) - u,  # (10f)"),
        ("a", "rotation", "-np.cross(omega, q1)", "np.cross(omega, q1)"),
    ]],
    _m('discrete: M block A1 flipped', KN,
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)',
       '    return sub(sc(-1.0, mv(A1, x)), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)', T_OBS),
    _m('discrete: M block -Q flipped', KN,
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)',
       '    return add(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)', T_OBS),
    _m('discrete: M block A2 flipped', KN,
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)',
       '    return sub(mv(A1, x), mv(Q, y)), add(sc(-1.0, mv(A2, x)), z), mv(A3, x)', T_OBS),
    _m('discrete: M block I flipped', KN,
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)',
       '    return sub(mv(A1, x), mv(Q, y)), sub(mv(A2, x), z), mv(A3, x)', T_OBS),
    _m('discrete: M block A3 flipped', KN,
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), mv(A3, x)',
       '    return sub(mv(A1, x), mv(Q, y)), add(mv(A2, x), z), sc(-1.0, mv(A3, x))', T_OBS),
    _m('discrete: input -A q flipped', KN,
       'sc(-1.0, mv(A1, q)), sc(-1.0, mv(A2, q)),\n                            sc(-1.0, mv(A3, q)), 2)',
       'sc(1.0, mv(A1, q)), sc(1.0, mv(A2, q)),\n                            sc(1.0, mv(A3, q)), 2)', T_OBS),
    _m('discrete: input u flipped', KN,
       '_horner(A1, A2, A3, Q, h, Z3, Z3, u, 2)',
       '_horner(A1, A2, A3, Q, h, Z3, Z3, sc(-1.0, u), 2)', T_OBS),
    _m('held_body_input rotation flipped', KN,
       '    pv = cross(phi, v)\n',
       '    phi = sc(-1.0, phi)\n    pv = cross(phi, v)\n', T_OBS),
    _m("(11) beta1 flipped", OBS, "beta1=-4.0 * g1 / D,", "beta1=4.0 * g1 / D,", T_OBS),
    _m("(11) beta2 flipped", OBS, "beta2=8.0 / D,", "beta2=-8.0 / D,", T_OBS),
    _m("(11) beta3 flipped", OBS, "beta3=lam * 4.0 * g2 / D,", "beta3=-lam * 4.0 * g2 / D,", T_OBS),
    _m("pole placement A1 flipped", OBS, "alpha1=-3.0 * w,", "alpha1=3.0 * w,", T_OBS),
    _m("pole placement A2 flipped", OBS, "c2=3.0 * w * w,", "c2=-3.0 * w * w,", T_OBS),
    _m("pole placement A3 flipped", OBS, "c3=w**3)", "c3=-w**3)", T_OBS),
    # --- the discrete law step
    _m('step: rho^ Heun flipped', LK,
       'st[S_RHO] + 0.5 * dt * (st[S_RHODOT] + rde)',
       'st[S_RHO] - 0.5 * dt * (st[S_RHODOT] + rde)', T_LAW),
    _m('step: a^ Euler flipped', LK,
       'kn.clip(st[S_A] + dt * st[S_ADOT]',
       'kn.clip(st[S_A] - dt * st[S_ADOT]', T_LAW),
    _m('step: T integration flipped', LK,
       '        T = kn.clip(T0 + dt * Tdot0, Tmin, Tmax)',
       '        T = kn.clip(T0 - dt * Tdot0, Tmin, Tmax)', T_LAW),
    _m('step: frame change inverted', LK,
       '        Rrel = kn.mtm(R, kn.get9(st, S_R))',
       '        Rrel = kn.mtm(kn.get9(st, S_R), R)', T_LAW),
    _m('step: mid-ramp T flipped', LK,
       '        Tm = T0 + 0.5 * dt * Tdot0',
       '        Tm = T0 - 0.5 * dt * Tdot0', T_LAW),
    _m('step: anti-windup freeze removed', LK,
       '    out[so + S_RHODOT] = 0.0 if sat else out[O_TERMS + T_RHODOT]\n    out[so + S_ADOT] = 0.0 if sat else out[O_TERMS + T_ADOT]',
       '    out[so + S_RHODOT] = out[O_TERMS + T_RHODOT]\n    out[so + S_ADOT] = out[O_TERMS + T_ADOT]', T_LAW),
]


def _copy_repo(dst: str) -> None:
    for d in ("companion", "sim_bridge", "tests", "configs", "benchmarks"):
        shutil.copytree(os.path.join(REPO, d), os.path.join(dst, d),
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for f in ("pyproject.toml", "conftest.py"):
        if os.path.exists(os.path.join(REPO, f)):
            shutil.copy(os.path.join(REPO, f), dst)


def _run_one(m: Mutation, timeout_s: float) -> tuple[str, str, float]:
    t0 = time.perf_counter()
    src = os.path.join(REPO, m.path)
    with open(src, encoding="utf-8") as fh:
        text = fh.read()
    n = text.count(m.old)
    if n != 1:
        return "PATCH?", f"the patched text occurs {n} times in {m.path}", 0.0
    with tempfile.TemporaryDirectory(prefix="mut_") as tmp:
        _copy_repo(tmp)
        with open(os.path.join(tmp, m.path), "w", encoding="utf-8") as fh:
            fh.write(text.replace(m.old, m.new))
        # the kernels run as plain Python: the mutated source itself, without a cold
        # numba compile per mutated copy (tests/test_law_kernels.py holds compiled ==
        # plain bit for bit)
        env = dict(os.environ, PYTHONPATH=tmp, PYTHONDONTWRITEBYTECODE="1", COMPANION_JIT="0")
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
               "--no-header", "-rf", *dict.fromkeys(m.tests)]
        try:
            r = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True,
                               timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return "caught", f"timeout after {timeout_s:.0f} s (hung)", time.perf_counter() - t0
    dt = time.perf_counter() - t0
    print(f"{m.name}: {'passed' if r.returncode == 0 else 'failed'} ({dt:.0f} s)",
          file=sys.stderr)
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", r.stdout, re.M)
    if r.returncode == 0:
        return "SURVIVED", "all listed tests pass", dt
    if "during collection" in r.stdout or r.returncode in (3, 4, 5):
        # the mutated tree did not import, or pytest itself failed: not a catch
        return "BROKEN", f"pytest exit {r.returncode}: {r.stdout.strip().splitlines()[-1:]}", dt
    if failed:
        return "caught", failed[0].split(" - ")[0], dt
    return "caught", f"pytest exit {r.returncode}: {r.stdout.strip().splitlines()[-1:]}", dt


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="", help="run the mutations whose name contains this")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=600.0)
    a = ap.parse_args()
    ms = [m for m in MUTATIONS if a.only.lower() in m.name.lower()]
    if a.list:
        for m in ms:
            print(f"{m.name:45s} {m.path}")
        return 0
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=a.jobs) as ex:
        results = list(ex.map(lambda m: _run_one(m, a.timeout), ms))
    print("| mutation | result | caught by | s |\n|---|---|---|---|")
    for m, (res, by, dt) in zip(ms, results, strict=True):
        print(f"| {m.name} | {res} | {by} | {dt:.0f} |")
    bad = sum(r[0] != "caught" for r in results)
    print(f"\n{len(ms) - bad}/{len(ms)} caught, {bad} survived or did not apply; "
          f"{time.perf_counter() - t0:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
