# Tiny experiment on a Gymnasium environment for the test suite (optional extra gym): Pendulum-v1 held upright,
# the whole CLI in seconds.
experiment: smoke-gym
system:
  kind: gymnasium
  env: Pendulum-v1          # theta = 0 is upright: the kind knows this equilibrium
  initial_std: 0.1
  process_noise_std: 0.001
data:
  n_trajectories: 10
  train_fraction: 0.8
  horizon: 20
cost:
  Q: 1.0
  R: 0.1
  P: dare
refine:
  methods: [f-spc, u-spc, plan-only, iter-ls]
  optimizer: {max_iterations: 200, lipschitz_samples: 2}
  lipschitz_iterations: 10
  lipschitz_ablation: true       # every method also as <method>@lipschitz (the paper's rule, Algorithm 1)
  box: {radius: 0.1}
evaluate:
  n_deploy: 20
  closed_loop: {n_runs: 2, horizon: 5}
report:
  seeds: [0]
