"""What the image and the gyro can tell, per scene of issue 11's table (forward camera):
the lower bound on the features' frame error at 120 s that any estimator has, and the
lateral and height errors it implies (distance x angle; docs/derivation.md section 10,
"The information floor").

**Heading (lateral).** The image fixes the heading through the keystone only (a yaw and
a lateral offset differ at second order in the target's angular size): per fix the noise
is ``g sigma_b`` (``g``: ``companion.ibvs.heading.fix_noise_gain`` of the desired image,
``sigma_b``: the scene's bearing noise), one fix per frame. Between fixes the heading is
carried by the gyro, whose white noise (``sigma_g`` per tick of ``dt``) integrates to a
random walk of ``q = sigma_g^2 dt``, and by the estimate of an unknown constant yaw-rate
bias (both SITL autopilots show one: ArduCopter 6e-4 rad/s, PX4 SIH up to 2.7e-3 rad/s,
the session-27 logs' replayed heading filter, ``benchmarks/sitl_tilt_budget.py OUT``).
The bound is the time-varying Kalman filter's standard deviation at 120 s for that
model (heading from an uninformed prior, the bias from a prior of ``sigma_b0``; every fix
at the set point's noise from t = 0, so the bound is optimistic: the approach's fixes
are noisier): the best any estimator can do with these measurements if the errors are
Gaussian.

**Pitch (height).** The autopilot's pitch is off by a constant (the scene's
``attitude_bias_deg``, 0.15 deg); the image's pitch fix has the noise ``g_p sigma_b``
(``companion.ibvs.tilt.fix_noise_gains``). The bound is the posterior standard deviation
after 120 s of fixes, with the bias's own size as the prior.

The last column: the probability that the lateral error alone exceeds issue 11's 0.03 m
at 120 s under the heading bound (``2 (1 - Phi(0.03 / sigma_y))``).

    .venv/bin/python benchmarks/heading_floor.py
"""

from __future__ import annotations

import math

import numpy as np

from companion.ibvs.heading import fix_noise_gain
from companion.ibvs.tilt import fix_noise_gains
from sim_bridge.scenes import BOUND_120_M, default_scenes, scenario_dict
from sim_bridge.simulate import load_scenario

T_S = 120.0
#: the yaw-rate bias priors: none (known zero: the simulator), ArduCopter SITL's, PX4 SIH's
#: (about)
BIAS_PRIORS_RAD_S = (0.0, 6e-4, 2.6e-3)


def heading_bound_rad(sigma_fix_rad: float, q_rad2_s: float, bias_prior_rad_s: float,
                      frame_hz: float, t_s: float = T_S) -> float:
    """The Kalman filter's heading standard deviation at ``t_s`` for the state ``(psi,
    b)``: ``psi' = gyro - b + w`` (``E[w^2] = q``), ``b`` constant of prior
    ``bias_prior_rad_s``, one fix of noise ``sigma_fix_rad`` per frame."""
    dt = 1.0 / frame_hz
    P = np.diag([1e6, bias_prior_rad_s ** 2])
    F = np.array([[1.0, -dt], [0.0, 1.0]])
    r = sigma_fix_rad ** 2
    for _ in range(round(t_s * frame_hz)):
        P = F @ P @ F.T
        P[0, 0] += q_rad2_s * dt
        k = P[:, 0] / (P[0, 0] + r)
        P = P - np.outer(k, P[0, :])
    return math.sqrt(P[0, 0])


def pitch_bound_rad(sigma_fix_rad: float, bias_rad: float, frame_hz: float,
                    t_s: float = T_S) -> float:
    """The posterior standard deviation of a constant pitch offset of prior ``bias_rad``
    after ``t_s`` of fixes of noise ``sigma_fix_rad`` (``bias_rad`` itself when 0)."""
    if bias_rad == 0.0:
        return 0.0
    return 1.0 / math.sqrt(1.0 / bias_rad ** 2 + t_s * frame_hz / sigma_fix_rad ** 2)


def main() -> None:
    print(__doc__.split("\n\n")[0].replace("\n", " "))
    print()
    hdr = " | ".join(f"heading floor, bias prior {b:g} rad/s: deg / lateral m"
                     for b in BIAS_PRIORS_RAD_S)
    print(f"| scene | distance m | heading noise gain | {hdr} | pitch floor deg / height m "
          f"| P(lateral > {BOUND_120_M:g} m), bias prior {BIAS_PRIORS_RAD_S[1]:g} |")
    print("|---|---|---|" + "---|" * len(BIAS_PRIORS_RAD_S) + "---|---|")
    for s in default_scenes():
        if s.camera != "forward" or s.marks < 4 or s.name.startswith("forward,"):
            continue
        sc = load_scenario(scenario_dict(s))
        sens = sc.world.sensing
        sb, f = sens.feature_noise_rad, sens.camera_rate_hz
        q = sens.gyro_noise_rad_s ** 2 / sc.controller.rate_hz
        view = sc.session_params().desired_view  # the daemon's own desired image
        assert view is not None
        g = fix_noise_gain(view)
        gp = fix_noise_gains(view)[1]
        cells = []
        sig_y = math.nan
        for b0 in BIAS_PRIORS_RAD_S:
            sp = heading_bound_rad(g * sb, q, b0, f)
            cells.append(f"{math.degrees(sp):.3f} / {s.distance_m * sp:.4f}")
            if b0 == BIAS_PRIORS_RAD_S[1]:
                sig_y = s.distance_m * sp
        pb = pitch_bound_rad(gp * sb, math.radians(sens.attitude_bias_deg[1]), f)
        p_exceed = math.erfc(BOUND_120_M / sig_y / math.sqrt(2.0))
        print(f"| {s.name} | {s.distance_m:g} | {g:.1f} | " + " | ".join(cells) +
              f" | {math.degrees(pb):.3f} / {s.distance_m * pb:.4f} | {p_exceed:.2f} |")


if __name__ == "__main__":
    main()
