"""The report's sections: pure builders from the collected per-seed numbers to markdown and named figures.

Nothing here reads or writes a file: the report stage (:mod:`spc_cli.stages.report`) collects the runs'
artifacts through the checked reads, calls :func:`build_report`, and writes what it returns.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .. import report as rp
from ..config import ExperimentConfig, set_options
from ..methods import (
    LIPSCHITZ_SUFFIX,
    METHODS,
    ONPOLICY_METHODS,
    REFINE_METHODS,
    base_method,
    controller_name,
    parse_method,
    split_method,
    uses_lipschitz_rule,
)
from ..refine import ROUNDING_PROBE_SIZE, ROUNDING_PROBE_TRIGGER
from ..systems import build_task

__all__ = [
    "build_report",
    "gap_reference",
    "METRICS",
    "TRACKING_METRICS",
    "FIGURE_METHODS",
    "refine_names",
    "evaluated",
]

METRICS = [
    "deployment_cost",
    "V_rel_tpc",
    "V_rel_oracle",
    "cl_cost",
    "rmse",
    "control_effort",
    "pred_mse",
    "n_plant_flights",
]
TRACKING_METRICS = ["rmse", "cl_cost", "control_effort", "pred_mse", "n_plant_flights"]


def _has_path(method: str) -> bool:
    """A refine method optimized by a step rule has an objective path to plot and diagnose (iter-LS has not)."""
    return METHODS[base_method(method)].step_rule


#: controllers drawn in the trajectory figures (the rest are in the tables)
FIGURE_METHODS = (
    "tpc",
    "nominal",
    "cw-reg",
    "diffctrl",
    "f-spc+preview",
    "u-spc+preview",
    "tpc+preview",
    "tpc+dob",
    "nominal+dob",
)


def gap_reference(cfg: ExperimentConfig, method: str) -> tuple[str, str] | None:
    """(baseline, reference) of a controller's gap closed: TPC and the ceiling (V), or TPC and the physics prior
    at the controller's own disturbance treatment (RMSE); None where the experiment has no such reference."""
    treatment = cfg.disturbance_mode(method)
    baseline = controller_name("tpc", treatment)
    if cfg.system_kind.deployment_metric:
        return (baseline, controller_name("ceiling", treatment)) if "ceiling" in cfg.refine.methods else None
    reference = controller_name("nominal", treatment)  # the same treatment, or no gap is defined
    return (baseline, reference) if {baseline, reference} <= set(cfg.evaluated_methods) else None


def _gap_closed_rows(cfg: ExperimentConfig, per_seed: pd.DataFrame) -> pd.DataFrame:
    """Per seed and controller: (M_TPC − M_method) / (M_TPC − M_ref), the share of the achievable gap closed.

    M is V on systems with a truth (M_ref: the ceiling) and the RMSE on the quadrotor (M_ref: the physics
    prior with the same disturbance treatment). NaN where M_TPC ≤ M_ref: no gap to close.
    """
    metric = "deployment_cost" if cfg.system_kind.deployment_metric else "rmse"
    table = per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")
    rows = []
    for method in table.columns:
        pair = gap_reference(cfg, method)
        if pair is None or not set(pair) <= set(table.columns):
            continue
        values = rp.gap_closed(table[pair[0]], table[method], table[pair[1]])
        rows += [{"seed": seed, "method": method, "metric": "gap_closed", "value": v} for seed, v in values.items()]
    frame = pd.DataFrame(rows, columns=["seed", "method", "metric", "value"])
    return frame.astype({"seed": per_seed.seed.dtype, "value": float})


def _count(flags) -> str:
    flags = [bool(f) for f in flags if f is not None and not (isinstance(f, float) and np.isnan(f))]
    return f"{sum(flags)}/{len(flags)}"


#: A relative change a reader would see in the tables (they print 3-4 significant digits).
VISIBLE_CHANGE = 1e-3


def _rounding_probe_lines(diag: pd.DataFrame) -> list[str]:
    """What the refine stage's rounding probe found, per method that needed one (see stages/refine.py)."""
    # a run without a constant-step rule has no η·L_path anywhere (the column is all None)
    diag = diag.assign(eta_times_path_lipschitz=pd.to_numeric(diag.eta_times_path_lipschitz, errors="coerce"))
    if "rounding_probe_parameter_change" not in diag:
        beyond = diag[
            np.isfinite(diag.eta_times_path_lipschitz) & (diag.eta_times_path_lipschitz > ROUNDING_PROBE_TRIGGER)
        ]
        if not len(beyond):
            return []
        names = ", ".join(dict.fromkeys(rp.method_label(m) for m in beyond.method))
        return [
            f"**Rounding probe off** (`refine.rounding_probe: false`): {names} exceeded the stability limit on their "
            f"path (η·L_path > {ROUNDING_PROBE_TRIGGER:g}) on some seed; whether their per-seed numbers reproduce "
            "beyond rounding was not checked in this run."
        ]
    out = []
    for method, dm in diag.groupby("method", sort=False):
        probed = dm[np.isfinite(dm.eta_times_path_lipschitz) & (dm.eta_times_path_lipschitz > ROUNDING_PROBE_TRIGGER)]
        if probed.empty:
            continue
        dtheta = probed.rounding_probe_parameter_change
        dV = probed.get("rounding_probe_deployment_change", pd.Series(dtype=float)).dropna()
        changes = pd.concat([dtheta, dV], axis=1).max(axis=1)
        visible_seeds = probed.seed[(changes > VISIBLE_CHANGE).to_numpy()].astype(int).tolist()
        visible = len(visible_seeds)
        text = (
            f"**{rp.method_label(method)} rounding probe**: on {len(probed)}/{len(dm)} seeds the step "
            f"exceeded the stability limit on the path (η·L_path > {ROUNDING_PROBE_TRIGGER:g}, up to "
            f"{probed.eta_times_path_lipschitz.max():.2g}), so the method was rerun from its start and θ_emp perturbed "
            f"by {ROUNDING_PROBE_SIZE:g} (relative). The final parameters moved by a median of {dtheta.median():.1e} "
            f"(at most {dtheta.max():.1e})"
            + (f", V by a median of {dV.median():.1e} (at most {dV.max():.1e})" if len(dV) else "")
            + f", an amplification of up to {changes.max() / ROUNDING_PROBE_SIZE:.1e}×. "
        )
        if visible:
            text += (
                f"On {visible} of them (seed{'s' if visible > 1 else ''} {', '.join(map(str, visible_seeds))}) a "
                f"result moved by more than {VISIBLE_CHANGE:.1%}: there this method's per-seed "
                "numbers are not reproducible beyond rounding (another BLAS, compiler or summation order gives other "
                "values), and only their spread over seeds carries information."
            )
        else:
            text += (
                f"No result moved by more than {VISIBLE_CHANGE:.1%}: the per-seed numbers are reproducible at the "
                "precision of the tables (the digits beyond it are not)."
            )
        out.append(text)
    return out


def _findings(cfg, results: pd.DataFrame, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Plain statements computed from the numbers (no hand-written results)."""
    out = []

    seeds = sorted(per_seed.seed.unique())
    V = per_seed[per_seed.metric == "deployment_cost"].pivot(index="seed", columns="method", values="value")
    for method in [m for m in cfg.evaluate.methods if m in REFINE_METHODS]:
        rel = _mean_of(results, method, "V_rel_tpc")
        better = int((V[method] < V["tpc"]).sum())
        verdict = "lower" if rel < 1 else "higher"
        worse_seeds = len(seeds) - better
        if rel > 1:
            who = "SPC" if method in ("f-spc", "u-spc", "u-spc-onpolicy", "r-spc") else rp.method_label(method)
            tail = (
                f" {who} made V worse here."
                if worse_seeds > len(seeds) / 2
                else f" {who} made V worse on average, carried by {worse_seeds} seed(s) of {len(seeds)}."
            )
        else:
            tail = ""
        size = f"{abs(rel - 1):.1%} {verdict} than TPC's" if rel < 3 else f"{rel:.3g}× TPC's"
        out.append(
            f"**{rp.method_label(method)}**: V is {size} on average (V/V_TPC = {rel:.4g}); V fell below TPC's on "
            f"{better}/{len(seeds)} seeds." + tail
        )
    if "oracle" in V:
        gap = (V["tpc"] - V["oracle"]).mean()
        out.append(
            f"The oracle (θ_true, same scenarios) has V/V_TPC = {_mean_of(results, 'oracle', 'V_rel_tpc'):.3f}; "
            f"the room for improvement over TPC is {gap:.4g} in V on average."
        )
    d0 = diag.drop_duplicates("seed")
    share = diag[diag.method == cfg.refine.methods[0]].spread_share_initial
    out.append(
        f"At θ_TPC, {share.mean():.0%} of the self-evaluation mean_i F_i(U_i*, θ) is c(A), the open-loop spread of the "
        "residual deviations W_j − W̄ through the model's A (docs/design.md §4.2): it does not depend on the inputs, so its "
        "gradient pulls A (towards open-loop contraction) whatever the controls do."
    )
    out.append(
        f"‖θ_emp − θ0‖ = {d0.theta_emp_distance.max():.1e} at most; at rounding level on "
        f"{_count(d0.theta_emp_at_rounding_level)} seeds. With θ_emp = θ0 the F-SPC surrogate is "
        "L̃(θ) = mean_i [2 F_i(U_i*(θ), θ) − F_i(U_i*(θ), θ_TPC)], a self-evaluation term that the data never check."
    )
    for method in [m for m in refine_names(cfg) if _has_path(m)]:
        dm = diag[diag.method == method]
        neg = int((dm.surrogate_final < 0).sum())
        out.append(
            f"**{rp.method_label(method)} diagnostics**: surrogate still falling at the iteration limit on "
            f"{_count(dm.surrogate_still_falling)} seeds; final box-boundary fraction "
            f"{dm.boundary_fraction_final.mean():.0%}; L̃ ended below zero (so it cannot be a cost bound) on "
            f"{neg}/{len(dm)}; Theorem 5 bound held on "
            f"{_count(dm.theorem1_bound_holds)}"
            + (
                f" ({'the armijo form' if str(dm.rule.iloc[0]) == 'armijo' else 'the constant-step form'})"
                if "rule" in dm
                else ""
            )
            + (
                f"; η·max path secant = {rp.format_number(dm.eta_times_path_lipschitz.max())} "
                f"({'η ≤ 1/L on the path' if dm.eta_times_path_lipschitz.max() <= 1 else 'η exceeded 1/L on the path'})"
                if np.isfinite(dm.eta_times_path_lipschitz.max())
                else ""
            )
            + f"; transfer condition held on {_count(dm.transfer_condition_holds)}, "
            f"V fell on {_count(dm.deployment_cost_fell)}."
            + (
                ""
                if bool(dm.covered_by_theory.iloc[0])
                else " (its objective changes during the run: outside the theory.)"
            )
        )
    out.extend(_rounding_probe_lines(diag))
    return out


#: what each candidate beyond the paper is, for its section (the registry says which methods are candidates)
CANDIDATE_TEXT = {
    "pc-diffctrl": "DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε)·L_pred(θ_TPC), the ε-constraint form of CW-Reg "
    "(bounded by construction), solved by augmented-Lagrangian rounds (each an inner solve to the optimizer's "
    "stopping rule, then λ ← max(0, λ + μg)); DiffCtrl's loss in place of R-SPC's regret, whose minimizer is θ_emp, "
    "the least-squares fit (so it would return iter-LS)",
    "rollout-diffctrl": "DiffCtrl trained on its own plant rollouts: rounds inside a trust region of Θ's half-widths "
    "around where each starts, each followed by a batch of flights with the LQR of its θ (the collect policy); "
    "part of each batch is held out and its measured cost (eq. (2) along the flown trajectory) judges that θ, the "
    "rest joins the training windows; the result is the θ with the lowest held-out cost (model-based policy search "
    "through the MPC layer with a stopping rule that uses only its own flights)",
    "ar-ls": "least squares with an AR(1) noise model e_t = Φe_{t−1} + ν_t (the prediction-error method with a noise "
    "model, the direct method of closed-loop identification), by alternating exact least squares in θ and Φ",
    "pw-ls": "eq. (4) with each one-step error weighted by the terminal weight P (the cost-to-go, so eᵀPe is what "
    "the error costs the closed loop to second order): the one-step form of identification for control",
}


def _candidate_stop(dm: pd.DataFrame) -> str:
    """How a candidate's runs ended, per seed: its held-out rule, its constraint's KKT test, or its optimizer's stop."""
    if not len(dm):
        return "n/a"
    if "held_out_stopped" in dm and dm.held_out_stopped.notna().any():
        return f"held-out rule {_count(dm.held_out_stopped)} (else the flight budget)"
    if "constraint_met" in dm and dm.constraint_met.notna().any():
        return f"constraint met {_count(dm.constraint_met)}; inner: {_stop_counts(dm)}"
    return _stop_counts(dm)


def _candidates_section(cfg, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Each control-aware identification beyond the paper against TPC, iter-LS and the prior at the same treatment.

    The goal (docs/design.md §6): lower V than TPC and iter-LS on ≥ 8 of 10 seeds on both linear benchmarks and
    ≥ 50 % of the gap closed on linear-lag (median); lower RMSE than TPC, iter-LS and the prior on every seed of
    the quadrotor. The verdict is this experiment's part of it, computed from the per-seed numbers below.
    """
    controllers = [m for m in cfg.evaluate.methods if METHODS[base_method(m)].candidate]
    if not controllers:
        return []
    linear = cfg.system_kind.deployment_metric
    metric, name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
    piv = per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")
    gaps = per_seed[per_seed.metric == "gap_closed"].pivot(index="seed", columns="method", values="value")
    flights = per_seed[per_seed.metric == "n_plant_flights"].pivot(index="seed", columns="method", values="value")
    cl = per_seed[per_seed.metric == "cl_cost"].pivot(index="seed", columns="method", values="value")
    comparisons = ["tpc", "iter-ls"] + ([] if linear else ["nominal"])
    goal = cfg.report.candidate_goal  # (the config's report.candidate_goal; docs/design.md §6)
    head = (
        f"| controller | {name} / {name}(TPC) (median) | closed-loop cost (median) | plant flights | gap closed "
        "(median) | " + " | ".join(f"lower than {rp.method_label(c)}" for c in comparisons) + " | stopped | "
        "result counts |"
    )
    lines = [
        "## Beyond the paper: control-aware identifications",
        "",
        *[f"- **{rp.method_label(m)}**: {CANDIDATE_TEXT[m]}." for m in dict.fromkeys(map(base_method, controllers))],
        "",
        f"Each against TPC, iter-LS{'' if linear else ' and the physics prior'} with the same disturbance treatment, "
        f"seed by seed ({name}; a comparison not run is n/a). **Result counts**: the seeds where the result is the "
        "method's own, not its optimizer's: a closed form, an alternation or KKT test that converged (with the last "
        "inner solve stationary, not cut off at its iteration limit), or a stopping rule on its own held-out flights. "
        "The verdict takes only results that count.",
        "",
        head,
        "|---|" + "---|" * (len(comparisons) + 6),
    ]
    verdicts = []
    for m in controllers:
        treatment = cfg.disturbance_mode(m)
        others = {c: controller_name(c, treatment) for c in comparisons}
        counts, meets = [], True
        for other in others.values():
            if other not in piv or m not in piv:
                counts.append("n/a")
                meets = False
                continue
            both = piv[[m, other]].dropna()
            wins = int((both[m] < both[other] * (1 - 1e-9)).sum())  # lower beyond rounding (P-weighted LS = LS)
            counts.append(f"{wins}/{len(both)}")
            meets = meets and wins >= int(np.ceil(goal.seeds_share * len(both) - 1e-9))
        tpc = others["tpc"]
        ratio = float((piv[m] / piv[tpc]).median()) if tpc in piv and m in piv else np.nan
        gap = float(gaps[m].median()) if m in gaps else np.nan
        if goal.gap_closed is not None:
            meets = meets and np.isfinite(gap) and gap >= goal.gap_closed
        dm = diag[diag.method == base_method(m)]
        counts_flags = dm.result_counts if "result_counts" in dm else pd.Series(dtype=object)
        valid = bool(len(counts_flags)) and bool(counts_flags.fillna(False).astype(bool).all())
        meets = meets and valid
        lines.append(
            f"| {rp.method_label(m)} | {ratio:.3g} | "
            f"{rp.format_number(float(cl[m].median())) if m in cl else 'n/a'} | "
            f"{rp.format_number(float(flights[m].median())) if m in flights else 'n/a'} | {rp.format_gap(gap)} | "
            + " | ".join(counts)
            + f" | {_candidate_stop(dm)} | {_count(counts_flags) if len(counts_flags) else 'n/a'} |"
        )
        verdicts.append((m, meets))
    lines.append("")
    for m in dict.fromkeys(map(base_method, controllers)):
        dm = diag[diag.method == m]
        if len(dm):
            text = f"**{rp.method_label(m)}** (seed {int(dm.iloc[0].seed)}): {dm.iloc[0].get('diagnosis', 'n/a')}"
            if "constraint_met" in dm and dm.constraint_met.notna().any():
                text += f"; constraint met on {_count(dm.constraint_met)} seeds"
            lines.append(f"- {text}.")
    seeds = "every seed" if goal.seeds_share == 1 else f"at least {goal.seeds_share:.0%} of the seeds"
    labels = [rp.method_label(c) for c in comparisons]
    against = ", ".join(labels[:-1]) + " and " + labels[-1]
    part = f"lower {name} than {against}, at the same treatment, on {seeds}" + (
        f", and at least {goal.gap_closed:.0%} of the gap to the reference closed (median)"
        if goal.gap_closed is not None
        else ""
    )
    absent = [m for m, info in METHODS.items() if info.candidate and m not in cfg.refine.methods]
    if absent:
        lines.append(
            f"- Not run in this experiment (not in `refine.methods`; the config says why): "
            f"{', '.join(rp.method_label(m) for m in absent)}."
        )
    winners = [rp.method_label(m) for m, ok in verdicts if ok]
    lines += [
        "",
        f"**Verdict** (this experiment's part of the goal: {part}): "
        + (f"met by {', '.join(winners)}." if winners else "none of the candidates meets it."),
        "",
    ]
    return lines


def _ratio_summary(piv: pd.DataFrame, method: str, baseline: str) -> tuple[float, int, int]:
    """(median over seeds of M_method / M_baseline, seeds where the method is lower, seeds)."""
    both = piv[[method, baseline]].dropna()
    ratio = both[method] / both[baseline]
    return float(ratio.median()), int((both[method] < both[baseline]).sum()), len(both)


def _short_stop(reason: str) -> str:
    """A stop reason for a table cell: an on-policy run's rounds summarized, a failed data update named."""
    if "; update" in reason and "failed" in reason:
        return "flights unusable"
    if "rounds:" in reason:
        return "all rounds done"
    return reason


def _stop_counts(dm: pd.DataFrame) -> str:
    reasons = [_short_stop(r) for r in dm.stop_reason.astype(str)] if "stop_reason" in dm else []
    return ", ".join(f"{reason} {reasons.count(reason)}/{len(reasons)}" for reason in dict.fromkeys(reasons)) or "n/a"


def _step_rule_section(cfg, results, per_seed, diag) -> list[str]:
    """Every refine method at its optimizer's stopping rule beside its @lipschitz reading, with the diagnosis."""
    linear = cfg.system_kind.deployment_metric
    metric, name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
    piv = per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")
    gaps = per_seed[per_seed.metric == "gap_closed"].pivot(index="seed", columns="method", values="value")
    opt = cfg.refine.optimizer
    lines = [
        "## Optimized to convergence, and the paper's step rule",
        "",
        f"Each method runs twice. **Optimized**: `refine.optimizer` (rule {opt.rule}, scaling {opt.scaling}): it stops "
        f"when the gradient mapping in box-scaled coordinates falls to {opt.tol:g} × its start value (`converged`, a "
        f"stationary point), when the objective falls by less than {opt.min_relative_decrease:g} of itself over "
        f"{opt.window} accepted steps (`stalled`), when no trial step lowers it (`no-decrease`), or at its iteration "
        "limit (`iteration-limit`: not converged; the diagnosis says whether it was still falling). **@lipschitz**: "
        f"η = 1/L̂_∇ (Theorem 5's premise), L̂_∇ the largest of {opt.lipschitz_samples} random gradient secants of "
        f"length {opt.lipschitz_probe:g} × each coordinate's width, as many steps as the method's iteration limit, no "
        "early stop: the reading of the first builds, where a tiny η leaves θ where it started. "
        f"{name} ratios are medians over seeds of the per-seed ratio to TPC with the same disturbance "
        "treatment; gap closed is the median share of the gap to the "
        + (
            "ceiling (argmin_Θ V)."
            if linear
            else "physics prior with the same treatment (where TPC is already within a fraction of a percent of "
            "the prior, any change is many times that gap: read it beside the RMSE ratio)."
        )
        + (" Per-seed numbers: `per_seed.csv`, `diagnostics.csv`." if linear else ""),
        "",
        f"| method | optimized: {name}/{name}(TPC) | lower than TPC | gap closed | stopped | @lipschitz: "
        f"{name}/{name}(TPC) | lower than TPC | gap closed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    notes, noted = [], set()
    for controller in cfg.evaluate.methods:
        model, treatment = split_method(controller)
        if not (model in METHODS and METHODS[model].has_lipschitz_reading):
            continue
        reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
        baseline = controller_name("tpc", treatment) if controller_name("tpc", treatment) in piv else "tpc"
        if controller not in piv or baseline not in piv:
            continue
        cells = []
        for m in (controller, reading):
            if m not in piv:
                cells += ["not run", "", ""]
                continue
            ratio, lower, n = _ratio_summary(piv, m, baseline)
            gap = gaps[m].median() if m in gaps else np.nan
            cells += [f"{ratio:.3g}", f"{lower}/{n}", rp.format_gap(gap)]
        dm, dl = diag[diag.method == model], diag[diag.method == model + LIPSCHITZ_SUFFIX]
        lines.append(
            f"| {rp.method_label(controller)} | {cells[0]} | {cells[1]} | {cells[2]} | {_stop_counts(dm)} | "
            f"{cells[3]} | {cells[4]} | {cells[5]} |"
        )
        if len(dm) and model not in noted:
            noted.add(model)
            first = dm.iloc[0]
            text = (
                f"**{rp.method_label(model)}** ({first.get('rule', '?')}, seed {int(first.seed)}): "
                f"{first.get('diagnosis', 'n/a')}; {int(first.get('iterations', 0))} iterations, "
                f"{int(first.get('evaluations', 0))} objective evaluations"
            )
            if len(dl):
                last = dl.iloc[0]
                text += f". @lipschitz: {last.get('diagnosis', 'n/a')}"
            if not bool(first.get("covered_by_theory", True)):
                text += " (its objective changes during the run: outside Theorem 5)"
            notes.append(text + ".")
    lines += ["", *[f"- {note}" for note in notes], ""]
    lines += [f"- {line}" for line in _convergence_findings(cfg, piv, diag, name)]
    return [*lines, ""]


def _convergence_findings(cfg, piv, diag, name) -> list[str]:
    """What the paper's surrogate does when it is actually optimized, from the numbers."""
    out = []
    for controller in cfg.evaluate.methods:
        model, treatment = split_method(controller)
        if model != "f-spc":
            continue
        baseline = controller_name("tpc", treatment) if controller_name("tpc", treatment) in piv else "tpc"
        reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
        if controller not in piv or reading not in piv:
            continue
        ratio, lower, n = _ratio_summary(piv, controller, baseline)
        ratio_l, lower_l, _ = _ratio_summary(piv, reading, baseline)
        dm = diag[diag.method == model]
        stops = _stop_counts(dm)
        falling = int(dm.surrogate_still_falling.sum()) if "surrogate_still_falling" in dm else 0
        how = f"optimized by the step rule of refine.optimizer (stopped: {stops})"
        if ratio > 1.5:
            verdict = (
                f"the paper's surrogate, {how}, drives {name} far above TPC's: a median {ratio:.3g}× TPC's, above it "
                f"on {n - lower}/{n} seeds"
            )
        elif ratio > 1:
            verdict = f"the paper's surrogate, {how}, raises {name} to a median {ratio:.3g}× TPC's"
        else:
            verdict = f"the paper's surrogate, {how}, lowers {name} to a median {ratio:.3g}× TPC's (lower on {lower}/{n} seeds)"
        if falling:
            verdict += (
                f"; it was still falling at its iteration limit on {falling}/{len(dm)} seeds, so it would go further"
            )
        out.append(
            f"**{rp.method_label(controller)}**: {verdict}. Under η = 1/L̂_∇ the same surrogate ends at {ratio_l:.3g}× "
            f"TPC's (lower on {lower_l}/{n}): where the two differ, the @lipschitz row shows where the step rule "
            "stopped the method, not what its objective rewards."
        )
    return out


def _box_text(cfg: ExperimentConfig) -> str:
    box = cfg.refine.box
    center = "θ_nominal" if box.center == "nominal" else "θ_TPC"
    if box.radius is not None:
        text = f"{center} ± {box.radius} in every entry"
    elif box.relative is not None:
        text = f"{center} ± {box.relative:g}·|{center}| entry by entry"
    else:
        text = "explicit bounds"
    return text + (", intersected with each parameter's physically admissible range" if cfg.has_prior else "")


def _treatment_text(cfg: ExperimentConfig) -> str:
    """How the evaluated controllers treat the disturbance, from their names."""
    tracking = cfg.system_kind.tracks_reference
    rows = "its wind rows (the velocities)" if tracking else "every row (the disturbance enters every state)"
    return (
        "A controller's name is its model plus its disturbance treatment: a plain name plans with no disturbance "
        f"model; **+preview** with the time-aligned mean training residual W̄ in {rows}"
        + (
            ", moved into the feedforward tilt and thrust; **+preview (all rows)** (`+preview-full`) with all 8 rows "
            "of W̄"
            if tracking
            else ""
        )
        + " (a preview is the mean training residual of the controller's own model, eq. (5) with its θ; the "
        "SPC surrogates and DiffCtrl's training plan with θ_TPC's W̄, as eq. (5) defines the scenarios)"
        + f"; **+DOB** with an online disturbance observer (offset-free MPC: the mean of the last "
        f"{cfg.evaluate.dob_window} one-step residuals, held over the horizon"
        + (", with the same feedforward correction" if tracking else "")
        + ")."
    )


def _lipschitz_text(cfg: ExperimentConfig) -> str:
    """Which methods the run also reads under η = 1/L̂_∇ (all, the listed ones, or none)."""
    ablation = cfg.refine.lipschitz_ablation
    if not ablation:
        return ""
    if ablation is True:
        return "; each method also as <method>@lipschitz, η = 1/L̂_∇"
    listed = ", ".join(m for m in cfg.refine.methods if cfg.refine.reads_lipschitz(m))
    return f"; {listed} also as <method>@lipschitz, η = 1/L̂_∇ (the others not, to keep the run's time)"


def _methods_section(cfg: ExperimentConfig) -> list[str]:
    opt = cfg.refine.optimizer
    step_text = (
        f"refine.optimizer, rule {opt.rule} in {'box-scaled' if opt.scaling == 'box' else 'unscaled'} coordinates, "
        f"at most {opt.max_iterations} iterations (section 'Optimized to convergence')"
        + (
            f"; per-method overrides: {', '.join(cfg.refine.optimizer_by_method)}"
            if cfg.refine.optimizer_by_method
            else ""
        )
        + _lipschitz_text(cfg)
    )
    P_text = (
        "P is the DARE of θ_TPC, held fixed for every model (only the oracle and the ceiling use the truth)"
        if cfg.cost.P == "dare"
        else "P as given in cost.P"
    )
    start = "θ_nominal (the physics prior)" if cfg.refine.start == "nominal" else "θ_TPC"
    lines = [
        "## Methods",
        "",
        "- **TPC**: θ_TPC, least squares on the training trajectories, eq. (4).",
    ]
    if "f-spc" in cfg.refine.methods:
        lines.append(f"- **F-SPC**: Algorithm 1 from {start}, projected gradient on Θ, θ_emp of eq. (7) held fixed.")
    if "u-spc" in cfg.refine.methods:
        lines.append(
            f"- **U-SPC**: Remark 2 as implemented here: every τ = {cfg.refine.tau} accepted iterations θ_emp is "
            "recomputed by eq. (7) with θ^(0) replaced by the current iterate θ^(k) (counterfactual rollout of "
            "U*(θ^(k)) through θ^(k) with the fixed residuals W_i); the residuals stay those of θ_TPC."
        )
    if "plan-only" in cfg.refine.methods:
        lines.append("- **plan-only**: the ablation minimizing mean_i F_i(U_i*(θ), θ), the self-evaluation alone.")
    if "cw-reg" in cfg.refine.methods:
        lines.append(
            f"- **CW-Reg** (Remark 1): minimizes L_pred(θ)/L_pred(θ_TPC) + λ·F̄(θ)/F̄(θ_TPC), λ = {cfg.refine.cw_reg.lam:g}, "
            "with L_pred the one-step prediction loss of eq. (4) and F̄ = mean_i F_i(U_i*(θ), θ); both terms are "
            "normalized at θ_TPC so λ is dimensionless (the literal L_pred + λ'F̄ with λ' = λ·L_pred(θ_TPC)/F̄(θ_TPC)). "
            "Same projected-gradient machinery and Θ."
        )
    if "diffctrl" in cfg.refine.methods:
        plans = {"none": "no disturbance model", "preview": "the +preview rows of W̄", "preview-full": "all rows of W̄"}
        lines.append(
            "- **DiffCtrl** (Amos et al., 2018): learns θ and log diag(Q), log diag(R) (within "
            f"±{cfg.refine.diffctrl.log_weight_radius:g} of the task weights' logs) by back-propagating through the "
            "MPC layer the loss mean_s J_task(x_{0,s}, U_s*(θ, Q, R); θ_TPC, W_s): each window s starts at a recorded "
            "state of a training trajectory, U_s* is the controller's QP solution there (input bounds included; it "
            f"plans with {plans[cfg.refine.diffctrl.disturbance]}), and the plan is scored with the task weights under "
            "θ_TPC driven by that window's recorded residuals W_s (the data SPC uses, no more). Gradients by implicit "
            "differentiation of the QP's KKT conditions at the solution with the active bounds held. Its controller "
            "keeps the learned weights at evaluation."
        )
    if any(base_method(m) == "nominal" for m in cfg.evaluate.methods):
        prior = (
            "the hover linearization of the drag-free plant with the configured mass, gravity and attitude lag "
            "(the exact zero-order hold exp(−dt/τ) of the lag)"
            if cfg.system_kind.tracks_reference
            else "the plugin's `nominal_theta`"
        )
        lines.append(
            f"- **nominal** (a reference, not a method): the physics prior θ_nominal, {prior}. It uses knowledge of "
            "the physics that the identified methods are not given."
        )
    if "oracle" in cfg.evaluate.methods:
        lines.append("- **oracle**† (a reference): θ_true, with the same scenarios W̄.")
    if "ceiling" in cfg.refine.methods:
        lines.append(
            "- **ceiling**† (a reference): argmin over Θ of V(θ) itself (Definition 1 with the true plant and the "
            "deployment scenarios), by the same optimizer, with V's exact gradient (the adjoint of eq. (16) with "
            "the true plant's input gradient in place of θ_emp's): the best any model in Θ does on this metric."
        )
    lines += [
        f"- {_treatment_text(cfg)}",
        f"- Θ: {_box_text(cfg)}; optimizer: {step_text}.",
        f"- Terminal weight: {P_text}.",
        f"- {rp.REFERENCE_NOTE}",
        "",
    ]
    if cfg.system_kind.tracks_reference:
        lines += [
            "The error model is e⁺ = A(θ)e + B(θ)δu + d_t(θ) with the reference propagation term "
            "d_t(θ) = A(θ)r_t + B(θ)ū_t − r_{t+1} (`docs/design.md` §4, item 5): least squares, the surrogates and "
            "their gradients, DiffCtrl and the MPC all carry it. The feedforward tilt commands invert the attitude "
            "lag of the prior, so d_t(θ_nominal) is zero in the attitude rows.",
            "",
        ]
    return lines


#: the diagnostics' columns in plain words (their diagnostics.csv names are the keys)
DIAGNOSTIC_LABELS = {
    "iterations": "iterations",
    "evaluations": "objective evaluations",
    "displacement_box_final": "final ‖Δz‖∞ (box half-widths)",
    "lipschitz_estimate": "L̂_∇ (sampled over Θ)",
    "max_path_lipschitz": "largest gradient secant on the path",
    "step_size": "step size η",
    "surrogate_initial": "objective at the start",
    "surrogate_final": "objective at the end",
    "spread_share_initial": "share of c(A) in F at θ_TPC",
    "boundary_fraction_final": "share of θ at a bound of Θ",
    "theta_displacement": "‖θ_K − θ_0‖",
    "theta_emp_distance": "‖θ_emp − θ_TPC‖",
    "deployment_cost_initial": "V at the start",
    "deployment_cost_final": "V at the end",
    "bias_lipschitz_empirical": "L_B measured on the path",
}


def _diagnostics_table(diag: pd.DataFrame, cols: list[str]) -> list[str]:
    """Mean over seeds per method, columns named in plain words (a column no method has is left out)."""
    cols = [c for c in cols if c in diag.columns and diag[c].notna().any()]
    mean = diag.groupby("method", sort=False)[cols].mean()
    lines = [
        "| method | " + " | ".join(DIAGNOSTIC_LABELS.get(c, c.replace("_", " ")) for c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for method, row in mean.iterrows():
        lines.append(f"| {rp.method_label(method)} | " + " | ".join(rp.format_number(v) for v in row) + " |")
    return lines


def _size_of(factor: float) -> str:
    """A gap's new size relative to the old: ``150% of its size``, ``1.09e+03× its size``."""
    return f"{factor:.3g}× its size" if factor > 10 else f"{factor:.0%} of its size"


def _summary(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """At most 5 lines of findings, each computed from the per-seed numbers the tables below aggregate."""
    linear = cfg.system_kind.deployment_metric
    metric, name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
    table = per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")
    gaps = per_seed[per_seed.metric == "gap_closed"].groupby("method")["value"].median()
    n = len(table)

    def ratio_to_tpc(method: str) -> float:
        baseline = controller_name("tpc", cfg.disturbance_mode(method))
        return float((table[method] / table[baseline]).median()) if baseline in table else np.inf

    def times(ratio: float) -> str:
        return f"{ratio:.3f}×" if 0.5 < ratio < 2 else f"{ratio:.3g}×"

    def versus_tpc(method: str, with_gap: bool = True) -> str:
        baseline = controller_name("tpc", cfg.disturbance_mode(method))
        if baseline not in table or method not in table:
            return ""
        ratio = ratio_to_tpc(method)
        lower = int((table[method] < table[baseline]).sum())
        gap = gaps.get(method, np.nan) if with_gap else np.nan
        closed = ""
        if np.isfinite(gap) and abs(gap) < 0.005:
            closed = ", the gap to the reference unchanged"
        elif np.isfinite(gap):
            closed = (
                f", closing {rp.format_gap(gap)} of the gap to the reference"
                if gap >= 0
                else f", widening the gap to the reference instead (to {_size_of(1 - gap)})"
            )
        return f"{name} {times(ratio)} {rp.method_label(baseline)}'s (median), lower on {lower}/{n} seeds{closed}"

    controllers = [
        m
        for m in cfg.evaluate.methods
        if base_method(m) not in ("nominal", "oracle", "ceiling") and not uses_lipschitz_rule(m) and m in table
    ]
    refined = [m for m in controllers if base_method(m) != "tpc"]
    lines = [f"**In short** ({n} seed{'s' if n != 1 else ''}; medians over seeds, from the tables below):", ""]
    if controllers:
        lowest = min(controllers, key=lambda m: table[m].median())
        ratio = float((table[lowest] / table["tpc"]).median()) if "tpc" in table else np.nan
        lines.append(
            f"- Lowest {name} of the identified controllers: **{rp.method_label(lowest)}**, median "
            f"{rp.format_number(table[lowest].median())}"
            + (
                f", {times(ratio)} TPC's."
                if lowest != "tpc"
                else ": no refinement of θ and no disturbance treatment lowers it below least squares."
            )
        )
    if refined:
        best = min(refined, key=ratio_to_tpc)
        lines.append(
            f"- The best refinement of θ, against TPC with the same disturbance treatment: "
            f"**{rp.method_label(best)}**, {versus_tpc(best)}."
        )
    paper = next((m for m in ("f-spc+preview", "f-spc") if m in table), None)
    if paper is not None:
        at_rounding = diag.drop_duplicates("seed")["theta_emp_at_rounding_level"]
        lines.append(
            f"- The paper's surrogate, **{rp.method_label(paper)}**, optimized to its stopping rule: "
            f"{versus_tpc(paper)}; θ_emp equals θ_TPC to rounding on {_count(at_rounding)} seeds."
        )
        lipschitz = controller_name(split_method(paper)[0] + LIPSCHITZ_SUFFIX, cfg.disturbance_mode(paper))
        if lipschitz in table:
            moved = diag.loc[diag.method == split_method(lipschitz)[0], "theta_relative_change"].median()
            disagree = (ratio_to_tpc(paper) - 1) * (ratio_to_tpc(lipschitz) - 1) < 0
            lines.append(
                f"- Under the paper's step rule η = 1/L̂_∇ the same surrogate gives {versus_tpc(lipschitz)}, with "
                f"θ moved by a median {moved:.2g} (relative)"
                + (
                    ": the two readings of one objective disagree, so the difference is the step rule's, not the "
                    "method's."
                    if disagree
                    else "."
                )
            )
    reference = "ceiling" if linear else "nominal+preview"
    if reference in table:
        lines.append(f"- The reference **{rp.method_label(reference)}**: {versus_tpc(reference, with_gap=False)}.")
    return [*lines[:2], *lines[2:7], ""]  # the heading, a blank line and at most 5 findings


def _bounds_text(cfg) -> str:
    """The closed loop's input bounds in words."""
    bounds = cfg.input_bounds()
    if bounds is None:
        return "no input bounds"
    lo, hi = bounds
    if np.allclose(lo, -hi) and np.allclose(hi, hi[0]):
        return f"|u| ≤ {hi[0]:g}"
    return "u within [" + ", ".join(f"{a:g}" for a in lo) + "] to [" + ", ".join(f"{b:g}" for b in hi) + "]"


def _linear_sections(cfg, results, per_seed, diag, traces, figs) -> list[str]:
    paths = {m: t for m, t in traces.items() if _has_path(m)}
    figs["deployment_path.png"] = rp.figure_paths(
        paths, "deployment_cost", "V(θ^(k)) / V(θ^(0))", "Deployment cost V along the refine paths"
    )
    figs["surrogate_path.png"] = rp.figure_paths(
        paths, "loss", "L̃(θ^(k)) / |L̃(θ^(0))|", "The refine objective along the paths"
    )
    figs["bias_decomposition.png"] = rp.figure_bias_decomposition(
        {m: t for m, t in paths.items() if not m.endswith(LIPSCHITZ_SUFFIX)}
    )
    diag_cols = [
        "iterations",
        "evaluations",
        "displacement_box_final",
        "lipschitz_estimate",
        "step_size",
        "surrogate_initial",
        "surrogate_final",
        "spread_share_initial",
        "boundary_fraction_final",
        "theta_displacement",
        "deployment_cost_initial",
        "deployment_cost_final",
        "bias_lipschitz_empirical",
    ]
    return [
        "## Metrics",
        "",
        "- **V**: the deployment metric of Definition 1, eq. (3): the scenario-optimal open-loop inputs of each "
        f"model (horizon T = {cfg.data.horizon}, training W̄) applied to the true plant from "
        f"{cfg.evaluate.n_deploy} fresh (x0, W) deployment scenarios; exact, no approximation.",
        "- **V / V(TPC)**, **V / V(oracle)**: the same, per seed relative to TPC and to θ_true.",
        f"- **closed-loop cost**: eq. (2) along a receding-horizon Clarabel MPC (horizon "
        f"{cfg.evaluate.closed_loop.horizon}, {_bounds_text(cfg)}) on the true plant, "
        f"mean over {cfg.evaluate.closed_loop.n_runs} deployment scenarios.",
        "- **closed-loop RMS ‖x‖**: root mean square of the state norm along those runs (the reference is 0).",
        "- **control effort**: Σ_t ‖u_t‖² along those runs, mean over runs.",
        "- **test one-step MSE**: one-step prediction error of the model on the test trajectories.",
        "",
        "- **gap closed**: per seed (V(TPC) − V(method)) / (V(TPC) − V(ceiling)), the share of the gap to the best "
        "model in Θ the method closes (1: it reached the ceiling; negative: worse than TPC); the median over seeds, "
        "the mean beside it.",
        "",
        rp.metrics_table(results, list(cfg.evaluate.methods), [*METRICS, "gap_closed"]),
        "",
        rp.REFERENCE_NOTE,
        "",
        *_step_rule_section(cfg, results, per_seed, diag),
        *_sweep_section(cfg, results, ["deployment_cost", "V_rel_tpc", "pred_mse"]),
        *_onpolicy_section(cfg, results, per_seed, traces, figs),
        *_candidates_section(cfg, per_seed, diag),
        "## What the numbers show",
        "",
        *[f"- {line}" for line in _findings(cfg, results, per_seed, diag)],
        "",
        "## Theory diagnostics (section IV), mean over seeds",
        "",
        "L̃_best (the best iterate's surrogate value) stands in for L̃* in Theorem 5's bound; L_B is measured a "
        "posteriori on the path itself (Assumption 7 asks for it on all of Θ), so the transfer condition is a "
        "consistency check, not a prediction. Per-seed values: `diagnostics.csv`.",
        "",
        *_diagnostics_table(diag, diag_cols),
        "",
        "## Figures",
        "",
        "![surrogate and gradient-mapping bound](figures/surrogate_and_bound.png)",
        "",
        "![deployment cost along the path](figures/deployment_path.png)",
        "",
        "![the objective along the path](figures/surrogate_path.png)",
        "",
        "![bias decomposition](figures/bias_decomposition.png)",
        "",
    ]


def _mean_of(results: pd.DataFrame, method: str, metric: str) -> float:
    r = results[(results.method == method) & (results.metric == metric)]
    return float(r["mean"].iloc[0]) if len(r) else np.nan


def _tracking_findings(cfg, results, per_seed, diag, thetas) -> list[str]:
    out = []
    seeds = sorted(per_seed.seed.unique())
    rmse = per_seed[per_seed.metric == "rmse"].pivot(index="seed", columns="method", values="value")
    paper = rp.PAPER_TABLE_I
    for method in [m for m in cfg.evaluate.methods if m in rp.TABLE_I_METHODS and m != "tpc"]:
        ours = _mean_of(results, method, "rmse") / _mean_of(results, "tpc", "rmse") - 1
        ours_cost = _mean_of(results, method, "cl_cost") / _mean_of(results, "tpc", "cl_cost") - 1
        line = (
            f"**{rp.method_label(method)}** vs TPC: RMSE {rp.format_change(ours + 1)}, closed-loop cost "
            f"{rp.format_change(ours_cost + 1)} "
            f"(lower RMSE on {int((rmse[method] < rmse['tpc']).sum())}/{len(seeds)} seeds)"
        )
        column = rp.paper_column(method)
        if column in paper["rmse"]:
            p_rmse = paper["rmse"][column][0] / paper["rmse"]["tpc"][0] - 1
            p_cost = paper["cl_cost"][column][0] / paper["cl_cost"]["tpc"][0] - 1
            agree = "agrees in sign" if np.sign(p_rmse) == np.sign(ours) else "disagrees in sign"
            line += (
                f"; the paper reports RMSE {rp.format_change(p_rmse + 1)} and cost {rp.format_change(p_cost + 1)}: "
                f"ours {agree}, "
            )
            line += f"{'smaller' if abs(ours) < abs(p_rmse) else 'larger'} in size."
        else:
            line += "."
        out.append(line)
    table = results[results.method.isin(rp.TABLE_I_METHODS)]
    best_pred = table[table.metric == "pred_mse"].sort_values("mean").method.iloc[0]
    out.append(
        f"Lowest test one-step prediction MSE: {rp.method_label(best_pred)}"
        + (" (as in the paper, TPC predicts best)." if best_pred == "tpc" else " (the paper has TPC lowest).")
    )
    d0 = diag.drop_duplicates("seed")
    out.append(
        f"‖θ_emp − θ0‖ ≤ {d0.theta_emp_distance.max():.1e}, at rounding level on "
        f"{_count(d0.theta_emp_at_rounding_level)} seeds, so F-SPC's surrogate is 2F(θ) − F(θ_TPC)."
    )
    moved = {}
    for method in [m for m in cfg.refine.methods if _has_path(m)]:
        dm = diag[diag.method == method]
        if method in thetas:
            moved[method] = float(np.linalg.norm(thetas[method] - thetas["tpc"]) / np.linalg.norm(thetas["tpc"]))
        out.append(
            f"**{rp.method_label(method)} path**: L̃ {dm.surrogate_initial.mean():.4g} → "
            f"{dm.surrogate_final.mean():.4g} (below zero on {int((dm.surrogate_final < 0).sum())}/{len(dm)} seeds, "
            f"still falling at K on {_count(dm.surrogate_still_falling)}); box-boundary fraction at K "
            f"{dm.boundary_fraction_final.mean():.0%}; ‖θ_K − θ_TPC‖/‖θ_TPC‖ = {moved.get(method, np.nan):.2e} "
            f"(seed {seeds[0]}); c(A) is {dm.spread_share_initial.mean():.0%} of the self-evaluation at θ_TPC."
        )
    if "eta_times_path_lipschitz" in diag:
        ratio = diag.eta_times_path_lipschitz.max()
        if ratio < 1:
            out.append(
                f"η = 1/L̂_∇ with L̂_∇ sampled over Θ: the largest gradient secant met along any path is {ratio:.1e} of "
                "L̂_∇, so the theory's step rule is that much more cautious than the paths needed."
            )
        else:
            out.append(
                f"η = 1/L̂_∇ with L̂_∇ sampled over Θ: a path met a gradient secant {ratio:.2g}× L̂_∇, so η exceeded "
                "1/L_∇ there and Theorem 5's premise did not hold on that path."
            )
    if moved:
        out.append(f"The refined θ moved by at most {max(moved.values()):.1e} (relative) from θ_TPC.")
    out.extend(_rounding_probe_lines(diag))
    return out


def _attribution(cfg, results, per_seed) -> list[str]:
    """Where the RMSE change from TPC comes from, computed from the ablation rows."""
    methods = set(cfg.evaluate.methods)
    out = []
    rmse = per_seed[per_seed.metric == "rmse"].pivot(index="seed", columns="method", values="value")

    def rm(method, cond=None):
        return _mean_of(results, method, "rmse" if cond is None else f"rmse@{cond}")

    def rel(a, b, cond=None):
        return rm(a, cond) / rm(b, cond) - 1

    def seeds_lower(a, b):
        return f"lower on {int((rmse[a] < rmse[b]).sum())}/{len(rmse)} seeds"

    def compare(label, a, b):
        if {a, b} <= methods:
            out.append(
                f"**{label}** ({rp.method_label(a)} against {rp.method_label(b)}): RMSE {rp.format_change(rel(a, b) + 1)} "
                f"({seeds_lower(a, b)})."
            )

    compare("The wind preview alone, same θ_TPC", "tpc+preview", "tpc")
    compare("All 8 rows of W̄ instead of the wind rows", "tpc+preview-full", "tpc+preview")
    compare("The observer instead of no disturbance model", "tpc+dob", "tpc")
    for spc in ("f-spc", "u-spc"):
        with_preview = f"{spc}+preview"
        compare(f"Refining θ by {rp.method_label(spc)}, given the preview", with_preview, "tpc+preview")
        compare(f"Refining θ by {rp.method_label(spc)}, without a disturbance model", spc, "tpc")
        if {with_preview, "tpc", "tpc+preview"} <= methods:
            gain = rm("tpc") - rm(with_preview)
            if gain > 0:  # a share of a decrease; where refining made it worse the two lines above say so
                out.append(
                    f"Of {rp.method_label(with_preview)}'s RMSE change against TPC ({rp.format_change(1 - gain / rm('tpc'))}), the "
                    f"preview accounts for {(rm('tpc') - rm('tpc+preview')) / gain:.0%}."
                )
    for treatment in ("", "+preview", "+dob"):
        compare(
            f"The physics prior instead of least squares{', with ' + treatment if treatment else ''}",
            "nominal" + treatment,
            "tpc" + treatment,
        )
    random = next((c.name for c in cfg.evaluate.conditions if c.random_phase), None)
    spc = "f-spc+preview"
    if random and spc in methods:
        nominal_gain = -rel(spc, "tpc")
        random_gain = -rel(spc, "tpc", random)
        line = (
            f"**With randomized gust phases** the time-aligned preview no longer matches the wind: "
            f"{rp.method_label(spc)}'s RMSE change against TPC goes from {rp.format_change(1 - nominal_gain)} (nominal) "
            f"to {rp.format_change(1 - random_gain)}"
        )
        if nominal_gain > 0:
            line += f", so {max(random_gain, 0) / nominal_gain:.0%} of it survives"
        for dob in ("tpc+dob", "nominal+dob"):
            if dob in methods:
                line += (
                    f". {rp.method_label(dob)} (no memorized wind) changes RMSE against TPC by "
                    f"{rp.format_change(rel(dob, 'tpc') + 1)} nominally and "
                    f"{rp.format_change(rel(dob, 'tpc', random) + 1)} with random phases"
                )
        out.append(line + ".")
    for cond in [c.name for c in cfg.evaluate.conditions][1:]:
        if cond == random:
            continue
        best = min((m for m in cfg.evaluate.methods), key=lambda m: rm(m, cond))
        out.append(
            f"Wind condition **{cond}**: lowest RMSE {rp.method_label(best)} ({rm(best, cond):.4g} m); "
            f"TPC {rm('tpc', cond):.4g} m."
        )
    return out


def _reference_lines(cfg, results, per_seed) -> list[str]:
    """Each disturbance treatment's best identified controller against the physics prior with the same treatment."""
    rmse = per_seed[per_seed.metric == "rmse"].pivot(index="seed", columns="method", values="value")
    out = []
    for treatment in ("none", "preview", "dob"):
        ref = controller_name("nominal", treatment)
        if ref not in rmse:
            continue
        rivals = [
            m
            for m in cfg.evaluate.methods
            if base_method(m) not in ("nominal", "oracle") and cfg.disturbance_mode(m) == treatment
        ]
        if not rivals:
            continue
        best = min(rivals, key=lambda m: _mean_of(results, m, "rmse"))
        tpc_s = controller_name("tpc", treatment)
        gap = _mean_of(results, tpc_s, "rmse")
        ref_rmse, best_rmse = _mean_of(results, ref, "rmse"), _mean_of(results, best, "rmse")
        closed = ""
        if tpc_s in rmse and np.isfinite(gap) and gap > ref_rmse:
            closed = (
                f"; it closes {(gap - best_rmse) / (gap - ref_rmse):.0%} of the gap from {rp.method_label(tpc_s)} to it"
            )
        elif tpc_s in rmse and np.isfinite(gap):
            closed = f" ({rp.method_label(tpc_s)} itself is already below the prior: there is no gap to close)"
        verdict = "beats" if best_rmse < ref_rmse else "does not beat"
        out.append(
            f"**{rp.method_label(ref)}** (RMSE {ref_rmse:.4g} m): the best identified controller with the same "
            f"treatment, {rp.method_label(best)} ({best_rmse:.4g} m, lower on "
            f"{int((rmse[best] < rmse[ref]).sum())}/{len(rmse)} seeds), {verdict} it{closed}."
        )
    return out


def _identification_lines(task, diag, thetas, residual_rows) -> list[str]:
    """Θ against θ_nominal and θ_TPC, and the size of W̄'s rows (the non-wind rows should be about zero)."""
    state_names, wind_rows = task.state_names, task.disturbance_rows

    out = []
    d0 = diag.drop_duplicates("seed")
    for column, name in (("nominal_outside_theta", "θ_nominal"), ("tpc_outside_theta", "θ_TPC")):
        if column not in d0:
            continue
        outside = {int(r.seed): r[column] for _, r in d0.iterrows() if isinstance(r[column], str) and r[column]}
        if not outside:
            out.append(f"{name} lies in Θ on every seed.")
        else:
            listed = "; ".join(f"seed {seed}: {entries.replace(',', ', ')}" for seed, entries in outside.items())
            flag = " **The box excludes the physics prior: no method can reach it.**" if name == "θ_nominal" else ""
            out.append(f"{name} lies outside Θ in these entries ({listed}).{flag}")
    rows = [r for r in residual_rows.values() if r is not None]
    if rows:
        worst = np.max(np.array(rows), axis=0)
        wind = [state_names[k] for k in wind_rows]
        other = [k for k in range(len(state_names)) if k not in wind_rows]
        largest_other = max(other, key=lambda k: worst[k])
        out.append(
            f"W̄, the mean training residual, largest |entry| over the flight and the seeds: wind rows "
            f"({', '.join(wind)}) up to {max(worst[k] for k in wind_rows):.2e}; the other rows up to "
            f"{worst[largest_other]:.2e} ({state_names[largest_other]}); attitude rows up to "
            f"{max(worst[6], worst[7]):.1e}. With the reference propagation term the attitude rows carry nothing "
            "(no wind acts on the attitude lag), so +preview and +preview (all rows) differ only by the position rows."
        )
    nominal = task.theta_nominal
    if "tpc" in thetas and nominal is not None:
        rel = np.abs(thetas["tpc"] / nominal - 1)
        k = int(np.argmax(rel))
        attitude = ", ".join(f"{thetas['tpc'][j]:.5f}" for j in (12, 13, 14, 15))
        out.append(
            f"θ_TPC against the physics prior (seed {int(d0.seed.min())}): the attitude lags and gains "
            f"{attitude} against "
            f"{nominal[12]:.5f} and {nominal[14]:.5f}; the largest relative difference is {task.model.names[k]} "
            f"({rel[k]:.1%}), where the wind, the drag and the tilt nonlinearity the hover model leaves out enter "
            "least squares."
        )
    return out


def _onpolicy_section(cfg, results, per_seed, traces, figs) -> list[str]:
    """Issue 5's comparison at equal flight budgets: R-SPC and U-SPC (on-policy) against iter-LS."""
    methods = [m for m in ONPOLICY_METHODS if m in cfg.evaluate.methods]
    if "iter-ls" not in methods or len(methods) < 2:
        return []
    linear = cfg.system_kind.deployment_metric
    metric = "deployment_cost" if linear else "rmse"
    name = "V" if linear else "RMSE"
    piv = per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")
    flights = _mean_of(results, "iter-ls", "n_plant_flights")
    budget = (
        int(flights)
        if np.isfinite(flights)
        else cfg.n_train + cfg.refine.onpolicy.flights_per_update * cfg.refine.n_updates
    )
    lines = [
        "## On-policy refinement at an equal flight budget",
        "",
        f"At each of its {cfg.refine.n_updates} updates, each on-policy method flies "
        f"{cfg.refine.onpolicy.flights_per_update} new flights with the LQR of its current θ (the collect code), pools them, refits θ_emp by least squares on the "
        "pool and refreshes the residual scenarios from it; between updates it optimizes to its stopping rule "
        "(its @lipschitz reading takes max_iterations / updates steps of η = 1/L̂_∇ instead). R-SPC minimizes the "
        "regret under θ_emp, "
        "mean_i [F_i(U_i*(θ), θ_emp) − F_i(U_i*(θ_emp), θ_emp)] ≥ 0, plus ρ‖θ − θ_TPC‖² "
        f"(ρ = {cfg.refine.onpolicy.rho:g}); U-SPC (on-policy) is the paper's surrogate with that θ_emp; iter-LS "
        f"spends the budget, {budget} flights, on repeated least squares; a method whose controller destabilized the "
        f"plant stops flying there (its flights are counted as flown). TPC uses {cfg.n_train}.",
        "",
    ]
    for m in methods:
        if m == "iter-ls":
            continue
        diff = _mean_of(results, m, metric) / _mean_of(results, "iter-ls", metric) - 1
        wins = int((piv[m] < piv["iter-ls"]).sum())
        # a verdict needs the mean and the per-seed majority to agree
        if diff < 0 and wins > len(piv) / 2:
            verdict = "beats"
        elif diff >= 0 and wins < len(piv) / 2:
            verdict = "does not beat"
        else:
            verdict = "is mixed against"
        lines.append(
            f"- **{rp.method_label(m)} {verdict} iter-LS**: {name} {rp.format_change(diff + 1)} on average (lower "
            f"on {wins}/{len(piv)} seeds), with {_mean_of(results, m, 'n_plant_flights'):.3g} plant flights on "
            f"average against iter-LS's {budget}; against TPC: "
            f"{rp.format_change(float((piv[m] / piv['tpc']).mean()))} and iter-LS "
            f"{rp.format_change(float((piv['iter-ls'] / piv['tpc']).mean()))} (means over seeds of the per-seed "
            "ratios, as in the tables)."
        )
    moved = per_seed[(per_seed.metric == metric) & per_seed.method.isin(["tpc", "r-spc"])]
    if "r-spc" in methods and len(moved):
        same = np.allclose(piv["r-spc"], piv["tpc"], rtol=1e-3)
        if same:
            lines.append(
                f"- R-SPC's {name} equals TPC's to 0.1% on every seed: its θ barely moves, so any difference from "
                "iter-LS is iter-LS's own change from TPC."
            )
    if linear and any(traces.get(m) for m in methods):
        figs["deployment_vs_flights.png"] = rp.figure_deployment_vs_flights(
            {m: traces[m] for m in methods if traces.get(m)}
        )
        lines += ["", "![V against plant flights](figures/deployment_vs_flights.png)"]
    return [*lines, ""]


def _conditions_section(cfg, results) -> list[str]:
    conds = [c.name for c in cfg.evaluate.conditions]
    if len(conds) < 2:
        return []
    described = ", ".join(
        f"{c.name} (wind × {c.wind_scale:g}{', random gust phases' if c.random_phase else ''})"
        for c in cfg.evaluate.conditions
    )
    return [
        "## Generalization: RMSE (m) under other winds",
        "",
        f"Evaluation conditions, training data unchanged: {described}.",
        "",
        rp.condition_table(results, [m for m in cfg.evaluate.methods if not cfg.nominal_condition_only(m)], conds),
        "",
    ]


def _sweep_section(cfg, results, metrics) -> list[str]:
    """One appendix table per method with a sweep (CW-Reg's λ, PC-DiffCtrl's ε), the config's value among them."""
    out = []
    labels = rp.METRIC_LABELS if cfg.system_kind.deployment_metric else rp.TABLE_I_METRICS
    for method in cfg.refine.methods:
        points = [m for m in cfg.sweep_points if parse_method(m).base == method]
        if not points:
            continue
        symbol, value, _ = cfg.refine.sweep_of(method)
        rows = sorted([(value, method), *[(parse_method(m).lam, m) for m in points]])
        head = f"| {symbol} | " + " | ".join(labels.get(m, m) for m in metrics) + " |"
        out += [
            f"## Appendix: {rp.method_label(method)} {symbol} sweep (nominal condition)",
            "",
            head,
            "|---|" + "---|" * len(metrics),
        ]
        for point, name in rows:
            cells = []
            for metric in metrics:
                r = results[(results.method == name) & (results.metric == metric)]
                cells.append(
                    rp.format_mean_std(float(r["mean"].iloc[0]), float(r["std"].iloc[0]), int(r["n_seeds"].iloc[0]))
                    if len(r)
                    else "n/a"
                )
            out.append(f"| {point:g} | " + " | ".join(cells) + " |")
        out.append("")
    return out


def _tracking_sections(cfg, results, per_seed, diag, traces, rollouts, thetas, residual_rows, figs) -> list[str]:
    task = build_task(cfg)
    methods = list(cfg.evaluate.methods)
    figs["trajectories.png"] = rp.figure_trajectories({m: runs[0] for m, runs in rollouts.items()})
    figs["position_error.png"] = rp.figure_position_error(rollouts, cfg.system.dt_s)
    figs["surrogate_path.png"] = rp.figure_paths(
        {m: t for m, t in traces.items() if _has_path(m)},
        "loss",
        "L̃(θ^(k)) / |L̃(θ^(0))|",
        "The refine objective along the paths",
    )
    references = [m for m in methods if base_method(m) == "nominal"]
    ablations = [m for m in methods if m not in rp.TABLE_I_METHODS and m not in references]
    return [
        *_tracking_metric_lines(cfg),
        *_tracking_tables(cfg, results, per_seed, diag, references, ablations),
        "## Identification",
        "",
        *[f"- {line}" for line in _identification_lines(task, diag, thetas, residual_rows)],
        "",
        *_conditions_section(cfg, results),
        *_onpolicy_section(cfg, results, per_seed, {}, figs),
        *_candidates_section(cfg, per_seed, diag),
        *_sweep_section(cfg, results, ["rmse", "cl_cost", "pred_mse"]),
        "",
        "## Table I: the paper's numbers (quoted for comparison, not produced here)",
        "",
        rp.paper_table_one(),
        "",
        "Absolute scales differ (the paper does not define its cost and effort in full); compare changes relative "
        "to TPC.",
        "",
        "## Where we agree with the paper and where not",
        "",
        *[f"- {line}" for line in _tracking_findings(cfg, results, per_seed, diag, thetas)],
        "",
        *_tracking_diagnostics(task, diag, per_seed, thetas),
        "## Figures",
        "",
        "![closed-loop trajectories](figures/trajectories.png)",
        "",
        "![position error over time](figures/position_error.png)",
        "",
        "![surrogate and gradient-mapping bound](figures/surrogate_and_bound.png)",
        "",
        "![the objective along the path](figures/surrogate_path.png)",
        "",
    ]


def _tracking_diagnostics(task, diag, per_seed, thetas) -> list[str]:
    """The optimizers' diagnostics (mean over seeds) and the first seed's parameters against the prior."""
    nominal = task.theta_nominal
    cols = ["nominal physics", *[rp.method_label(m) for m in thetas]]
    theta_lines = ["| parameter | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for k, name in enumerate(task.model.names):
        values = " | ".join(f"{t[k]:.5g}" for t in thetas.values())
        theta_lines.append(f"| `{name}` | {nominal[k]:.5g} | {values} |")
    diag_cols = [
        "lipschitz_estimate",
        "max_path_lipschitz",
        "step_size",
        "surrogate_initial",
        "surrogate_final",
        "spread_share_initial",
        "boundary_fraction_final",
        "theta_displacement",
        "theta_emp_distance",
    ]
    return [
        "## Diagnostics, mean over seeds",
        "",
        *_diagnostics_table(diag, diag_cols),
        "",
        f"Parameters of seed {int(per_seed.seed.min())} (the error model's {len(task.model.names)} entries):",
        "",
        *theta_lines,
        "",
    ]


def _tracking_metric_lines(cfg) -> list[str]:
    """What each tracking metric is."""
    return [
        "## Metrics",
        "",
        "- **RMSE (m)**: sqrt of the mean over test flights and steps of ‖p − p_ref‖², the Euclidean position error "
        "along the closed loop.",
        "- **CL cost**: eq. (2) in error coordinates along the closed loop, "
        "Σ_t (eᵀQe + δuᵀRδu) + e_TᵀPe_T, δu the deviation from the nominal feedforward; mean over test flights.",
        "- **Ctrl eff.**: Σ_t ‖δu_t‖² (rad², rad², N²), mean over test flights.",
        "- **Pred MSE**: one-step prediction MSE of the error model (with its reference propagation term) on the "
        "test flights, mean over the 8 components.",
        f"- Closed loop: Clarabel MPC (horizon {cfg.evaluate.closed_loop.horizon}, the plant's input bounds) on the "
        "true nonlinear plant from each test flight's initial condition, under the same wind as the data.",
        "",
    ]


def _tracking_tables(cfg, results, per_seed, diag, references, ablations) -> list[str]:
    """Table I (ours), the references, the ablations, the step-rule section and the attribution."""
    return [
        "## Table I: ours",
        "",
        "The paper's F-SPC and U-SPC inject the wind preview into the prediction model and the feedforward tilt "
        "reference, so their columns here are F-SPC+preview and U-SPC+preview; TPC, CW-Reg and DiffCtrl plan with no "
        "disturbance model, as in the paper.",
        "",
        rp.table_one(results, rp.TABLE_I_METHODS),
        "",
        "## References: the physics prior",
        "",
        "θ_nominal uses the plant's physics (mass, gravity, attitude lag), which no identified method is given; a "
        "method is judged by how much of the gap to it, at the same disturbance treatment, it closes.",
        "",
        rp.table_one(results, references) if references else "none configured",
        "",
        *[f"- {line}" for line in _reference_lines(cfg, results, per_seed)],
        "",
        "## Ablations (same metrics)",
        "",
        rp.table_one(results, ablations) if ablations else "none configured",
        "",
        rp.REFERENCE_NOTE,
        "",
        *_step_rule_section(cfg, results, per_seed, diag),
        "## Where the change from TPC comes from",
        "",
        *[f"- {line}" for line in _attribution(cfg, results, per_seed)],
        "",
    ]


def build_report(
    cfg: ExperimentConfig,
    config_path,
    seeds: list[int],
    overrides: tuple[str, ...],
    collected: tuple,
) -> tuple[str, dict, pd.DataFrame, pd.DataFrame]:
    """(results.md's text, {figure file name: figure}, the per-seed rows with the gap closed, results.csv's rows)
    from the collected runs (:func:`spc_cli.stages.report.collect`)."""
    per_seed, diag, traces, rollouts, thetas, residual_rows = collected
    per_seed = pd.concat([per_seed, _gap_closed_rows(cfg, per_seed)], ignore_index=True)
    results = rp.aggregate(per_seed)
    figs: dict = {}
    # Theorem 5's check per method at its converged rule (iter-LS has no surrogate path)
    gradient_paths = {m: t for m, t in traces.items() if _has_path(m) and not m.endswith(LIPSCHITZ_SUFFIX)}
    if gradient_paths:  # a run of least-squares methods only has no step-rule path to draw
        figs["surrogate_and_bound.png"] = rp.figure_surrogate_and_bound(gradient_paths)
    header = [
        f"# {cfg.experiment}: results",
        "",
        *([cfg.description, ""] if cfg.description else []),
        *_summary(cfg, per_seed, diag),
        f"Seeds {', '.join(map(str, seeds))} (mean ± sample std over seeds). Regenerate with "
        f"`spc run --config {config_path} --seeds {','.join(map(str, seeds))}"
        + set_options(overrides)
        + ("` (or `make reproduce`)." if not overrides else "`."),
        "",
        *_methods_section(cfg),
    ]
    if cfg.system_kind.deployment_metric:
        body = _linear_sections(cfg, results, per_seed, diag, traces, figs)
    else:
        body = _tracking_sections(cfg, results, per_seed, diag, traces, rollouts, thetas, residual_rows, figs)
    return "\n".join(header + body), figs, per_seed, results


def refine_names(cfg: ExperimentConfig) -> list[str]:
    """The refine artifacts a report reads: every method and its @lipschitz reading (not the λ sweep)."""
    return [m for m in cfg.refine.all_methods if m not in cfg.sweep_points]


def evaluated(cfg: ExperimentConfig) -> list[str]:
    """The config's evaluated methods plus the CW-Reg λ sweep points."""
    return cfg.evaluated_methods
