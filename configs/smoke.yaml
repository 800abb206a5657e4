# Tiny experiment for the test suite: runs the whole CLI in seconds.
experiment: smoke
system:
  kind: linear
  A: [[1.01, 0.10],
      [0.00, 0.95]]
  B: [[0.00],
      [0.10]]
  x0_std: 1.0
  disturbance:
    mean: [0.03, -0.02]
    std: 0.05
    correlation: 0.8
data:
  n_trajectories: 10
  train_fraction: 0.8
  horizon: 12
cost:
  Q: 1.0
  R: 0.1
  P: dare
refine:
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl, u-spc-onpolicy, r-spc, iter-ls, ceiling]
  cw_reg: {lambda: 1.0, sweep: [0.1]}
  diffctrl: {disturbance: preview}
  onpolicy: {flights_per_update: 2, rho: 0.0, updates: 2}
  optimizer: {max_iterations: 500, lipschitz_samples: 2}
  lipschitz_iterations: 10
  lipschitz_ablation: true       # every method also as <method>@lipschitz (the paper's rule, Algorithm 1)
  # 40 deployment scenarios: a second draw would differ from the reported one by more than the gaps, so the
  # ceiling here minimizes V on the reported draw itself (a true minimum there; the experiments use their own draw)
  ceiling: {separate_draw: false, random_starts: 1}
  tau: 5
  box: {radius: 0.1}
evaluate:
  methods: [tpc, f-spc, u-spc, plan-only, cw-reg, diffctrl, oracle, ceiling, tpc+dob, u-spc-onpolicy, r-spc, iter-ls]
  n_deploy: 40
  closed_loop: {n_runs: 2, horizon: 5, u_max: 1.0}
report:
  seeds: [0, 1]
