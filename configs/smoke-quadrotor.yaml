# Tiny quadrotor experiment for the test suite: 2 s of the reference, 5 flights, short MPC.
experiment: smoke-quadrotor
system:
  kind: quadrotor
  wind:
    mean_n: [0.35, -0.15, 0.0]
    amplitude_n: [0.20, 0.25, 0.0]
    frequency_hz: [0.05, 0.08, 0.0]
    phase_rad: [0.0, 1.0471975511965976, 0.0]
data:
  n_trajectories: 5
  train_fraction: 0.8
  horizon: 100
  policy:
    excitation_std: [0.02, 0.02, 0.3]
cost:
  Q: [100, 100, 100, 4, 4, 4, 25, 25]
  R: [11.1, 11.1, 0.04]
  P: dare
refine:
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl]
  optimizer: {max_iterations: 4, lipschitz_samples: 2}
  lipschitz_ablation: true       # every method also as <method>@lipschitz (the paper's rule, Algorithm 1)
  tau: 2
  box: {relative: 0.5, center: nominal}
  cw_reg: {lambda: 1.0, sweep: [0.1]}
  diffctrl: {window_stride: 30}
evaluate:
  methods: [tpc, cw-reg, diffctrl, f-spc+preview, u-spc+preview, nominal, tpc+preview, tpc+preview-full, f-spc, u-spc,
            plan-only, tpc+dob, nominal+preview, nominal+dob]
  conditions:
    - {name: nominal}
    - {name: random-phase, random_phase: true}
    - {name: wind-1.5, wind_scale: 1.5}
  closed_loop:
    horizon: 10
report:
  seeds: [0]
