"""Inner controllers used inside a CCD method at every step of the mission.

An inner controller maps (k, x_k, u_prev, disturbance preview, p, controller state) to a
:class:`StepOutcome` and the next controller state. Controller state (warm starts, the
mission tube) is passed in and returned explicitly: the object holds only what was built
once per problem (CasADi functions, QP solvers).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

__all__ = ["StepOutcome", "InnerController"]


@dataclass(frozen=True)
class StepOutcome:
    """What one receding-horizon step produced.

    Attributes
    ----------
    feasible : bool
        h_k = 0 in Alg. 1 (the robust problem had a verified solution).
    reason : str
        Why the step is infeasible ("" when feasible).
    u : ndarray (n_u,)
        Input applied on the design run: u = c + K (x - x_e) + u_e with x = x_e.
    c, K, x_e, u_e : ndarray
        What the schedule stores for this step (full-state K, shape (n_u, n_x)).
    info : dict
        Diagnostics (solver status, iterations, smallest slack, rows, ...).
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
        """One step: returns the outcome and the next controller state."""
