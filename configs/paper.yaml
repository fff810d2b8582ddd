# The paper's section 4: ideal VTOL (m = 5 kg, ideal rate loop, exact features), a 1 m
# square target on the vertical plane x = 0, set point xi* = (-3, 0, -3), start xi0.
# Gains: ERRATA section 4 (k1 = k2 = k3 = 0.1, small adaptation gains), inside (12).

target: &target
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]        # camera -> target (eta)

vehicle:
  mass_kg: 5.0
  inertia_kg_m2: [0.12, 0.12, 0.2]
  rate_loop: ideal                 # Omega = setpoint (the paper's assumption)

initial:
  p_W_m: [-4.5, -2.0, -4.0]        # xi0
  euler_deg: [0.0, 0.0, 0.0]       # R0 = I, at rest, hovering

sensing:
  camera_rate_hz: 50.0             # exact features at every law tick
  camera_latency_s: 0.0
  physics_rate_hz: 1000.0

controller:
  vehicle_mass_kg: 5.0
  sigma: 0.3                       # Q(xi*) > sigma I; conditions (12) are checked against it
  rate_hz: 50.0
  gains: {k1: 0.1, k2: 0.1, k3: 0.1, kappa_rho: 0.01, kappa_a: 0.01, kappa0: 0.1}
  observer: {k: 1.0, gamma1: 1.0, gamma2: 1.0, lam: 0.015}
  limits:
    rate_max_rad_s: 2.0
    yaw_rate_max_rad_s: 0.5
    thrust_min_over_hover: 0.2
    thrust_max_over_hover: 2.0
    thrust_rate_max_over_hover_1_s: 5.0
  desired:
    normal_W: [1.0, 0.0, 0.0]
    marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
    xi_star_W_m: [-3.0, 0.0, -3.0]
  # the paper's frame tilt: the autopilot's (exact here); the offsets from the target
  # would follow the float32 rounding of the attitude and the bearings (1e-7 rad), which
  # moves (41) by 1e-9 per tick (docs/derivation.md section 8)
  heading: {tilt_gain_1_s: 0.0}
  # the paper's nonlinear damping: this step's M3 (noise-free here, so the low-pass of
  # docs/derivation.md section 13 would only lag it)
  damping_filter_s: 0.0

simulation:
  duration_s: 150.0

daemon:
  # the paper's thrust is applied exactly as commanded (section 2): no in-flight hover
  # estimate (companion/daemon/hover_adapt.py), so that the run is the printed law's
  hover_adapt: {enabled: false}

basin:                             # sim-bridge basin: the paper's Fig. 2 cross-section
  m_delta: 2.5
  x_range_m: [-12.0, -0.5]
  y_range_m: [-12.0, 12.0]
  grid: 50
  duration_s: 80.0
  converged_error_m: 0.3
