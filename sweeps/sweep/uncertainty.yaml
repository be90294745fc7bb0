# How much uncertainty the controller tolerates: perturbation and disturbance scales (0 = none,
# 1 = the paper's), 8 Monte-Carlo plants per point.
name: uncertainty
axes:
  - {key: uncertainty.perturbation_scale, values: [0.0, 0.5, 1.0, 2.0, 4.0]}
  - {key: uncertainty.disturbance_scale, values: [0.0, 0.5, 1.0, 2.0, 4.0]}
seeds: 8
