# MuJoCo's cart-pole, Gymnasium's InvertedPendulum-v5, held upright (optional extra gym): the plant is MuJoCo's
# simulation stepped from the states the pipeline sets (qpos, qvel), the force clipped to the action space [-3, 3].
# The model x+ = A x + B u has the entries of A and B that the linearization at upright does not hold at zero; the
# prior is that central-difference linearization.
experiment: gym-cartpole
description: "MuJoCo's cart-pole (InvertedPendulum-v5) held upright: a simulated nonlinear plant, a linear model."
system:
  kind: gymnasium
  env: InvertedPendulum-v5       # the kind knows its upright rest state (the pole's hinge at -atan(0.001/0.6))
  initial_std: [0.02, 0.02, 0.05, 0.05]   # cart (m), pole (rad), their velocities
  process_noise_std: 0.001       # added to each next state
  structure: linearization       # the 17 entries of A (4 x 4) and B (4 x 1) nonzero at upright
data:
  n_trajectories: 40
  train_fraction: 0.8
  horizon: 25                    # 1 s at dt = 0.04
  policy:
    kind: lqr                    # the LQR of the prior, as every system with a prior collects
    excitation_std: 0.3
cost:
  Q: [1.0, 1.0, 0.1, 0.1]
  R: 0.1
  P: dare
refine:
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl, u-spc-onpolicy, r-spc, iter-ls, pc-diffctrl, rollout-diffctrl,
            ar-ls, pw-ls]
  optimizer:
    rule: lbfgs
    scaling: box
    max_iterations: 5000
    max_evaluations: 20000
    tol: 1.0e-6
    window: 10
    min_relative_decrease: 1.0e-12
    stationary_factor: 1.0e-3
    unbounded_factor: 1000.0
    memory: 30
    lipschitz_samples: 8
    lipschitz_probe: 0.01
  lipschitz_ablation: true
  lipschitz_iterations: 100
  deployment_trace_every: 10     # V along the paths every 10th iterate and at the last (each V: 200 x 25 env steps)
  tau: 10
  box: {radius: 0.1}
  cw_reg: {lambda: 1.0, sweep: [0.1, 10.0]}
  diffctrl: {log_weight_radius: 2.3, disturbance: preview}
  pc_diffctrl: {epsilon: 0.1, sweep: [0.01, 1.0]}
  rollout_diffctrl: {trust_radius: 0.25, judge_flights: 8, test_level: 0.05, patience: 2}
  onpolicy: {flights_per_update: 4, updates: 10, rho: 0.0}
evaluate:
  n_deploy: 200
  closed_loop:
    n_runs: 20
    horizon: 10
    exact_active_set: true
report:
  seeds: [0, 1, 2, 3, 4]
