name: two_link
plant:
  robot: two_link
  tau1: 1.0
  tau2: 2.0
  torque_limit: null
  pert_amp: null
  pert_freq: null
  pert_phase: null
  dist_coef: null
gains:
  k1: 2.0
  k2: 10.0
  k01: 20.0
  k3: 30.0
  k4: 40.0
  k02: 60.0
  scale: 1.0
uncertainty:
  perturbation_scale: 1.0
  delayed_term_scale: 1.0
  disturbance_scale: 1.0
init:
  q1:
  - 0.0
  - 0.0
  q1d:
  - 0.0
  - 0.0
  q2:
  - 0.0
  - 0.0
  q2d:
  - 0.0
  - 0.0
  eta10:
  - 0.0
  - 0.0
  eta20:
  - 0.0
  - 0.0
reference:
  omega: 1.0
  amplitude:
  - 0.5
  - 0.5
  phase:
  - 0.0
  - -1.5707963267948966
  offset:
  - 0.0
  - 0.5
controller:
  kind: observer
  sample_time: 0.001
sim:
  dt: auto
  dt_max: 0.001
  stability_safety: 0.8
  verify: null
  verify_fraction: 0.02
  refine_factor: 4
  refine_levels: 2
  verify_rtol: 0.01
  thin_margin: 1.25
  t_end: 20.0
  settle: null
  save_every: 0.001
  tau_max: null
  divergence_threshold: 1000000.0
  switching: corrected
  precision: float64
  chunk_size: null
  memory_budget_mb: 2048.0
  progress: false
montecarlo:
  amp_factor:
  - 0.5
  - 1.5
  freq_factor:
  - 0.5
  - 1.5
  phase_jitter: 3.141592653589793
  tau1: null
  tau2: null
  dist_factor:
  - 0.5
  - 1.5
  init_offset: 0.05
  draw: null
sweep:
  name: gain_scale
  axes:
  - key: gains.scale
    values: null
    start: 0.25
    stop: 4.0
    num: 9
    log: true
  seeds: 16
  store: results/sweeps
  fresh: false
  figures: true
  distributed: false
  coordinator: null
  num_processes: null
  process_id: null
  shard: null
  merge: false
  confidence: 0.95
  failure_level: 0.05
  plan: null
  use_plan: false
  stop_looks: 0
check:
  mode: check
  delta_mode: printed
  verbatim: false
  constants:
    alpha1: 29.0
    alpha5: 8.8e-05
    beta2: 0.1
    beta3: 160.0
    beta4: 19.0
    beta6: 0.022
    a1: 590.0
    a2: 110.0
    a3: 34.0
    a4: 0.74
    a5: 20.0
    a6: 1.1
    a7: 47.0
    a8: 110.0
    a9: 4.7
    a10: 99.0
    a11: 720.0
    a12: 0.063
    a13: 0.13
    a14: 0.15
    a15: 0.054
    rho: 9.6
  search: false
  search_steps: 1000
  search_starts: 8
  search_time_grid: 256
  margin: 0.02
  tau_bar: null
  time_grid: 4096
  horizon: null
  q_grid: 17
tune:
  steps: 100
  train_seeds: 8
  heldout_seeds: 64
  heldout_start: 1000000
  t_end: null
  start: null
  lower: null
  upper: null
  lower_factor: 0.1
  upper_factor: 10.0
  freeze: []
  error: rms
  torque_weight: 0.5
  normalize: true
  cvar_alpha: 0.0
  failure_penalty: 100.0
  optimizer: adam
  lr: 0.1
  clip_norm: null
  max_bad_steps: 5
  patience: 15
  min_delta: 0.001
  gradient: sensitivity
  chunk_size: null
  peak_torque_max: 69.62076266168374
  rms_torque_max: null
  failure_rate_max: null
  goal_margin: 0.1
  goal_method: projection
  al_rho: 10.0
  al_every: 10
  heldout_candidates: 8
  front: 0
  front_min: 1.1
  front_max: 4.0
  front_steps: null
  random_search: false
  mode: tune
  at:
    k1: null
    k2: null
    k01: null
    k3: null
    k4: null
    k02: null
  adversary: false
  adversary_every: 10
  adversary_iterations: 3
worst:
  measure: ultimate_bound
  budget: 1000
  first_batch: 256
  starts: 4
  directions: 7
  step: 0.25
  fd_step: 0.0001
  power: 16
  save_every: 0.01
  gradient: fd
  compare: true
seed: 0
