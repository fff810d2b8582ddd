# How far the shipped defaults hold a hover-thrust error and a camera latency they were
# not told about: configs/realistic.yaml (its own 30 ms latency and 1 % hover error
# replaced by the axes), 60 s per run, 2 noise seeds, monitors on at their defaults.
#   sim-bridge campaign configs/campaigns/hover_latency.yaml --out out/campaign
base: ../realistic.yaml
seeds: 2
set:
  simulation.duration_s: 60.0
axes:
  simulation.hover_thrust_error: {range: [-0.15, 0.25, 0.05]}
  sensing.camera_latency_s: [0.03, 0.08, 0.13]
metrics: [converged, final_position_error_m, max_position_error_m, error_at_20s_m,
          error_at_40s_m, error_at_60s_m, ended_by, failsafe_monitor, failsafe_t_s]
