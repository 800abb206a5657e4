"""The one place that knows the methods: every model a controller can use, what it needs, and its name grammar.

A controller's name is ``<model>[@<λ>][@lipschitz][+<treatment>]``:

- ``<model>``: a key of :data:`METHODS` (``tpc``, ``nominal``, ``oracle`` or a refine method);
- ``@<λ>``: a point of a method's sweep (CW-Reg's λ: ``cw-reg@0.1``; PC-DiffCtrl's ε: ``pc-diffctrl@0.5``);
- ``@lipschitz``: the method run with the paper's step rule η = 1/L̂_∇ (the ablation beside the converged run);
- ``+<treatment>``: how the MPC treats the disturbance (:data:`DISTURBANCE_TREATMENTS`; a plain name: none).

:func:`parse_method` reads a name into a :class:`Method`; the other modules ask it, the helpers below, or
:data:`METHODS` for what a model is and needs. Adding a method is one :class:`MethodInfo` entry here, and for a
refine method its setup in ``stages/refine.py``'s ``METHOD_SETUPS`` (a test holds the two to the same names)
and its objective in the core; the report describes each method in prose of its own (``report/sections.py``),
so a new one also wants its sentence there.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "MethodInfo",
    "Method",
    "METHODS",
    "REFINE_METHODS",
    "ONPOLICY_METHODS",
    "STEP_RULE_METHODS",
    "BASE_METHODS",
    "REFERENCES",
    "LIPSCHITZ_SUFFIX",
    "DISTURBANCE_TREATMENTS",
    "parse_method",
    "split_method",
    "controller_name",
    "base_method",
    "uses_lipschitz_rule",
]

#: the suffix of a refine method run with the paper's step rule η = 1/L̂_∇ (the inert reading)
LIPSCHITZ_SUFFIX = "@lipschitz"
#: the disturbance treatments of a controller, the suffix of its name (a plain name: none):
#: ``+preview`` plans with the wind rows of the mean training residual W̄ (the rows the task's
#: disturbance enters), ``+preview-full`` with all rows of W̄, ``+dob`` with an online observer
DISTURBANCE_TREATMENTS = ("preview", "preview-full", "dob")


@dataclass(frozen=True)
class MethodInfo:
    """What one model of a controller is and needs.

    Attributes
    ----------
    name : its name in configs and artifacts; label : its name in reports (the paper's where it has one).
    refined : produced by ``spc refine`` (else: TPC, the prior, the truth).
    step_rule : refined by a step rule (so it also runs as ``<name>@lipschitz``); iter-LS is not.
    needs_plant_data : its objective reads the training trajectories (not only the scenarios).
    onpolicy : flies new plant flights during refine.
    covered_by_theory : its objective is fixed along the path (Theorem 5's premise).
    reference : uses knowledge no method has (the truth or the physics): a † in reports.
    needs_truth, needs_prior : defined only where θ_true is in the model class / there is a physics prior.
    has_sweep : takes ``@<λ>`` points (CW-Reg's weight λ, PC-DiffCtrl's tolerance ε).
    candidate : a control-aware identification beyond the paper, reported in its own section.
    held_out_judge : chooses its θ among its rounds by held-out flights of its own deployed controller.
    learns_weights : learns the controller's diagonal weights (log diag Q, log diag R) beside θ (DiffCtrl's).
    """

    name: str
    label: str
    refined: bool = True
    step_rule: bool = True
    needs_plant_data: bool = False
    onpolicy: bool = False
    covered_by_theory: bool = True
    reference: bool = False
    needs_truth: bool = False
    needs_prior: bool = False
    has_sweep: bool = False
    #: a control-aware identification beyond the paper (the report's candidates section)
    candidate: bool = False
    #: chooses its θ by held-out flights of the controller it deploys (their count is in its flight budget)
    held_out_judge: bool = False
    #: learns the controller's weights log diag(Q), log diag(R) beside θ: the task weights must be diagonal
    learns_weights: bool = False
    #: also read under the paper's step rule (false where a reading would not be the same method)
    lipschitz_reading: bool = True

    @property
    def has_lipschitz_reading(self) -> bool:
        """A refine method with a step rule that is not a reference also runs as ``<name>@lipschitz``."""
        return self.refined and self.step_rule and not self.reference and self.lipschitz_reading


#: every model, in the order reports list them
METHODS: dict[str, MethodInfo] = {
    info.name: info
    for info in (
        MethodInfo("tpc", "TPC", refined=False, step_rule=False),
        MethodInfo(
            "nominal", "nominal (physics prior)", refined=False, step_rule=False, reference=True, needs_prior=True
        ),
        MethodInfo("f-spc", "F-SPC"),
        MethodInfo("u-spc", "U-SPC", covered_by_theory=False),
        MethodInfo("plan-only", "plan-only"),
        MethodInfo("cw-reg", "CW-Reg", needs_plant_data=True, has_sweep=True),
        MethodInfo("diffctrl", "DiffCtrl", needs_plant_data=True, learns_weights=True),
        MethodInfo(
            "u-spc-onpolicy", "U-SPC (on-policy)", needs_plant_data=True, onpolicy=True, covered_by_theory=False
        ),
        MethodInfo("r-spc", "R-SPC", needs_plant_data=True, onpolicy=True, covered_by_theory=False),
        MethodInfo(
            "iter-ls", "iter-LS", step_rule=False, needs_plant_data=True, onpolicy=True, covered_by_theory=False
        ),
        # beyond the paper (docs/design.md §6): four control-aware identifications measured as the others are
        MethodInfo(
            "pc-diffctrl",
            "PC-DiffCtrl",
            needs_plant_data=True,
            covered_by_theory=False,
            has_sweep=True,
            candidate=True,
            learns_weights=True,
            lipschitz_reading=False,  # the step-rule reading is the paper's methods' question, not this one's
        ),
        MethodInfo(
            "rollout-diffctrl",
            "DiffCtrl (plant rollouts)",
            needs_plant_data=True,
            onpolicy=True,
            covered_by_theory=False,
            candidate=True,
            held_out_judge=True,
            learns_weights=True,
            lipschitz_reading=False,  # its rounds fly between trust-region solves: a constant step is not it
        ),
        MethodInfo("ar-ls", "AR-LS", step_rule=False, needs_plant_data=True, candidate=True),
        MethodInfo("pw-ls", "P-weighted LS", step_rule=False, needs_plant_data=True, candidate=True),
        MethodInfo("ceiling", "ceiling (argmin_Θ V)", reference=True, needs_truth=True),
        MethodInfo("oracle", "oracle (θ_true)", refined=False, step_rule=False, reference=True, needs_truth=True),
    )
}
#: methods produced by `spc refine` (``ceiling``: the reference argmin_Θ V, on systems with a known truth)
REFINE_METHODS = tuple(m for m, info in METHODS.items() if info.refined)
#: methods that fly new plant flights during refine
ONPOLICY_METHODS = tuple(m for m, info in METHODS.items() if info.onpolicy)
#: refine methods with a step rule (the others: iter-ls, a repeated least squares)
STEP_RULE_METHODS = tuple(m for m, info in METHODS.items() if info.refined and info.step_rule)
#: every model `spc evaluate` knows, in the order of the messages that list them
BASE_METHODS = ("tpc", "nominal", *REFINE_METHODS, "oracle")
#: the models that use knowledge no method has (the truth, the physics); their labels carry a †
REFERENCES = tuple(m for m, info in METHODS.items() if info.reference)


@dataclass(frozen=True)
class Method:
    """A controller's name, read: its model, the λ of a sweep point, the step-rule reading, the treatment."""

    base: str
    lam: float | None = None
    lipschitz: bool = False
    disturbance: str = "none"
    #: the name's model part as written (``cw-reg@0.1@lipschitz``), so names round-trip exactly
    model: str = ""

    @property
    def info(self) -> MethodInfo:
        return METHODS[self.base]

    @property
    def name(self) -> str:
        return controller_name(self.model or self.base, self.disturbance)


def split_method(name: str) -> tuple[str, str]:
    """``"tpc+preview"`` -> ``("tpc", "preview")``; a plain name -> ``(name, "none")``.

    ``cw-reg@<λ>`` names a point of the CW-Reg λ sweep. Raises ValueError for an unknown treatment.
    """
    model, plus, treatment = name.partition("+")
    if not plus:
        return name, "none"
    if treatment not in DISTURBANCE_TREATMENTS:
        raise ValueError(
            f"unknown disturbance treatment '+{treatment}'; expected a plain name (no disturbance model) or one of "
            + ", ".join(f"+{t}" for t in DISTURBANCE_TREATMENTS)
        )
    return model, treatment


def controller_name(model: str, treatment: str) -> str:
    """The inverse of :func:`split_method`: ``("tpc", "preview")`` -> ``"tpc+preview"``, ``("tpc", "none")`` -> ``"tpc"``."""
    return model if treatment == "none" else f"{model}+{treatment}"


def base_method(name: str) -> str:
    """The method a controller name belongs to: ``cw-reg@0.1@lipschitz+preview`` -> ``cw-reg``."""
    base, _ = split_method(name)
    return base.split("@", 1)[0]


def uses_lipschitz_rule(name: str) -> bool:
    """Whether a name is the ``@lipschitz`` ablation of a refine method."""
    return split_method(name)[0].endswith(LIPSCHITZ_SUFFIX)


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
