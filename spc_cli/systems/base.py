"""What every system kind shares: its flights, and the Task protocol the stages use (the model and the plant
interfaces are the core's, in :mod:`spc_cli.model`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import NumericalError
from ..lq import QuadraticCost
from ..model import AffineParametricModel, Plant, Policy
from ..report_facts import ReportFacts

__all__ = [
    "AffineParametricModel",
    "ClosedLoopBatch",
    "Flight",
    "Plant",
    "Policy",
    "SystemKind",
    "Task",
    "task_cost",
]


@dataclass
class Flight:
    """One closed-loop run on the plant.

    Attributes
    ----------
    X : (T+1, n) plant states; U : (T, m) applied inputs; R : (T+1, n) reference states;
    E : (T+1, n) tracking error X − R; dU : (T, m) input deviation from the nominal feedforward.
    """

    X: np.ndarray
    U: np.ndarray
    R: np.ndarray
    E: np.ndarray
    dU: np.ndarray


@dataclass
class ClosedLoopBatch:
    """Closed-loop runs of one controller: the flights and the QP statuses over all of them."""

    flights: list[Flight]
    statuses: dict
    solve_time_s: float
    failures: list = field(default_factory=list)


class Task(Protocol):
    """An experiment's system: what the stages need, with no I/O.

    ``model`` and ``cost`` live in the model's coordinates (tracking error and
    input deviation for tracking tasks; the plain state and input for
    regulation). ``theta_true`` is None when the truth is not in the model class
    (the deployment metric V is then undefined).

    A task is built whole (:func:`spc_cli.systems.build_task`, with the terminal weight of θ_TPC) and never
    changed after: every attribute is read-only (the tasks are frozen dataclasses).
    """

    @property
    def model(self) -> AffineParametricModel: ...

    @property
    def horizon(self) -> int: ...

    @property
    def state_names(self) -> tuple[str, ...]: ...

    @property
    def input_names(self) -> tuple[str, ...]: ...

    @property
    def tracked(self) -> tuple[int, ...]: ...

    @property
    def cost(self) -> QuadraticCost:
        """Q, R, P of eq. (2); for ``cost.P: dare`` P is the DARE of θ_TPC (:func:`task_cost`)."""
        ...

    @property
    def disturbance_rows(self) -> tuple[int, ...]:
        """The rows of the model a disturbance enters (the rows ``+preview`` plans with)."""
        ...

    @property
    def theta_true(self) -> np.ndarray | None: ...

    @property
    def theta_nominal(self) -> np.ndarray | None:
        """The physics prior θ_nominal, or None for a system without one."""
        ...

    def collect(
        self, rng: np.random.Generator, count: int, policy_theta: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def model_coordinates(self, X: np.ndarray, U: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def deployment_scenarios(self, rng: np.random.Generator): ...

    def deployment_cost(
        self, theta: np.ndarray, w_bar: np.ndarray, scenarios, controller_cost=None
    ) -> float | None: ...

    def held_out_cases(self, rng: np.random.Generator, count: int) -> list:
        """``count`` closed-loop runs a method flies on its own (its held-out judge): what each run starts from and
        meets, drawn from ``rng`` as the plant draws them, in :meth:`closed_loop`'s case format."""
        ...

    def closed_loop_cases(self, test_X: np.ndarray, scenarios, rng: np.random.Generator | None = None) -> list:
        """The closed-loop runs of every controller; ``rng`` draws what each run meets (e.g. measurement noise)."""
        ...

    def closed_loop(
        self,
        theta: np.ndarray,
        cases: list,
        mode: str = "none",
        w_bar: np.ndarray | None = None,
        controller_cost=None,
        condition=None,
    ) -> ClosedLoopBatch:
        """Run the MPC of model θ on the plant for every case; ``mode`` is none, preview, preview-full or dob."""
        ...

    def diffctrl_windows(
        self, E_train: np.ndarray, W_train: np.ndarray, w_bar: np.ndarray, stride: int, treatment: str
    ):
        """DiffCtrl's training windows (a :class:`~spc_cli.diffctrl.DiffCtrlWindows`); ``treatment``: what the
        controller plans with (none, preview, preview-full)."""
        ...


class SystemKind:
    """One kind of system (``system.kind`` in a config): its config section, its validation, what the
    config layer and the stages may ask of it, and the task it builds. Every kind is one instance,
    registered in :data:`spc_cli.systems.SYSTEM_KINDS`; nothing outside ``systems/`` branches on a kind.

    Class attributes
    ----------------
    name : the ``system.kind`` value; config_model : its pydantic section (a :class:`~spc_cli.schema.Strict`).
    tracks_reference : a tracking task in error coordinates (its trajectories carry the reference r).
    deployment_metric : V of Definition 1 (eq. (3)) is defined (a regulation task with a simulable plant).
    has_ceiling : argmin_Θ V can be found with V's exact gradient (a linear plant).
    has_conditions : evaluation conditions beyond the nominal one (scaled wind, random gust phases).

    What the report says differently on a kind, it asks :meth:`report_facts` (through the report stage).
    """

    name: str = ""
    config_model: type = object
    tracks_reference: bool = False
    deployment_metric: bool = True
    has_ceiling: bool = False
    has_conditions: bool = False

    def load(self, system, source: str) -> None:
        """Anything the kind must load before the config's other checks, knowing the config file's path."""

    def dims(self, system) -> tuple[int, int, int]:
        """(n, m, p): the model's state and input sizes and its number of parameters."""
        raise NotImplementedError

    def input_bounds(self, system) -> tuple[np.ndarray, np.ndarray] | None:
        """The kind's own input bounds (lower (m,), upper (m,)), or None (then ``evaluate.closed_loop.u_max``)."""
        return None

    def has_truth(self, system) -> bool:
        """Whether θ_true lies in the model class (then the ``oracle`` is defined)."""
        return False

    def has_prior(self, system) -> bool:
        """Whether there is a physics prior θ_nominal (then ``nominal`` is defined)."""
        return False

    def prior(self, system, source: str) -> tuple[np.ndarray, AffineParametricModel] | None:
        """(θ_nominal (p,), the model: its admissible range and names), or None without a prior."""
        return None

    def source_hash(self, system) -> str:
        """A hash of code outside the package the results depend on (a plugin's source), else ''."""
        return ""

    def source_files(self, system) -> tuple[Path, tuple[str, ...]] | None:
        """(folder, file names in it) of that code, whose hash is :meth:`source_hash`; None where there is none."""
        return None

    def check(self, cfg, source: str) -> None:
        """Kind-specific validation of a whole experiment config; ConfigError naming the field."""

    def build_task(self, cfg, theta_tpc: np.ndarray | None = None) -> Task:
        """The :class:`Task` an already validated config describes, its cost by :func:`task_cost` (with
        ``theta_tpc``, θ_TPC (p,): the terminal weight of ``cost.P: dare`` is its DARE)."""
        raise NotImplementedError

    def report_facts(self, system) -> ReportFacts:
        """What the report says differently on this kind (:class:`~spc_cli.report_facts.ReportFacts`), for a
        validated ``system`` section: the headline metric, the reference of the gap closed, the rows a treatment
        uses, the prior in words, the layout. The default: a regulation task with V and no prior."""
        return ReportFacts()


def task_cost(
    cfg, own: tuple[np.ndarray, np.ndarray], model: AffineParametricModel, theta_tpc: np.ndarray | None
) -> QuadraticCost:
    """The task's weights (Q, R, P) of eq. (2), fixed when the task is built.

    ``cost.P: dare`` is the DARE of θ_TPC's model (``theta_tpc``, identify's θ), held fixed for every model of
    the run: only the oracle and the ceiling may use the truth, so the terminal weight every model's
    surrogate, MPC and V use comes from the identified model, the same for all of them. Without
    ``theta_tpc`` it is the DARE of ``own`` (A, B), the system's own model (the truth of a linear benchmark,
    the prior otherwise): the task collect and identify are built with, before θ_TPC exists (neither reads P).

    Raises
    ------
    NumericalError (one line) when the DARE of θ_TPC has no stabilizing solution.
    """
    if theta_tpc is None or cfg.cost.P != "dare":
        return QuadraticCost(*cfg.weights(*own))
    try:
        Q, R, P = cfg.weights(*model.matrices(theta_tpc))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NumericalError(
            f"cost.P: dare: the DARE of θ_TPC has no stabilizing solution ({exc}); give cost.P explicitly"
        ) from None
    return QuadraticCost(Q, R, P)
