# The paper's geometry on a realistic plant ("Robustness beyond the paper", issue 2):
# linear drag 0.25 1/s, a 50 ms first-order rate loop, a 30 Hz camera with 30 ms
# latency and 1e-3 rad feature noise, a 0.15 deg roll/pitch estimate bias, 0.03 m/s of
# vertical-speed noise, and a hover
# thrust known to 1 %. The product's default gains: normalised by the desired image (the same
# closed-loop rates in every scene) and a pole-placement observer, outside the proof of (12).

target:
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]

vehicle:
  mass_kg: 5.0
  inertia_kg_m2: [0.12, 0.12, 0.2]
  drag_1_s: 0.25
  rate_loop: first_order
  rate_tau_s: 0.05

initial:
  p_W_m: [-4.5, -2.0, -4.0]
  euler_deg: [0.0, 0.0, 0.0]

sensing:
  camera_rate_hz: 30.0
  camera_latency_s: 0.03
  feature_noise_rad: 0.001
  gyro_noise_rad_s: 0.002
  attitude_bias_deg: [0.15, 0.15, 0.0]
  # the autopilot's vertical speed (VFR_HUD.climb, the sink monitor's and the hover
  # estimate's input): 3x the white noise of PX4 1.15 SIH's (0.011 m/s at 20 Hz, from the
  # second differences of its VFR_HUD in docs/sitl.md's sink-monitor flight)
  climb_noise_m_s: 0.03
  physics_rate_hz: 1000.0

controller:
  vehicle_mass_kg: 5.0
  sigma: 0.3
  allow_unproven_gains: true       # pole-placement observer gains are outside the proof of (12)
  rate_hz: 50.0
  # the scene-normalised gains (docs/derivation.md section 10): k1 = 0.2 / lambda_min(Q*)
  # (0.498 here), kappa0 from the inner rate 40 1/s (0.0576 here), the observer's
  # bandwidth x lambda_min(Q*) / 0.4 when above it, at most x 2 (1.004 rad/s here);
  # raw gains instead:
  # gains: {k1: 0.5, k2: 0.5, k3: 0.5, kappa_rho: 0.01, kappa_a: 0.01, kappa0: 0.1}
  tuning: {depth_rate_1_s: 0.2, k2_1_s: 0.5, k3_1_s: 0.5, inner_rate_1_s: 40.0,
           kappa_rho: 0.01, kappa_a: 0.01, observer_lambda_ref: 0.4,
           observer_speedup_max: 2.0}
  # all observer poles at -bandwidth (docs/derivation.md); (11) leaves the depth direction
  # with a force-estimate time constant of minutes, which a 1 % thrust error turns into
  # a fly-away
  observer: {design: pole_placement, bandwidth_rad_s: 1.0}
  limits:
    rate_max_rad_s: 1.0
    yaw_rate_max_rad_s: 0.5
    thrust_min_over_hover: 0.3
    thrust_max_over_hover: 1.8
    thrust_rate_max_over_hover_1_s: 2.0
  desired:
    normal_W: [1.0, 0.0, 0.0]
    marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
    xi_star_W_m: [-3.0, 0.0, -3.0]

simulation:
  duration_s: 120.0
  hover_thrust_error: 0.01         # the measured hover thrust is 1 % off
