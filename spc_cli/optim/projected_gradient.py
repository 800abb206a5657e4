"""The refine optimizer: Algorithm 1 (F-SPC), Remark 2 (U-SPC) and every other refine objective, minimized over Θ.

One loop for every step rule (:mod:`.rules`, ``OptimizerSettings.rule``; scipy's L-BFGS-B, the default, has its
own loop to the same stopping rules, :mod:`.results`).

All of them work in scaled coordinates ``z = D⁻¹(θ − θ_start)``, D = diag(box half-widths)
(``scaling: box``) or D = I (``scaling: none``), so a parameter's units do not set its step.

Reading of Remark 2 implemented here (U-SPC): every τ accepted iterations θ_emp is recomputed
by eq. (7) with θ^(0) replaced by the current iterate θ^(k); the residuals stay
those of eq. (5) at θ_TPC. The distance ‖θ_emp − θ^(k)‖ is recorded at every update; by
construction it is at rounding level (docs/design.md §4.1), which the trace shows. Under ``lbfgs`` each
update restarts the quasi-Newton memory (the objective changed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import NumericalError
from ..surrogates import SurrogateEvaluation
from .box import Box
from .results import AT_FLOOR_RELATIVE, RefineDiverged, RefineResult
from .rules import STEP_RULES, checked

__all__ = ["OptimizerSettings", "scale_of", "optimize"]

#: ``objective(theta, theta_emp) -> SurrogateEvaluation``
Objective = Callable[[np.ndarray, np.ndarray], SurrogateEvaluation]


@dataclass(frozen=True)
class OptimizerSettings:
    """One refine optimizer (the ``refine.optimizer`` block of a config).

    Attributes
    ----------
    rule : a key of :data:`~spc_cli.optim.rules.STEP_RULES` (lbfgs, armijo, lipschitz, fixed or adam).
    scaling : ``box`` (z = D⁻¹(θ − θ_start), D the box half-widths) or ``none`` (z = θ − θ_start).
    max_iterations : accepted iterations at most (K).
    max_evaluations : objective evaluations at most (every call counts: line-search trials, probes).
    tol : ``converged`` when the gradient-mapping norm in z is ≤ tol × its value at the start.
    window, min_relative_decrease : the objective fell by less than this share of its magnitude over the last
        ``window`` accepted iterations (``window = 0``: never): ``stationary`` if the gradient test below also
        holds, else ``stalled``.
    stationary_factor : the gradient-mapping norm in z has fallen to ≤ this × its start value (the second
        half of ``stationary``).
    unbounded_factor : M: ``unbounded`` when the objective falls below −M·|f(θ⁰)|.
    memory : L-BFGS-B's number of stored correction pairs.
    sigma, beta : Armijo's sufficient-decrease constant σ ∈ (0, ½) and backtracking factor β ∈ (0, 1).
    initial_step : Armijo's first trial step (in z).
    max_backtracks : trials per iteration before ``no-decrease``.
    step_size : the fixed rule's step (in z).
    learning_rate, betas : Adam's step and moment decay rates (in z).
    lipschitz_samples, lipschitz_probe : the lipschitz rule's L̂_∇: random secant pairs and the secant
        length as a fraction of the box width; ``lipschitz_probe_mode`` ``per-coordinate`` scales each
        coordinate's displacement by its own width, ``isotropic`` uses the mean width for all (the
        first builds' probe).
    tau : θ_emp update period of U-SPC, in accepted iterations (0: never).
    deployment_trace_every : k: the analytical reference V (``deployment_cost`` of :func:`optimize`) is recorded at
        every k-th accepted iterate and at the last one; the trace's other rows hold NaN (a plant stepped in Python
        pays for every flight of V; the algorithm never reads V).
    """

    rule: str = "lbfgs"
    scaling: str = "box"
    max_iterations: int = 5000
    max_evaluations: int = 100_000
    tol: float = 1e-6
    window: int = 10
    min_relative_decrease: float = 1e-12
    stationary_factor: float = 1e-3
    unbounded_factor: float = 1e3
    memory: int = 30
    sigma: float = 1e-4
    beta: float = 0.5
    initial_step: float = 1.0
    max_backtracks: int = 40
    step_size: float | None = None
    learning_rate: float = 0.05
    betas: tuple[float, float] = (0.9, 0.999)
    lipschitz_samples: int = 8
    lipschitz_probe: float = 1e-2
    lipschitz_probe_mode: str = "per-coordinate"
    tau: int = 0
    deployment_trace_every: int = 1

    def __post_init__(self) -> None:
        if self.rule not in STEP_RULES:
            raise ValueError(f"unknown step rule {self.rule!r}; expected one of {', '.join(STEP_RULES)}")
        if STEP_RULES[self.rule].needs_step_size and (self.step_size is None or self.step_size <= 0):
            raise ValueError(f"the {self.rule} rule needs a positive step_size")
        if self.max_evaluations < 1:
            raise ValueError(f"max_evaluations must be at least 1, not {self.max_evaluations}")
        if not self.unbounded_factor > 0:
            raise ValueError(f"unbounded_factor (M) must be positive, not {self.unbounded_factor}")
        if self.deployment_trace_every < 1:
            raise ValueError(f"deployment_trace_every must be at least 1, not {self.deployment_trace_every}")


_COLUMNS = (
    "loss",
    "grad_norm",
    "gradient_mapping_norm",
    "gradient_mapping_z",
    "step",
    "accepted_step",
    "evaluations",
    "displacement_box",
    "on_boundary_fraction",
    "theta_emp_distance",
    "self_cost",
    "emp_cost",
    "local_lipschitz",
    "deployment_cost",
)


class _Trace:
    """Rows of the accepted iterates, grown as the loop goes (its length is not known in advance)."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {name: [] for name in _COLUMNS}
        self.updated: list[bool] = []
        self.thetas: list[np.ndarray] = []

    def add(self, theta, updated, **values) -> None:
        for name in _COLUMNS:
            self.rows[name].append(values.get(name, np.nan))
        self.updated.append(updated)
        self.thetas.append(np.array(theta, dtype=float))

    def set_last(self, name: str, value: float) -> None:
        self.rows[name][-1] = value

    def columns(self) -> dict[str, np.ndarray]:
        cols = {name: np.array(values, dtype=float) for name, values in self.rows.items()}
        out = {"iter": np.arange(len(self.updated)), **cols, "theta_emp_updated": np.array(self.updated, dtype=bool)}
        out["bias"] = out["deployment_cost"] - out["loss"]
        return out

    def partial(self) -> dict[str, np.ndarray]:
        out = self.columns()
        for j, col in enumerate(np.array(self.thetas).T if self.thetas else []):
            out[f"theta{j}"] = col
        return out


def scale_of(box: Box, scaling: str) -> np.ndarray:
    """D: the box half-widths, or ones."""
    return np.ones_like(box.lower) if scaling == "none" else box.half_widths


def optimize(
    objective: Objective,
    theta0: np.ndarray,
    theta_emp: np.ndarray,
    box: Box,
    settings: OptimizerSettings,
    rng: np.random.Generator,
    update_theta_emp: Callable[[np.ndarray], tuple[np.ndarray, float]] | None = None,
    deployment_cost: Callable[[np.ndarray], float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RefineResult:
    """Minimize ``objective(θ, θ_emp)`` over Θ from θ0 by the configured rule, with diagnostics.

    Parameters
    ----------
    objective : ``(θ, θ_emp) -> SurrogateEvaluation``.
    theta0 : (p,) start θ^(0) (projected onto Θ).
    theta_emp : (p,) initial auxiliary parameter.
    box : Θ.
    settings : rule, scaling, stopping rule, τ.
    rng : used only for the L̂_∇ estimate of the lipschitz rule.
    update_theta_emp : for U-SPC, ``θ -> (θ_emp_new, ‖θ_emp_new − θ‖)``, called after every
        τ accepted iterations.
    deployment_cost : optional ``θ -> V(θ)`` (Definition 1); an analytical reference the
        algorithm never uses, recorded for the theory diagnostics (at every ``settings.deployment_trace_every``-th
        accepted iterate and at the last; NaN in the other rows).
    progress : optional ``(k, K)`` callback.

    Returns
    -------
    RefineResult. Trace columns: iter, loss, grad_norm, gradient_mapping_norm (of the step the
    rule took, ``‖z − z⁺‖/η``; with scaling none ``‖θ − θ⁺‖/η``), gradient_mapping_z (unit step in z: the stopping
    measure), step (‖θ⁺ − θ‖), accepted_step (α or η), evaluations (cumulative), displacement_box
    (‖z‖∞: θ's displacement from the start in box half-widths), on_boundary_fraction,
    theta_emp_updated, theta_emp_distance, self_cost, emp_cost, local_lipschitz, deployment_cost, bias.
    """
    run = _Optimization(objective, theta0, theta_emp, box, settings, deployment_cost)
    run.updates_scheduled = update_theta_emp is not None and settings.tau > 0
    rule = STEP_RULES[settings.rule]
    rule.prepare(run, rng)
    return rule.minimize(run, update_theta_emp, progress)


class _Unbounded(Exception):
    """Raised out of scipy's solver at an evaluation below the unbounded threshold (its point and evaluation)."""

    def __init__(self, z: np.ndarray, evaluation: SurrogateEvaluation):
        super().__init__("the objective fell below the unbounded threshold")
        self.z, self.evaluation = z, evaluation


@dataclass
class _LbfgsState:
    """What L-BFGS-B's callback carries between iterations: the iterate, its counters, the last evaluation."""

    z: np.ndarray
    ev: SurrogateEvaluation
    accepted: int = 0
    last_update: int = 0
    updated: bool = False
    distance: float = float("nan")
    gm: float = float("nan")
    previous: tuple[np.ndarray, np.ndarray] | None = None
    last: tuple[np.ndarray, SurrogateEvaluation] | None = None
    ended: tuple[str, str] | None = None
    #: L-BFGS-B restarts after a failed line search, and the iteration of the last one
    restarts: int = 0
    restarted_at: int = 0


class _Optimization:
    """One run of :func:`optimize`: the box-scaled coordinates z = D⁻¹(θ − origin), the trace, the counters.

    The origin is θ_start when scaled; unscaled, z is θ itself, so the lipschitz rule takes exactly the steps
    Π(θ − η∇L) of Algorithm 1 (bit for bit, as the first builds did).
    """

    def __init__(self, objective, theta0, theta_emp, box: Box, settings: OptimizerSettings, deployment_cost):
        self.objective, self.theta_emp, self.box, self.s = objective, theta_emp, box, settings
        self.deployment_cost = deployment_cost
        self.start = box.project(np.asarray(theta0, dtype=float))
        self.D = scale_of(box, settings.scaling)
        self.origin = self.start if settings.scaling == "box" else np.zeros_like(self.start)
        self.z_lo, self.z_hi = (box.lower - self.origin) / self.D, (box.upper - self.origin) / self.D
        self.evaluations = 0
        self.trace = _Trace()
        self.eta: float = float("nan")
        self.lipschitz: float | None = None
        self.alphas: list[float] = []
        #: θ_emp updates every τ iterations are to come in this run (set by :func:`optimize`): the objective will change
        self.updates_scheduled = False

    def theta_of(self, z):
        return self.origin + self.D * z if self.s.scaling == "box" else z

    def project(self, z):
        return np.clip(z, self.z_lo, self.z_hi)

    def evaluate(self, z, k):
        self.evaluations += 1
        try:
            return checked(self.objective(self.theta_of(z), self.theta_emp), f"at iteration {k}")
        except NumericalError as exc:
            raise RefineDiverged(str(exc), k, self.trace.partial()) from None

    def trial_evaluate(self, z):
        """A line-search trial; a non-finite one (the model left where the objective is defined) is rejected."""
        self.evaluations += 1
        try:
            ev = self.objective(self.theta_of(z), self.theta_emp)
        except NumericalError:
            return None
        return ev if np.isfinite(ev.value) and np.all(np.isfinite(ev.gradient)) else None

    def record(self, z, theta, ev, gm_z, updated, distance, previous) -> None:
        """One row of the trace for the accepted iterate z = θ's coordinates (``previous``: the last (∇L, θ) or None)."""
        D = self.D
        local = np.nan  # the secant of the z-gradient since the last iterate (θ's own when unscaled)
        if previous is not None:
            prev_grad_theta, prev_theta = previous
            dist = np.linalg.norm((theta - prev_theta) / D)
            if dist > 0:
                local = float(np.linalg.norm(D * (ev.gradient - prev_grad_theta)) / dist)
        self.trace.add(
            theta,
            updated,
            loss=ev.value,
            grad_norm=float(np.linalg.norm(ev.gradient)),
            gradient_mapping_z=gm_z,
            evaluations=self.evaluations,
            displacement_box=float(np.max(np.abs((theta - self.start) / self.box.half_widths))) if z.size else 0.0,
            on_boundary_fraction=self.box.on_boundary_fraction(theta),
            theta_emp_distance=distance if updated else np.nan,
            self_cost=ev.self_cost,
            emp_cost=ev.emp_cost,
            local_lipschitz=local,
            deployment_cost=self.traced_deployment_cost(theta, len(self.trace.updated)),
        )

    def traced_deployment_cost(self, theta: np.ndarray, row: int) -> float:
        """V(θ) at trace row ``row`` when it is on the cadence (every ``deployment_trace_every``-th), else NaN
        (:meth:`result` fills in the last row)."""
        if self.deployment_cost is None or row % self.s.deployment_trace_every:
            return np.nan
        return self.deployment_cost(theta)

    def stalled(self, accepted: int, last_update: int) -> float | None:
        """The objective's relative decrease over the window when it is ≤ min_relative_decrease, else None (within
        one objective: a θ_emp update changes it, so the window counts from the last one)."""
        s, losses = self.s, self.trace.rows["loss"]
        if s.window > 0 and accepted - last_update >= s.window:
            old = losses[-1 - s.window]
            decrease = (old - losses[-1]) / max(abs(old), 1e-300)
            if decrease <= s.min_relative_decrease:
                return float(decrease)
        return None

    def stationary_or(
        self, reason: str, gm_z: float, gm_z0: float, what: str, at_start: bool = False
    ) -> tuple[str, str]:
        """``stationary`` when the projected gradient has also fallen by ``stationary_factor``, else ``reason``.

        ``at_start``: no step at all lowered the objective from the start (a descent direction with steps down
        to rounding size): the start itself is stationary to rounding, whatever its gradient's size.
        """
        if at_start:
            return "stationary", f"{what}, from the start: the start is stationary to rounding"
        ratio = gm_z / gm_z0 if gm_z0 > 0 else 0.0
        fallen = ratio <= self.s.stationary_factor
        detail = f"{what}; projected gradient {ratio:.1e} × its start ({'≤' if fallen else '>'} {self.s.stationary_factor:g})"
        return ("stationary" if fallen else reason), detail

    def stop_test(self, accepted, last_update, gm_z, gm_z0, ev, f0) -> tuple[str, str] | None:
        """(stop reason, detail) when a stopping rule holds at this iterate ``ev``, else None (module docstring)."""
        s, value = self.s, ev.value
        if gm_z <= s.tol * gm_z0:
            ratio = gm_z / gm_z0 if gm_z0 > 0 else 0.0
            return "converged", f"projected gradient {ratio:.1e} × its start (≤ tol {s.tol:g})"
        at_floor = ev.floor is not None and value - ev.floor <= AT_FLOOR_RELATIVE * max(
            abs(value), abs(ev.self_cost), 1e-300
        )
        if at_floor and not self.updates_scheduled:  # (a θ_emp update to come changes the objective and its floor)
            return "converged", f"objective {value:.3g} at its known lower bound {ev.floor:g} (a minimizer)"
        if value < -s.unbounded_factor * abs(f0):
            return (
                "unbounded",
                f"objective {value:.4g} < −{s.unbounded_factor:g} × |f(θ⁰)| = {-s.unbounded_factor * abs(f0):.4g}",
            )
        if accepted >= s.max_iterations:
            return "iteration-limit", f"{accepted} iterations (max_iterations)"
        if self.evaluations >= s.max_evaluations:
            return "evaluation-limit", f"{self.evaluations} evaluations (max_evaluations)"
        decrease = self.stalled(accepted, last_update)
        if decrease is not None:
            what = f"relative decrease {decrease:.1e} over {s.window} iterations (≤ {s.min_relative_decrease:g})"
            return self.stationary_or("stalled", gm_z, gm_z0, what)
        return None

    def iterate(self, update_theta_emp, progress) -> RefineResult:
        """Accepted steps of the rule until a stopping rule holds; the result with its trace."""
        s, K, trace = self.s, self.s.max_iterations, self.trace
        rule = STEP_RULES[s.rule]
        z = (self.start - self.origin) / self.D
        ev = self.evaluate(z, 0)
        f0 = ev.value
        state = rule.new_state(z)
        gm_z0 = None
        stop, detail = "iteration-limit", ""
        previous = None
        accepted, updated, distance, last_update = 0, False, np.nan, 0
        while True:
            theta = self.theta_of(z)
            g = self.D * ev.gradient  # ∇_z f
            gm_z = float(np.linalg.norm(z - self.project(z - g)))
            gm_z0 = gm_z if gm_z0 is None else gm_z0
            self.record(z, theta, ev, gm_z, updated, distance, previous)
            if progress is not None:
                progress(accepted, K)
            planned = rule.planned_step(self, z, g)  # a constant step: its gradient mapping is in this row
            ended = self.stop_test(accepted, last_update, gm_z, gm_z0, ev, f0)
            if ended is not None:
                stop, detail = ended
                break
            found = rule.step(self, z, g, ev, state, accepted, planned)
            if found is None:
                stop, detail = self.stationary_or(
                    "no-decrease", gm_z, gm_z0, "no trial step lowered the objective", at_start=accepted == 0
                )
                break
            z_next, ev_next = found
            trace.set_last("step", float(np.linalg.norm(self.theta_of(z_next) - theta)))
            previous = (ev.gradient, theta)
            z = z_next
            accepted += 1
            updated = update_theta_emp is not None and s.tau > 0 and accepted % s.tau == 0
            if updated and update_theta_emp is not None:
                self.theta_emp, distance = update_theta_emp(self.theta_of(z))
                last_update = accepted
                ev_next = None  # the objective changed: evaluate the new one at the iterate
            ev = ev_next if ev_next is not None else self.evaluate(z, accepted)
        if progress is not None:
            progress(K, K)
        return self.result(stop, accepted, detail)

    def iterate_lbfgs(self, update_theta_emp, progress) -> RefineResult:
        """L-BFGS-B (scipy) in z with Θ's bounds, to this module's stopping rules; one trace row per iteration.

        scipy's own tests are off (``ftol = gtol = 0``): the run ends on :meth:`stop_test` at scipy's callback, on
        an objective below the unbounded threshold at any evaluation, or when scipy can lower the objective no
        further (``stationary`` or ``no-decrease`` by the gradient test). A θ_emp update (U-SPC, every τ
        iterations) changes the objective: the solver restarts from the iterate with an empty memory. So does a
        failed line search while the projected gradient has not fallen (the quasi-Newton model, not the descent,
        failed: a kink, a stale curvature pair), as long as the previous restart accepted an iteration; a
        restart that accepts none ends the run as ``no-decrease``.
        """
        from scipy.optimize import minimize  # here, not at import: it costs every command's start

        s, K = self.s, self.s.max_iterations
        z = (self.start - self.origin) / self.D
        ev = self.evaluate(z, 0)
        f0 = ev.value
        st = _LbfgsState(z=z, ev=ev)
        self.lbfgs_record(st)
        gm0 = st.gm
        ended = self.stop_test(0, 0, st.gm, gm0, ev, f0)
        bounds = list(zip(self.z_lo, self.z_hi, strict=True))

        def fun(x):
            ev_x = self.trial_evaluate(x)
            if ev_x is None:  # the model left where the objective is defined: a line search backs off
                return np.inf, np.zeros_like(x)
            st.last = (x.copy(), ev_x)
            if ev_x.value < -s.unbounded_factor * abs(f0):
                raise _Unbounded(x.copy(), ev_x)
            return ev_x.value, self.D * ev_x.gradient

        def callback(intermediate_result):
            x = np.asarray(intermediate_result.x, dtype=float).copy()
            last_x, last_ev = st.last if st.last is not None else (None, None)
            ev_x = last_ev if last_x is not None and np.array_equal(last_x, x) else self.evaluate(x, st.accepted + 1)
            st.accepted += 1
            st.z, st.ev, st.updated = x, ev_x, False
            if update_theta_emp is not None and self.updates_scheduled and st.accepted % s.tau == 0:
                self.theta_emp, st.distance = update_theta_emp(self.theta_of(x))
                st.last_update, st.updated = st.accepted, True
                st.ev = self.evaluate(x, st.accepted)  # the objective changed: evaluate the new one at the iterate
            self.lbfgs_record(st)
            if progress is not None:
                progress(st.accepted, K)
            st.ended = self.stop_test(st.accepted, st.last_update, st.gm, gm0, st.ev, f0)
            if st.ended is not None or st.updated:
                raise StopIteration

        while ended is None:
            st.last = (st.z.copy(), st.ev)
            options = {
                "maxiter": K - st.accepted + 1,
                "maxfun": max(s.max_evaluations - self.evaluations, 1),
                "ftol": 0.0,
                "gtol": 0.0,
                "maxcor": s.memory,
            }
            try:
                out = minimize(
                    fun, st.z, jac=True, method="L-BFGS-B", bounds=bounds, callback=callback, options=options
                )
            except _Unbounded as found:
                st.z, st.ev, st.updated = found.z, found.evaluation, False
                st.accepted += 1
                self.lbfgs_record(st)
                ended = self.stop_test(st.accepted, st.last_update, st.gm, gm0, st.ev, f0)
                break
            if st.ended is not None:
                ended = st.ended
            elif not st.updated:  # scipy ended by itself: no lower point, or its own budget
                ended = self.lbfgs_ended(st, out, gm0)
        if ended is not None and st.restarts:
            ended = (ended[0], f"{ended[1]} (after {st.restarts} restart{'s' if st.restarts > 1 else ''} of L-BFGS-B)")
        if progress is not None:
            progress(K, K)
        stop, detail = ended if ended is not None else ("iteration-limit", "")
        return self.result(stop, st.accepted, detail)

    def lbfgs_ended(self, st: _LbfgsState, out, gm0: float) -> tuple[str, str] | None:
        """Why L-BFGS-B ended by itself (no lower point, or its own budget), or None to restart it: a failed line
        search while the projected gradient has not fallen is the quasi-Newton model failing, not the descent (a
        kink of a non-smooth objective, a stale curvature pair), as long as the last restart made progress."""
        if out.status == 1:
            return "evaluation-limit", f"{self.evaluations} evaluations (max_evaluations)"
        ended = self.stationary_or("no-decrease", st.gm, gm0, f"L-BFGS-B: {out.message}", at_start=st.accepted == 0)
        if ended[0] == "no-decrease" and st.accepted > st.restarted_at:
            st.restarts += 1
            st.restarted_at = st.accepted
            return None
        return ended

    def lbfgs_record(self, st: _LbfgsState) -> None:
        """The trace row of L-BFGS-B's iterate ``st.z`` (its gradient mapping is the unit-step one in z)."""
        theta = self.theta_of(st.z)
        g = self.D * st.ev.gradient
        st.gm = float(np.linalg.norm(st.z - self.project(st.z - g)))
        if st.previous is not None:
            self.trace.set_last("step", float(np.linalg.norm(theta - st.previous[1])))
        self.record(st.z, theta, st.ev, st.gm, st.updated, st.distance, st.previous)
        self.trace.set_last("gradient_mapping_norm", st.gm)
        st.previous = (st.ev.gradient, theta)

    def result(self, stop: str, accepted: int, detail: str = "") -> RefineResult:
        alphas = self.alphas
        rule_step = STEP_RULES[self.s.rule].step_size(self)
        thetas = np.array(self.trace.thetas)
        if self.deployment_cost is not None and np.isnan(self.trace.rows["deployment_cost"][-1]):
            self.trace.set_last("deployment_cost", self.deployment_cost(thetas[-1]))  # the result's V, always
        return RefineResult(
            theta=thetas[-1],
            step_size=rule_step,
            lipschitz_estimate=float("nan") if self.lipschitz is None else float(self.lipschitz),
            stop_reason=stop,
            evaluations=self.evaluations,
            trace=self.trace.columns(),
            thetas=thetas,
            scale=self.D,
            last_step=alphas[-1] if alphas else float("nan"),
            steps=accepted,
            stop_detail=detail,
        )
