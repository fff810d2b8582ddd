# `sim-bridge serve configs/emulator/ardupilot_sitl.yaml` = the built-in default scenario, spelled
# out: the paper's geometry with the realism of a real SITL quad, ArduCopter flavour.
# World sections (vehicle/target/initial/sensing/wind) are sim_bridge.world_config's;
# autopilot/link/camera/faults/status are sim_bridge.emulator_config's (docs/emulator.md).

vehicle:
  mass_kg: 5.0
  inertia_kg_m2: [0.1, 0.1, 0.18]
  drag_1_s: 0.245                  # linear drag measured on ArduCopter SITL
  rate_loop: pid                   # PX4-like rate PID + quad-X mixer + motor lag
  motor_tau_s: 0.02
  thrust_expo: 0.65                # MOT_THST_EXPO
  max_thrust_per_motor_N: 56.3426  # true hover throttle 0.369 through the expo curve

target:
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]

initial:
  p_W_m: [-4.5, -2.0, -4.0]        # hovering
  euler_deg: [0.0, 0.0, 0.0]

sensing:
  camera_rate_hz: 30.0
  camera_latency_s: 0.0
  attitude_bias_deg: [0.1, -0.1, 1.0]   # reported ATTITUDE vs truth (roll, pitch, yaw)
  physics_rate_hz: 1000.0

autopilot:
  flavour: ardupilot
  system_id: 1
  component_id: 1
  start_armed: true
  start_mode: loiter               # loiter | guided | guided_nogps | brake | alt_hold | poshold | land
  hover_throttle_reported: 0.39    # MOT_THST_HOVER (the true hover is 0.369)
  params: {GUID_OPTIONS: 0, GUID_TIMEOUT: 3.0}
  stream_rates_hz: {}              # ArduPilot streams nothing until asked
  rc_connected: true               # a pilot's RC ...
  rc_throttle_us: 1500             # ... throttle centred: LOITER holds (1000, as SITL: descends)

link:
  url: tcpin:127.0.0.1:5760        # ArduPilot SITL serial 0
  tlog: ""                         # e.g. emulator.tlog

camera:
  enabled: true
  calibration: ../cameras/sim_640x480.yaml
  mount: forward
  mount_rpy_deg: [0.0, 0.0, 0.0]
  exposure_s: 0.0
  noise_sigma: 0.0
  jpeg_quality: 90
  mjpeg_host: 127.0.0.1
  mjpeg_port: 8554                 # http://127.0.0.1:8554/stream.mjpg
  target: dots                     # dots | aruco
  mark_radius_m: 0.05

faults: []

status:
  path: ""                         # JSON status file
  period_s: 1.0
  truth_log: ""                    # ground-truth CSV
  truth_rate_hz: 100.0
  frames_log: ""
