# A user's own system through the plugin protocol (tests/support/plugins/msd.py).
experiment: msd-plugin
system:
  kind: python
  target: "tests.support.plugins.msd:MassSpringDamper"
  params: {friction_n: 0.3, noise_std: 0.01}
data:
  n_trajectories: 10
  horizon: 30
  policy: {excitation_std: 0.5}
cost:
  Q: [10.0, 1.0]
  R: 0.1
  P: dare
refine:
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl]
  optimizer: {max_iterations: 8, lipschitz_samples: 2}
  tau: 4
  box: {relative: 0.5}
evaluate:
  methods: [tpc, f-spc, u-spc, plan-only, cw-reg, diffctrl, tpc+dob]
  n_deploy: 50
  closed_loop: {n_runs: 3, horizon: 10}
report:
  seeds: [0]
