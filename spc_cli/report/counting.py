"""One rule for what counts, and one tie tolerance for every "lower than". Pure: frames in, frames out.

A refine run's result **counts** when its run ended by a test that counts (``result_counts``: converged,
stationary, unbounded, diverged, a closed form, or chosen by its own held-out rule over inner solves that
count); an unbounded run whose θ the rounding probe found rounding-chaotic counts only when the probe's rerun
found no minimum either (``no_minimum_reproduced``): that finding is then its result. TPC, the physics prior and
the oracle are not refined: they count by construction. :func:`counts` is the rule.

Its **numbers** (θ, V, RMSE) enter the win counts, gaps closed and verdicts only when, besides, the rounding
probe did not find them rounding-chaotic (``rounding_chaotic``; :func:`numbers_count`): neither the refine stage's
rerun (V, else θ) nor the evaluate stage's second evaluation of each of its model's controllers at that rerun's θ
(every number a report shows; folded in by :func:`with_evaluation_probe`). A given model (TPC, the prior, the
oracle) counts by construction unless that second evaluation moved one of its numbers. Every mask here is of the
numbers.

A value is **lower** than another only when it is below it by more than :data:`TIE_TOLERANCE` of the other's
magnitude (:func:`lower`); a diverged evaluation (+inf) is a valid worst value: never lower, and lower is any
finite value against it.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Mapping

import numpy as np
import pandas as pd

from ..methods import METHODS, base_method, split_method
from ..optim import ROUNDING_CHAOTIC_ABOVE

__all__ = [
    "TIE_TOLERANCE",
    "counts",
    "numbers_count",
    "with_evaluation_probe",
    "given_counted_seeds",
    "counted",
    "counted_mask",
    "counted_values",
    "lower",
    "lower_count",
    "not_counted_reason",
    "stop_summary",
    "is_refined",
]

#: the one tie tolerance of every "lower than": below the other by more than this share of its magnitude
TIE_TOLERANCE = 1e-6

#: why a result that counts has numbers that do not
NUMBERS_CHAOTIC = "its numbers rounding-chaotic (the result counts)"
#: the same, where the evaluate stage's probe moved them (the number that moved most is in diagnostics.csv's
#: ``evaluation_probe_metric``); a reason is one phrase, without "; " (reasons are joined and split on it)
NUMBERS_CHAOTIC_IN_EVALUATION = "its numbers rounding-chaotic in its evaluation (the result counts)"

#: a single run's stop reasons that do not count, in words (the refine stage decides; this only names them)
_NOT_COUNTED_STOPS = {
    "iteration-limit": "stopped at its iteration limit",
    "evaluation-limit": "stopped at its evaluation limit",
    "stalled": "stalled (the projected gradient had not fallen)",
    "no-decrease": "no lower point found (the projected gradient had not fallen)",
}
_ROUNDS = re.compile(r"^(\d+) rounds: ([^;]*)(.*)$")
_ROUND_ITEM = re.compile(r"(\S+) ×(\d+)")


def _flag(value) -> bool | None:
    """A diagnostics flag as True, False or None (missing: None, NaN, or a column that was never written)."""
    if value is None:
        return None
    if isinstance(value, str):
        return {"true": True, "false": False}.get(value.strip().lower())
    if isinstance(value, float | np.floating) and np.isnan(value):
        return None
    return bool(value)


def with_evaluation_probe(diag: pd.DataFrame, probes: pd.DataFrame) -> pd.DataFrame:
    """The diagnostics with the evaluate stage's rounding probe folded in.

    ``probes`` has one row per (seed, controller): ``change``, the largest relative change of a number of its
    metrics.json when evaluated again under the probe, and ``metric``, which. Per refine run (a row of ``diag``):
    ``evaluation_probe_change`` and ``evaluation_probe_metric`` (``controller: metric``) of the largest change over
    its model's controllers, ``evaluation_rounding_chaotic`` where that exceeds :data:`ROUNDING_CHAOTIC_ABOVE`, and
    ``rounding_chaotic`` set there too; on every row of a seed, ``given_rounding_chaotic``, the given models'
    controllers whose numbers moved beyond it there (comma-separated, '' for none) and ``given_probe_change``, the
    largest change of a given model's number there. Without probes (a run without
    the evaluation probe), ``diag`` unchanged.
    """
    if not len(diag) or probes is None or not len(probes):
        return diag
    out = diag.copy()
    probes = probes.assign(model=[split_method(c)[0] for c in probes.controller])
    refined = probes[[is_refined(c) for c in probes.controller]]
    given = probes[[not is_refined(c) for c in probes.controller]]
    worst = refined.sort_values("change", ascending=False, kind="stable").drop_duplicates(["seed", "model"])
    by_run = {(int(r.seed), r.model): r for r in worst.itertuples()}
    change, metric = [], []
    for seed, model in zip(out.seed, out.method, strict=True):
        r = by_run.get((int(seed), str(model)))
        change.append(np.nan if r is None else float(r.change))
        metric.append(None if r is None else f"{r.controller}: {r.metric}")
    out["evaluation_probe_change"], out["evaluation_probe_metric"] = change, metric
    moved = pd.Series(change, index=out.index) > ROUNDING_CHAOTIC_ABOVE
    out["evaluation_rounding_chaotic"] = moved.where(pd.Series(change, index=out.index).notna())
    refine_flag = [_flag(v) is True for v in out.get("rounding_chaotic", pd.Series([None] * len(out)))]
    out["rounding_chaotic"] = [a or bool(b) for a, b in zip(refine_flag, moved, strict=True)]
    chaotic_given = given[given.change > ROUNDING_CHAOTIC_ABOVE]
    names = {int(s): ", ".join(sorted(g.controller)) for s, g in chaotic_given.groupby("seed")}
    out["given_rounding_chaotic"] = [names.get(int(s), "") for s in out.seed]
    largest = given.groupby("seed").change.max() if len(given) else pd.Series(dtype=float)
    out["given_probe_change"] = [float(largest.get(int(s), np.nan)) for s in out.seed]
    return out


def _given_chaotic(diag: pd.DataFrame | None) -> dict[int, set[str]]:
    """{seed: the given models' controllers whose numbers the evaluation probe moved beyond rounding}."""
    if diag is None or not len(diag) or "given_rounding_chaotic" not in diag:
        return {}
    out: dict[int, set[str]] = {}
    for seed, names in zip(diag.seed, diag.given_rounding_chaotic, strict=True):
        out.setdefault(int(seed), set()).update(n for n in str(names or "").split(", ") if n and n != "nan")
    return out


def given_counted_seeds(diag: pd.DataFrame, model: str, seeds: Iterable[int]) -> int:
    """On how many of ``seeds`` a given model's numbers count: none of its controllers' evaluations moved beyond
    rounding under the probe."""
    chaotic = _given_chaotic(diag)
    return sum(not any(split_method(c)[0] == model for c in chaotic.get(int(s), ())) for s in seeds)


def counts(row: Mapping | None) -> bool:
    """Whether one refine run's result counts: ``result_counts``, except an unbounded run that is
    ``rounding_chaotic`` while its rerun found a minimum (not ``no_minimum_reproduced``).

    ``row`` is a row of the report's diagnostics frame (a refine manifest's diagnostics); no row, or a row that
    does not say ``result_counts``, does not count. A missing ``rounding_chaotic`` (no probe) is not chaotic.
    """
    if row is None or _flag(row.get("result_counts")) is not True:
        return False
    chaotic = _flag(row.get("rounding_chaotic")) is True
    return not (chaotic and _ends_without_minimum(row) and _flag(row.get("no_minimum_reproduced")) is not True)


def numbers_count(row: Mapping | None) -> bool:
    """Whether one refine run's numbers (θ, V, RMSE) count: its result counts and is not ``rounding_chaotic``."""
    return counts(row) and _flag(row.get("rounding_chaotic") if row is not None else None) is not True


def _ends_without_minimum(row: Mapping) -> bool:
    """Whether a run's stop says its objective has no minimum in Θ: ``unbounded``, or rounds that all ended
    unbounded (an on-policy method's flights possibly diverging after them)."""
    reason = str(row.get("stop_reason", ""))
    if reason == "unbounded":
        return True
    found = _ROUNDS.match(reason)
    if not found:
        return False
    inner = {name for name, _ in _ROUND_ITEM.findall(found.group(2))}
    return inner == {"unbounded"}


def is_refined(controller: str) -> bool:
    """Whether a controller's model is produced by refine (TPC, the prior and the oracle are not)."""
    return METHODS[base_method(controller)].refined


def _rows(diag: pd.DataFrame) -> dict[tuple[int, str], Mapping]:
    """{(seed, refine method): its diagnostics row}."""
    if diag is None or not len(diag):
        return {}
    return {(int(r["seed"]), str(r["method"])): r for r in diag.to_dict("records")}


def counted(diag: pd.DataFrame, controller: str, seed: int) -> bool:
    """Whether a controller's numbers on a seed count (its model's refine run by :func:`numbers_count`)."""
    if not is_refined(controller):
        return controller not in _given_chaotic(diag).get(int(seed), set())
    return numbers_count(_rows(diag).get((int(seed), split_method(controller)[0])))


def counted_mask(diag: pd.DataFrame, controllers: Iterable[str], seeds: Iterable[int]) -> pd.DataFrame:
    """A (seed × controller) frame of bools: :func:`numbers_count` of each controller's refine run on each seed."""
    rows, given = _rows(diag), _given_chaotic(diag)
    seeds = [int(s) for s in seeds]
    columns = {}
    for controller in dict.fromkeys(controllers):
        model = split_method(controller)[0]
        if is_refined(controller):
            columns[controller] = [numbers_count(rows.get((seed, model))) for seed in seeds]
        else:
            columns[controller] = [controller not in given.get(seed, set()) for seed in seeds]
    return pd.DataFrame(columns, index=pd.Index(seeds, name="seed"), dtype=bool)


def counted_values(per_seed: pd.DataFrame, diag: pd.DataFrame) -> pd.DataFrame:
    """The long per-seed frame (seed, method, metric, value) with every value that does not count set to NaN.

    Its rows stay, so a pivot of it has the same seeds and controllers as the full frame's.
    """
    if not len(per_seed):
        return per_seed.copy()
    mask = counted_mask(diag, per_seed.method.unique(), per_seed.seed.unique())
    keep = np.array([mask.at[int(s), m] for s, m in zip(per_seed.seed, per_seed.method, strict=True)], dtype=bool)
    out = per_seed.copy()
    out["value"] = out["value"].astype(float).where(keep)
    return out


def lower(a, b) -> np.ndarray:
    """Elementwise: ``a`` is lower than ``b`` by more than :data:`TIE_TOLERANCE` × |b|.

    +inf (a diverged evaluation) is the worst value: it is never lower, and any finite value is lower than it.
    NaN is never lower and never beaten.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(b)
        margin = TIE_TOLERANCE * np.abs(np.where(finite, b, 0.0))
        return np.where(finite, a < b - margin, np.isposinf(b) & np.isfinite(a))


def lower_count(a: pd.Series, b: pd.Series) -> tuple[int, int]:
    """(seeds where ``a`` is lower than ``b``, seeds where both have a value)."""
    both = pd.concat([a.rename("a"), b.rename("b")], axis=1).dropna()
    return int(lower(both["a"], both["b"]).sum()), len(both)


def not_counted_reason(row: Mapping | None) -> str | None:
    """Why a refine run's numbers do not count, in words; None when they count."""
    if numbers_count(row):
        return None
    if row is None:
        return "no refine diagnostics"
    if counts(row):
        if _flag(row.get("evaluation_rounding_chaotic")) is True:  # which number moved: diagnostics.csv
            return NUMBERS_CHAOTIC_IN_EVALUATION
        return NUMBERS_CHAOTIC
    reasons = []
    flag = _flag(row.get("result_counts"))
    if flag is None:
        reasons.append("no result_counts recorded")
    elif flag is False:
        reasons.append(_stop_words(str(row.get("stop_reason", ""))))
    if _flag(row.get("rounding_chaotic")) is True:
        reasons.append(_chaotic_words(row))
    return "; ".join(reasons)


def _chaotic_words(row: Mapping) -> str:
    """Why a rounding-chaotic result is so, in words: its probe's rerun failed, or (an unbounded run that counts
    by its stop) the rerun found a minimum, or plainly rounding-chaotic."""
    change = pd.to_numeric(pd.Series([row.get("rounding_probe_parameter_change")]), errors="coerce").iloc[0]
    if _flag(row.get("evaluation_rounding_chaotic")) is True:
        return "rounding-chaotic in its evaluation"
    if np.isposinf(change):
        return "rounding-chaotic (the probe's rerun failed)"
    reproduced = _flag(row.get("no_minimum_reproduced"))
    if _ends_without_minimum(row) and _flag(row.get("result_counts")) is True and reproduced is False:
        return "rounding-chaotic, and the rerun found a minimum"
    return "rounding-chaotic"


def _stop_words(reason: str) -> str:
    """Why a stop reason that does not count does not, in words (rounds: the first inner stop that does not)."""
    if reason in _NOT_COUNTED_STOPS:
        return _NOT_COUNTED_STOPS[reason]
    found = _ROUNDS.match(reason)
    if found:
        inner = [name for name, _ in _ROUND_ITEM.findall(found.group(2))]
        for name in inner:
            if name in _NOT_COUNTED_STOPS:
                return "a round: " + _NOT_COUNTED_STOPS[name]
        tail = found.group(3)
        if "constraint violated" in tail:
            return "its constraint violated"
        if "round limit" in tail:
            return "its KKT test not met (round limit)"
        if "not stationary" in tail:
            return "its KKT test not met (the Lagrangian not stationary)"
    return f"stopped: {reason.split('; ')[0] or 'not recorded'}"


def _top_level_parts(text: str) -> list[str]:
    """``text`` split at the semicolons outside parentheses (a tail's numbers may hold their own)."""
    parts, depth, start = [], 0, 0
    for k, char in enumerate(text):
        depth += {"(": 1, ")": -1}.get(char, 0)
        if char == ";" and depth == 0:
            parts.append(text[start:k])
            start = k + 1
    parts.append(text[start:])
    return parts


def _tail_words(part: str) -> str:
    """A round-based run's tail (``; update 2 failed: …``, ``; held-out rule: …``) without its numbers."""
    part = part.strip()
    if part.startswith("update") and "failed" in part:
        return "flights unusable (an update failed)"
    if part.startswith("held-out rule"):
        return "held-out rule"
    return part.split(" (", 1)[0]


def stop_summary(reasons: Iterable[object]) -> str:
    """How a method's runs ended over the seeds: ``converged 8/10, iteration-limit 2/10``; round-based runs
    summed over their rounds (``rounds: converged ×12, iteration-limit ×3``) with their tails counted per seed."""
    texts = [str(r) for r in reasons if r is not None and not (isinstance(r, float) and np.isnan(r))]
    if not texts:
        return "n/a"
    n = len(texts)
    single: Counter[str] = Counter()
    inner: Counter[str] = Counter()
    tails: Counter[str] = Counter()
    rounds = 0
    for reason in texts:
        found = _ROUNDS.match(reason)
        if not found:
            single[reason] += 1
            continue
        rounds += int(found.group(1))
        for name, count in _ROUND_ITEM.findall(found.group(2)):
            inner[name] += int(count)
        for part in dict.fromkeys(_tail_words(p) for p in _top_level_parts(found.group(3)) if p.strip()):
            tails[part] += 1
    groups = [", ".join(f"{reason} {count}/{n}" for reason, count in single.items())]
    if rounds:
        seeds = n - sum(single.values())
        groups.append(
            f"{rounds} rounds over {seeds} seed{'s' if seeds != 1 else ''}: "
            + ", ".join(f"{name} ×{count}" for name, count in inner.items())
        )
        groups.append(", ".join(f"{tail} {count}/{n}" for tail, count in tails.items()))
    return "; ".join(g for g in groups if g)
