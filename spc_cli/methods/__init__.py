"""The one place that knows the methods: every model a controller can use, what it needs, and its name grammar.

Each method is one :class:`~spc_cli.methods.base.MethodUnit` in a module of this package, registered below:
its facts (:class:`~spc_cli.methods.base.MethodInfo`), the config sections it defines, how it builds its problem
and solves it. Adding a method is one module (or one unit in a family's module) and one line in
:data:`METHOD_UNITS`; the config's ``refine`` sections and every list below are assembled from it.

A controller's name is ``<model>[@<λ>][@lipschitz][+<treatment>]``:

- ``<model>``: a key of :data:`METHODS` (``tpc``, ``nominal``, ``oracle`` or a refine method);
- ``@<λ>``: a point of a method's sweep (CW-Reg's λ: ``cw-reg@0.1``; PC-DiffCtrl's ε: ``pc-diffctrl@0.5``);
- ``@lipschitz``: the method run with the paper's step rule η = 1/L̂_∇ (the ablation beside the converged run);
- ``+<treatment>``: how the MPC treats the disturbance (:data:`DISTURBANCE_TREATMENTS`; a plain name: none).

:func:`parse_method` reads a name into a :class:`Method`; the other modules ask it, the helpers below, or
:data:`METHODS` for what a model is and needs, never a method's name.
"""

from __future__ import annotations

from . import ceiling, cw_reg, diffctrl, least_squares, onpolicy, pw_ls, references, spc
from .base import (
    DISTURBANCE_TREATMENTS,
    LIPSCHITZ_SUFFIX,
    TREATMENT_SUMMARIES,
    DescriptionInputs,
    Method,
    MethodInfo,
    MethodInputs,
    MethodResult,
    MethodUnit,
    Problem,
    base_method,
    controller_name,
    split_method,
    uses_lipschitz_rule,
)

__all__ = [
    "MethodInfo",
    "Method",
    "MethodUnit",
    "MethodInputs",
    "MethodResult",
    "DescriptionInputs",
    "Problem",
    "METHOD_UNITS",
    "METHODS",
    "REFINE_METHODS",
    "ONPOLICY_METHODS",
    "STEP_RULE_METHODS",
    "BASE_METHODS",
    "REFERENCES",
    "LIPSCHITZ_SUFFIX",
    "DISTURBANCE_TREATMENTS",
    "TREATMENT_SUMMARIES",
    "REFINE_SECTIONS",
    "parse_method",
    "split_method",
    "controller_name",
    "base_method",
    "uses_lipschitz_rule",
    "unit_of",
    "default_controllers",
    "BASELINE",
    "PRIOR",
    "TRUTH",
    "CEILING",
    "SAME_BUDGET_LS",
    "PAPER_SURROGATE",
    "REGRET",
]

#: every method, in the order reports list them (section Methods lists the references after the methods, and the
#: on-policy sentence puts the regret first: their own orders)
METHOD_UNITS: dict[str, MethodUnit] = {
    unit.name: unit
    for unit in (
        references.TPC,
        references.NOMINAL,
        spc.F_SPC,
        spc.U_SPC,
        spc.PLAN_ONLY,
        cw_reg.CW_REG,
        diffctrl.DIFFCTRL,
        onpolicy.U_SPC_ONPOLICY,
        onpolicy.R_SPC,
        least_squares.ITER_LS,
        # beyond the paper (docs/design.md §6): four control-aware identifications measured as the others are
        diffctrl.PC_DIFFCTRL,
        diffctrl.ROLLOUT_DIFFCTRL,
        least_squares.AR_LS,
        pw_ls.PW_LS,
        ceiling.CEILING,
        references.ORACLE,
    )
}
#: every model's facts, in the order reports list them
METHODS: dict[str, MethodInfo] = {name: unit.info for name, unit in METHOD_UNITS.items()}
#: methods produced by `spc refine` (``ceiling``: the reference argmin_Θ V, on systems with a known truth)
REFINE_METHODS = tuple(m for m, info in METHODS.items() if info.refined)
#: methods that fly new plant flights during refine
ONPOLICY_METHODS = tuple(m for m, info in METHODS.items() if info.onpolicy)
#: refine methods with a step rule (the others: iter-ls, a repeated least squares)
STEP_RULE_METHODS = tuple(m for m, info in METHODS.items() if info.refined and info.step_rule)
#: every model `spc evaluate` knows, in the order of the messages that list them
BASE_METHODS = tuple(
    [m for m, info in METHODS.items() if info.theta_source in ("identify", "prior")]
    + list(REFINE_METHODS)
    + [m for m, info in METHODS.items() if info.theta_source == "truth"]
)
#: the models that use knowledge no method has (the truth, the physics); their labels carry a †
REFERENCES = tuple(m for m, info in METHODS.items() if info.reference)


#: the roles the report and the stages compare against, each played by one method (the one place that knows which):
#: θ_TPC (least squares, eq. (4)), every method's baseline
BASELINE = references.TPC.name
#: the physics prior θ_nominal, and the truth θ_true (references)
PRIOR, TRUTH = references.NOMINAL.name, references.ORACLE.name
#: the reference argmin_Θ V
CEILING = ceiling.CEILING.name
#: least squares on the same flight budget as the on-policy methods (their comparison)
SAME_BUDGET_LS = least_squares.ITER_LS.name
#: the paper's surrogate with θ_emp fixed (Algorithm 1), whose converged run the report sets against its reading
PAPER_SURROGATE = spc.F_SPC.name
#: the regret of R-SPC, whose minimizer is θ_emp (the report says when its θ barely moves)
REGRET = onpolicy.R_SPC.name


def _sections() -> dict[str, tuple[type, object]]:
    """{refine.<field>: (its config model, its default)} of every section a method defines, in the methods' order
    (a section several methods read, such as ``onpolicy``, is one section, defined once)."""
    found: dict[str, tuple[type, object]] = {}
    for unit in METHOD_UNITS.values():
        for field, model, default in unit.sections:
            if found.setdefault(field, (model, default))[0] is not model:
                raise TypeError(f"refine.{field}: two methods define it with different models")  # a bug
    return found


#: the ``refine`` config sections the methods define (the config's RefineConfig is assembled from them)
REFINE_SECTIONS = _sections()


def unit_of(name: str) -> MethodUnit:
    """The method a controller name belongs to (``cw-reg@0.1@lipschitz+preview`` -> CW-Reg's unit)."""
    return METHOD_UNITS[base_method(name)]


def default_controllers(refine_methods: list[str], has_prior: bool, has_truth: bool) -> list[str]:
    """The controllers evaluate runs where the config lists none: TPC, the refine methods, the prior where the
    system has one, the truth where it has one."""
    identified = [m for m, info in METHODS.items() if info.theta_source == "identify"]
    prior = [m for m, info in METHODS.items() if info.theta_source == "prior"] if has_prior else []
    truth = [m for m, info in METHODS.items() if info.theta_source == "truth"] if has_truth else []
    return [*identified, *refine_methods, *prior, *truth]


def parse_method(name: str) -> Method:
    """Read a controller name (see the module docstring) into a :class:`Method`.

    Raises
    ------
    ValueError naming what is wrong: an unknown model, treatment or variant, a λ that is not a number or
    on a model without a sweep, ``@lipschitz`` on a model without a step rule.
    """
    model, treatment = split_method(name)
    base, *variants = model.split("@")
    if base not in METHODS:
        raise ValueError(
            f"unknown model {base!r}: the models are {', '.join(BASE_METHODS)}, each optionally with "
            + ", ".join(f"+{t}" for t in DISTURBANCE_TREATMENTS)
        )
    info, lam, lipschitz = METHODS[base], None, False
    for k, variant in enumerate(variants):
        if variant == LIPSCHITZ_SUFFIX[1:] and k == len(variants) - 1:
            if not info.has_lipschitz_reading:
                steps = ", ".join(m for m in STEP_RULE_METHODS if METHODS[m].has_lipschitz_reading)
                raise ValueError(f"@lipschitz only on a refine method with a step rule ({steps})")
            lipschitz = True
        elif k == 0 and info.has_sweep:
            try:
                lam = float(variant)
            except ValueError:
                raise ValueError(f"{base}@{variant}: a sweep point is {base}@<λ> with λ a number") from None
        else:
            sweeps = ", ".join(m for m, i in METHODS.items() if i.has_sweep)
            raise ValueError(f"unknown variant @{variant} of {base!r} (expected @lipschitz, or @<value> on {sweeps})")
    return Method(base=base, lam=lam, lipschitz=lipschitz, disturbance=treatment, model=model)
