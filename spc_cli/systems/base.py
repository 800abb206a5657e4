"""What every system kind shares: its flights, and the Task protocol the stages use (the model and the plant
interfaces are the core's, in :mod:`spc_cli.model`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..model import AffineParametricModel, Plant, Policy

__all__ = ["AffineParametricModel", "ClosedLoopBatch", "Flight", "Plant", "Policy", "Task"]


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
    """

    model: AffineParametricModel
    horizon: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    tracked: tuple[int, ...]

    @property
    def cost(self): ...

    #: the rows of the model a disturbance enters (the rows ``+preview`` plans with)
    disturbance_rows: tuple[int, ...]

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

    def closed_loop_cases(self, test_X: np.ndarray, scenarios) -> list: ...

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

    def diffctrl_windows(self, E_train: np.ndarray, W_train: np.ndarray, w_bar: np.ndarray, stride: int, preview: bool):
        """DiffCtrl's training windows (a :class:`~spc_cli.diffctrl.DiffCtrlWindows`)."""
        ...
