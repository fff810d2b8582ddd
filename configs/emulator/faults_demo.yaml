# The built-in scenario plus a scripted fault timeline (simulated seconds).
# Every kind, with its parameters: docs/emulator.md "Faults".
vehicle: {mass_kg: 5.0, inertia_kg_m2: [0.1, 0.1, 0.18], drag_1_s: 0.245, rate_loop: pid,
          motor_tau_s: 0.02, max_thrust_per_motor_N: 33.5959}
target:
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]
initial: {p_W_m: [-4.5, -2.0, -4.0]}
sensing: {attitude_bias_deg: [0.1, -0.1, 1.0]}
faults:
  seed: 1
  events:
    - {kind: link_latency, start_s: 10, end_s: 20, latency_s: 0.05}
    - {kind: link_loss, start_s: 20, end_s: 25, probability: 0.3, direction: up}
    - {kind: link_outage, start_s: 30, end_s: 31.5}          # > COM_OF_LOSS_T: the failsafe (Land without RC)
    - {kind: camera_freeze, start_s: 40, end_s: 41}
    - {kind: camera_drop, start_s: 45, end_s: 47, probability: 0.5}
    - {kind: occlusion, start_s: 50, end_s: 52, marks: [2]}
    - {kind: out_of_view, start_s: 55, end_s: 56}
    - {kind: gyro_bias, start_s: 60, bias_B_rad_s: [0.005, -0.005, 0.01]}
    - {kind: gyro_noise, start_s: 60, std_rad_s: 0.002}
    - {kind: thrust_scale, start_s: 70, scale: 0.95}
    - {kind: wind_gust, start_s: 80, end_s: 84, W_m_s: [0.0, 3.0, 0.0], ramp_s: 1.0}
