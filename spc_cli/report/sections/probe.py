"""What the rounding probe found, in words: the refine stage's rerun (methods/step_rule.py) and the evaluate stage's
second evaluation (stages/evaluate.py). Pure: the diagnostics in, text out."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ...optim import (
    PROBE_MARGIN,
    REPRODUCIBLE_RELATIVE,
    ROUNDING_CHAOTIC_ABOVE,
    ROUNDING_PROBE_SIZE,
    ROUNDING_PROBE_TRIGGER,
)
from ..formatting import seed_list
from ..labels import method_label
from .common import VISIBLE_CHANGE, has_path, is_set

__all__ = [
    "REPRODUCIBLE_RELATIVE",
    "ROUNDING_CHAOTIC_ABOVE",
    "PROBE_MARGIN",
    "ROUNDING_PROBE_SIZE",
    "probe_path",
    "rounding_probe_lines",
]


def probe_path(diag: pd.DataFrame) -> str:
    """How the rounding probe's reruns rounded differently (``rounding_probe_path``), as a clause; '' where the
    diagnostics do not say (a run from before the probe ran under another BLAS kernel)."""
    named = diag.get("rounding_probe_path", pd.Series(dtype=object)).dropna() if len(diag) else pd.Series()
    paths = sorted({str(p) for p in named if str(p)})
    return f" under {'; '.join(paths)}" if paths else ""


def rounding_probe_lines(diag: pd.DataFrame) -> list[str]:
    """What the refine stage's rounding probe found: one line per method whose step exceeded the stability limit
    on its path or whose result moved beyond rounding, one line for the other probed runs."""
    # a run without a constant-step rule has no η·L_path anywhere (the column is all None)
    diag = diag.assign(eta_times_path_lipschitz=pd.to_numeric(diag.get("eta_times_path_lipschitz"), errors="coerce"))
    stepped = diag[[has_path(m) for m in diag.method]] if len(diag) else diag
    if "rounding_probe_parameter_change" not in diag:
        if not len(stepped):
            return []
        return [
            "**Rounding probe off** (`refine.rounding_probe: false`): whether the per-seed numbers of the methods "
            "with a step rule reproduce beyond rounding was not checked in this run (none is marked rounding-chaotic)."
        ]
    out = []
    path = probe_path(diag)
    quiet_runs, quiet_methods, largest = 0, [], (0.0, "", 0)
    for method, dm in diag.groupby("method", sort=False):
        dtheta = pd.to_numeric(dm.rounding_probe_parameter_change, errors="coerce")
        probed = dm[dtheta.notna().to_numpy()]
        if probed.empty:
            continue
        text = _probed_method_text(str(method), dm, probed, path)
        if text is None:
            changes = _changes(probed)
            seeds = probed.seed.astype(int).tolist()
            quiet_runs += len(probed)
            quiet_methods.append(method)
            k = int(np.argmax(changes.to_numpy()))
            if changes.iloc[k] >= largest[0]:
                largest = (float(changes.iloc[k]), method, seeds[k])
            continue
        out.append(text)
    out.extend(_evaluation_probe_lines(diag, path))
    if quiet_runs:
        out.append(
            f"**Rounding probe**: {'the other' if out else 'the'} {quiet_runs} runs with a step rule "
            f"({', '.join(method_label(m) for m in quiet_methods)}) were rerun{path} from a start perturbed by "
            f"{ROUNDING_PROBE_SIZE:g} (relative); none moved by more than {ROUNDING_CHAOTIC_ABOVE:g} (the largest "
            f"change, {largest[0]:.1e}, {method_label(largest[1])} on seed {largest[2]}): their per-seed numbers "
            "reproduce beyond rounding."
        )
    return out


def _evaluation_probe_lines(diag: pd.DataFrame, path: str) -> list[str]:
    """What the evaluate stage's probe found: the largest change of a number of the tables over the refine runs
    and over the given models, and the runs it marked rounding-chaotic ([] where it did not run)."""
    if "evaluation_probe_change" not in diag:
        return []
    change = pd.to_numeric(diag.evaluation_probe_change, errors="coerce")
    runs = diag[change.notna().to_numpy()]
    if runs.empty:
        return []
    change = change[change.notna()]
    k = int(np.argmax(change.to_numpy()))
    worst = runs.iloc[k]
    text = (
        f"**Evaluation probe**: every controller was evaluated again{path} at its refine run's rerun θ (a closed "
        "form and a given model at its own θ), each number of the tables compared. Over the "
        f"{len(runs)} refine runs the largest change was {change.iloc[k]:.1e} ({worst.evaluation_probe_metric}, "
        f"seed {int(worst.seed)})"
    )
    given = pd.to_numeric(diag.get("given_probe_change", pd.Series(dtype=float)), errors="coerce").dropna()
    if len(given):
        text += f"; over the given models {given.max():.1e}"
    marked = runs[(change > ROUNDING_CHAOTIC_ABOVE).to_numpy()]
    if marked.empty:
        return [text + f": none beyond {ROUNDING_CHAOTIC_ABOVE:g}, so every number reproduces beyond rounding."]
    by_method = {m: g.seed.astype(int).tolist() for m, g in marked.groupby("method", sort=False)}
    listed = "; ".join(f"{method_label(m)} on {seed_list(s)}" for m, s in by_method.items())
    text += (
        f". {len(marked)} run{'s' if len(marked) > 1 else ''} moved a number beyond {ROUNDING_CHAOTIC_ABOVE:g} and "
        f"{'are' if len(marked) > 1 else 'is'} marked rounding-chaotic ({listed}); their numbers are shown and kept "
        "out of the verdicts. " + _evaluation_cause_text(marked)
    )
    given_names = sorted(
        {n for v in diag.get("given_rounding_chaotic", []) for n in str(v or "").split(", ") if n and n != "nan"}
    )
    if given_names:
        text += (
            f" The given models' {', '.join(method_label(n) for n in given_names)} moved beyond it too: on those "
            "seeds their numbers do not count."
        )
    return [text]


def _evaluation_cause_text(marked: pd.DataFrame) -> str:
    """Why the marked runs' numbers moved, split by whether the refine probe's rerun reproduced θ itself (then a
    closed loop amplified θ's last digits, or its own rounding) or not (the rerun's θ moved)."""
    dtheta = pd.to_numeric(marked.get("rounding_probe_parameter_change", pd.Series(dtype=float)), errors="coerce")
    kept = int((dtheta <= ROUNDING_CHAOTIC_ABOVE).sum())
    moved = int((dtheta > ROUNDING_CHAOTIC_ABOVE).sum())
    parts = []
    if kept:
        parts.append(
            f"On {kept} of them the rerun reproduced θ to {ROUNDING_CHAOTIC_ABOVE:g}: there a closed loop amplified "
            "a change of θ in its last digits, or its own rounding, beyond what θ and V show"
        )
    if moved:
        parts.append(f"on {moved} the rerun's θ itself moved by more than {ROUNDING_CHAOTIC_ABOVE:g}")
    if own := int(dtheta.isna().sum()):
        parts.append(f"on {own} (evaluated at their own θ: no rerun) the evaluation's own rounding")
    if not parts:
        return ""
    text = "; ".join(parts)
    return text[0].upper() + text[1:] + "."


def _changes(probed: pd.DataFrame) -> pd.Series:
    """Per probed run, the larger of the relative changes of θ and V."""
    dtheta = pd.to_numeric(probed.rounding_probe_parameter_change, errors="coerce")
    dV = pd.to_numeric(probed.get("rounding_probe_deployment_change", pd.Series(dtype=float)), errors="coerce")
    return pd.concat([dtheta, dV.dropna()], axis=1).max(axis=1)


def _probed_method_text(method: str, dm: pd.DataFrame, probed: pd.DataFrame, path: str) -> str | None:
    """The probe's line of one method; None where nothing moved visibly, nothing is chaotic and the step stayed
    within the stability limit (the method joins the summary line of the quiet ones)."""
    dtheta = pd.to_numeric(probed.rounding_probe_parameter_change, errors="coerce")
    dV = pd.to_numeric(probed.get("rounding_probe_deployment_change", pd.Series(dtype=float)), errors="coerce")
    dV = dV.dropna()
    changes = _changes(probed)
    seeds = probed.seed.astype(int).tolist()
    visible_seeds = [s for s, c in zip(seeds, changes, strict=True) if c > VISIBLE_CHANGE]
    chaotic_flags = probed.get("rounding_chaotic", pd.Series([None] * len(probed)))
    chaotic_seeds = [s for s, f in zip(seeds, chaotic_flags, strict=True) if is_set(f)]
    eta_l = probed.eta_times_path_lipschitz
    unstable = bool((eta_l > ROUNDING_PROBE_TRIGGER).any())
    if not (unstable or visible_seeds or chaotic_seeds):
        return None
    text = (
        f"**{method_label(method)} rounding probe**: on {len(probed)}/{len(dm)} seeds the method was rerun{path} "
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
            f"On {seed_list(chaotic_seeds)} the result moved by more than {ROUNDING_CHAOTIC_ABOVE:g} (relative): "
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
    return text.rstrip()


def _chaos_kind_text(probed: pd.DataFrame, chaotic_seeds: list[int]) -> str:
    """What kind of chaos the probe found on these seeds: a finding of no minimum that reproduced, an objective
    that is flat between the two results (it does not determine θ), or two results at different objectives."""
    at = probed.set_index(probed.seed.astype(int))
    no_minimum = (
        [s for s in chaotic_seeds if is_set(at.at[s, "no_minimum_reproduced"])] if "no_minimum_reproduced" in at else []
    )
    out = ""
    if no_minimum:
        counted = all("result_counts" in at and is_set(at.at[s, "result_counts"]) for s in no_minimum)
        out += f"On {seed_list(no_minimum)} the rerun found no minimum in Θ either" + (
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
            f"On {seed_list(flat)} the objective at the two results agrees to {df[flat].max():.1e} (relative) while θ "
            f"moved by up to {dtheta[flat].max():.1e}: the objective hardly tells them apart, as in a flat valley or an "
            "ill-conditioned minimum, so its stopping tests do not fix θ to the reproducibility tolerance there. "
        )
    if apart:
        out += (
            f"On {seed_list(apart)} the two results' objectives differ by up to {df[apart].max():.1e} (relative): "
            "the two paths ended at different points, not in one flat valley. "
        )
    return out
