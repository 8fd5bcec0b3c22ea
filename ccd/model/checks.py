"""Checks of a problem's functions at construction: shapes, finiteness, a regular DAE.

Each user function is called once on CasADi SX symbols (it must be pure and use CasADi
operations) and evaluated at a check point inside the bounds: the middle of the initial-state,
input and design bounds, the first nominal disturbance and, for a DAE, the solution z of the
algebraic equations sought from the algebraic states' guesses. There dg/dz must be
nonsingular (index 1); a singular block is an error at construction.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ccd.errors import ProblemDefinitionError

__all__ = ["check_functions", "COND_MAX"]

COND_MAX = 1e12  # condition number of dg/dz above which the algebraic block counts as singular


def _shape(name: str, value, rows: int | None, what: str):
    shape = tuple(getattr(value, "shape", (1, 1)))
    want = (rows, 1) if rows is not None else (1, 1)
    if shape != want:
        raise ProblemDefinitionError(f"{name} returned shape {shape}; expected {want}, {what}.")


def _call(name: str, fn, signature: str):
    try:
        return fn()
    except ProblemDefinitionError:
        raise
    except Exception as exc:  # a user function failing on SX symbols
        raise ProblemDefinitionError(
            f"{name}{signature} failed on CasADi SX symbols: {exc!r}; it must be pure and use "
            "CasADi-compatible operations (ca.exp, ca.fmax, ...), not numpy/math.") from exc


def check_functions(pr) -> None:
    """Check every function of a problem (module docstring).

    Raises
    ------
    ProblemDefinitionError
        Naming the function, what it returned and what was expected.
    """
    x, z, u = ca.SX.sym("x", pr.n_x), ca.SX.sym("z", pr.n_z), ca.SX.sym("u", pr.n_u)
    d, p = ca.SX.sym("d", pr.n_d), ca.SX.sym("p", pr.n_p)
    dae = pr.n_z > 0
    sig = "(x, z, u, d, p)" if dae else "(x, u, d, p)"
    xdot = _call("dynamics", lambda: pr.f(x, z, u, d, p), sig)
    _shape("dynamics", xdot, pr.n_x, "one derivative per state")
    res = _call("alg", lambda: pr.g(x, z, u, d, p), "(x, z, u, d, p)")
    if dae:
        _shape("alg", res, pr.n_z, "one residual per algebraic state")
    obj = _call("objective", lambda: pr.objective(p, x), "(p, x0)")
    _shape("objective", obj, None, "a scalar")
    if pr.tie_break is not None:
        _shape("tie_break", _call("tie_break", lambda: pr.tie_break(p, x), "(p, x0)"), None,
               "a scalar")
    if not (math.isfinite(pr.tie_break_weight) and pr.tie_break_weight >= 0):
        raise ProblemDefinitionError(
            f"tie_break_weight = {pr.tie_break_weight!r}; expected a finite number >= 0.")
    if pr.path is not None:
        hx = _call("path", lambda: pr.h(x, z, u, d, p), sig)
        if tuple(hx.shape) != (pr.n_path, 1):
            raise ProblemDefinitionError(
                f"path returned shape {tuple(hx.shape)} but path_names has {pr.n_path} names; "
                f"expected ({pr.n_path}, 1).")
    elif pr.path_names:
        raise ProblemDefinitionError("path_names given without a path function.")
    stage = _call("stage_cost", lambda: pr.L(x, z, u, d, p), sig)
    _shape("stage_cost", stage, None, "a scalar")
    end_sig = "(x_N, z_N, p)" if dae else "(x_N, p)"
    _shape("terminal_cost", _call("terminal_cost", lambda: pr.Phi(x, z, p), end_sig), None,
           "a scalar")
    psi = _call("terminal", lambda: pr.psi(x, z, p), end_sig)
    _shape("terminal", psi, pr.n_terminal, "one value per terminal row")

    # numbers at the check point
    x_m, u_m, p_m = (pr._midpoint(g) for g in ("states", "inputs", "params"))
    d_m = pr.d_nominal[0]
    z_m = _consistent_z(pr, x, z, u, d, p, res, x_m, u_m, d_m, p_m) if dae else np.zeros(0)
    outs = {"dynamics": xdot, "stage_cost": stage, "terminal": psi,
            "terminal_cost": pr.Phi(x, z, p)}
    if pr.path is not None:
        outs["path"] = pr.h(x, z, u, d, p)
    values = ca.Function("check", [x, z, u, d, p], list(outs.values()))(x_m, z_m, u_m, d_m, p_m)
    values = values if isinstance(values, list | tuple) else [values]
    for name, value in zip(outs, values, strict=True):
        arr = np.array(value, dtype=float).ravel()
        if not np.all(np.isfinite(arr)):
            raise ProblemDefinitionError(
                f"{name} returned non-finite values {arr.tolist()} at a point inside the bounds; "
                "a math.* or float() call on a CasADi symbol gives NaN silently: use casadi "
                "functions (ca.exp, ca.sqrt, ...).")


def _consistent_z(pr, x, z, u, d, p, res, x_m, u_m, d_m, p_m) -> np.ndarray:
    """Solve g = 0 at the check point from the guesses and check that dg/dz is regular there."""
    jac = ca.jacobian(res, z)
    if ca.sprank(jac.sparsity()) < pr.n_z:
        raise ProblemDefinitionError(
            f"the algebraic block dg/dz is structurally singular (rank "
            f"{ca.sprank(jac.sparsity())} < {pr.n_z} algebraic states): the DAE must be index 1, "
            "each algebraic state determined by alg(x, z, u, d, p) = 0.")
    G = ca.Function("g", [z, ca.vertcat(x, u, d, p)], [res])
    solver = ca.rootfinder("check_z", "newton", G, {"error_on_fail": False, "max_iter": 100})
    other = np.concatenate([x_m, u_m, d_m, p_m])
    sol = solver(pr.z_guess, other)
    z_m = np.array(sol, dtype=float).ravel()
    g_at = np.array(G(z_m, other), dtype=float).ravel()
    scale = 1.0 + np.abs(np.array(G(np.zeros(pr.n_z), other), dtype=float)).max()
    if not (np.all(np.isfinite(z_m)) and np.max(np.abs(g_at)) <= 1e-8 * scale):
        raise ProblemDefinitionError(
            f"alg(x, z, u, d, p) = 0 has no solution found from the guesses "
            f"{pr.z_guess.tolist()} at the check point (largest residual "
            f"{np.max(np.abs(g_at)):.3g}); give each algebraic Signal a better guess.")
    J = np.array(ca.Function("dgdz", [z, ca.vertcat(x, u, d, p)],
                             [ca.jacobian(res, z)])(z_m, other), dtype=float)
    cond = np.linalg.cond(J) if J.size else 1.0
    if not np.isfinite(cond) or cond > COND_MAX:
        raise ProblemDefinitionError(
            f"the algebraic block dg/dz is singular at the check point (condition number "
            f"{cond:.3g} > {COND_MAX:g}; z = {z_m.tolist()}): the DAE must be index 1, each "
            "algebraic state determined by alg(x, z, u, d, p) = 0.")
    return z_m
