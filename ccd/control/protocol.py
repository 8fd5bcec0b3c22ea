"""The inner-controller protocol and its registry.

An inner controller maps (k, x_k, u_prev, disturbance preview, p, controller state) to a
:class:`StepOutcome` and the next controller state. Everything that changes between steps
(a reused decomposition, warm starts, a mission tube) is in the state it returns: the object
holds only what was built once per problem (CasADi functions, QP solvers), so a step's result
depends on its arguments alone.

Adding a controller is one file: an options dataclass deriving from :class:`ControllerOptions`,
a class with ``initial_state`` and ``step``, and ``register_controller(name, factory,
options)`` where ``factory(problem, options, plant) -> controller`` (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ccd.options import Options, PartRegistry

__all__ = ["StepOutcome", "InnerController", "ControllerOptions", "CONTROLLERS",
           "register_controller", "controller_names"]


@dataclass(frozen=True)
class StepOutcome:
    """What one receding-horizon step produced.

    Attributes
    ----------
    feasible : bool
        h_k = 0 in Alg. 1 (the step had a verified solution).
    reason : str
        Why the step is infeasible ("" when feasible).
    u : ndarray (n_u,)
        Input applied on the design run: u = c + K (x - x_e) + u_e with x = x_e.
    c, K, x_e, u_e : ndarray
        What the affine schedule stores for this step (full-state K, shape (n_u, n_x)).
    info : dict
        Diagnostics (solver status, smallest slack, rows, ...).
    """

    feasible: bool
    reason: str
    u: np.ndarray
    c: np.ndarray
    K: np.ndarray
    x_e: np.ndarray
    u_e: np.ndarray
    info: dict = field(default_factory=dict)


class InnerController(Protocol):
    """Protocol of an inner controller (see the module docstring)."""

    def initial_state(self, x0: np.ndarray, u0: np.ndarray, p: np.ndarray) -> Any:
        """Return the controller state before the first step."""

    def step(self, k: int, x: np.ndarray, u_prev: np.ndarray, preview: np.ndarray,
             p: np.ndarray, state: Any) -> tuple[StepOutcome, Any]:
        """One step: the outcome and the next controller state.

        Never raises for a numerical failure (that is an infeasible outcome with its reason).
        """

    # Optional: ``run_steps(k, x, u_prev, previews, D, p, state) -> (block, state)``, steps
    # k, k + 1, ... on the nominal plant at once (a ``ccd.control.unrolled.StepBlock``, each
    # step exactly what ``step`` gives; None or an empty block: ``step`` takes step k; a
    # block that says ``declined``: ``step`` takes the step after it). The evaluator uses it
    # where a controller has it (``RobustMPC.run_steps``).


@dataclass(frozen=True)
class ControllerOptions(Options):
    """Base of the options of every inner controller."""


CONTROLLERS = PartRegistry("inner controller")


def register_controller(name: str, factory, options: type, *, replace: bool = False) -> None:
    """Register an inner controller: ``factory(problem, options, plant) -> controller``."""
    CONTROLLERS.register(name, factory, options, replace=replace)


def controller_names() -> tuple[str, ...]:
    """Names of the registered inner controllers."""
    return CONTROLLERS.names()
