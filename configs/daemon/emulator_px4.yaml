# `companion run configs/daemon/emulator_px4.yaml --engage` against
# `sim-bridge serve --autopilot px4` (the built-in scenario: the paper's geometry, a
# 640x480 forward camera over MJPEG). The controller is the product's default
# (configs/realistic.yaml: normalised gains, pole-placement observer).
controller:
  vehicle_mass_kg: 5.0
  sigma: 0.3
  allow_unproven_gains: true       # pole-placement observer: outside the proof of (12)
  rate_hz: 50.0
  # the product's default: gains and monitors normalised by the desired image
  # (docs/derivation.md section 10; configs/realistic.yaml)
  tuning: {depth_rate_1_s: 0.2, k2_1_s: 0.5, k3_1_s: 0.5, inner_rate_1_s: 40.0,
           kappa_rho: 0.01, kappa_a: 0.01, observer_lambda_ref: 0.4,
           observer_speedup_max: 2.0}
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

link:
  url: udpin:0.0.0.0:14540         # PX4 SITL's onboard link
  autopilot: auto                  # from the heartbeat
  component_id: 191
  hover_throttle: measure          # from ATTITUDE_TARGET while the autopilot hovers

camera:
  source: http://127.0.0.1:8554/stream.mjpg
  calibration: ../cameras/sim_640x480.yaml
  mount: forward
  timestamps: auto                 # X-Timestamp-Us headers (autopilot clock)

vision:
  detector: dots

daemon:
  engage: flag
  attitude_tracking: true
  tlog: companion.tlog             # relative: in --out DIR, else this file's directory
