# The paper's experiment (section V) under the paper's own conditions: every value the paper states, as
# stated (dt, 24 s in three phases, the geometry, the wind, N = 50, τ = 10, 3 seeds, the 80/20 split).
# The values it leaves open are chosen so that TPC's one-step prediction MSE lies within ×3 of the
# paper's 1.5e-3 and its RMSE within ×1.5 of its 0.199 m (tests/systems/test_quadrotor_closed_loop.py), tuned to
# TPC's numbers only, never to the SPC columns. configs/quadrotor.yaml is our own, easier setting.
experiment: quadrotor-paper
description: "Wind-disturbed quadrotor tracking under the paper's conditions: noisy measurements, an even 8/8/8 s split, a soft tracking weight."
system:
  kind: quadrotor
  mass_kg: 1.0
  gravity_m_s2: 9.81
  drag_linear_n_s_m: 0.10        # F_drag = -(k1 v + k2 |v| v), per axis
  drag_quadratic_n_s2_m2: 0.03
  attitude_lag_s: 0.15           # roll and pitch follow their commands through a first-order lag
  dt_s: 0.02
  rk4_substeps: 4
  # Open value 1: measurement noise on every observed state (data and closed loop alike), 0.03 in SI
  # units per component: it brings TPC's prediction MSE to the paper's level (1.7e-3 against 1.5e-3).
  measurement_noise_std: 0.03
  # Open value 2: the tilt bound the even split needs (the figure-8 in 8 s asks 0.81 rad of the prior).
  tilt_max_rad: 0.85
  thrust_bounds_weight: [0.3, 2.0]   # in units of the prior's weight (the actuator's rating: the controller knows it)
  # What the controller is told: θ_nominal, the feedforward, the reference attitudes, the preview's
  # conversion into tilt and thrust, and the data policy come from this prior alone (drag assumed 0);
  # only the simulator has the values above. A design mass that leaves out the battery and payload
  # (−10 %), and an attitude lag from a bench step response, faster than in flight (−20 %).
  prior:
    mass_kg: 0.9
    attitude_lag_s: 0.12
    gravity_m_s2: 9.81
  initial_position_std_m: 0.1    # initial offset from the reference, per axis
  initial_velocity_std_m_s: 0.05
  wind:
    mean_n: [0.35, -0.15, 0.0]
    amplitude_n: [0.20, 0.25, 0.0]
    frequency_hz: [0.05, 0.08, 0.0]
    phase_rad: [0.0, 1.0471975511965976, 0.0]   # [0, π/3, 0]
  reference:
    arc_radius_m: 2.5
    arc_angle_rad: 3.141592653589793
    descent_depth_m: 2.5         # S-descent down to z = -2.5 m
    descent_sway_m: 1.0
    descent_advance_m: 2.0
    eight_x_m: 2.5
    eight_y_m: 1.25
    durations_s: [8.0, 8.0, 8.0]   # 24 s in three phases, split evenly (the paper states no split)
data:
  n_trajectories: 40             # open value 3: as ours (at noise 0.04 and our Q, 10 flights gave 0.088 m, 40 gave 0.087)
  train_fraction: 0.8
  horizon: 1200                  # 24 s at 0.02 s
  policy:
    kind: lqr                    # LQR on the nominal-physics error model (the prior)
    excitation_std: [0.02, 0.02, 0.3]   # open value 4: as ours (a quarter of it moved that RMSE by 1e-4 m)
cost:
  # Open value 5 (the paper states no Q or R): Bryson's rule with a looser tracking tolerance than ours.
  # Position error 0.5 m -> 4; velocity error 1 m/s -> 1; attitude error 0.2 rad -> 25;
  # tilt-command deviation 0.3 rad -> 11.1; thrust deviation 5 N -> 0.04. With noise alone TPC's RMSE
  # stayed at 0.07-0.09 m (noise 0.03-0.04, any split, flight count or excitation), far from 0.199 m:
  # our Q = 100 on position holds the vehicle stiffly against the wind; this one gives 0.18 m.
  Q: [4, 4, 4, 1, 1, 1, 25, 25]
  R: [11.1, 11.1, 0.04]
  P: dare                        # the DARE of θ_TPC, held fixed for every model
refine:
  # Table I's methods (and plan-only, the self-evaluation ablation); the candidates beyond the paper
  # run in configs/quadrotor.yaml
  methods: [f-spc, u-spc, plan-only, cw-reg, diffctrl]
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
  lipschitz_ablation: true       # every method also as <method>@lipschitz (the paper's rule, Algorithm 1)
  lipschitz_iterations: 60       #   for K = 60 steps (the paper states no K)
  rounding_probe: true           # every method rerun from a start perturbed by 1e-12: is its result reproducible?
  tau: 10
  start: tpc                     # every method starts from θ_TPC (nominal: from the physics prior)
  box: {relative: 0.5, center: nominal}   # Θ = θ_nominal ± 50 % of |θ_nominal| entry by entry, ∩ the physical ranges
  cw_reg:
    lambda: 1.0                  # L_pred/L_pred(θ_TPC) + λ F̄/F̄(θ_TPC): both terms weigh 1 at θ_TPC
    sweep: [0.1, 10.0]           # appendix
  diffctrl:
    window_stride: 400           # a 50-step window every 8 s of every training flight
    log_weight_radius: 2.3       # Q and R diagonals may move by up to 10x
evaluate:
  # A controller is a model with its disturbance treatment: plain (none), +preview (the wind rows
  # of the time-aligned mean training residual W̄), +preview-full (all 8 rows of W̄), +dob (an
  # online observer). Table I's methods first (the paper gives SPC the wind preview), then the
  # physics prior, the ablations (the preview alone on θ_TPC, F-SPC's θ without it), the
  # observer, and the on-policy methods.
  methods: [tpc, cw-reg, diffctrl, f-spc+preview, u-spc+preview, nominal, tpc+preview, tpc+preview-full, f-spc,
            plan-only, tpc+dob, nominal+preview, nominal+dob]
  dob_window: 10                    # steps of residuals averaged by the observer (0.2 s)
  closed_loop:
    horizon: 50
    exact_active_set: true          # a step where a bound binds: the exact QP optimum (Clarabel the fallback)
  conditions:                       # the paper's wind only (configs/quadrotor.yaml: the other winds)
    - {name: nominal}
report:
  seeds: [0, 1, 2]
  candidate_goal: {seeds_share: 1.0}   # beyond the paper: lower RMSE than TPC, iter-LS and the prior on every seed
