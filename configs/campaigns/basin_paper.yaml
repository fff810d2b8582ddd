# The paper's Fig. 2 as a campaign: starts over north x east at the set point's height,
# flown at once per task by the ideal_batch runner (what `sim-bridge basin` runs).
#   sim-bridge campaign configs/campaigns/basin_paper.yaml --out out/basin_campaign
base: ../paper.yaml
runner: ideal_batch
set:
  simulation.duration_s: 80.0
  initial.p_W_m[2]: -3.0
axes:
  initial.p_W_m[0]: {linspace: [-7.0, -1.0, 50]}
  initial.p_W_m[1]: {linspace: [-5.0, 5.0, 50]}
