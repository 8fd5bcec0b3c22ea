"""Options of the robust MPC (``controller.*``), the effective ``compile`` and ``tube_kernel``.

One frozen dataclass, validated by ``ccd.options`` before any work starts (types, ranges) and
by :meth:`RMPCOptions.check` (back-offs, weights); ``ccd.control.rmpc`` uses it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ccd.control.protocol import ControllerOptions
from ccd.control.rows import row_groups
from ccd.errors import CCDError, ProblemDefinitionError, unknown_name
from ccd.model.problem import Problem
from ccd.options import option

__all__ = ["RMPCOptions", "resolve_compile", "resolve_tube_kernel"]


def resolve_compile(value: bool | None) -> bool:
    """Return the effective ``compile`` option (None: ``ccd.compile.default_compile()``).

    An explicit True without a C compiler is False in effect (and so recorded).
    """
    from ccd.compile import compiler_available, default_compile
    if value is None:
        return default_compile()
    return bool(value) and compiler_available() is not None


def resolve_tube_kernel(options: RMPCOptions) -> bool:
    """Return whether the mission tube's margins come from the compiled kernel, in effect.

    False with the horizon tube (it has no margins to compute). None: when ``compile`` is in
    effect and the kernel builds here with its vector path (``ccd.control.tube``); True: the
    kernel or an error; False: numpy's.

    Raises
    ------
    CCDError
        ``tube_kernel=True`` where the kernel cannot be built or has no vector path (a
        worker told to compute as its parent does, on a machine that cannot).
    """
    if options.tube != "mission" or options.tube_kernel is False:
        return False
    if options.tube_kernel is None and not resolve_compile(options.compile):
        return False  # (nothing is built where compiling is off)
    from ccd.control.tube import kernel_status
    status = kernel_status()
    if options.tube_kernel is None:
        return status is None
    if status is not None:
        import socket
        raise CCDError(f"option tube_kernel = True, but on {socket.gethostname()} {status}; "
                       "expected a machine where it builds (a run's workers are given the "
                       "value its client resolved; or tube_kernel = false: numpy's margins)")
    return True


@dataclass(frozen=True)
class RMPCOptions(ControllerOptions):
    """Options of the robust MPC (``controller.*``).

    Parameters
    ----------
    horizon : int
        Prediction horizon N_p (samples); default 10.
    solver : {"daqp", "qpoases", "ipopt"}
        ``"daqp"``: the exact QP by DAQP, a dual active-set solver for small dense QPs,
        through CasADi's conic interface (default, fastest); ``"qpoases"``: the same QP by
        qpOASES (the same solution to round-off, about 4x slower per QP); ``"ipopt"``: the
        same robust problem built symbolically in CasADi Opti and solved by IPOPT (the paper's
        YALMIP + IPOPT route; a reference, tens of times slower).
    tube : {"horizon", "mission"}
        ``"horizon"``: robust over the N_p-step horizon only (the paper, Eq. 5).
        ``"mission"``: also robust to the deviation accumulated since the mission began.
    bryson : bool
        Scale the LQR and rMPC weights by the signals' ranges (Bryson's rule): Q_ii =
        q_i / range(x_i)^2, R_jj = r_j / range(u_j)^2. With ``False`` the weights are the raw
        multipliers (docs/robust-mpc.md: unscaled weights saturate the deployed loop).
    lqr_q, lqr_r, cost_r : mapping name -> float, optional
        Multipliers of the LQR state weights, LQR input weights and the rMPC effort weights
        R of J_u = sum c_i' R c_i (default 1 for every signal; lqr_r and cost_r > 0).
    check_tol : float
        Largest violation (in units of each row's range) accepted when the returned C is
        checked against the tightened rows; above it the step is infeasible.
    curvature : bool
        ``tube="mission"`` only: add to the tube, every step, a box for the linearisation
        error, 0.5 D'|H_i|D per state i with H_i the Hessian of the one-step map in (x, u, d)
        at the design run and D the tube's half-widths (an estimate). Off by default
        (docs/robust-mpc.md).
    backoff : mapping name -> (float, float), optional
        Extra tightening of every predicted row of a group, (lower, upper) in the row's units
        (a single float: both sides). Groups: a state or input name, ``"rate NAME"``,
        ``"path NAME"``, an algebraic state's name, ``"terminal NAME"``. rCCD's ``calibrate``
        sizes them (docs/robust-mpc.md).
    linearization : {"step", "trajectory"}
        ``"step"``: one linearisation at (x_k, u_{k-1}, d_k) held over the horizon (Alg. 1);
        ``"trajectory"``: one per horizon step, at the points of the previous step's plan
        (its inputs shifted by one, the states re-simulated on the nonlinear plant from x_k
        under the previewed loads), so the rows follow the plant's nonlinearity along the
        horizon; still one QP per step. The feedback gain is the LQR gain of the first
        point's model. What linearisation error remains is the back-off's to cover
        (``calibrate``; docs/robust-mpc.md).
    output_cost : mapping name -> float, optional
        A quadratic stage cost on named rows, added to the effort cost: sum over the horizon
        of q (y / scale)^2 for each named row group y (a state, an input, ``"path NAME"``, an
        algebraic state; scale as the rows': a state's range, ...), at the centre of W. So
        closed-loop performance (a body's acceleration, a temperature's deviation) enters the
        controller as well as the design. Default none: the paper's effort cost alone.
    compile : bool, optional
        Compile the per-step CasADi functions to C (cached on disk, ``ccd.compile``).
        Default None: when a C compiler is found, unless the environment sets
        ``CCD_COMPILE=0`` (which changes this default only); the effective value is recorded
        in a result's ``stats["options"]``. The CasADi functions give the same bits compiled
        or not; the mission tube's margins follow ``tube_kernel``.
    tube_kernel : bool, optional
        With ``tube="mission"``: compute each step's margins and shifts by the compiled kernel
        (``ccd/control/tube_kernel.c``, built into the same cache at first use; one pass, no
        product matrix: a mission-tube evaluation about 12 % faster, docs/performance.md)
        instead of numpy's product and sums. The two differ in the last bits (sums in another
        order), so a run keeps to one: the effective value is recorded in
        ``stats["options"]``, compared on ``resume``, and given to workers. Default None: the
        kernel where ``compile`` is in effect and the kernel builds with its vector path
        (AVX2 and FMA; elsewhere numpy's is faster); True: the kernel, or an error where it
        cannot be had; False: numpy's.
    """

    horizon: int = option(10, lo=1)
    solver: Literal["daqp", "qpoases", "ipopt"] = "daqp"
    tube: Literal["horizon", "mission"] = "horizon"
    bryson: bool = True
    lqr_q: Mapping[str, float] | None = None
    lqr_r: Mapping[str, float] | None = None
    cost_r: Mapping[str, float] | None = None
    check_tol: float = option(1e-8, lo=0.0, lo_open=True)
    curvature: bool = False
    backoff: Mapping[str, float | tuple[float, float]] | None = None
    compile: bool | None = None
    tube_kernel: bool | None = None
    linearization: Literal["step", "trajectory"] = "step"
    output_cost: Mapping[str, float] | None = None

    def check(self) -> None:
        """Back-off values: a float >= 0 or a pair of them."""
        for key, value in dict(self.backoff or {}).items():
            _backoff_pair(key, value)
        for name in ("lqr_r", "cost_r"):
            for key, value in dict(getattr(self, name) or {}).items():
                if not value > 0:
                    raise ProblemDefinitionError(
                        f"option {name}[{key!r}] = {value!r}; expected a number > 0 (R must "
                        "be positive definite).")
        for key, value in dict(self.output_cost or {}).items():
            if not value >= 0:
                raise ProblemDefinitionError(
                    f"option output_cost[{key!r}] = {value!r}; expected a number >= 0.")
        for key, value in dict(self.lqr_q or {}).items():
            if value < 0:
                raise ProblemDefinitionError(
                    f"option lqr_q[{key!r}] = {value!r}; expected a number >= 0.")

    def backoffs(self, problem: Problem) -> dict[str, tuple[float, float]]:
        """Back-offs (lower, upper) per row group, in the rows' units.

        The row groups are those of ``ccd.control.rows.row_groups``: a state, an input,
        ``"rate NAME"``, ``"path NAME"``, an algebraic state, ``"terminal NAME"``.

        Raises
        ------
        UnknownNameError
            For a key that names no row group of the problem.
        """
        groups = row_groups(problem)
        out = {}
        for key, value in dict(self.backoff or {}).items():
            if key not in groups:
                raise unknown_name("backoff row", key, groups)
            out[key] = tuple(float(v) for v in _backoff_pair(key, value))
        return out


def _backoff_pair(key: str, value) -> np.ndarray:
    """(lower, upper) back-off from a float or a pair, checked (both >= 0, finite)."""
    try:
        pair = np.broadcast_to(np.asarray(value, float), (2,))
    except (TypeError, ValueError):
        pair = np.zeros(0)
    if pair.size != 2 or not np.all(np.isfinite(pair)) or np.any(pair < 0):
        raise ProblemDefinitionError(
            f"backoff[{key!r}] = {value!r}; expected a float >= 0 or a pair (lower, upper) of "
            "floats >= 0 in the state's units.")
    return pair
