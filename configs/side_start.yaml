# Hard case: start 3 m off to the side of the target axis on the realistic plant.
# linear drag 0.25 1/s, a 50 ms first-order rate loop, a 30 Hz camera with 30 ms
# latency and 1e-3 rad feature noise, a 0.15 deg roll/pitch estimate bias, and a hover
# thrust known to 1 %. The product's default gains (normalised, section 10) and a pole-placement observer, outside the
# proof of (12).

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
  p_W_m: [-4.0, -3.0, -3.5]
  euler_deg: [0.0, 0.0, 0.0]

sensing:
  camera_rate_hz: 30.0
  camera_latency_s: 0.03
  feature_noise_rad: 0.001
  gyro_noise_rad_s: 0.002
  attitude_bias_deg: [0.15, 0.15, 0.0]
  physics_rate_hz: 1000.0

controller:
  vehicle_mass_kg: 5.0
  sigma: 0.3
  allow_unproven_gains: true       # pole-placement observer gains are outside the proof of (12)
  rate_hz: 50.0
  # the product's default: gains and monitors normalised by the desired image
  # (docs/derivation.md section 10; configs/realistic.yaml)
  tuning: {depth_rate_1_s: 0.2, k2_1_s: 0.5, k3_1_s: 0.5, inner_rate_1_s: 40.0,
           kappa_rho: 0.01, kappa_a: 0.01, observer_lambda_ref: 0.4,
           observer_speedup_max: 2.0}
  # all observer poles at -1 rad/s (docs/derivation.md); (11) leaves the depth direction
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
