"""The step rules and the stopping rules of ``refine.optimizer`` in words. Pure: a config section in, text out."""

from __future__ import annotations

from ...optim import STEP_RULES

__all__ = ["optimizer_text", "stop_rules_text", "optimizer_field"]


def optimizer_field(opt, name: str, default):
    """A field of refine.optimizer, or its default where the config does not have the field yet."""
    return getattr(opt, name, default)


def optimizer_text(opt) -> str:
    """The step rule of refine.optimizer and its coordinates, in words: ``scipy's L-BFGS-B in box-scaled …``."""
    rule = str(opt.rule)
    text = (STEP_RULES[rule].description if rule in STEP_RULES else rule) + (
        " in box-scaled coordinates z = D⁻¹(θ − θ_start) (D the box half-widths)"
        if opt.scaling == "box"
        else " in θ's own units"
    )
    if rule == "lbfgs":
        text += f", Θ its bounds, {optimizer_field(opt, 'memory', 30)} correction pairs"
    return text


def stop_rules_text(opt) -> str:
    """How a run of refine.optimizer ends, in the stop vocabulary of :mod:`spc_cli.optim`, with the settings."""
    tol, window, decrease = opt.tol, opt.window, opt.min_relative_decrease
    factor = optimizer_field(opt, "stationary_factor", 1e-3)
    unbounded = optimizer_field(opt, "unbounded_factor", 1e3)
    iterations, evaluations = opt.max_iterations, optimizer_field(opt, "max_evaluations", 100_000)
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
