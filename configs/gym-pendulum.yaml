# Gymnasium's Pendulum-v1 held upright (optional extra gym): the plant is the environment's own dynamics, stepped
# from the states the pipeline sets, its torque clipped to the action space [-2, 2]. The model x+ = A x + B u is
# linear, the pendulum is not (sin θ), so the model class is misspecified; the prior is the environment's
# central-difference linearization at upright.
experiment: gym-pendulum
description: "Gymnasium's Pendulum-v1 held upright: a nonlinear plant, a linear model, the action space's bounds."
system:
  kind: gymnasium
  env: Pendulum-v1               # θ = 0 is upright: the kind knows this equilibrium
  initial_std: [0.05, 0.1]       # rad, rad/s around upright: within the torque's reach (|u| <= 2)
  process_noise_std: 0.002       # added to each next state
  structure: full                # every entry of A (2 x 2) and B (2 x 1): p = 6
data:
  n_trajectories: 40
  train_fraction: 0.8
  horizon: 20                    # 1 s at dt = 0.05 (V flies U*(θ) open loop: upright grows 1.19x a step)
  policy:
    kind: lqr                    # the LQR of the prior, as every system with a prior collects
    excitation_std: 0.1
cost:
  Q: [1.0, 0.1]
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
  deployment_trace_every: 10     # V along the paths every 10th iterate and at the last (each V: 200 x 20 env steps)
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
