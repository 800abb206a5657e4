"""The config's rules that span fields (the schema checks each field alone): each raises the one-line
ConfigError of :func:`spc_cli.schema.config_error`, naming the file, the field, the value and the fix.

``cfg`` is a validated :class:`spc_cli.config.ExperimentConfig` (not imported here: the config calls these).
"""

from __future__ import annotations

import numpy as np
from pydantic import ValidationError

from .methods import METHOD_UNITS, METHODS, base_method, parse_method
from .optim import STEP_RULES, resolve_box
from .schema import check_weight, config_error, weight_matrix

__all__ = ["check_consistency"]


def check_consistency(cfg, source: str) -> None:
    """Every rule that spans fields (the schema checks each field alone); the first broken one is the error."""
    cfg.system_kind.check(cfg, source)
    _check_cost_and_data(cfg, source)
    _check_box(cfg, source)
    _check_optimizers(cfg, source)
    _check_evaluated_methods(cfg, source)
    _check_conditions(cfg, source)
    _check_learned_weights(cfg, source)
    for method in cfg.refine.methods:  # what only a method knows it needs
        validate = METHOD_UNITS[method].validate
        if validate is not None:
            validate(cfg, source)


def _check_cost_and_data(cfg, source: str) -> None:
    """The weights for the system's sizes, the closed loop's options, the excitation and the split."""
    n, m, _ = cfg.dims
    check_weight(source, "cost.Q", cfg.cost.Q, n, positive_definite=False)
    check_weight(source, "cost.R", cfg.cost.R, m, positive_definite=True)
    if cfg.cost.P != "dare":
        check_weight(source, "cost.P", cfg.cost.P, n, positive_definite=False)
    closed_loop = cfg.evaluate.closed_loop
    if closed_loop.exact_active_set and not closed_loop.fast_path:
        raise config_error(
            source,
            "evaluate.closed_loop.exact_active_set",
            True,
            "false, or fast_path: true (the active-set step starts from the fast path's unconstrained plan)",
        )
    exc_std = cfg.data.policy.excitation_std
    if isinstance(exc_std, list) and len(exc_std) != m:
        raise config_error(source, "data.policy.excitation_std", exc_std, f"a number or a list of {m}")
    n_train = cfg.n_train
    if n_train < 1 or cfg.data.n_trajectories - n_train < 1:
        raise config_error(
            source,
            "data.train_fraction",
            cfg.data.train_fraction,
            f"a fraction leaving at least one train and one test trajectory of {cfg.data.n_trajectories}",
        )


def _check_box(cfg, source: str) -> None:
    """refine.start and refine.box: one way to give the box, a prior where one is asked for, no empty box."""
    p = cfg.dims[2]
    if cfg.refine.start == "nominal" and not cfg.has_prior:
        raise config_error(
            source, "refine.start", "nominal", "tpc: this system has no physics prior θ_nominal to start from"
        )
    box = cfg.refine.box
    if box.center == "nominal" and not cfg.has_prior:
        raise config_error(source, "refine.box.center", "nominal", "tpc: this system has no physics prior θ_nominal")
    kinds = [box.radius is not None, box.relative is not None, box.lower is not None or box.upper is not None]
    if sum(kinds) != 1:
        raise config_error(
            source,
            "refine.box",
            box.model_dump(exclude_none=True),
            "exactly one of radius, relative, or lower and upper",
        )
    if kinds[2]:
        if box.lower is None or box.upper is None:
            raise config_error(source, "refine.box", box.model_dump(), "both lower and upper")
        for name, vec in (("lower", box.lower), ("upper", box.upper)):
            if len(vec) != p:
                raise config_error(source, f"refine.box.{name}", vec, f"a list of length p = {p}")
        bad = [k for k in range(p) if box.lower[k] > box.upper[k]]
        if bad:
            raise config_error(
                source, "refine.box.lower", box.lower[bad[0]], f"<= refine.box.upper[{bad[0]}] = {box.upper[bad[0]]}"
            )
    if kinds[2] and "center" in box.model_fields_set:
        raise config_error(source, "refine.box.center", box.center, "no center with explicit lower and upper bounds")
    prior = cfg.system_kind.prior(cfg.system, source)
    if prior is not None and (kinds[2] or box.center == "nominal"):
        theta_nominal, model = prior
        # a box with no admissible value for some parameter fails here, before any stage runs
        admissible_lower, admissible_upper = model.admissible_range()
        resolve_box(box, theta_nominal, admissible_lower, admissible_upper, source, model.names)


def _check_evaluated_methods(cfg, source: str) -> None:
    """Every evaluate.methods entry: a known model and treatment, one the system and refine.methods provide."""
    for k, name in enumerate(cfg.evaluate.methods):
        field = f"evaluate.methods.{k}"
        try:
            method = parse_method(name)
        except ValueError as exc:
            raise config_error(source, field, name, f"a controller name ({exc})") from None
        info = method.info
        if info.needs_prior and not cfg.has_prior:
            raise config_error(source, field, name, f"no '{method.base}': this system has no physics prior θ_nominal")
        if info.needs_truth and not cfg.has_truth and not info.refined:
            raise config_error(source, field, name, f"no '{method.base}': this system has no true θ in the model class")
        if method.lipschitz and not cfg.refine.reads_lipschitz(method.base):
            raise config_error(source, field, name, f"refine.lipschitz_ablation to list {method.base} (or be true)")
        if info.refined and method.base not in cfg.refine.methods:
            raise config_error(source, field, name, f"a method that refine.methods produces ({cfg.refine.methods})")


def _check_conditions(cfg, source: str) -> None:
    """evaluate.conditions: the nominal one first, unique names, others only where the system has them."""
    conds = cfg.evaluate.conditions
    if not conds or conds[0].wind_scale != 1.0 or conds[0].random_phase:
        raise config_error(
            source,
            "evaluate.conditions.0",
            conds[0].model_dump() if conds else None,
            "the nominal condition first (wind_scale 1, random_phase false)",
        )
    if len({c.name for c in conds}) != len(conds):
        raise config_error(source, "evaluate.conditions", [c.name for c in conds], "unique names")
    if not cfg.system_kind.has_conditions and len(conds) > 1:
        raise config_error(
            source,
            "evaluate.conditions",
            [c.name for c in conds],
            "only the nominal condition (the wind conditions are a quadrotor feature)",
        )


def _check_learned_weights(cfg, source: str) -> None:
    """A method that learns log diag(Q), log diag(R) (DiffCtrl's variants) needs positive diagonal task weights."""
    n, m, _ = cfg.dims
    learning = [method for method in cfg.refine.methods if METHODS[base_method(method)].learns_weights]
    if not learning:
        return
    for field, value, size in (("cost.Q", cfg.cost.Q, n), ("cost.R", cfg.cost.R, m)):
        M = weight_matrix(value, size)
        if not np.allclose(M, np.diag(np.diag(M))) or np.any(np.diag(M) <= 0):
            raise config_error(
                source,
                field,
                value,
                f"a diagonal with positive entries: {', '.join(learning)} "
                f"{'learns' if len(learning) == 1 else 'learn'} log diag(Q) and log diag(R), which must stay "
                "positive definite",
            )


def _check_optimizers(cfg, source: str) -> None:
    """The optimizer block and its per-method overrides, merged as each method will use them."""
    refine = cfg.refine
    for method, override in refine.optimizer_by_method.items():
        if method not in refine.methods:
            raise config_error(
                source, f"refine.optimizer_by_method.{method}", method, f"one of refine.methods ({refine.methods})"
            )
        try:
            type(refine.optimizer).model_validate({**refine.optimizer.model_dump(), **override})
        except ValidationError as exc:
            err = exc.errors()[0]
            field = f"refine.optimizer_by_method.{method}." + ".".join(str(p) for p in err["loc"])
            raise config_error(source, field, err.get("input"), err["msg"]) from None
    for method in refine.methods:
        opt = refine.optimizer_for(method)
        where = f"refine.optimizer_by_method.{method}" if method in refine.optimizer_by_method else "refine.optimizer"
        if STEP_RULES[opt.rule].needs_step_size and opt.step_size is None:
            raise config_error(source, f"{where}.step_size", None, f"a positive step size for rule: {opt.rule}")
        if METHODS[method].recomputes_theta_emp and refine.tau > opt.max_iterations:
            raise config_error(source, "refine.tau", refine.tau, f"<= {where}.max_iterations = {opt.max_iterations}")
        reading = refine.lipschitz_iterations
        if METHODS[method].onpolicy and refine.reads_lipschitz(method) and reading < refine.onpolicy.updates:
            raise config_error(
                source,
                "refine.lipschitz_iterations",
                reading,
                f">= refine.onpolicy.updates = {refine.onpolicy.updates} (the @lipschitz reading updates every "
                "max_iterations / updates steps)",
            )
