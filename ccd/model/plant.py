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

from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.model.calls import FlatCall, Packed, flat_slices  # noqa: F401 (importable from here)
from ccd.model.problem import Problem
from ccd.options import Options, option

__all__ = ["Discretisation", "Integrator", "SampledPlant", "one_step_map", "linearization",
           "linearize", "path_function", "path_bounds", "path_labels", "algebraic_function",
           "terminal_function",
           "Linearization", "Packed", "rollout"]

INTEGRATORS = ("rk4", "cvodes", "idas", "collocation")
ODE_ONLY = ("cvodes",)


@dataclass(frozen=True)
class Discretisation(Options):
    """How the one-step map over a sample is computed (the ``discretisation`` options).

    Parameters
    ----------
    method : {"rk4", "cvodes", "idas", "collocation"}
        ``"rk4"``: fixed-step RK4 (default; for a DAE, z is solved at every stage);
        ``"cvodes"``: SUNDIALS CVODES (ODE only); ``"idas"``: SUNDIALS IDAS (DAE or ODE);
        ``"collocation"``: Radau IIA collocation (fixed step, implicit; DAE or ODE).
    substeps : int
        RK4 steps per sample (default 20: see the module docstring).
    elements : int
        Collocation: finite elements per sample (each of degree ``degree``).
    degree : int
        Collocation: Radau points per element (order 2 degree - 1).
    newton_iterations : int
        Newton iterations of the algebraic equations (RK4 on a DAE: per stage, started from
        the last stage's z) and of the collocation equations (per element, started from the
        element's start). Unrolled in the map, which stays SX and C-code-generatable; the
        residual left is checked at every sample (``SampledPlant.Z``).
    rtol, atol : float
        CVODES/IDAS tolerances (relative, absolute).
    """

    method: Literal["rk4", "cvodes", "idas", "collocation"] = "rk4"
    # upper bounds: the symbolic map grows linearly with each (the dual tank's builds in 4 s at
    # 10**4 substeps, so 10**6 would take 7 min before any work); far beyond any need here
    substeps: int = option(20, lo=1, hi=10_000)
    elements: int = option(4, lo=1, hi=1_000)
    degree: int = option(3, lo=1, hi=9)
    newton_iterations: int = option(4, lo=1, hi=100)
    rtol: float = option(1e-10, lo=0.0, lo_open=True)
    atol: float = option(1e-10, lo=0.0, lo_open=True)


Integrator = Discretisation  # the name of earlier versions


def _symbols(problem: Problem, sym=ca.SX):
    return (sym.sym("x", problem.n_x), sym.sym("u", problem.n_u),
            sym.sym("d", problem.n_d), sym.sym("p", problem.n_p))


def _newton(problem: Problem, x, z, u, d, p, iterations: int):
    """Return z after Newton iterations on g(x, z, u, d, p) = 0 (unrolled; SX in, SX out)."""
    zs = ca.SX.sym("z", problem.n_z)
    xs, us, ds, ps = _symbols(problem)
    g = problem.g(xs, zs, us, ds, ps)
    step = ca.Function("newton_step", [xs, zs, us, ds, ps],
                       [zs - ca.solve(ca.jacobian(g, zs), g)])
    for _ in range(iterations):
        z = step(x, z, u, d, p)
    return z


def algebraic_function(problem: Problem, iterations: int = 8) -> ca.Function:
    """Build Z(x, u, d, p) -> (z, largest |residual|): z solved at a sample from the guesses.

    For an ODE, z is empty and the residual 0.
    """
    x, u, d, p = _symbols(problem)
    if not problem.n_z:
        return ca.Function("Z", [x, u, d, p], [ca.SX(0, 1), ca.SX(0)],
                           ["x", "u", "d", "p"], ["z", "residual"])
    z = _newton(problem, x, ca.DM(problem.z_guess), u, d, p, iterations)
    res = ca.mmax(ca.fabs(problem.g(x, z, u, d, p)))
    return ca.Function("Z", [x, u, d, p], [z, res], ["x", "u", "d", "p"], ["z", "residual"])


def _radau(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau IIA points and the derivative matrix of their Lagrange polynomials.

    The points are tau_1..tau_d in (0, 1]; the matrix holds the derivatives of the Lagrange
    polynomials through (0, tau_1, ..., tau_d) at tau_1..tau_d (rows: points).
    """
    tau = np.append(0.0, np.array(ca.collocation_points(degree, "radau")))
    D = np.zeros((degree, degree + 1))
    for r in range(degree + 1):
        coeffs = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                coeffs *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        D[:, r] = np.polyder(coeffs)(tau[1:])
    return tau[1:], D


def one_step_map(problem: Problem, integrator: Discretisation | str = "rk4") -> ca.Function:
    """Build F(x, u, d, p) -> x_next over one sample with zero-order hold on u and d.

    For a DAE the algebraic states are solved inside the map (consistently with x at every
    stage or collocation point), so F has the same signature for ODEs and DAEs.

    Parameters
    ----------
    problem : Problem
        Supplies the dynamics and the sample time.
    integrator : Discretisation or str
        Integration method and its settings.

    Returns
    -------
    casadi.Function
        Inputs ``x, u, d, p``; output ``x_next``. Build it once and call it many times.

    Raises
    ------
    ProblemDefinitionError
        For an ODE-only method on a DAE.
    """
    integ = Discretisation(integrator) if isinstance(integrator, str) else integrator
    if problem.n_z and integ.method in ODE_ONLY:
        raise ProblemDefinitionError(
            f"discretisation.method = {integ.method!r} integrates ODEs only; problem "
            f"{problem.name!r} has algebraic states: use 'rk4', 'idas' or 'collocation'.")
    x, u, d, p = _symbols(problem)
    tau = problem.dt
    names = (["x", "u", "d", "p"], ["x_next"])
    if integ.method == "rk4":
        z0 = ca.DM(problem.z_guess)
        if problem.n_z:
            xs, zs = ca.SX.sym("x", problem.n_x), ca.SX.sym("z", problem.n_z)
            us, ds, ps = ca.SX.sym("u", problem.n_u), ca.SX.sym("d", problem.n_d), \
                ca.SX.sym("p", problem.n_p)
            f = ca.Function("f", [xs, zs, us, ds, ps], [problem.f(xs, zs, us, ds, ps)])
        else:  # an ODE: f built on F's own symbols (2549 instructions for the dual tank,
            # against 2904 through fresh symbols)
            f_x = ca.Function("f", [x, u, d, p], [problem.f(x, z0, u, d, p)])

            def f(xa, za, ua, da, pa):
                return f_x(xa, ua, da, pa)
        h = tau / integ.substeps
        # z at the sample's start from the guesses (the algebraic function's iterations),
        # then every stage from the last one's
        xk = x
        zk = _newton(problem, x, z0, u, d, p, 2 * integ.newton_iterations) \
            if problem.n_z else z0

        def rate(xa):
            nonlocal zk
            if problem.n_z:  # z at this stage, from the last stage's
                zk = _newton(problem, xa, zk, u, d, p, integ.newton_iterations)
            return f(xa, zk, u, d, p)
        for _ in range(integ.substeps):
            k1 = rate(xk)
            k2 = rate(xk + h / 2 * k1)
            k3 = rate(xk + h / 2 * k2)
            k4 = rate(xk + h * k3)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("F", [x, u, d, p], [xk], *names)
    if integ.method == "collocation":
        return ca.Function("F", [x, u, d, p], [_collocation(problem, integ, x, u, d, p)],
                           *names)
    # SUNDIALS: the parameters (u, d, p) frozen over the sample
    q = ca.vertcat(u, d, p)
    zs = ca.SX.sym("z", problem.n_z)
    dae = {"x": x, "p": q, "ode": problem.f(x, zs, u, d, p)}
    if problem.n_z:
        dae.update(z=zs, alg=problem.g(x, zs, u, d, p))
    opts = {"abstol": integ.atol, "reltol": integ.rtol, "max_num_steps": 100000}
    sim = ca.integrator(f"F_{integ.method}", integ.method, dae, 0.0, tau, opts)
    xm, um, dm, pm = _symbols(problem, ca.MX)
    out = sim(x0=xm, z0=ca.DM(problem.z_guess), p=ca.vertcat(um, dm, pm))["xf"]
    return ca.Function("F", [xm, um, dm, pm], [out], *names)


def _collocation(problem: Problem, integ: Discretisation, x, u, d, p):
    """Radau IIA collocation over the sample: x at its end (SX, Newton unrolled)."""
    n_x, n_z, deg = problem.n_x, problem.n_z, integ.degree
    _, D = _radau(deg)
    h = problem.dt / integ.elements
    # one element's equations in V = [X_1..X_d, Z_1..Z_d] given its start x_s
    xs = ca.SX.sym("xs", n_x)
    V = ca.SX.sym("V", deg * (n_x + n_z))
    X = [V[j * n_x:(j + 1) * n_x] for j in range(deg)]
    Z = [V[deg * n_x + j * n_z: deg * n_x + (j + 1) * n_z] for j in range(deg)]
    us, ds, ps = ca.SX.sym("u", problem.n_u), ca.SX.sym("d", problem.n_d), \
        ca.SX.sym("p", problem.n_p)
    eqs = []
    for j in range(deg):
        slope = D[j, 0] * xs + sum(D[j, r + 1] * X[r] for r in range(deg))
        eqs.append(slope - h * problem.f(X[j], Z[j], us, ds, ps))
        if n_z:
            eqs.append(problem.g(X[j], Z[j], us, ds, ps))
    G = ca.vertcat(*eqs)
    newton = ca.Function("colloc_newton", [V, xs, us, ds, ps],
                         [V - ca.solve(ca.jacobian(G, V), G)])
    xk = x
    zk = ca.DM(problem.z_guess)
    for _ in range(integ.elements):
        Vk = ca.vertcat(*([xk] * deg), *([zk] * deg))
        for _ in range(integ.newton_iterations):
            Vk = newton(Vk, xk, u, d, p)
        xk = Vk[(deg - 1) * n_x: deg * n_x]  # Radau: the last point is the element's end
        if n_z:
            zk = Vk[deg * n_x + (deg - 1) * n_z:]
    return xk


@dataclass(frozen=True)
class Linearization:
    """Local affine model of the one-step map at (x_e, u_e, d_e).

    ``x_next ~ x_e + g + A dx + B du + E dd`` with ``g = F(x_e, u_e, d_e) - x_e`` the affine
    term (the point is not an equilibrium), and likewise for the path rows
    ``h ~ h_e + Hx dx + Hu du + Hd dd`` and the terminal rows ``psi ~ t + Tx dx + ...``.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    g: np.ndarray
    h: np.ndarray
    Hx: np.ndarray
    Hu: np.ndarray
    Hd: np.ndarray
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    Tx: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    Tu: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    Td: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def path_function(problem: Problem, iterations: int = 8) -> ca.Function:
    """Build h(x, u, d, p) -> the path rows at a sample (empty when the problem has none).

    The rows are the problem's path rows (required >= 0) followed by its algebraic states
    (required inside their bounds; z solved from x, u, d, p): :func:`path_bounds` gives
    every row's bounds and :func:`path_labels` their names.
    """
    x, u, d, p = _symbols(problem)
    z = algebraic_function(problem, iterations)(x, u, d, p)[0] if problem.n_z else ca.SX(0, 1)
    rows = [problem.h(x, z, u, d, p)] if problem.path is not None else []
    if problem.n_z:
        rows.append(z)
    h = ca.vertcat(*rows) if rows else ca.SX(0, 1)
    return ca.Function("h", [x, u, d, p], [h], ["x", "u", "d", "p"], ["h"])


def path_bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the rows of :func:`path_function`: [0, inf) for path rows, z's for z."""
    lb = np.concatenate([np.zeros(problem.n_path), problem.lb("algebraic")])
    ub = np.concatenate([np.full(problem.n_path, np.inf), problem.ub("algebraic")])
    return lb, ub


def path_labels(problem: Problem) -> tuple[str, ...]:
    """Names of the rows of :func:`path_function` ("path NAME", then the algebraic states)."""
    return tuple(f"path {n}" for n in problem.path_names) + problem.names("algebraic")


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
    x, u, d, p = _symbols(problem, ca.SX if F.is_a("SXFunction") else ca.MX)
    xn = F(x, u, d, p)
    hf = path_function(problem)
    h = hf(x, u, d, p)
    t = terminal_function(problem)(x, u, d, p)
    outs = [xn - x, ca.jacobian(xn, x), ca.jacobian(xn, u), ca.jacobian(xn, d),
            h, ca.jacobian(h, x), ca.jacobian(h, u), ca.jacobian(h, d),
            t, ca.jacobian(t, x), ca.jacobian(t, u), ca.jacobian(t, d)]
    return ca.Function("lin", [x, u, d, p], outs, ["x", "u", "d", "p"],
                       ["g", "A", "B", "E", "h", "Hx", "Hu", "Hd", "t", "Tx", "Tu", "Td"])


def terminal_function(problem: Problem, iterations: int = 8) -> ca.Function:
    """Build psi(x, u, d, p) -> the terminal rows at a state (z solved from x, u, d, p)."""
    x, u, d, p = _symbols(problem)
    z = algebraic_function(problem, iterations)(x, u, d, p)[0] if problem.n_z else ca.SX(0, 1)
    psi = problem.psi(x, z, p) if problem.n_terminal else ca.SX(0, 1)
    return ca.Function("psi", [x, u, d, p], [psi], ["x", "u", "d", "p"], ["psi"])


def linearize(lin, x, u, d, p) -> Linearization:
    """Evaluate a function from :func:`linearization` (or its Packed form) into arrays."""
    if isinstance(lin, Packed):
        g, A, B, E, h, Hx, Hu, Hd, t, Tx, Tu, Td = lin(x, u, d, p)
    else:
        g, A, B, E, h, Hx, Hu, Hd, t, Tx, Tu, Td = (np.array(v) for v in lin(x, u, d, p))
    return Linearization(A=A, B=B, E=E, g=g.ravel(), h=h.ravel(), Hx=Hx, Hu=Hu, Hd=Hd,
                         t=t.ravel(), Tx=Tx, Tu=Tu, Td=Td)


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


class SampledPlant:
    """The plant of a problem, sampled: what every consumer integrates and linearises.

    Built once per problem and discretisation (CasADi functions only; it holds no state that
    changes between calls).

    Attributes
    ----------
    F : casadi.Function
        One-step map ``(x, u, d, p) -> x_next`` (:func:`one_step_map`).
    path : casadi.Function
        Path rows ``(x, u, d, p) -> h`` (:func:`path_function`; algebraic states included).
    lin : casadi.Function
        Local model ``(x, u, d, p) -> (g, A, B, E, h, Hx, Hu, Hd)`` (:func:`linearization`).
    Z : casadi.Function
        ``(x, u, d, p) -> (z, residual)``: the algebraic states at a sample
        (:func:`algebraic_function`).
    """

    def __init__(self, problem: Problem, discretisation: Discretisation | str = "rk4") -> None:
        self.problem = problem
        self.discretisation = (Discretisation(discretisation) if isinstance(discretisation, str)
                               else discretisation)
        self.F = one_step_map(problem, self.discretisation)
        self.path = path_function(problem)
        self.lin = linearization(problem, self.F)
        self.Z = algebraic_function(problem)
