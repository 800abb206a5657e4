# A plugin plant that a wrong controller destabilizes (tests/support/plugins/cubic.py, tests/stages/test_stages.py).
experiment: cubic-plugin
system:
  kind: python
  target: "tests.support.plugins.cubic:CubicSpringOscillator"
  params: {cubic_softening_n_m3: 5.0, noise_std: 0.01}
data:
  n_trajectories: 10
  horizon: 40
  policy: {excitation_std: 0.5}
cost:
  Q: [10.0, 1.0]
  R: 0.1
  P: dare
refine:
  methods: [f-spc]
  optimizer: {max_iterations: 8, lipschitz_samples: 2}
  tau: 4
  lipschitz_ablation: false
  box: {relative: 0.5}
evaluate:
  methods: [tpc, nominal, f-spc, f-spc+dob]
  n_deploy: 20
  closed_loop: {n_runs: 4, horizon: 10, exact_active_set: true}
report:
  seeds: [0]
