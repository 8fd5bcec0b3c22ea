"""Deployed policies: what a design runs online, with no optimisation, and what a file stores.

Two kinds:

- ``"affine"`` (:class:`AffineSchedule`, rCCD's output; Alg. 1 line 17):
  u_k = clip(c_k + K_k (x_k - x_e_k) + u_e_k, u_lb, u_ub) with the measured state x_k;
- ``"open_loop"`` (:class:`OpenLoop`, OL CCD's output): u_k as planned, whatever the state.

Deployment (``ccd.simulate``, ``ccd.robustness``, ``ccd.adversarial``) and the tube generators
all go through :meth:`Policy.inputs` and :meth:`Policy.deviation_map`: the law is written once,
here. The deviation map of step k is the linearised deployed loop around the design run,
e_{k+1} = Phi_k e_k + E_k w_k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from ccd.errors import CCDError

__all__ = ["Policy", "AffineSchedule", "OpenLoop", "POLICY_KINDS", "policy_from_arrays"]


class Policy(Protocol):
    """Protocol of a deployed policy."""

    kind: ClassVar[str]

    @property
    def n_steps(self) -> int:
        """Number of mission steps the policy covers."""

    def inputs(self, k: int, x: np.ndarray, u_lb: np.ndarray, u_ub: np.ndarray) -> np.ndarray:
        """Input at step k for measured states x (n_x,) or (n_draws, n_x), clipped."""

    def deviation_map(self, k: int, lin_fn, x_nom: np.ndarray, u_nom: np.ndarray,
                      d: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Phi_k, E_k) of the linearised deployed loop at step k of the design run."""

    def arrays(self) -> dict[str, np.ndarray]:
        """Return what a file stores of the policy (name -> array)."""


def _lin(lin_fn, x, u, d, p):
    from ccd.model.plant import linearize
    return linearize(lin_fn, x, u, d, p)


@dataclass(frozen=True)
class AffineSchedule:
    """Per-step feedforward and feedback: u_k = clip(c_k + K_k (x_k - x_e_k) + u_e_k).

    Arrays: c (n_steps, n_u), K (n_steps, n_u, n_x) full-state gains, x_e (n_steps, n_x),
    u_e (n_steps, n_u).
    """

    c: np.ndarray
    K: np.ndarray
    x_e: np.ndarray
    u_e: np.ndarray
    kind: ClassVar[str] = "affine"
    FIELDS: ClassVar[tuple[str, ...]] = ("c", "K", "x_e", "u_e")

    @property
    def n_steps(self) -> int:
        """Number of mission steps the schedule covers."""
        return int(self.c.shape[0])

    def inputs(self, k: int, x: np.ndarray, u_lb: np.ndarray, u_ub: np.ndarray) -> np.ndarray:
        """Return the deployed input at step k for measured state(s) x."""
        u = self.c[k] + (np.asarray(x) - self.x_e[k]) @ self.K[k].T + self.u_e[k]
        return np.clip(u, u_lb, u_ub)

    def raw_inputs(self, k: int, x: np.ndarray) -> np.ndarray:
        """Return the law at step k before its clip to the input bounds (x: (n_x,) or (n, n_x))."""
        return self.c[k] + (np.asarray(x) - self.x_e[k]) @ self.K[k].T + self.u_e[k]

    def input(self, k: int, x: np.ndarray, u_lb: np.ndarray, u_ub: np.ndarray) -> np.ndarray:
        """One state's input (the name of earlier versions)."""
        return self.inputs(k, x, u_lb, u_ub)

    def deviation_map(self, k, lin_fn, x_nom, u_nom, d, p):
        """Phi_k = A_k + B_k K_k at the schedule's own point (x_e_k, u_e_k, d_k)."""
        lin = _lin(lin_fn, self.x_e[k], self.u_e[k], d, p)
        return lin.A + lin.B @ self.K[k], lin.E

    def arrays(self) -> dict[str, np.ndarray]:
        """c, K, x_e, u_e."""
        return {k: np.asarray(getattr(self, k), float) for k in self.FIELDS}


@dataclass(frozen=True)
class OpenLoop:
    """The planned input sequence u (n_steps, n_u), applied whatever the state."""

    u: np.ndarray
    kind: ClassVar[str] = "open_loop"
    FIELDS: ClassVar[tuple[str, ...]] = ("u",)

    @property
    def n_steps(self) -> int:
        """Number of mission steps the sequence covers."""
        return int(self.u.shape[0])

    def inputs(self, k: int, x: np.ndarray, u_lb: np.ndarray, u_ub: np.ndarray) -> np.ndarray:
        """u_k, broadcast to the shape of the states given."""
        x = np.asarray(x)
        u = np.clip(self.u[k], u_lb, u_ub)
        return np.broadcast_to(u, (*x.shape[:-1], u.size)).copy()

    def raw_inputs(self, k: int, x: np.ndarray) -> np.ndarray:
        """Return u_k as planned, before the clip to the input bounds, shaped like the states."""
        x = np.asarray(x)
        return np.broadcast_to(self.u[k], (*x.shape[:-1], self.u.shape[1])).copy()

    def deviation_map(self, k, lin_fn, x_nom, u_nom, d, p):
        """Phi_k = A_k at the design run (no feedback)."""
        lin = _lin(lin_fn, x_nom[k], u_nom[k], d, p)
        return lin.A, lin.E

    def arrays(self) -> dict[str, np.ndarray]:
        """U."""
        return {"u": np.asarray(self.u, float)}


POLICY_KINDS: dict[str, Any] = {AffineSchedule.kind: AffineSchedule, OpenLoop.kind: OpenLoop}


def policy_from_arrays(kind: str, arrays: dict[str, np.ndarray]):
    """Rebuild a policy from what a file stores.

    Raises
    ------
    CCDError
        For an unknown kind or a missing array.
    """
    from ccd.errors import unknown_name
    if kind not in POLICY_KINDS:
        raise unknown_name("policy kind", kind, POLICY_KINDS)
    cls = POLICY_KINDS[kind]
    missing = [f for f in cls.FIELDS if f not in arrays]
    if missing:
        raise CCDError(f"policy {kind!r} needs arrays {list(cls.FIELDS)}; missing {missing}.")
    return cls(**{f: np.asarray(arrays[f], float) for f in cls.FIELDS})
