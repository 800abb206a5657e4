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
  methods: [f-spc, u-spc]
  iterations: 4
  tau: 2
  box: {relative: 0.5}
  lipschitz_samples: 2
evaluate:
  methods: [tpc, f-spc, u-spc]
  preview_methods: [f-spc, u-spc]
  closed_loop:
    horizon: 10
report:
  seeds: [0]
