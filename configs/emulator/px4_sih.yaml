# PX4 SITL with SIH (PX4 1.15.2, `PX4_SIM_MODEL=sihsim_quadx`) as issue 10 and the SITL
# probes (/work/sitl/NOTES.md) measured it: MPC_THR_HOVER 0.5 and a true hover of 0.493,
# no RC, COM_OBL_RC_ACT 0 (Position, which without RC descends and lands), the onboard
# stream set, SIH's origin as home, its gyro noise (|omega| in Hold: median 0.113, p90
# 0.196 rad/s = white noise of 0.0735 rad/s per axis). Starts hovering, already booted (boot_s
# applies to a disarmed start: set start_armed: false and boot_s: 35 for a power-on).
vehicle:
  mass_kg: 5.0
  inertia_kg_m2: [0.1, 0.1, 0.18]
  drag_1_s: 0.245
  rate_loop: pid
  motor_tau_s: 0.02
  thrust_expo: 0.0                 # PX4: linear thrust curve
  max_thrust_per_motor_N: 24.8732  # true hover throttle 0.493 (m g / 4 / 0.493)

target:
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]

initial:
  p_W_m: [-4.5, -2.0, -4.0]
  euler_deg: [0.0, 0.0, 0.0]

sensing:
  camera_rate_hz: 30.0
  attitude_bias_deg: [0.1, -0.1, 1.0]
  physics_rate_hz: 1000.0
  gyro_noise_rad_s: 0.0735

autopilot:
  flavour: px4
  start_armed: true
  start_mode: hold
  hover_throttle_reported: 0.5     # MPC_THR_HOVER (PX4 default)
  params: {COM_OF_LOSS_T: 1.0, COM_OBL_RC_ACT: 0}
  boot_s: null                     # 35 s when starting disarmed (start_armed: false), else 0
  rc_connected: false
  home_lat_lon_alt: [45.4671160, -73.7578370, 32.34]   # SIH_LOC_LAT0 / LON0 / H0

camera:
  calibration: ../cameras/sim_640x480.yaml
