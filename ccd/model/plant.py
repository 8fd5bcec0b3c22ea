"""Plant integration: the one-step map over a sample, and its linearisation.

The one-step map F(x, u, d, p) integrates dx/dt = f(x, u, d, p) over one sample tau with u and
d held constant (zero-order hold). Its Jacobians give the exact discretisation of the local
linear model used by the robust MPC (Nash, Pangborn, Jain, Alg. 1, "linearize ... discretize"):

    F(x, u, d) ~ F(x_e, u_e, d_e) + A (x - x_e) + B (u - u_e) + E (d - d_e)

The default integrator is fixed-step RK4 with ``substeps`` steps per sample: its cost is fixed
and it differentiates cheaply. The dual tank's tank mode -(m_m - m_e)/M_r reaches about
-4 1/s at M_r = 0.1 kg, so explicit Euler at 1 s diverges; RK4 at tau/20 is well inside its
stability region (|h lambda| = 0.2 < 2.78). CasADi's ``cvodes`` (BDF, adaptive) is offered as a
reference and for deployment runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from ccd.model.problem import Problem, _as_vector
from ccd.options import Options, option

__all__ = ["Discretisation", "Integrator", "SampledPlant", "one_step_map", "linearization",
           "linearize", "path_function", "Linearization", "Packed", "rollout"]

INTEGRATORS = ("rk4", "cvodes")


@dataclass(frozen=True)
class Discretisation(Options):
    """How the one-step map over a sample is computed (the ``discretisation`` options).

    Parameters
    ----------
    method : {"rk4", "cvodes"}
        Fixed-step RK4 (default) or CasADi's SUNDIALS CVODES.
    substeps : int
        RK4 steps per sample (default 20: see the module docstring).
    rtol, atol : float
        CVODES tolerances (relative, absolute).
    """

    method: Literal["rk4", "cvodes"] = "rk4"
    substeps: int = option(20, lo=1)
    rtol: float = option(1e-10, lo=0.0, lo_open=True)
    atol: float = option(1e-10, lo=0.0, lo_open=True)


Integrator = Discretisation  # the name of earlier versions


def _symbols(problem: Problem) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    return (ca.SX.sym("x", problem.n_x), ca.SX.sym("u", problem.n_u),
            ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p))


def one_step_map(problem: Problem, integrator: Discretisation | str = "rk4") -> ca.Function:
    """Build F(x, u, d, p) -> x_next over one sample with zero-order hold on u and d.

    Parameters
    ----------
    problem : Problem
        Supplies the dynamics and the sample time.
    integrator : Integrator or {"rk4", "cvodes"}
        Integration method.

    Returns
    -------
    casadi.Function
        Inputs ``x, u, d, p``; output ``x_next``. Build it once and call it many times.
    """
    integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
    x, u, d, p = _symbols(problem)
    f = ca.Function("f", [x, u, d, p], [_as_vector(problem.dynamics(x, u, d, p))])
    tau = problem.dt
    if integ.method == "rk4":
        h = tau / integ.substeps
        xk = x
        for _ in range(integ.substeps):
            k1 = f(xk, u, d, p)
            k2 = f(xk + h / 2 * k1, u, d, p)
            k3 = f(xk + h / 2 * k2, u, d, p)
            k4 = f(xk + h * k3, u, d, p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("F", [x, u, d, p], [xk], ["x", "u", "d", "p"], ["x_next"])
    # cvodes: a DAE with parameters (u, d, p) frozen over the sample.
    q = ca.vertcat(u, d, p)
    dae = {"x": x, "p": q, "ode": f(x, u, d, p)}
    opts = {"abstol": integ.atol, "reltol": integ.rtol, "max_num_steps": 100000}
    sim = ca.integrator("F_cvodes", "cvodes", dae, 0.0, tau, opts)
    out = sim(x0=x, p=q)["xf"]
    return ca.Function("F", [x, u, d, p], [out], ["x", "u", "d", "p"], ["x_next"])


@dataclass(frozen=True)
class Linearization:
    """Local affine model of the one-step map at (x_e, u_e, d_e).

    ``x_next ~ x_e + g + A dx + B du + E dd`` with ``g = F(x_e, u_e, d_e) - x_e`` the affine
    term (the point is not an equilibrium), and likewise for the path constraints
    ``h ~ h_e + Hx dx + Hu du + Hd dd``.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    g: np.ndarray
    h: np.ndarray
    Hx: np.ndarray
    Hu: np.ndarray
    Hd: np.ndarray


def path_function(problem: Problem) -> ca.Function:
    """Build h(x, u, d, p) -> path constraint column (empty when the problem has none)."""
    x, u, d, p = _symbols(problem)
    if problem.path is None:
        h = ca.SX(0, 1)
    else:
        h = _as_vector(problem.path(x, u, d, p))
    return ca.Function("h", [x, u, d, p], [h], ["x", "u", "d", "p"], ["h"])


def linearization(problem: Problem, F: ca.Function) -> ca.Function:
    """Build the function returning the local model of F and of the path constraints.

    Parameters
    ----------
    problem : Problem
        Supplies sizes and the path constraints.
    F : casadi.Function
        The one-step map of :func:`one_step_map`.

    Returns
    -------
    casadi.Function
        ``(x, u, d, p) -> (g, A, B, E, h, Hx, Hu, Hd)``, see :class:`Linearization`.
    """
    x, u, d, p = _symbols(problem)
    xn = F(x, u, d, p)
    hf = path_function(problem)
    h = hf(x, u, d, p)
    outs = [xn - x, ca.jacobian(xn, x), ca.jacobian(xn, u), ca.jacobian(xn, d),
            h, ca.jacobian(h, x), ca.jacobian(h, u), ca.jacobian(h, d)]
    return ca.Function("lin", [x, u, d, p], outs, ["x", "u", "d", "p"],
                       ["g", "A", "B", "E", "h", "Hx", "Hu", "Hd"])


def linearize(lin, x, u, d, p) -> Linearization:
    """Evaluate a function from :func:`linearization` (or its Packed form) into arrays."""
    if isinstance(lin, Packed):
        g, A, B, E, h, Hx, Hu, Hd = lin(x, u, d, p)
    else:
        g, A, B, E, h, Hx, Hu, Hd = (np.array(v) for v in lin(x, u, d, p))
    return Linearization(A=A, B=B, E=E, g=g.ravel(), h=h.ravel(), Hx=Hx, Hu=Hu, Hd=Hd)


def rollout(F: ca.Function, x0, U, D, p) -> np.ndarray:
    """Simulate F from x0 under input and disturbance sequences (open loop).

    Parameters
    ----------
    F : casadi.Function
        One-step map.
    x0 : array (n_x,)
    U : array (n_steps, n_u)
    D : array (n_steps, n_d)
    p : array (n_p,)

    Returns
    -------
    ndarray (n_steps + 1, n_x)
    """
    U = np.atleast_2d(U)
    n = U.shape[0]
    sim = F.mapaccum(n)
    P = np.repeat(np.asarray(p, float).reshape(-1, 1), n, axis=1)
    X = np.array(sim(np.asarray(x0, float), U.T, np.asarray(D, float).T, P))
    return np.vstack([np.asarray(x0, float).reshape(1, -1), X.T])


def flat_slices(sizes) -> list[slice]:
    """Consecutive slices of a flat vector holding pieces of the given sizes."""
    ends = np.cumsum(sizes, dtype=int)
    return [slice(int(a), int(b)) for a, b in zip([0, *ends[:-1]], ends, strict=True)]


class FlatCall:
    """Call a one-input, one-output CasADi Function through its zero-copy buffers.

    Converting numpy arguments at a CasADi call costs 20 to 60 microseconds whatever their
    size; ``Function.buffer()`` binds preallocated numpy arrays instead (under a microsecond
    per call, measured in bench/run.py). ``FlatCall(fn)(z)`` writes z into the input buffer,
    evaluates and returns a copy of the output's nonzeros. Callers that assemble the input
    piece by piece write into ``input`` and call :meth:`run`. ``stats()`` reports the last
    call (an embedded solver's success and status).
    """

    def __init__(self, fn: ca.Function) -> None:
        if fn.n_in() != 1 or fn.n_out() != 1:
            raise ValueError(f"{fn.name()}: expected one input and one output")
        self.fn = fn
        self.input = np.zeros(fn.nnz_in(0))
        self._out = np.zeros(fn.nnz_out(0))
        self._buf, self._trigger = self.fn.buffer()
        self._buf.set_arg(0, memoryview(self.input))
        self._buf.set_res(0, memoryview(self._out))

    def run(self) -> np.ndarray:
        """Evaluate on the current ``input``; a copy of the output."""
        self._trigger()
        return self._out.copy()

    def __call__(self, z) -> np.ndarray:
        self.input[:] = z
        return self.run()

    def stats(self) -> dict:
        """Statistics of the last call."""
        return self._buf.stats()


class Packed:
    """A CasADi Function called with one flat input and one flat output.

    Every numpy <-> CasADi conversion costs tens of microseconds whatever its size, so the hot
    path (one call per mission step per function) packs all inputs into one vector and reads
    all outputs from one vector, through zero-copy buffers (:class:`FlatCall`).
    ``Packed(fn)(a, b, ...)`` returns the outputs as numpy arrays of fn's shapes
    (column-major, like CasADi). ``compile=True`` compiles the flat function to C
    (``ccd.compile``).
    """

    def __init__(self, fn: ca.Function, compile: bool = False) -> None:
        sym = ca.SX if fn.is_a("SXFunction") else ca.MX
        self.in_shapes = [fn.size_in(i) for i in range(fn.n_in())]
        self.out_shapes = [fn.size_out(i) for i in range(fn.n_out())]
        n_in = sum(r * c for r, c in self.in_shapes)
        z = sym.sym("z", n_in)
        pieces, offset = [], 0
        for r, c in self.in_shapes:
            pieces.append(ca.reshape(z[offset:offset + r * c], r, c))
            offset += r * c
        outs = fn(*pieces)
        outs = [outs] if not isinstance(outs, list | tuple) else outs
        flat = ca.vertcat(*(ca.vec(ca.densify(o)) for o in outs))
        self.fn = ca.Function(f"{fn.name()}_packed", [z], [flat])
        if compile:
            from ccd.compile import compiled
            self.fn = compiled(self.fn)
        self._call = FlatCall(self.fn)
        self._in_slices = flat_slices([r * c for r, c in self.in_shapes])
        self._out_slices = flat_slices([r * c for r, c in self.out_shapes])
        self.source = fn

    def __call__(self, *args) -> list[np.ndarray]:
        """Evaluate with numpy arguments in fn's input order; outputs in fn's shapes."""
        z = self._call.input
        for a, sl in zip(args, self._in_slices, strict=True):
            z[sl] = np.ravel(a, order="F")
        flat = self._call.run()
        return [flat[sl].reshape(shape, order="F") for sl, shape in
                zip(self._out_slices, self.out_shapes, strict=True)]

    def stats(self) -> dict:
        """Statistics of the last call (for an embedded solver: its success and status)."""
        return self._call.stats()


class SampledPlant:
    """The plant of a problem, sampled: what every consumer integrates and linearises.

    Built once per problem and discretisation (CasADi functions only; it holds no state that
    changes between calls).

    Attributes
    ----------
    F : casadi.Function
        One-step map ``(x, u, d, p) -> x_next`` (:func:`one_step_map`).
    path : casadi.Function
        Path rows ``(x, u, d, p) -> h`` (:func:`path_function`).
    lin : casadi.Function
        Local model ``(x, u, d, p) -> (g, A, B, E, h, Hx, Hu, Hd)`` (:func:`linearization`).
    """

    def __init__(self, problem: Problem, discretisation: Discretisation | str = "rk4") -> None:
        self.problem = problem
        self.discretisation = (Discretisation(discretisation) if isinstance(discretisation, str)
                               else discretisation)
        self.F = one_step_map(problem, self.discretisation)
        self.path = path_function(problem)
        self.lin = linearization(problem, self.F)
