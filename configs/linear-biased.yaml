# Truth inside the model class; least squares made inconsistent by closed-loop
# data (LQR on the true plant plus white excitation) under a coloured (AR(1))
# and biased disturbance. The bias is absorbed into (A, B) by LS without intercept,
# and the AR(1) noise correlates with the regressors through the feedback.
experiment: linear-biased
description: "3-state, 2-input LTI plant; AR(1) biased disturbance; closed-loop data."
system:
  kind: linear
  A: [[1.02, 0.10, 0.00],
      [0.00, 0.97, 0.12],
      [0.04, 0.00, 0.94]]
  B: [[0.00, 0.06],
      [0.10, 0.00],
      [0.02, 0.10]]
  actuator_lag: 0.0
  x0_std: 1.0
  disturbance:
    mean: [0.04, -0.03, 0.02]
    std: 0.05
    correlation: 0.9
data:
  n_trajectories: 50
  train_fraction: 0.8
  horizon: 40
  policy:
    kind: lqr
    excitation_std: 0.3
cost:
  Q: 1.0
  R: 0.1
  P: dare             # the DARE of θ_TPC, held fixed for every model (not of the truth)
refine:
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl, u-spc-onpolicy, r-spc, iter-ls, pc-diffctrl, rollout-diffctrl,
            ar-ls, pw-ls, ceiling]
  optimizer:                     # every method (override per method in optimizer_by_method)
    rule: lbfgs                  # scipy's L-BFGS-B in z = D⁻¹(θ − θ_start), D the box half-widths, Θ its bounds
    scaling: box
    max_iterations: 5000         # a safety net: every run here ends on a test below, not on a budget
    max_evaluations: 20000
    tol: 1.0e-6                  # converged: projected gradient in z ≤ 1e-6 × its start value
    window: 10                   # stationary: relative decrease over 10 iterations ≤ 1e-12 ...
    min_relative_decrease: 1.0e-12
    stationary_factor: 1.0e-3    #   ... and the projected gradient ≤ 1e-3 × its start value
    unbounded_factor: 1000.0     # unbounded: the objective below −1000 × |f(θ⁰)|
    memory: 30                   # L-BFGS-B's correction pairs
    lipschitz_samples: 8          # the <method>@lipschitz reading: η = 1/L̂_∇ from 8 secants
    lipschitz_probe: 0.01        #   of length 1 % of each coordinate's width
  lipschitz_ablation: true       # run every method also as <method>@lipschitz (the paper's rule, Algorithm 1)
  lipschitz_iterations: 100      #   for K = 100 steps (the paper states no K)
  ceiling: {starts: [tpc, truth], random_starts: 2}   # argmin_Θ V from 4 starts, on its own deployment draw
  tau: 10
  box: {radius: 0.1}   # Θ = θ_TPC ± 0.1 in every entry
  cw_reg:
    lambda: 1.0                  # L_pred/L_pred(θ_TPC) + λ F̄/F̄(θ_TPC): both terms weigh 1 at θ_TPC
    sweep: [0.1, 10.0]           # appendix
  diffctrl:
    log_weight_radius: 2.3       # Q and R diagonals may move by up to 10x
    disturbance: preview         # its controller plans with W̄ in training, as V's U*(θ) does
  pc_diffctrl:                   # beyond the paper: DiffCtrl's loss s.t. L_pred ≤ (1 + ε) L_pred(θ_TPC)
    epsilon: 0.1                 # (its ε sweep runs on linear-lag, where the constraint binds hardest)
  rollout_diffctrl:              # beyond the paper: DiffCtrl on its own flights (the on-policy budget)
    trust_radius: 0.25           # each round within 0.25 of Θ's half-widths of its start
    judge_flights: 8             # the deployed MPC judged on 8 held-out flights, the same every round
    test_level: 0.05             # a round wins only if a one-sided paired t-test says it is lower at 5 %
    patience: 2                  # (budget 40 flights: the judge of θ_TPC and 2 rounds of 4 + 8)
  onpolicy:
    flights_per_update: 4        # new plant flights per update
    updates: 10                  # 10 updates: 40 more flights; between them, optimize to the stopping rule
    rho: 0.0                     # r-spc proximal weight; the box Θ already bounds the step
evaluate:
  methods: [tpc, f-spc, u-spc, plan-only, cw-reg, diffctrl, u-spc-onpolicy, r-spc, iter-ls, pc-diffctrl, rollout-diffctrl,
            ar-ls, pw-ls, ceiling, oracle]
  n_deploy: 400
  closed_loop:
    n_runs: 20
    horizon: 10
    u_max: 1.0
    exact_active_set: true   # a step where a bound binds: the exact QP optimum (Clarabel the fallback)
report:
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  candidate_goal: {seeds_share: 0.8}   # beyond the paper: lower V than TPC and iter-LS on 8 of 10 seeds
