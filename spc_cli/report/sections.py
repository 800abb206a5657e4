"""The report's sections: pure builders from the collected per-seed numbers to markdown and named figures.

Nothing here reads or writes a file: the report stage (:mod:`spc_cli.stages.report`) collects the runs'
artifacts through the checked reads, calls :func:`build_report`, and writes what it returns.
"""

from __future__ import annotations

from collections import Counter
from functools import partial

import numpy as np
import pandas as pd

from .. import optim as refine_core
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
from ..optim import ROUNDING_PROBE_SIZE, ROUNDING_PROBE_TRIGGER
from ..systems import build_task

#: the relative change of V (else θ) beyond which the rounding probe calls a result rounding-chaotic (the
#: refine stage decides; the report states it)
REPRODUCIBLE_RELATIVE = getattr(refine_core, "REPRODUCIBLE_RELATIVE", 1e-6)
#: the models whose controller also learns its weights Q, R (DiffCtrl's family): outside the ceiling's search,
#: which is θ ∈ Θ with the task's weights
LEARNED_WEIGHTS = tuple(m for m, info in METHODS.items() if info.learns_weights)

__all__ = [
    "build_report",
    "gap_reference",
    "METRICS",
    "TRACKING_METRICS",
    "FIGURE_METHODS",
    "refine_names",
    "evaluated",
    "TABLE_I_CLAIMS",
    "table_one_claims",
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


def _pivot(per_seed: pd.DataFrame, metric: str) -> pd.DataFrame:
    """seed × controller of one metric."""
    return per_seed[per_seed.metric == metric].pivot(index="seed", columns="method", values="value")


def _counted_pivot(per_seed: pd.DataFrame, diag: pd.DataFrame, metric: str) -> pd.DataFrame:
    """seed × controller of one metric, NaN where the controller's result does not count (:func:`rp.counts`)."""
    table = _pivot(per_seed, metric)
    if table.empty:
        return table
    mask = rp.counted_mask(diag, table.columns, table.index)
    return table.where(mask.to_numpy())


def _paired(piv: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """The seeds where both controllers have a value (in a counted pivot: where both results count)."""
    if a not in piv or b not in piv:
        return pd.DataFrame(columns=[a, b], dtype=float)
    return piv[list(dict.fromkeys([a, b]))].dropna()


def _on_seeds(k: int, n: int, total: int) -> str:
    """``3/10 seeds``; where fewer seeds count than there are, ``3/7 counted seeds (of 10)``."""
    if n == total:
        return f"{k}/{n} seeds"
    return f"{k}/{n} counted seed{'s' if n != 1 else ''} (of {total})"


def _gap_facts(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> pd.DataFrame:
    """Per seed and controller: (M_TPC − M_method) / (M_TPC − M_ref), the share of the achievable gap closed,
    and why it is undefined where it is (columns seed, method, metric, value, why).

    M is V on systems with a truth (M_ref: the ceiling) and the RMSE on the quadrotor (M_ref: the physics
    prior with the same disturbance treatment). NaN (n/a) where M_TPC − M_ref < GAP_MIN_SHARE × M_TPC (no gap,
    or one too small to divide by), and where the method's or the reference's result does not count.
    """
    metric = "deployment_cost" if cfg.system_kind.deployment_metric else "rmse"
    table = _pivot(per_seed, metric)
    mask = rp.counted_mask(diag, table.columns, table.index) if not table.empty else pd.DataFrame()
    rows = []
    for method in table.columns:
        pair = gap_reference(cfg, method)
        if pair is None or not set(pair) <= set(table.columns):
            continue
        base, ref = pair
        values = rp.gap_closed(table[base], table[method], table[ref])
        for seed, value in values.items():
            gap = table.at[seed, base] - table.at[seed, ref]
            why = ""
            if np.isnan([table.at[seed, base], table.at[seed, ref], table.at[seed, method]]).any():
                why = "no value"
            elif not gap > 0:
                why = "no gap"
            elif np.isnan(value):
                why = f"gap below {rp.GAP_MIN_SHARE:.1%} of {rp.method_label(base)}'s"
            elif not mask.at[seed, ref]:
                why = "reference not counted"
            elif not mask.at[seed, method]:
                why = "not counted"
            rows.append(
                {
                    "seed": seed,
                    "method": method,
                    "metric": "gap_closed",
                    "value": np.nan if why else value,
                    "why": why,
                }
            )
    frame = pd.DataFrame(rows, columns=["seed", "method", "metric", "value", "why"])
    return frame.astype({"seed": per_seed.seed.dtype, "value": float})


def _gap_closed_rows(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> pd.DataFrame:
    """The per-seed gap closed rows (seed, method, metric, value) of :func:`_gap_facts`."""
    return _gap_facts(cfg, per_seed, diag)[["seed", "method", "metric", "value"]]


def _gap_text(facts: pd.DataFrame, method: str) -> str:
    """A controller's gap closed over seeds with its seed count, or n/a with why (``n/a (no gap 3/3)``)."""
    rows = facts[facts.method == method]
    if not len(rows):
        return "n/a"
    values = rows.value.dropna()
    if len(values):
        return rp.format_gap_summary(float(values.median()), float(values.mean()), len(values))
    why = Counter(rows.why)
    return "n/a (" + ", ".join(f"{reason} {count}/{len(rows)}" for reason, count in why.items()) + ")"


def _table_cells(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> dict:
    """The tables' cells computed here rather than from results.csv's mean ± std: each gap closed with its seed
    count (or why it is n/a), and every metric where a seed diverged (+inf): ``diverged on 1/3 seeds``."""
    cells: dict = {}
    values = per_seed[per_seed.metric != "gap_closed"]
    for (method, metric), group in values.groupby(["method", "metric"], sort=False):
        v = group.value.astype(float)
        diverged = int(np.isposinf(v).sum())
        if not diverged:
            continue
        n = int(v.notna().sum())
        median = float(v.median())
        cells[(method, metric)] = (
            "diverged"
            if diverged == n
            else f"diverged on {diverged}/{n} seeds"
            + (f" (median {rp.format_value(median)})" if np.isfinite(median) else "")
        )
    facts = _gap_facts(cfg, per_seed, diag)
    for method in dict.fromkeys(facts.method):
        cells[(method, "gap_closed")] = _gap_text(facts, method)
    return cells


def _marks(diag: pd.DataFrame, controllers, seeds) -> dict[str, str]:
    """{controller: ‡} for every controller whose result does not count on at least one seed."""
    controllers = list(dict.fromkeys(controllers))
    if not controllers:
        return {}
    mask = rp.counted_mask(diag, controllers, seeds)
    return {c: rp.NOT_COUNTED_MARK for c in controllers if not bool(mask[c].all())}


def _not_counted_reasons(diag: pd.DataFrame, controllers, seeds) -> list[str]:
    """Why the results of these controllers do not count, over their seeds (each reason once)."""
    rows = {(int(r["seed"]), str(r["method"])): r for r in diag.to_dict("records")} if len(diag) else {}
    reasons: dict[str, None] = {}
    for controller in controllers:
        if not rp.is_refined(controller):
            continue
        model = split_method(controller)[0]
        for seed in seeds:
            why = rp.not_counted_reason(rows.get((int(seed), model)))
            if why:
                reasons.update(dict.fromkeys(why.split("; ")))
    return list(reasons)


def _mark_note(diag: pd.DataFrame, marks: dict[str, str], shown, seeds) -> list[str]:
    """The footnote of a table whose rows include controllers marked ‡ (none where no row is marked)."""
    marked = [c for c in dict.fromkeys(shown) if c in marks]
    if not marked:
        return []
    reasons = _not_counted_reasons(diag, marked, seeds)
    return [
        "",
        f"{rp.NOT_COUNTED_MARK} not counted on at least one seed ({'; '.join(reasons)}): the row shows every seed, "
        "the win counts, gaps closed and verdicts only the seeds whose result counts (section What counts).",
    ]


def _count(flags) -> str:
    flags = [bool(f) for f in flags if f is not None and not (isinstance(f, float) and np.isnan(f))]
    return f"{sum(flags)}/{len(flags)}"


#: A relative change a reader would see in the tables (they print 3-4 significant digits).
VISIBLE_CHANGE = 1e-3


def _probe_path(diag: pd.DataFrame) -> str:
    """How the rounding probe's reruns rounded differently (``rounding_probe_path``), as a clause; '' where the
    diagnostics do not say (a run from before the probe ran under another BLAS kernel)."""
    named = diag.get("rounding_probe_path", pd.Series(dtype=object)).dropna() if len(diag) else pd.Series()
    paths = sorted({str(p) for p in named if str(p)})
    return f" under {'; '.join(paths)}" if paths else ""


def _rounding_probe_lines(diag: pd.DataFrame) -> list[str]:
    """What the refine stage's rounding probe found (see methods/step_rule.py): one line per method whose step exceeded
    the stability limit on its path or whose result moved beyond rounding, one line for the other probed runs."""
    # a run without a constant-step rule has no η·L_path anywhere (the column is all None)
    diag = diag.assign(eta_times_path_lipschitz=pd.to_numeric(diag.get("eta_times_path_lipschitz"), errors="coerce"))
    stepped = diag[[_has_path(m) for m in diag.method]] if len(diag) else diag
    if "rounding_probe_parameter_change" not in diag:
        if not len(stepped):
            return []
        return [
            "**Rounding probe off** (`refine.rounding_probe: false`): whether the per-seed numbers of the methods "
            "with a step rule reproduce beyond rounding was not checked in this run (none is marked rounding-chaotic)."
        ]
    out = []
    path = _probe_path(diag)
    quiet_runs, quiet_methods, largest = 0, [], (0.0, "", 0)
    for method, dm in diag.groupby("method", sort=False):
        dtheta = pd.to_numeric(dm.rounding_probe_parameter_change, errors="coerce")
        probed = dm[dtheta.notna().to_numpy()]
        if probed.empty:
            continue
        dtheta = pd.to_numeric(probed.rounding_probe_parameter_change, errors="coerce")
        dV = pd.to_numeric(probed.get("rounding_probe_deployment_change", pd.Series(dtype=float)), errors="coerce")
        dV = dV.dropna()
        changes = pd.concat([dtheta, dV], axis=1).max(axis=1)
        seeds = probed.seed.astype(int).tolist()
        visible_seeds = [s for s, c in zip(seeds, changes, strict=True) if c > VISIBLE_CHANGE]
        chaotic_flags = probed.get("rounding_chaotic", pd.Series([None] * len(probed)))
        chaotic_seeds = [s for s, f in zip(seeds, chaotic_flags, strict=True) if _true(f)]
        eta_l = probed.eta_times_path_lipschitz
        unstable = bool((eta_l > ROUNDING_PROBE_TRIGGER).any())
        if not (unstable or visible_seeds or chaotic_seeds):
            quiet_runs += len(probed)
            quiet_methods.append(method)
            k = int(np.argmax(changes.to_numpy()))
            if changes.iloc[k] >= largest[0]:
                largest = (float(changes.iloc[k]), method, seeds[k])
            continue
        text = (
            f"**{rp.method_label(method)} rounding probe**: on {len(probed)}/{len(dm)} seeds the method was rerun{path} "
            f"from its start and θ_emp perturbed by {ROUNDING_PROBE_SIZE:g} (relative)"
            + (
                f", its step having exceeded the stability limit on the path (η·L_path > {ROUNDING_PROBE_TRIGGER:g}, "
                f"up to {eta_l.max():.2g})"
                if unstable
                else ""
            )
            + f". The final parameters moved by a median of {dtheta.median():.1e} (at most {dtheta.max():.1e})"
            + (f", V by a median of {dV.median():.1e} (at most {dV.max():.1e})" if len(dV) else "")
            + f", an amplification of up to {changes.max() / ROUNDING_PROBE_SIZE:.1e}×. "
        )
        if chaotic_seeds:
            text += (
                f"On {_seed_list(chaotic_seeds)} the result moved by more than {REPRODUCIBLE_RELATIVE:g} (relative): "
                "rounding-chaotic, so its numbers do not count. " + _chaos_kind_text(probed, chaotic_seeds)
            )
        visible = len(visible_seeds)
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
        out.append(text.rstrip())
    if quiet_runs:
        out.append(
            f"**Rounding probe**: {'the other' if out else 'the'} {quiet_runs} runs with a step rule "
            f"({', '.join(rp.method_label(m) for m in quiet_methods)}) were rerun{path} from a start perturbed by "
            f"{ROUNDING_PROBE_SIZE:g} (relative); none moved by more than {REPRODUCIBLE_RELATIVE:g} (the largest "
            f"change, {largest[0]:.1e}, {rp.method_label(largest[1])} on seed {largest[2]}): their per-seed numbers "
            "reproduce beyond rounding."
        )
    return out


def _chaos_kind_text(probed: pd.DataFrame, chaotic_seeds: list[int]) -> str:
    """What kind of chaos the probe found on these seeds: a finding of no minimum that reproduced, an objective
    that is flat between the two results (it does not determine θ), or two results at different objectives."""
    at = probed.set_index(probed.seed.astype(int))
    no_minimum = (
        [s for s in chaotic_seeds if _true(at.at[s, "no_minimum_reproduced"])] if "no_minimum_reproduced" in at else []
    )
    out = ""
    if no_minimum:
        counted = all("result_counts" in at and _true(at.at[s, "result_counts"]) for s in no_minimum)
        out += f"On {_seed_list(no_minimum)} the rerun found no minimum in Θ either" + (
            ": that finding counts, the θ where the path crossed the threshold does not. "
            if counted
            else "; the θ where the path crossed the threshold does not count. "
        )
    if "rounding_probe_objective_change" not in at:
        return out
    rest = [s for s in chaotic_seeds if s not in no_minimum]
    df = pd.to_numeric(at.rounding_probe_objective_change, errors="coerce")
    dtheta = pd.to_numeric(at.rounding_probe_parameter_change, errors="coerce")
    flat = [s for s in rest if df.get(s, np.nan) <= REPRODUCIBLE_RELATIVE]
    apart = [s for s in rest if df.get(s, np.nan) > REPRODUCIBLE_RELATIVE]
    if flat:
        out += (
            f"On {_seed_list(flat)} the objective at the two results agrees to {df[flat].max():.1e} (relative) while θ "
            f"moved by up to {dtheta[flat].max():.1e}: the objective hardly tells them apart, as in a flat valley or an "
            "ill-conditioned minimum, so its stopping tests do not fix θ to the reproducibility tolerance there. "
        )
    if apart:
        out += (
            f"On {_seed_list(apart)} the two results' objectives differ by up to {df[apart].max():.1e} (relative): "
            "the two paths ended at different points, not in one flat valley. "
        )
    return out


def _seed_list(seeds: list[int]) -> str:
    """``seed 3`` or ``seeds 0, 2``."""
    return f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"


def _true(flag) -> bool:
    """A diagnostics flag that is set (True; not False, None or NaN)."""
    return flag is not None and not (isinstance(flag, float) and np.isnan(flag)) and bool(flag)


def _no_count_text(diag: pd.DataFrame, controller: str, seeds) -> str:
    """Why a controller has no result that counts, from its refine runs: ``stopped at its iteration limit``."""
    reasons = _not_counted_reasons(diag, [controller], seeds)
    return "; ".join(reasons) if reasons else "not counted"


def _findings(cfg, results: pd.DataFrame, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Plain statements computed from the numbers (no hand-written results); verdicts take only results that count."""
    out = []

    seeds = sorted(per_seed.seed.unique())
    V = _counted_pivot(per_seed, diag, "deployment_cost")
    for method in [m for m in cfg.evaluate.methods if m in REFINE_METHODS]:
        both = _paired(V, method, "tpc")
        if not len(both):
            out.append(
                f"**{rp.method_label(method)}**: no result counts on any of the {len(seeds)} seeds "
                f"({_no_count_text(diag, method, seeds)}); its V is in the tables ({rp.NOT_COUNTED_MARK})."
            )
            continue
        per_seed_ratio = both[method] / both["tpc"]
        rel = float(per_seed_ratio.mean())
        better = int(rp.lower(both[method], both["tpc"]).sum())
        n = len(both)
        worse_seeds = n - better
        if np.isposinf(rel):
            diverged = int(np.isposinf(both[method]).sum())
            out.append(
                f"**{rp.method_label(method)}**: its controller diverged on {diverged} of its {n} counted seeds (V = "
                f"+∞, the worst value); V fell below TPC's on {_on_seeds(better, n, len(seeds))}."
            )
            continue
        tie = abs(rel - 1) <= rp.TIE_TOLERANCE
        if rel > 1 and not tie:
            who = "SPC" if method in ("f-spc", "u-spc", "u-spc-onpolicy", "r-spc") else rp.method_label(method)
            tail = (
                f" {who} made V worse here."
                if worse_seeds > n / 2
                else f" {who} made V worse on average, carried by {worse_seeds} seed(s) of {n}."
            )
        else:
            tail = ""
        if tie:
            size = "equal to TPC's (within the tie tolerance)"
        elif rel < 3:
            size = f"{abs(rel - 1):.1%} {'lower' if rel < 1 else 'higher'} than TPC's"
        else:
            size = f"{rel:.3g}× TPC's"
        out.append(
            f"**{rp.method_label(method)}**: V is {size} on average (V/V_TPC = {rel:.4g}); V fell below TPC's on "
            f"{_on_seeds(better, n, len(seeds))}." + tail
        )
    if "oracle" in V:
        gap = (V["tpc"] - V["oracle"]).mean()
        out.append(
            f"The oracle (θ_true, same scenarios) has V/V_TPC = {rp.format_ratio(float((V['oracle'] / V['tpc']).mean()))}; "
            f"the room for improvement over TPC is {rp.format_value(gap)} in V on average."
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
        eta_l = pd.to_numeric(dm.get("eta_times_path_lipschitz"), errors="coerce")
        out.append(
            f"**{rp.method_label(method)} diagnostics**: surrogate still falling at the end on "
            f"{_count(dm.surrogate_still_falling)} seeds; final box-boundary fraction "
            f"{dm.boundary_fraction_final.mean():.0%}; L̃ ended below zero (so it cannot be a cost bound) on "
            f"{neg}/{len(dm)}; "
            + _theorem_text(dm)
            + (
                f"; η·max path secant = {rp.format_number(eta_l.max())} "
                f"({'η ≤ 1/L on the path' if eta_l.max() <= 1 else 'η exceeded 1/L on the path'})"
                if np.isfinite(eta_l.max())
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


def _theorem_text(dm: pd.DataFrame) -> str:
    """Theorem 5's bound on a method's paths: held on k/n in its rule's form, or no bound of that form (lbfgs, adam)."""
    rule = str(dm.rule.iloc[0]) if "rule" in dm and len(dm) else "?"
    flags = [f for f in dm.theorem1_bound_holds if f is not None and not (isinstance(f, float) and np.isnan(f))]
    if not flags:
        return f"Theorem 5's bound has no form for the {rule} rule (not a gradient-step rule)"
    form = {"armijo": "the armijo form"}.get(rule, "the constant-step form")
    return f"Theorem 5 bound held on {_count(dm.theorem1_bound_holds)} ({form})"


#: what each candidate beyond the paper is, for its section (the registry says which methods are candidates)
CANDIDATE_TEXT = {
    "pc-diffctrl": "DiffCtrl's loss subject to L_pred(θ) ≤ (1 + ε)·L_pred(θ_TPC), the ε-constraint form of CW-Reg "
    "(bounded by construction), solved by augmented-Lagrangian rounds (each an inner solve to the optimizer's "
    "stopping rule, then λ ← max(0, λ + μg)); DiffCtrl's loss in place of R-SPC's regret, whose minimizer is θ_emp, "
    "the least-squares fit (so it would return iter-LS)",
    "rollout-diffctrl": "DiffCtrl trained on its own plant rollouts: each round first flies training flights with "
    "the LQR of its incumbent θ (the collect policy), whose windows join the training windows, then optimizes inside "
    "a trust region of Θ's half-widths around the incumbent; a held-out judge flies the controller it would deploy "
    "(its MPC with the learned weights, as evaluate flies it, without a disturbance preview: its +preview row deploys "
    "the θ this plain judge chose) on the same held-out flights every round (common "
    "random numbers), θ_TPC's own controller first (round 0), and a round replaces the incumbent only if a one-sided "
    "paired t-test over those flights finds its cost (eq. (2)) lower at `refine.rollout_diffctrl.test_level`; every "
    "flight, the judge's included, counts in the budget (iter-LS's)",
    "ar-ls": "least squares with an AR(1) noise model around the disturbance's mean, e_t = Φe_{t−1} + c + ν_t (the "
    "prediction-error method with a noise model, the direct method of closed-loop identification), in (θ, Φ, c) "
    "jointly over θ ∈ Θ by scipy's trust-region least squares, from θ_TPC to the optimizer's tolerance on its "
    "projected gradient",
    "pw-ls": "eq. (4) with each one-step error weighted by the terminal weight P (the cost-to-go, so eᵀPe is what "
    "the error costs the closed loop to second order): the one-step form of identification for control",
}


def _candidate_stop(dm: pd.DataFrame) -> str:
    """How a candidate's runs ended, per seed: its held-out rule, its constraint's KKT test, or its optimizer's stop."""
    if not len(dm):
        return "n/a"
    if "held_out_round" in dm and dm.held_out_round.notna().any():
        kept = pd.to_numeric(dm.held_out_round, errors="coerce").dropna()
        own = int((kept == 0).sum())
        return (
            f"held-out rule: θ_TPC's own controller kept {own}/{len(dm)}, a round {len(kept) - own}/{len(dm)}; "
            f"{_stop_counts(dm)}"
        )
    if "constraint_met" in dm and dm.constraint_met.notna().any():
        return f"constraint met {_count(dm.constraint_met)}; inner: {_stop_counts(dm)}"
    return _stop_counts(dm)


def _win_cell(k: int, n: int, total: int) -> str:
    """A win count over the seeds that count: ``7/10``, or ``5/7 (of 10)`` where fewer count."""
    return f"{k}/{n}" if n == total else f"{k}/{n} (of {total})"


def _candidate_comparisons(cfg, m: str, comparisons: list[str], piv, counted, facts) -> tuple[list[str], list[str]]:
    """A candidate's counts against TPC's noise allowance and each comparison at its treatment (over the results
    that count), and the parts of the goal it misses, each with its numbers (none: it meets the goal). A seed
    that does not count is not a win; the gap closed is checked where the goal asks for one."""
    goal = cfg.report.candidate_goal
    treatment = cfg.disturbance_mode(m)
    cells: list[str] = []
    misses: list[str] = []
    tpc = controller_name("tpc", treatment)
    if tpc in piv and m in piv:  # never worse than TPC beyond noise: at most the goal's factor × TPC's
        total = len(_paired(piv, m, tpc))
        both = _paired(counted, m, tpc)
        fine = int((both[m] <= goal.never_worse_factor * both[tpc]).sum())
        cells.append(_win_cell(fine, len(both), total))
        if not (fine == total and total > 0):
            misses.append(f"never worse than TPC on {fine}/{total} seeds, not all")
    else:
        cells.append("n/a")
        misses.append("no comparison with TPC")
    for c in comparisons:
        other = controller_name(c, treatment)
        if other not in piv or m not in piv:
            cells.append("n/a")
            misses.append(f"no comparison with {rp.method_label(c)}")
            continue
        total = len(_paired(piv, m, other))
        wins, n = rp.lower_count(counted[m], counted[other])
        cells.append(_win_cell(wins, n, total))
        needed = int(np.ceil(goal.seeds_share * total - 1e-9))
        if wins < needed:
            misses.append(f"lower than {rp.method_label(c)} on {wins}/{total} seeds, not {needed}")
    if goal.gap_closed is not None:
        gaps = facts[facts.method == m].value.dropna()
        if not len(gaps):
            misses.append("no gap closed that counts")
        elif float(gaps.median()) < goal.gap_closed:
            misses.append(f"gap closed {float(gaps.median()):.0%} (median, n = {len(gaps)}), not {goal.gap_closed:.0%}")
    return cells, misses


def _candidates_section(cfg, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Each control-aware identification beyond the paper against TPC, iter-LS and the prior at the same treatment.

    The goal (docs/design.md §6): lower V than TPC and iter-LS on ≥ 8 of 10 seeds on both linear benchmarks and
    ≥ 50 % of the gap closed on linear-lag (median); lower RMSE than TPC, iter-LS and the prior on every seed of
    the quadrotor. The verdict is this experiment's part of it, computed from the per-seed numbers below, with
    only the results that count (:func:`spc_cli.report.counts`): a seed that does not count is not a win.
    """
    controllers = [m for m in cfg.evaluate.methods if METHODS[base_method(m)].candidate]
    if not controllers:
        return []
    linear = cfg.system_kind.deployment_metric
    metric, name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
    seeds = sorted(per_seed.seed.unique())
    piv = _pivot(per_seed, metric)
    counted = _counted_pivot(per_seed, diag, metric)
    facts = _gap_facts(cfg, per_seed, diag)
    flights = _pivot(per_seed, "n_plant_flights")
    cl = _pivot(per_seed, "cl_cost")
    comparisons = ["tpc", "iter-ls"] + ([] if linear else ["nominal"])
    goal = cfg.report.candidate_goal  # (the config's report.candidate_goal; docs/design.md §6)
    marks = _marks(diag, controllers, seeds)
    factor = goal.never_worse_factor
    head = (
        f"| controller | {name} / {name}(TPC) (median) | closed-loop cost (median) | plant flights | gap closed "
        f"(median) | never worse than TPC (≤ {factor:g}×) | "
        + " | ".join(f"lower than {rp.method_label(c)}" for c in comparisons)
        + " | stopped | result counts |"
    )
    lines = [
        "## Beyond the paper: control-aware identifications",
        "",
        *[f"- **{rp.method_label(m)}**: {CANDIDATE_TEXT[m]}." for m in dict.fromkeys(map(base_method, controllers))],
        "",
        f"Each against TPC, iter-LS{'' if linear else ' and the physics prior'} with the same disturbance treatment, "
        f"seed by seed ({name}; a comparison not run is n/a). **Result counts**: the seeds where the result counts by "
        "the report's one rule (section What counts): a closed form, a run that converged or is stationary, a KKT "
        "test met over inner solves that count, or a choice by its own held-out rule, and not rounding-chaotic. The "
        "ratio and cost columns take every seed; the win counts, the gap closed and the verdict only the results that "
        f"count (a seed that does not count is not a win; lower means lower by more than {rp.TIE_TOLERANCE:g} "
        "relative).",
        "",
        head,
        "|---|" + "---|" * (len(comparisons) + 7),
    ]
    verdicts = []
    for m in controllers:
        cells, misses = _candidate_comparisons(cfg, m, comparisons, piv, counted, facts)
        mask = rp.counted_mask(diag, [m], seeds)[m]
        dm = diag[diag.method == base_method(m)]
        tpc = controller_name("tpc", cfg.disturbance_mode(m))
        ratio = float((piv[m] / piv[tpc]).median()) if tpc in piv and m in piv else np.nan
        lines.append(
            f"| {rp.method_label(m)}{marks.get(m, '')} | {rp.format_ratio(ratio)} | "
            f"{rp.format_value(float(cl[m].median())) if m in cl else 'n/a'} | "
            f"{rp.format_number(float(flights[m].median())) if m in flights else 'n/a'} | {_gap_text(facts, m)} | "
            + " | ".join(cells)
            + f" | {_candidate_stop(dm)} | {int(mask.sum())}/{len(seeds)} |"
        )
        if not mask.any():
            misses.append("no result that counts")
        verdicts.append((m, misses))
    lines += _mark_note(diag, marks, controllers, seeds)
    lines += ["", *_candidates_per_seed(cfg, controllers, piv, diag, seeds, name)]
    lines.append("")
    for m in dict.fromkeys(map(base_method, controllers)):
        dm = diag[diag.method == m]
        if len(dm):
            text = f"**{rp.method_label(m)}** (seed {int(dm.iloc[0].seed)}): {dm.iloc[0].get('diagnosis', 'n/a')}"
            if "constraint_met" in dm and dm.constraint_met.notna().any():
                text += f"; constraint met on {_count(dm.constraint_met)} seeds"
            lines.append(f"- {text}.")
    seeds_text = "every seed" if goal.seeds_share == 1 else f"at least {goal.seeds_share:.0%} of the seeds"
    labels = [rp.method_label(c) for c in comparisons]
    against = ", ".join(labels[:-1]) + " and " + labels[-1]
    part = (
        f"never worse than TPC (at most {factor:g}× its {name}) on every seed, and lower {name} than {against}, at the "
        f"same treatment, with a result that counts, on {seeds_text}"
    ) + (
        f", and at least {goal.gap_closed:.0%} of the gap to the reference closed (median over the seeds that count)"
        if goal.gap_closed is not None
        else ""
    )
    absent = [m for m, info in METHODS.items() if info.candidate and m not in cfg.refine.methods]
    if absent:
        lines.append(
            f"- Not run in this experiment (not in `refine.methods`; the config says why): "
            f"{', '.join(rp.method_label(m) for m in absent)}."
        )
    winners = [rp.method_label(m) for m, misses in verdicts if not misses]
    lines += [
        "",
        f"**Verdict** (this experiment's part of the goal: {part}): "
        + (f"met by {', '.join(winners)}." if winners else "none of the candidates meets it."),
    ]
    lines += [f"- {rp.method_label(m)} misses it: {'; '.join(misses)}." for m, misses in verdicts if misses]
    lines.append("")
    return lines


def _candidates_per_seed(cfg, controllers: list[str], piv: pd.DataFrame, diag: pd.DataFrame, seeds, name: str):
    """Seed by seed, each candidate's metric over TPC's at its treatment (‡ where its numbers do not count), and
    for a method with a held-out judge the round it kept and the paired test's p-value."""
    judged = [m for m in controllers if METHODS[base_method(m)].held_out_judge]
    rows = _diag_rows(diag)
    mask = rp.counted_mask(diag, controllers, seeds)
    head = ["seed", *[f"{rp.method_label(m)} / TPC" for m in controllers]]
    head += [
        f"{rp.method_label(m)}: round kept (p); best round's judge cost / θ_TPC's (smallest p of any round)"
        for m in dict.fromkeys(map(base_method, judged))
    ]
    lines = [
        f"Per seed ({name} over TPC's at the same treatment; ‡ its numbers do not count there; a method with a "
        "held-out judge: the round it kept, 0 for θ_TPC's own controller, and the one-sided paired test's p-value "
        "over its common judge flights):",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for seed in seeds:
        cells = [str(int(seed))]
        for m in controllers:
            tpc = controller_name("tpc", cfg.disturbance_mode(m))
            if m not in piv or tpc not in piv or pd.isna(piv.at[seed, m]) or pd.isna(piv.at[seed, tpc]):
                cells.append("n/a")
                continue
            mark = "" if mask.at[int(seed), m] else rp.NOT_COUNTED_MARK
            cells.append(f"{rp.format_ratio(float(piv.at[seed, m] / piv.at[seed, tpc]))}{mark}")
        for m in dict.fromkeys(map(base_method, judged)):
            row = rows.get((int(seed), m)) or {}
            kept, p = row.get("held_out_round"), row.get("held_out_p_value")
            if kept is None or pd.isna(kept):
                cells.append("n/a")
                continue
            cell = f"{int(kept)} (p = {p:.2g})" if p is not None and not pd.isna(p) else f"{int(kept)}"
            best, least = row.get("held_out_best_round_ratio"), row.get("held_out_min_p_value")
            if best is not None and not pd.isna(best):
                cell += f"; {float(best):.3g}× (p = {least:.2g})"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    for m in dict.fromkeys(map(base_method, judged)):
        lines += ["", _judge_sentence(m, diag[diag.method == m])]
    return lines


def _judge_sentence(method: str, dm: pd.DataFrame) -> str:
    """What a method's held-out judge decided over the seeds: how often it kept θ_TPC's own controller, and how
    close its best round came (judge cost over θ_TPC's controller's, and the smallest p-value)."""
    kept = pd.to_numeric(dm.get("held_out_round", pd.Series(dtype=float)), errors="coerce").dropna()
    best = pd.to_numeric(dm.get("held_out_best_round_ratio", pd.Series(dtype=float)), errors="coerce").dropna()
    least = pd.to_numeric(dm.get("held_out_min_p_value", pd.Series(dtype=float)), errors="coerce").dropna()
    own = int((kept == 0).sum())
    text = (
        f"{rp.method_label(method)}'s judge kept θ_TPC's own controller on {own}/{len(kept)} "
        f"seed{'s' if len(kept) != 1 else ''} and a round of its own on {len(kept) - own}/{len(kept)}."
    )
    if len(best):
        text += (
            f" Its best round's judge cost was a median {float(best.median()):.3g}× θ_TPC's controller's "
            f"(from {float(best.min()):.4g}× to {float(best.max()):.3g}×), the smallest "
            f"p-value of any round against its incumbent {float(least.min()):.2g}: "
            + (
                "no round's deployed controller was measurably better than θ_TPC's on the judge's flights."
                if own == len(kept)
                else "where a round won, its controller was measurably better on the judge's flights."
            )
        )
    return text


def _times(ratio: float) -> str:
    """A ratio as a multiple: ``1.03×``, ``diverged`` for +inf, ``n/a`` when undefined."""
    text = rp.format_ratio(ratio)
    return text if text in ("diverged", "n/a") else text + "×"


def _ratio_summary(piv: pd.DataFrame, method: str, baseline: str) -> tuple[float, int, int]:
    """(median over seeds of M_method / M_baseline, seeds where the method is lower, seeds), over the seeds where
    both have a value (in a counted pivot: where both results count)."""
    both = _paired(piv, method, baseline)
    if not len(both):
        return np.nan, 0, 0
    ratio = both[method] / both[baseline]
    return float(ratio.median()), int(rp.lower(both[method], both[baseline]).sum()), len(both)


def _stop_counts(dm: pd.DataFrame) -> str:
    """How a method's runs ended over the seeds (:func:`spc_cli.report.stop_summary`)."""
    return rp.stop_summary(dm.stop_reason) if "stop_reason" in dm and len(dm) else "n/a"


def _getopt(opt, name: str, default):
    """A field of refine.optimizer, or its default where the config does not have the field yet."""
    return getattr(opt, name, default)


#: each step rule in words (refine.optimizer.rule)
RULE_TEXT = {
    "lbfgs": "scipy's L-BFGS-B",
    "armijo": "projected gradient with Armijo backtracking along the projection arc",
    "lipschitz": "projected gradient with η = 1/L̂_∇",
    "fixed": "projected gradient with a fixed step",
    "adam": "projected Adam",
}


def _optimizer_text(opt) -> str:
    """The step rule of refine.optimizer and its coordinates, in words: ``scipy's L-BFGS-B in box-scaled …``."""
    rule = str(opt.rule)
    text = RULE_TEXT.get(rule, rule) + (
        " in box-scaled coordinates z = D⁻¹(θ − θ_start) (D the box half-widths)"
        if opt.scaling == "box"
        else " in θ's own units"
    )
    if rule == "lbfgs":
        text += f", Θ its bounds, {_getopt(opt, 'memory', 30)} correction pairs"
    return text


def _stop_rules_text(opt) -> str:
    """How a run of refine.optimizer ends, in the stop vocabulary of :mod:`spc_cli.optim`, with the settings."""
    tol, window, decrease = opt.tol, opt.window, opt.min_relative_decrease
    factor = _getopt(opt, "stationary_factor", 1e-3)
    unbounded = _getopt(opt, "unbounded_factor", 1e3)
    iterations, evaluations = opt.max_iterations, _getopt(opt, "max_evaluations", 100_000)
    no_lower = "L-BFGS-B finds no lower point" if opt.rule == "lbfgs" else "no trial step lowers it"
    window_text = (
        f"falls by less than {decrease:g} of itself over {window} iterations, or {no_lower}"
        if window
        else no_lower.replace("finds", "find")
    )
    return (
        f"`converged` when the projected gradient in z is ≤ tol = {tol:g} × its start value; `stationary` when the "
        f"objective no longer falls (it {window_text}) and the projected gradient has fallen to ≤ "
        f"{factor:g} × its start value (`stationary_factor`); `unbounded` when the objective falls below "
        f"−{unbounded:g} × |f(θ⁰)| (`unbounded_factor`: it has no minimum in Θ); `diverged` when its controller "
        "destabilized the plant; `stalled` / `no-decrease` when the objective no longer falls but the projected "
        f"gradient has not fallen, and `iteration-limit` ({iterations}) / `evaluation-limit` ({evaluations}) at its "
        "budget: not converged. The first four count, the others do not (section What counts)."
    )


def _step_rule_section(cfg, results, per_seed, diag) -> list[str]:
    """Every refine method at its optimizer's stopping rule beside its @lipschitz reading, with the diagnosis."""
    linear = cfg.system_kind.deployment_metric
    metric, name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
    seeds = sorted(per_seed.seed.unique())
    piv = _pivot(per_seed, metric)
    counted = _counted_pivot(per_seed, diag, metric)
    facts = _gap_facts(cfg, per_seed, diag)
    opt = cfg.refine.optimizer
    overrides = (
        f" (per-method overrides: {', '.join(f'`{m}`' for m in cfg.refine.optimizer_by_method)})"
        if cfg.refine.optimizer_by_method
        else ""
    )
    lipschitz_k = getattr(cfg.refine, "lipschitz_iterations", opt.max_iterations)
    lines = [
        "## Optimized to convergence, and the paper's step rule",
        "",
        f"Each method runs twice. **Optimized**: `refine.optimizer`, rule {opt.rule}: {_optimizer_text(opt)}"
        f"{overrides}. It stops {_stop_rules_text(opt)} **@lipschitz**: "
        f"η = 1/L̂_∇ (Theorem 5's premise), L̂_∇ the largest of {opt.lipschitz_samples} random gradient secants of "
        f"length {opt.lipschitz_probe:g} × each coordinate's width, {lipschitz_k} steps (`refine.lipschitz_iterations`) "
        "with no window test, stopping early only at the convergence test: the reading of the first builds, where a "
        f"tiny η leaves θ where it started. {name} ratios are medians over all seeds of the per-seed ratio to TPC "
        "with the same disturbance treatment; the win counts (lower by more than "
        f"{rp.TIE_TOLERANCE:g} relative) and the gap closed take only the seeds whose result counts; gap closed is the "
        "median share of the gap to the "
        + (
            "ceiling (argmin_Θ V)."
            if linear
            else "physics prior with the same treatment (n/a where TPC is within "
            f"{rp.GAP_MIN_SHARE:.1%} of the prior: a change would be many times that gap)."
        )
        + (" Per-seed numbers: `per_seed.csv`, `diagnostics.csv`." if linear else ""),
        "",
        f"| method | optimized: {name}/{name}(TPC) | lower than TPC | gap closed | stopped | @lipschitz: "
        f"{name}/{name}(TPC) | lower than TPC | gap closed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    notes, noted, shown = [], set(), []
    marks = _marks(diag, piv.columns, seeds)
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
            shown.append(m)
            ratio, _, _ = _ratio_summary(piv, m, baseline)
            _, lower, n = _ratio_summary(counted, m, baseline)
            total = len(_paired(piv, m, baseline))
            cells += [rp.format_ratio(ratio) + marks.get(m, ""), _win_cell(lower, n, total), _gap_text(facts, m)]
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
            detail = first.get("stop_detail")
            if isinstance(detail, str) and detail:
                text += f"; stopped by: {detail}"
            if len(dl):
                last = dl.iloc[0]
                text += f". @lipschitz: {last.get('diagnosis', 'n/a')}"
            if not bool(first.get("covered_by_theory", True)):
                text += " (its objective changes during the run: outside Theorem 5)"
            notes.append(text + ".")
    lines += _mark_note(diag, {m: marks[m] for m in shown if m in marks}, shown, seeds)
    lines += ["", *[f"- {note}" for note in notes], ""]
    lines += [f"- {line}" for line in _convergence_findings(cfg, per_seed, diag, name)]
    return [*lines, ""]


def _convergence_findings(cfg, per_seed, diag, name) -> list[str]:
    """What the paper's surrogate does when it is actually optimized, from the results that count."""
    out = []
    metric = "deployment_cost" if cfg.system_kind.deployment_metric else "rmse"
    seeds = sorted(per_seed.seed.unique())
    piv = _counted_pivot(per_seed, diag, metric)
    for controller in cfg.evaluate.methods:
        model, treatment = split_method(controller)
        if model != "f-spc":
            continue
        baseline = controller_name("tpc", treatment) if controller_name("tpc", treatment) in piv else "tpc"
        reading = controller_name(model + LIPSCHITZ_SUFFIX, treatment)
        if controller not in piv or reading not in piv:
            continue
        ratio, lower, n = _ratio_summary(piv, controller, baseline)
        ratio_l, lower_l, n_l = _ratio_summary(piv, reading, baseline)
        dm = diag[diag.method == model]
        how = f"optimized by the step rule of refine.optimizer (stopped: {_stop_counts(dm)})"
        if not n:
            verdict = (
                f"the paper's surrogate, {how}, has no result that counts ({_no_count_text(diag, controller, seeds)})"
            )
        elif ratio > 1.5:
            verdict = (
                f"the paper's surrogate, {how}, drives {name} far above TPC's: a median {_times(ratio)} TPC's, not "
                f"lower on {_on_seeds(n - lower, n, len(seeds))}"
            )
        elif ratio > 1 + rp.TIE_TOLERANCE:
            verdict = f"the paper's surrogate, {how}, raises {name} to a median {_times(ratio)} TPC's"
        else:
            verb = "lowers" if ratio < 1 - rp.TIE_TOLERANCE else "leaves"
            verdict = (
                f"the paper's surrogate, {how}, {verb} {name} {'to' if verb == 'lowers' else 'at'} a median "
                f"{_times(ratio)} TPC's (lower on {_on_seeds(lower, n, len(seeds))})"
            )
        falling = (
            int(dm.surrogate_still_falling.fillna(False).astype(bool).sum()) if "surrogate_still_falling" in dm else 0
        )
        if falling:
            verdict += f"; it was still falling when it stopped on {falling}/{len(dm)} seeds, so it would go further"
        if n_l:
            reading_text = (
                f"Under η = 1/L̂_∇ the same surrogate ends at {_times(ratio_l)} TPC's (lower on "
                f"{_on_seeds(lower_l, n_l, len(seeds))})"
            )
            if n and abs(ratio / ratio_l - 1) > VISIBLE_CHANGE:
                reading_text += (
                    ": where the two differ, the @lipschitz row shows where the step rule stopped the method, not "
                    "what its objective rewards"
                )
        else:
            reading_text = (
                f"Under η = 1/L̂_∇ the same surrogate has no result that counts ({_no_count_text(diag, reading, seeds)})"
            )
        out.append(f"**{rp.method_label(controller)}**: {verdict}. {reading_text}.")
    return out


#: how a model refine does not produce comes about, in the What counts table
GIVEN_TEXT = {"tpc": "closed form (least squares)", "nominal": "given (the physics prior)", "oracle": "given (θ_true)"}
#: their names in a sentence
GIVEN_NAMES = {"tpc": "TPC", "nominal": "the physics prior", "oracle": "the oracle"}


def _diag_rows(diag: pd.DataFrame) -> dict[tuple[int, str], dict]:
    """{(seed, refine method): its diagnostics row}."""
    return {(int(r["seed"]), str(r["method"])): r for r in diag.to_dict("records")} if len(diag) else {}


def _and(names: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _share(k: int, n: int) -> str:
    return f"{k}/{n} ({k / n:.0%})" if n else "0/0"


def _what_counts_section(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """The share of the runs whose result counts, per method its counted seeds and how its runs ended, and where
    the ceiling is local: the facts every finding, win count, gap closed and verdict below is filtered by."""
    seeds = sorted(int(s) for s in per_seed.seed.unique())
    rows = _diag_rows(diag)
    runs = list(cfg.refine.all_methods)
    core = set(cfg.refine.methods)
    table = [
        "| method | results that count | numbers that count | how its runs ended | not counted because |",
        "|---|---|---|---|---|",
    ]
    given = [m for m in ("tpc", "nominal", "oracle") if m in {base_method(c) for c in cfg.evaluated_methods}]
    for model in given:
        n = len(seeds)
        table.append(f"| {rp.method_label(model)} | {n}/{n} | {n}/{n} | {GIVEN_TEXT[model]} | |")
    tally = {"all": [0, 0, 0], "core": [0, 0, 0]}  # results that count, numbers that count, runs
    for m in runs:
        k = sum(rp.counts(rows.get((s, m))) for s in seeds)
        k_numbers = sum(rp.numbers_count(rows.get((s, m))) for s in seeds)
        for group in ("all", "core") if m in core else ("all",):
            tally[group] = [a + b for a, b in zip(tally[group], (k, k_numbers, len(seeds)), strict=True)]
        reasons = [rows[(s, m)].get("stop_reason") for s in seeds if (s, m) in rows]
        why: Counter[str] = Counter()
        for s in seeds:
            why.update((rp.not_counted_reason(rows.get((s, m))) or "").split("; "))
        why_text = ", ".join(f"{reason} {count}/{len(seeds)}" for reason, count in why.items() if reason)
        table.append(
            f"| {rp.method_label(m)} | {k}/{len(seeds)} | {k_numbers}/{len(seeds)} | {rp.stop_summary(reasons)} | "
            f"{why_text} |".replace("|  |", "| |")
        )
    readings = [m for m in runs if uses_lipschitz_rule(m)]
    sweeps = [m for m in runs if parse_method(m).lam is not None]
    kinds = ["the methods", *(["the references"] if any(METHODS[m].reference for m in core) else [])]
    kinds += [*(["their @lipschitz readings"] if readings else []), *(["the sweep points"] if sweeps else [])]

    def share_row(label: str, group: str) -> str:
        k, k_numbers, n = tally[group]
        return f"| {label} | {_share(k, n)} | {_share(k_numbers, n)} |"

    shares = [
        "| runs (method × seed) | results that count | numbers that count (in the verdicts) |",
        "|---|---|---|",
        share_row(f"every refine run of the experiment ({', '.join(kinds)})", "all"),
    ]
    if readings or sweeps:
        shares.append(
            share_row(
                f"the methods{' and references' if 'the references' in kinds else ''} alone (`refine.methods`)", "core"
            )
        )
    values = per_seed[per_seed.metric != "gap_closed"].value.astype(float)
    diverged = bool(np.isposinf(values).any())
    text = (
        "A result **counts** when its refine run ended converged, stationary, unbounded or diverged, in a closed "
        "form, or by its own held-out rule over inner solves that count (`result_counts` in `diagnostics.csv`). Its "
        f"**numbers** (θ, V, RMSE) count when, besides, the rounding probe reproduced them: a rerun{_probe_path(diag)} "
        f"from a start perturbed by {ROUNDING_PROBE_SIZE:g} moved V, else θ, by at most {REPRODUCIBLE_RELATIVE:g} "
        "relative (else `rounding_chaotic`). An unbounded run's result is the finding that its objective has no "
        "minimum in Θ; where its θ is rounding-chaotic, it counts only if the rerun found no minimum either "
        "(`no_minimum_reproduced`). "
        + (
            f"{_and([GIVEN_NAMES[m] for m in given])} {'is' if len(given) == 1 else 'are'} not refined: "
            f"{'it counts' if len(given) == 1 else 'they count'} by construction (not in the shares). "
            if given
            else ""
        )
        + "Findings, win counts, gaps closed and verdicts take only the numbers that count; the tables show every "
        f"method and mark with {rp.NOT_COUNTED_MARK} those whose numbers do not count on some seed. One method is "
        f"lower than another only when it is below it by more than {rp.TIE_TOLERANCE:g} of the other's value "
        "(closer is a tie, not lower)."
        + (
            " A controller that destabilized the true plant has the value +∞, printed `diverged`: a result, the "
            "worst there is, never lower than another."
            if diverged
            else ""
        )
    )
    return [
        "## What counts",
        "",
        text,
        "",
        *shares,
        "",
        *table,
        "",
        *[f"- {line}" for line in _ceiling_lines(cfg, per_seed, diag)],
        "",
    ]


def _in_ceiling_search(controller: str, seed: int, rows: dict) -> bool:
    """Whether a controller's model lies where the ceiling searches, θ ∈ Θ with the task's weights: a refine
    method with a step rule (projected onto Θ) that learns no weights, or θ_TPC where it lies in Θ."""
    base = base_method(controller)
    if base == "tpc":
        outside = [r.get("tpc_outside_theta") for (s, _), r in rows.items() if s == int(seed)]
        return not any(isinstance(o, str) and o for o in outside)
    info = METHODS[base]
    return info.refined and info.step_rule and not info.reference and base not in LEARNED_WEIGHTS


def _ceiling_lines(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """Where a model in the ceiling's search has a lower V than the ceiling (by more than the tie tolerance): there
    the ceiling is a local minimum, not argmin_Θ V. None where no model beats it."""
    if not cfg.system_kind.deployment_metric:
        return []
    V = _pivot(per_seed, "deployment_cost")
    rows = _diag_rows(diag)
    out = []
    for ceiling in [m for m in V.columns if base_method(m) == "ceiling"]:
        treatment = split_method(ceiling)[1]
        rivals = [m for m in V.columns if m != ceiling and split_method(m)[1] == treatment]
        found = {}
        for seed in V.index:
            beaten = [
                m
                for m in rivals
                if _in_ceiling_search(m, seed, rows) and bool(rp.lower(V.at[seed, m], V.at[seed, ceiling]))
            ]
            if beaten:
                found[int(seed)] = min(beaten, key=lambda m: V.at[seed, m]), len(beaten)
        out += _references_below_the_ceiling(cfg, V, ceiling, rivals)
        if not found:
            continue
        parts = []
        for seed, (best, count) in found.items():
            row = rows.get((seed, split_method(ceiling)[0]))
            stop = row.get("stop_reason") if row is not None else None
            parts.append(
                f"seed {seed}: {rp.method_label(best)} V {rp.format_value(V.at[seed, best])} against "
                f"{rp.format_value(V.at[seed, ceiling])}"
                + (f" and {count - 1} more model{'s' if count > 2 else ''}" if count > 1 else "")
                + (f"; the ceiling's run: {stop}" if stop else "")
            )
        listed = ", ".join(map(str, found))
        out.append(
            f"**The ceiling is local** on seed{'s' if len(found) > 1 else ''} {listed}: there a model in Θ with the "
            f"task's weights has a lower V than {rp.method_label(ceiling)} by more than {rp.TIE_TOLERANCE:g} "
            f"({'; '.join(parts)}), so the ceiling is not argmin_Θ V there and the gaps closed on "
            f"{'those seeds' if len(found) > 1 else 'that seed'} are measured against a local minimum."
        )
    return out


def _references_below_the_ceiling(cfg: ExperimentConfig, V: pd.DataFrame, ceiling: str, rivals: list[str]) -> list[str]:
    """Where the oracle (θ_true) has a lower V than a ceiling optimized on a draw of its own: said, with the two
    reasons it can (the draws differ; θ_true need not lie in Θ). Nothing where the ceiling shares the reported draw
    (then θ_true outside Θ is the only reason, and the report does not know whether it is)."""
    if not cfg.refine.ceiling.separate_draw:
        return []
    lines = []
    for oracle in [m for m in rivals if base_method(m) == "oracle"]:
        below = [int(s) for s in V.index if bool(rp.lower(V.at[s, oracle], V.at[s, ceiling]))]
        if not below:
            continue
        values = "; ".join(
            f"seed {s}: {rp.format_value(V.at[s, oracle])} against {rp.format_value(V.at[s, ceiling])}" for s in below
        )
        lines.append(
            f"On seed{'s' if len(below) > 1 else ''} {', '.join(map(str, below))} {rp.method_label(oracle)} has a "
            f"lower V than {rp.method_label(ceiling)} on the reported draw ({values}): the ceiling is argmin_Θ V on "
            "a deployment draw of its own (`refine.ceiling.separate_draw`), not on the reported one, and θ_true need "
            "not lie in Θ."
        )
    return lines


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
        f"refine.optimizer, rule {opt.rule} ({_optimizer_text(opt)}), at most {opt.max_iterations} iterations and "
        f"{_getopt(opt, 'max_evaluations', 100_000)} objective evaluations (section 'Optimized to convergence')"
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
        how = (
            "projected gradient on Θ"
            if opt.rule in ("armijo", "lipschitz", "fixed")
            else f"minimized over Θ by refine.optimizer ({opt.rule}; its @lipschitz reading: Algorithm 1's projected "
            "gradient with η = 1/L̂_∇)"
        )
        lines.append(f"- **F-SPC**: Algorithm 1's surrogate from {start}, {how}, θ_emp of eq. (7) held fixed.")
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
            "Same optimizer and Θ."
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
            "the hover linearization of the drag-free plant with the prior's mass, gravity and attitude lag "
            f"(the exact zero-order hold exp(−dt/τ) of the lag; {_prior_text(cfg.system)})"
            if cfg.system_kind.tracks_reference
            else "the plugin's `nominal_theta`"
        )
        lines.append(
            f"- **nominal** (a reference, not a method): the physics prior θ_nominal, {prior}. No identified θ uses "
            "it; every controller's feedforward, reference attitudes and preview conversion, and the data policy, "
            "come from the same prior (only the simulator has the plant's values)."
            if cfg.system_kind.tracks_reference
            else f"- **nominal** (a reference, not a method): the physics prior θ_nominal, {prior}. It uses knowledge "
            "of the physics that the identified methods are not given."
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
            f"lag of the prior, so d_t(θ_nominal) is zero in the attitude rows{_lag_clause(cfg.system)}",
            "",
        ]
    return lines


def _lag_clause(system) -> str:
    """'.' where the prior's lag is the plant's; else what the difference does to the data."""
    if system.prior_is_the_plant:
        return "."
    return (
        f"; the plant's lag is {system.attitude_lag_s:g} s, not the prior's {system.controller_prior.attitude_lag_s:g} "
        "s, so its attitude does not follow the commanded reference exactly, and the data show it."
    )


def _prior_text(system) -> str:
    """'the prior: mass 0.9 kg (the plant's 1.0 kg, −10%), ...': what the controller is told, against the plant."""
    parts = []
    for quantity, prior, plant in system.prior_against_plant():
        if prior == plant:
            parts.append(f"{quantity} {prior:g}, the plant's")
        elif prior == 0:
            parts.append(f"{quantity} assumed 0, the plant's {plant:g}")
        elif plant != 0:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g} ({prior / plant - 1:+.0%})")
        else:
            parts.append(f"{quantity} {prior:g} against the plant's {plant:g}")
    return "the prior: " + "; ".join(parts)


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
    diag = diag[[parse_method(m).lam is None for m in diag.method]] if len(diag) else diag  # not the sweep points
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


class _AgainstTPC:
    """The summary's comparisons of a controller with TPC at its treatment, over the results that count."""

    def __init__(self, cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame):
        self.cfg, self.diag = cfg, diag
        linear = cfg.system_kind.deployment_metric
        metric, self.name = ("deployment_cost", "V") if linear else ("rmse", "RMSE")
        self.table = _counted_pivot(per_seed, diag, metric)
        gap_rows = per_seed[per_seed.metric == "gap_closed"].groupby("method")["value"]
        self.gaps, self.gap_seeds = gap_rows.median(), gap_rows.count()
        self.n = len(self.table)
        self.seeds = list(self.table.index)

    def baseline_of(self, method: str) -> str:
        return controller_name("tpc", self.cfg.disturbance_mode(method))

    def counted(self, method: str) -> int:
        """The seeds where the method and its TPC both have a result that counts."""
        return _ratio_summary(self.table, method, self.baseline_of(method))[2]

    def ratio(self, method: str) -> float:
        """The median ratio to TPC over the seeds that count (+inf where none counts)."""
        ratio, _, k = _ratio_summary(self.table, method, self.baseline_of(method))
        return ratio if k else np.inf

    @staticmethod
    def times(ratio: float) -> str:
        if not np.isfinite(ratio):
            return _times(ratio)
        return f"{ratio:.3f}×" if 0.5 < ratio < 2 else f"{ratio:.3g}×"

    def gap_text(self, method: str) -> str:
        """``, closing 29% of the gap to the reference (n = 10)``, or nothing where no seed has a gap closed."""
        gap, gap_n = self.gaps.get(method, np.nan), int(self.gap_seeds.get(method, 0))
        if np.isfinite(gap) and abs(gap) < 0.005:
            return f", the gap to the reference unchanged (n = {gap_n})"
        if np.isfinite(gap):
            return (
                f", closing {rp.format_gap(gap)} of the gap to the reference (n = {gap_n})"
                if gap >= 0
                else f", widening the gap to the reference instead (to {_size_of(1 - gap)}, n = {gap_n})"
            )
        return f", diverged (n = {gap_n})" if np.isneginf(gap) else ""

    def versus(self, method: str, with_gap: bool = True) -> str:
        """``V 0.95× TPC's (median), lower on 7/10 seeds, closing 29% of the gap …`` (the results that count)."""
        table, name, n = self.table, self.name, self.n
        baseline = self.baseline_of(method)
        if baseline not in table or method not in table:
            return ""
        ratio, lower, k = _ratio_summary(table, method, baseline)
        if not k:
            return f"no result that counts ({_no_count_text(self.diag, method, self.seeds)})"
        over = "" if k == n else f" over its {k} counted seed{'s' if k != 1 else ''}"
        if np.isposinf(ratio):
            diverged = int(np.isposinf(_paired(table, method, baseline)[method]).sum())
            return f"{name} diverged (+∞) on {diverged}/{k} seeds{over}, lower on {_on_seeds(lower, k, n)}"
        return (
            f"{name} {self.times(ratio)} {rp.method_label(baseline)}'s (median{over}), lower on "
            f"{_on_seeds(lower, k, n)}{self.gap_text(method) if with_gap else ''}"
        )


def _summary(cfg: ExperimentConfig, per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """At most 5 lines of findings, each computed from the per-seed numbers the tables below aggregate, with only
    the results that count."""
    against = _AgainstTPC(cfg, per_seed, diag)
    table, name, n, seeds = against.table, against.name, against.n, against.seeds
    linear = cfg.system_kind.deployment_metric
    controllers = [
        m
        for m in cfg.evaluate.methods
        if base_method(m) not in ("nominal", "oracle", "ceiling") and not uses_lipschitz_rule(m) and m in table
    ]
    with_result = [m for m in controllers if table[m].notna().any()]
    refined = [m for m in controllers if base_method(m) != "tpc"]
    lines = [
        f"**In short** ({n} seed{'s' if n != 1 else ''}; medians over seeds, from the tables below, with only the "
        "results that count):",
        "",
    ]
    if with_result:
        lowest = min(with_result, key=lambda m: table[m].median())
        ratio, _, k = _ratio_summary(table, lowest, "tpc") if "tpc" in table else (np.nan, 0, 0)
        k_lowest = int(table[lowest].notna().sum())
        lines.append(
            f"- Lowest {name} of the identified controllers: **{rp.method_label(lowest)}**, median "
            f"{rp.format_value(table[lowest].median())}"
            + ("" if k_lowest == n else f" over its {k_lowest} counted seeds")
            + (
                f", {against.times(ratio)} TPC's."
                if lowest != "tpc"
                else ": no refinement of θ and no disturbance treatment lowers it below least squares."
            )
        )
    if refined:
        ranked = [m for m in refined if against.counted(m)]  # a result that counts
        if ranked:
            best = min(ranked, key=against.ratio)
            lines.append(
                f"- The best refinement of θ, against TPC with the same disturbance treatment: "
                f"**{rp.method_label(best)}**, {against.versus(best)}."
            )
        else:
            why = "; ".join(_not_counted_reasons(diag, refined, seeds))
            lines.append(
                f"- No refinement of θ has a result that counts on any seed ({why}): there is no best refinement "
                "(section What counts)."
            )
    lines += _paper_lines(cfg, against)
    reference = "ceiling" if linear else "nominal+preview"
    if reference in table:
        lines.append(f"- The reference **{rp.method_label(reference)}**: {against.versus(reference, with_gap=False)}.")
    return [*lines[:2], *lines[2:7], ""]  # the heading, a blank line and at most 5 findings


def _paper_lines(cfg: ExperimentConfig, against: _AgainstTPC) -> list[str]:
    """The summary's lines on the paper's surrogate, optimized and under the paper's step rule."""
    table, diag = against.table, against.diag
    paper = next((m for m in ("f-spc+preview", "f-spc") if m in table), None)
    if paper is None:
        return []
    at_rounding = diag.drop_duplicates("seed")["theta_emp_at_rounding_level"]
    stops = diag.loc[diag.method == split_method(paper)[0], "stop_reason"].astype(str)
    unbounded = int((stops == "unbounded").sum())
    below = (
        f" Its surrogate is unbounded below on {unbounded}/{len(stops)} seeds (it fell below −"
        f"{cfg.refine.optimizer_for(split_method(paper)[0]).unbounded_factor:g} × its start value: no minimum in Θ), so the "
        f"θ it stops at, and its {'V' if cfg.system_kind.deployment_metric else 'RMSE'} there, are where a path "
        "happened to cross that threshold."
        if unbounded
        else ""
    )
    lines = [
        f"- The paper's surrogate, **{rp.method_label(paper)}**, optimized to its stopping rule: "
        f"{against.versus(paper)}; θ_emp equals θ_TPC to rounding on {_count(at_rounding)} seeds.{below}"
    ]
    lipschitz = controller_name(split_method(paper)[0] + LIPSCHITZ_SUFFIX, cfg.disturbance_mode(paper))
    if lipschitz in table:
        moved = diag.loc[diag.method == split_method(lipschitz)[0], "theta_relative_change"].median()
        r_paper, r_lip, tol = against.ratio(paper), against.ratio(lipschitz), rp.TIE_TOLERANCE
        disagree = bool(against.counted(paper) and against.counted(lipschitz)) and (
            (r_paper < 1 - tol and r_lip > 1 + tol) or (r_paper > 1 + tol and r_lip < 1 - tol)
        )
        lines.append(
            f"- Under the paper's step rule η = 1/L̂_∇ the same surrogate gives {against.versus(lipschitz)}, with "
            f"θ moved by a median {moved:.2g} (relative)"
            + (
                ": the two readings of one objective disagree, so the difference is the step rule's, not the method's."
                if disagree
                else "."
            )
        )
    return lines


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
    figs["deployment_path.png"] = partial(
        rp.figure_paths, paths, "deployment_cost", "V(θ^(k)) / V(θ^(0))", "Deployment cost V along the refine paths"
    )
    figs["surrogate_path.png"] = partial(
        rp.figure_paths, paths, "loss", "L̃(θ^(k)) / |L̃(θ^(0))|", "The refine objective along the paths"
    )
    figs["bias_decomposition.png"] = partial(
        rp.figure_bias_decomposition, {m: t for m, t in paths.items() if not m.endswith(LIPSCHITZ_SUFFIX)}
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
    methods = list(cfg.evaluate.methods)
    seeds = sorted(per_seed.seed.unique())
    marks = _marks(diag, methods, seeds)
    cells = _table_cells(cfg, per_seed, diag)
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
        "model in Θ the method closes (1: it reached the ceiling; negative: worse than TPC); the median over the "
        "seeds where it is defined, the mean and their number n beside it. It is n/a on a seed where V(TPC) − "
        f"V(ceiling) < {rp.GAP_MIN_SHARE:g} × V(TPC) (no gap, or one too small to divide by), or where the method's "
        "or the ceiling's result does not count.",
        "",
        rp.metrics_table(results, methods, [*METRICS, "gap_closed"], marks=marks, cells=cells),
        *_mark_note(diag, marks, methods, seeds),
        "",
        rp.REFERENCE_NOTE,
        "",
        *_step_rule_section(cfg, results, per_seed, diag),
        *_sweep_section(cfg, results, ["deployment_cost", "V_rel_tpc", "pred_mse"], per_seed, diag),
        *_onpolicy_section(cfg, results, per_seed, traces, figs, diag),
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


def _mean_ratio(piv: pd.DataFrame, a: str, b: str) -> tuple[float, int, int]:
    """(mean of a over mean of b, seeds where a is lower, seeds) over the seeds where both have a value (in a
    counted pivot: where both results count); NaN and 0 seeds where they share none."""
    both = _paired(piv, a, b)
    if not len(both):
        return np.nan, 0, 0
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = float(both[a].mean() / both[b].mean())
    return ratio, int(rp.lower(both[a], both[b]).sum()), len(both)


#: the paper's Table I claims, each (claim, a, relation, b, metric): ``a`` below (or above) ``b`` on that metric
TABLE_I_CLAIMS = (
    ("F-SPC's RMSE is below TPC's", "f-spc+preview", "below", "tpc", "rmse"),
    ("U-SPC's RMSE is below TPC's", "u-spc+preview", "below", "tpc", "rmse"),
    ("U-SPC's RMSE is below F-SPC's", "u-spc+preview", "below", "f-spc+preview", "rmse"),
    ("DiffCtrl's RMSE is below TPC's", "diffctrl", "below", "tpc", "rmse"),
    ("DiffCtrl's RMSE is above F-SPC's", "diffctrl", "above", "f-spc+preview", "rmse"),
    ("CW-Reg's RMSE is above TPC's", "cw-reg", "above", "tpc", "rmse"),
    ("TPC's prediction MSE is below CW-Reg's", "tpc", "below", "cw-reg", "pred_mse"),
    ("TPC's prediction MSE is below DiffCtrl's", "tpc", "below", "diffctrl", "pred_mse"),
    ("TPC's prediction MSE is below F-SPC's", "tpc", "below", "f-spc+preview", "pred_mse"),
)


def table_one_claims(per_seed: pd.DataFrame, diag: pd.DataFrame) -> pd.DataFrame:
    """Each Table I claim on this experiment's seeds where both results count: columns claim, holds (seeds where
    it holds), seeds (where both count), verdict (``holds`` on every one, ``fails`` on every one, ``mixed``, or
    ``no counted result``). Also read by reports/index.md, across experiments."""
    rows = []
    for claim, a, relation, b, metric in TABLE_I_CLAIMS:
        both = _paired(_counted_pivot(per_seed, diag, metric), a, b)
        low, high = (both[a], both[b]) if relation == "below" else (both[b], both[a])
        holds, n = int(rp.lower(low, high).sum()) if len(both) else 0, len(both)
        verdict = "no counted result" if n == 0 else "holds" if holds == n else "fails" if holds == 0 else "mixed"
        rows.append({"claim": claim, "holds": holds, "seeds": n, "verdict": verdict})
    return pd.DataFrame(rows)


def _claims_lines(per_seed: pd.DataFrame, diag: pd.DataFrame) -> list[str]:
    """The Table I claims, one line each: whether it holds here, on how many counted seeds."""
    seeds = per_seed.seed.nunique()
    words = {"holds": "holds", "fails": "does not hold", "mixed": "holds on some seeds only"}
    out = []
    for r in table_one_claims(per_seed, diag).itertuples():
        if r.verdict == "no counted result":
            out.append(f"- {r.claim}: no result that counts on any seed (section What counts).")
            continue
        out.append(f"- {r.claim}: **{words[r.verdict]}** here ({_on_seeds(r.holds, r.seeds, seeds)}).")
    return out


def _beside_the_paper(results: pd.DataFrame) -> list[str]:
    """Table I's RMSE and prediction MSE, ours beside the paper's, and each against its own TPC."""
    paper = rp.PAPER_TABLE_I
    lines = [
        "| method | RMSE (m), ours | RMSE (m), the paper | RMSE / TPC's, ours | RMSE / TPC's, the paper "
        "| Pred MSE, ours | Pred MSE, the paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in rp.TABLE_I_METHODS:
        column = rp.paper_column(m)
        ours, theirs = _mean_of(results, m, "rmse"), paper["rmse"][column][0]
        lines.append(
            f"| {rp.method_label(m)} | {rp.format_value(ours)} | {theirs:g} | {ours / _mean_of(results, 'tpc', 'rmse'):.3g} | "
            f"{theirs / paper['rmse']['tpc'][0]:.3g} | {rp.format_value(_mean_of(results, m, 'pred_mse'))} | "
            f"{paper['pred_mse'][column][0]:g} |"
        )
    return lines


def _tracking_findings(cfg, results, per_seed, diag, thetas) -> list[str]:
    out = []
    seeds = sorted(per_seed.seed.unique())
    rmse = _counted_pivot(per_seed, diag, "rmse")
    cost = _counted_pivot(per_seed, diag, "cl_cost")
    paper = rp.PAPER_TABLE_I
    for method in [m for m in cfg.evaluate.methods if m in rp.TABLE_I_METHODS and m != "tpc"]:
        ratio, lower, n = _mean_ratio(rmse, method, "tpc")
        if not n:
            out.append(
                f"**{rp.method_label(method)}** vs TPC: no result that counts ({_no_count_text(diag, method, seeds)})."
            )
            continue
        ours = ratio - 1
        ours_cost = _mean_ratio(cost, method, "tpc")[0] - 1
        line = (
            f"**{rp.method_label(method)}** vs TPC: RMSE {rp.format_change(ours + 1)}, closed-loop cost "
            f"{rp.format_change(ours_cost + 1)} (lower RMSE on {_on_seeds(lower, n, len(seeds))})"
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
    pred = _counted_pivot(per_seed, diag, "pred_mse")
    means = {m: float(pred[m].mean()) for m in rp.TABLE_I_METHODS if m in pred and pred[m].notna().any()}
    if means:
        best_pred = min(means, key=lambda m: means[m])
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
            f"still falling at the end on {_count(dm.surrogate_still_falling)}; stopped: {_stop_counts(dm)}); "
            f"box-boundary fraction at the end {dm.boundary_fraction_final.mean():.0%}; ‖θ_K − θ_TPC‖/‖θ_TPC‖ = "
            f"{moved.get(method, np.nan):.2e} (seed {seeds[0]}); c(A) is {dm.spread_share_initial.mean():.0%} of the "
            "self-evaluation at θ_TPC."
        )
    eta_l = pd.to_numeric(diag.get("eta_times_path_lipschitz"), errors="coerce")
    if eta_l is not None and np.isfinite(eta_l.max()):
        ratio = float(eta_l.max())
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


def _attribution(cfg, results, per_seed, diag) -> list[str]:
    """Where the RMSE change from TPC comes from, computed from the ablation rows (the results that count)."""
    methods = set(cfg.evaluate.methods)
    seeds = sorted(per_seed.seed.unique())
    out = []
    pivots: dict = {}

    def piv(cond=None) -> pd.DataFrame:
        name = "rmse" if cond is None else f"rmse@{cond}"
        if name not in pivots:
            pivots[name] = _counted_pivot(per_seed, diag, name)
        return pivots[name]

    def ratio(a, b, cond=None) -> float:
        return _mean_ratio(piv(cond), a, b)[0]

    def compare(label, a, b):
        if {a, b} <= methods:
            r, lower, n = _mean_ratio(piv(), a, b)
            text = (
                f"RMSE {rp.format_change(r)} (lower on {_on_seeds(lower, n, len(seeds))})"
                if n
                else f"no result that counts ({_no_count_text(diag, a if rp.is_refined(a) else b, seeds)})"
            )
            out.append(f"**{label}** ({rp.method_label(a)} against {rp.method_label(b)}): {text}.")

    compare("The wind preview alone, same θ_TPC", "tpc+preview", "tpc")
    compare("All 8 rows of W̄ instead of the wind rows", "tpc+preview-full", "tpc+preview")
    compare("The observer instead of no disturbance model", "tpc+dob", "tpc")
    for spc in ("f-spc", "u-spc"):
        with_preview = f"{spc}+preview"
        compare(f"Refining θ by {rp.method_label(spc)}, given the preview", with_preview, "tpc+preview")
        compare(f"Refining θ by {rp.method_label(spc)}, without a disturbance model", spc, "tpc")
        if {with_preview, "tpc", "tpc+preview"} <= methods:
            three = piv()[[with_preview, "tpc", "tpc+preview"]].dropna()
            tpc_mean = float(three["tpc"].mean()) if len(three) else np.nan
            gain = tpc_mean - float(three[with_preview].mean()) if len(three) else np.nan
            if (
                np.isfinite(gain) and gain > 0
            ):  # a share of a decrease; where refining made it worse the lines above say so
                out.append(
                    f"Of {rp.method_label(with_preview)}'s RMSE change against TPC "
                    f"({rp.format_change(1 - gain / tpc_mean)}, {len(three)} seeds that count), the preview accounts "
                    f"for {(tpc_mean - float(three['tpc+preview'].mean())) / gain:.0%}."
                )
    for treatment in ("", "+preview", "+dob"):
        compare(
            f"The physics prior instead of least squares{', with ' + treatment if treatment else ''}",
            "nominal" + treatment,
            "tpc" + treatment,
        )
    random = next((c.name for c in cfg.evaluate.conditions if c.random_phase), None)
    spc = "f-spc+preview"
    if random and spc in methods and _mean_ratio(piv(), spc, "tpc")[2] and _mean_ratio(piv(random), spc, "tpc")[2]:
        nominal_gain = 1 - ratio(spc, "tpc")
        random_gain = 1 - ratio(spc, "tpc", random)
        line = (
            f"**With randomized gust phases** the time-aligned preview no longer matches the wind: "
            f"{rp.method_label(spc)}'s RMSE change against TPC goes from {rp.format_change(1 - nominal_gain)} (nominal) "
            f"to {rp.format_change(1 - random_gain)}"
        )
        if np.isfinite(nominal_gain) and nominal_gain > 0 and np.isfinite(random_gain):
            line += f", so {max(random_gain, 0) / nominal_gain:.0%} of it survives"
        for dob in ("tpc+dob", "nominal+dob"):
            if dob in methods:
                line += (
                    f". {rp.method_label(dob)} (no memorized wind) changes RMSE against TPC by "
                    f"{rp.format_change(ratio(dob, 'tpc'))} nominally and "
                    f"{rp.format_change(ratio(dob, 'tpc', random))} with random phases"
                )
        out.append(line + ".")
    for cond in [c.name for c in cfg.evaluate.conditions][1:]:
        if cond == random:
            continue
        table = piv(cond)
        means = {m: float(table[m].mean()) for m in cfg.evaluate.methods if m in table and table[m].notna().any()}
        if not means or "tpc" not in means:
            continue
        best = min(means, key=lambda m: means[m])
        out.append(
            f"Wind condition **{cond}**: lowest RMSE {rp.method_label(best)} ({rp.format_value(means[best])} m); "
            f"TPC {rp.format_value(means['tpc'])} m."
        )
    return out


def _reference_lines(cfg, results, per_seed, diag) -> list[str]:
    """Each disturbance treatment's best identified controller against the physics prior with the same treatment
    (the results that count)."""
    seeds = sorted(per_seed.seed.unique())
    rmse = _counted_pivot(per_seed, diag, "rmse")
    facts = _gap_facts(cfg, per_seed, diag)
    out = []
    for treatment in ("none", "preview", "dob"):
        ref = controller_name("nominal", treatment)
        if ref not in rmse:
            continue
        rivals = [
            m
            for m in cfg.evaluate.methods
            if base_method(m) not in ("nominal", "oracle")
            and cfg.disturbance_mode(m) == treatment
            and m in rmse
            and rmse[m].notna().any()
        ]
        if not rivals:
            continue
        best = min(rivals, key=lambda m: float(rmse[m].mean()))
        both = _paired(rmse, best, ref)
        ref_rmse, best_rmse = float(both[ref].mean()), float(both[best].mean())
        lower = int(rp.lower(both[best], both[ref]).sum())
        tpc_s = controller_name("tpc", treatment)
        rows = facts[facts.method == best]
        closed = ""
        if len(rows):
            values = rows.value.dropna()
            if len(values):
                closed = (
                    f"; it closes {rp.format_gap(float(values.median()))} of the gap from {rp.method_label(tpc_s)} "
                    f"to it (median, n = {len(values)})"
                )
            else:
                why = ", ".join(f"{reason} {count}/{len(rows)}" for reason, count in Counter(rows.why).items())
                closed = f"; the gap from {rp.method_label(tpc_s)} to it is n/a ({why})"
        verdict = "beats" if bool(rp.lower(best_rmse, ref_rmse)) else "does not beat"
        out.append(
            f"**{rp.method_label(ref)}** (RMSE {rp.format_value(ref_rmse)} m): the best identified controller with the "
            f"same treatment, {rp.method_label(best)} ({rp.format_value(best_rmse)} m, lower on "
            f"{_on_seeds(lower, len(both), len(seeds))}), {verdict} it{closed}."
        )
    return out


def _identification_lines(cfg, task, diag, thetas, residual_rows) -> list[str]:
    """Θ against θ_nominal and θ_TPC, and the size of W̄'s rows (the non-wind rows should be about zero)."""
    state_names, wind_rows = task.state_names, task.disturbance_rows

    out = []
    d0 = diag.drop_duplicates("seed") if "seed" in diag else pd.DataFrame({"seed": []})  # no refine method: no rows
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
            f"θ_TPC against the physics prior ({f'seed {int(d0.seed.min())}' if len(d0) else 'the first seed'}): "
            "the attitude lags and gains "
            f"{attitude} against "
            f"{nominal[12]:.5f} and {nominal[14]:.5f}; the largest relative difference is {task.model.names[k]} "
            f"({rel[k]:.1%}), where the wind, the drag and the tilt nonlinearity the hover model leaves out enter "
            "least squares"
            + (
                "."
                if cfg.system.prior_is_the_plant
                else ", and where the prior's own mass and lag are not the plant's."
            )
        )
    return out


def _onpolicy_section(cfg, results, per_seed, traces, figs, diag) -> list[str]:
    """Issue 5's comparison at equal flight budgets: R-SPC and U-SPC (on-policy) against iter-LS (the results that
    count)."""
    methods = [m for m in ONPOLICY_METHODS if m in cfg.evaluate.methods]
    if "iter-ls" not in methods or len(methods) < 2:
        return []
    linear = cfg.system_kind.deployment_metric
    metric = "deployment_cost" if linear else "rmse"
    name = "V" if linear else "RMSE"
    seeds = sorted(per_seed.seed.unique())
    full = _pivot(per_seed, metric)
    piv = _counted_pivot(per_seed, diag, metric)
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
        f"(its @lipschitz reading takes {getattr(cfg.refine, 'lipschitz_iterations', cfg.refine.optimizer.max_iterations)} "
        "steps of η = 1/L̂_∇ in all instead, updating its data every 1/updates of them). R-SPC minimizes the "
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
        ratio, wins, n = _mean_ratio(piv, m, "iter-ls")
        if not n:
            lines.append(
                f"- **{rp.method_label(m)}** against iter-LS: no result that counts ({_no_count_text(diag, m, seeds)})."
            )
            continue
        diff = ratio - 1
        # a verdict needs the mean and the per-seed majority to agree
        if diff < -rp.TIE_TOLERANCE and wins > n / 2:
            verdict = "beats"
        elif diff >= -rp.TIE_TOLERANCE and wins < n / 2:
            verdict = "does not beat"
        else:
            verdict = "is mixed against"
        with_tpc = _paired(piv, m, "tpc")
        ls_tpc = _paired(piv, "iter-ls", "tpc")
        lines.append(
            f"- **{rp.method_label(m)} {verdict} iter-LS**: {name} {rp.format_change(ratio)} on average (lower "
            f"on {_on_seeds(wins, n, len(seeds))}), with {_mean_of(results, m, 'n_plant_flights'):.3g} plant flights "
            f"on average against iter-LS's {budget}; against TPC: "
            f"{rp.format_change(float((with_tpc[m] / with_tpc['tpc']).mean()))} and iter-LS "
            f"{rp.format_change(float((ls_tpc['iter-ls'] / ls_tpc['tpc']).mean()))} (means over the seeds that count "
            "of the per-seed ratios, as in the tables)."
        )
    moved = per_seed[(per_seed.metric == metric) & per_seed.method.isin(["tpc", "r-spc"])]
    if "r-spc" in methods and len(moved) and {"r-spc", "tpc"} <= set(full.columns):
        same = np.allclose(full["r-spc"], full["tpc"], rtol=1e-3)
        if same:
            lines.append(
                f"- R-SPC's {name} equals TPC's to 0.1% on every seed: its θ barely moves, so any difference from "
                "iter-LS is iter-LS's own change from TPC."
            )
    if linear and any(traces.get(m) for m in methods):
        figs["deployment_vs_flights.png"] = partial(
            rp.figure_deployment_vs_flights, {m: traces[m] for m in methods if traces.get(m)}
        )
        lines += ["", "![V against plant flights](figures/deployment_vs_flights.png)"]
    return [*lines, ""]


def _conditions_section(cfg, results, per_seed, diag) -> list[str]:
    conds = [c.name for c in cfg.evaluate.conditions]
    if len(conds) < 2:
        return []
    described = ", ".join(
        f"{c.name} (wind × {c.wind_scale:g}{', random gust phases' if c.random_phase else ''})"
        for c in cfg.evaluate.conditions
    )
    methods = [m for m in cfg.evaluate.methods if not cfg.nominal_condition_only(m)]
    seeds = sorted(per_seed.seed.unique())
    marks = _marks(diag, methods, seeds)
    return [
        "## Generalization: RMSE (m) under other winds",
        "",
        f"Evaluation conditions, training data unchanged: {described}.",
        "",
        rp.condition_table(results, methods, conds, marks=marks, cells=_table_cells(cfg, per_seed, diag)),
        *_mark_note(diag, marks, methods, seeds),
        "",
    ]


def _sweep_section(cfg, results, metrics, per_seed, diag) -> list[str]:
    """One appendix table per method with a sweep (CW-Reg's λ, PC-DiffCtrl's ε), the config's value among them;
    a point whose result does not count on some seed is marked ‡."""
    out = []
    labels = rp.METRIC_LABELS if cfg.system_kind.deployment_metric else rp.TABLE_I_METRICS
    seeds = sorted(per_seed.seed.unique())
    overrides = _table_cells(cfg, per_seed, diag)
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
        marks = _marks(diag, [name for _, name in rows], seeds)
        for point, name in rows:
            cells = []
            for metric in metrics:
                r = results[(results.method == name) & (results.metric == metric)]
                cells.append(
                    overrides.get((name, metric))
                    or (
                        rp.format_mean_std(float(r["mean"].iloc[0]), float(r["std"].iloc[0]), int(r["n_seeds"].iloc[0]))
                        if len(r)
                        else "n/a"
                    )
                )
            out.append(f"| {point:g}{marks.get(name, '')} | " + " | ".join(cells) + " |")
        out += _mark_note(diag, marks, [name for _, name in rows], seeds)
        out.append("")
    return out


def _tracking_sections(cfg, results, per_seed, diag, traces, rollouts, thetas, residual_rows, figs) -> list[str]:
    task = build_task(cfg)
    methods = list(cfg.evaluate.methods)
    figs["trajectories.png"] = partial(rp.figure_trajectories, {m: runs[0] for m, runs in rollouts.items()})
    figs["position_error.png"] = partial(rp.figure_position_error, rollouts, cfg.system.dt_s)
    figs["surrogate_path.png"] = partial(
        rp.figure_paths,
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
        *[f"- {line}" for line in _identification_lines(cfg, task, diag, thetas, residual_rows)],
        "",
        *_conditions_section(cfg, results, per_seed, diag),
        *_onpolicy_section(cfg, results, per_seed, {}, figs, diag),
        *_candidates_section(cfg, per_seed, diag),
        *_sweep_section(cfg, results, ["rmse", "cl_cost", "pred_mse"], per_seed, diag),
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
    seeds = sorted(per_seed.seed.unique())
    marks = _marks(diag, [*rp.TABLE_I_METHODS, *references, *ablations], seeds)
    cells = _table_cells(cfg, per_seed, diag)
    return [
        "## Table I: ours",
        "",
        "The paper's F-SPC and U-SPC inject the wind preview into the prediction model and the feedforward tilt "
        "reference, so their columns here are F-SPC+preview and U-SPC+preview; TPC, CW-Reg and DiffCtrl plan with no "
        "disturbance model, as in the paper.",
        "",
        rp.table_one(results, rp.TABLE_I_METHODS, marks=marks, cells=cells),
        *_mark_note(diag, marks, rp.TABLE_I_METHODS, seeds),
        "",
        "## References: the physics prior",
        "",
        (
            "θ_nominal uses the plant's physics (mass, gravity, attitude lag: the prior is the plant's), which no "
            "identified θ uses; a method is judged by how much of the gap to it, at the same disturbance treatment, "
            "it closes."
            if cfg.system.prior_is_the_plant
            else f"θ_nominal is the prior's hover model ({_prior_text(cfg.system)}), which no identified θ uses; a "
            "method is judged by how much of the gap to it, at the same disturbance treatment, it closes."
        ),
        "",
        rp.table_one(results, references, marks=marks, cells=cells) if references else "none configured",
        "",
        *[f"- {line}" for line in _reference_lines(cfg, results, per_seed, diag)],
        "",
        "## Ablations (same metrics)",
        "",
        rp.table_one(results, ablations, marks=marks, cells=cells) if ablations else "none configured",
        *_mark_note(diag, marks, ablations, seeds),
        "",
        rp.REFERENCE_NOTE,
        "",
        *_step_rule_section(cfg, results, per_seed, diag),
        "## Where the change from TPC comes from",
        "",
        *[f"- {line}" for line in _attribution(cfg, results, per_seed, diag)],
        "",
    ]


def build_report(
    cfg: ExperimentConfig,
    config_path,
    seeds: list[int],
    overrides: tuple[str, ...],
    collected: tuple,
    figures: bool = True,
) -> tuple[str, dict, pd.DataFrame, pd.DataFrame]:
    """(results.md's text, {figure file name: its builder}, the per-seed rows with the gap closed, results.csv's
    rows) from the collected runs (:func:`spc_cli.stages.report.collect`).

    A builder is a function of no arguments that draws its figure (drawing is most of a report's time). With
    ``figures=False`` there are none, and the text has no figure section or image links, but one line saying so.
    """
    per_seed, diag, traces, rollouts, thetas, residual_rows = collected
    per_seed = pd.concat([per_seed, _gap_closed_rows(cfg, per_seed, diag)], ignore_index=True)
    results = rp.aggregate(per_seed)
    figs: dict = {}
    # Theorem 5's check per method at its converged rule (iter-LS has no surrogate path)
    gradient_paths = {m: t for m, t in traces.items() if _has_path(m) and not m.endswith(LIPSCHITZ_SUFFIX)}
    if gradient_paths:  # a run of least-squares methods only has no step-rule path to draw
        figs["surrogate_and_bound.png"] = partial(rp.figure_surrogate_and_bound, gradient_paths)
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
        *_opening_table_one(cfg, results, per_seed, diag),
        *_what_counts_section(cfg, per_seed, diag),
        *_methods_section(cfg),
    ]
    if cfg.system_kind.deployment_metric:
        body = _linear_sections(cfg, results, per_seed, diag, traces, figs)
    else:
        body = _tracking_sections(cfg, results, per_seed, diag, traces, rollouts, thetas, residual_rows, figs)
    if not figures:
        return "\n".join(_without_figures(header + body)), {}, per_seed, results
    return "\n".join(header + body), figs, per_seed, results


def _opening_table_one(cfg, results, per_seed, diag) -> list[str]:
    """A tracking report with Table I's methods opens with its Table I beside the paper's, and the paper's claims."""
    if cfg.system_kind.deployment_metric or not all(m in cfg.evaluate.methods for m in rp.TABLE_I_METHODS):
        return []
    return [
        "## Table I beside the paper's",
        "",
        "Means over seeds, every seed (the marks and the counted seeds: section Table I: ours). The paper's F-SPC and "
        "U-SPC columns are ours with the wind preview, as the paper describes them. Absolute scales differ where the "
        "tasks differ; the ratios to each table's own TPC compare.",
        "",
        *_beside_the_paper(results),
        "",
        "The paper's claims from Table I, on the seeds where both results count:",
        "",
        *_claims_lines(per_seed, diag),
        "",
    ]


def _without_figures(lines: list[str]) -> list[str]:
    """The report's lines without its figure section and image links, and one line that says they were left out."""
    kept: list[str] = []
    for line in lines:
        if line == "## Figures" or line.startswith("!["):
            continue
        if line == "" and kept and kept[-1] == "":
            continue
        kept.append(line)
    while kept and kept[-1] == "":
        kept.pop()
    return [*kept, "", "Figures: not drawn in this run (`--no-figures`).", ""]


def refine_names(cfg: ExperimentConfig) -> list[str]:
    """The refine artifacts a report reads: every method and its @lipschitz reading (not the λ sweep)."""
    return [m for m in cfg.refine.all_methods if m not in cfg.sweep_points]


def evaluated(cfg: ExperimentConfig) -> list[str]:
    """The config's evaluated methods plus the CW-Reg λ sweep points."""
    return cfg.evaluated_methods
