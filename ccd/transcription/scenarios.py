"""Direct multiple shooting of a co-design over several load scenarios at once.

One design p, one initial state x_0 and one input before the mission u_{-1} are shared by
every scenario; each scenario s has its own states X^s = [x_1^s .. x_{n_t}^s] and inputs
U^s = [u_0 .. u_{n_t-1}^s] with full preview of its own loads D^s, and the first input u_0 is
shared (non-anticipative: at t = 0 nothing of the loads has been seen). Each scenario carries
every constraint of OL CCD (Eq. 6): continuity under the one-step map, state, input, rate,
path, algebraic and terminal rows. Variables are scaled by the magnitude of their bounds so
that IPOPT sees O(1) numbers (kg/s inputs are 1e-3 while temperatures are 1e1).

With one scenario, the profile designed for, this is OL CCD's NLP (``ccd.methods.olccd``);
``ccd.methods.scenario`` builds the clairvoyant multi-scenario bound on it.

The objective is J_design(p, x_0) (with the problem's tie-break, as OL CCD minimises it) plus
the trajectory terms of one scenario (``"nominal"``, the first), of the worst scenario
(``"worst"``, through an epigraph variable) or their mean (``"mean"``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ccd.errors import ProblemDefinitionError
from ccd.model.plant import path_function
from ccd.model.problem import Problem

__all__ = ["ScenarioShooting", "ScenarioSolution", "TranscriptionSolution", "TRAJECTORY_TERMS"]

TRAJECTORY_TERMS = ("nominal", "worst", "mean")


def _scale(lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Magnitude of each variable from its bounds (1 where unbounded or zero)."""
    mags = np.where(np.isfinite(lb), np.abs(lb), 0.0)
    mags = np.maximum(mags, np.where(np.isfinite(ub), np.abs(ub), 0.0))
    return np.where(mags > 0, mags, 1.0)


def _node_functions(problem: Problem) -> dict[str, ca.Function]:
    """g, h, L (at a node) and Phi, psi (at the end) with z as an argument (SX)."""
    x, z = ca.SX.sym("x", problem.n_x), ca.SX.sym("z", problem.n_z)
    u, d, p = ca.SX.sym("u", problem.n_u), ca.SX.sym("d", problem.n_d), ca.SX.sym("p", problem.n_p)
    node = [x, z, u, d, p]
    return {"g": ca.Function("g", node, [problem.g(*node)]),
            "h": ca.Function("h", node, [problem.h(*node)]),
            "L": ca.Function("L", node, [problem.L(*node)]),
            "Phi": ca.Function("Phi", [x, z, p], [problem.Phi(x, z, p)]),
            "psi": ca.Function("psi", [x, z, p], [problem.psi(x, z, p)])}


def _midpoint(lb: np.ndarray, ub: np.ndarray, fallback: float = 0.0) -> np.ndarray:
    lo = np.where(np.isfinite(lb), lb, np.where(np.isfinite(ub), ub, fallback))
    hi = np.where(np.isfinite(ub), ub, lo)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class TranscriptionSolution:
    """Values from one solve (plain arrays) and IPOPT's verdict."""

    success: bool
    return_status: str
    objective: float
    p: np.ndarray
    x: np.ndarray      # (n_steps + 1, n_x)
    u: np.ndarray      # (n_steps, n_u)
    u0: np.ndarray     # (n_u,)
    stats: dict
    z: np.ndarray | None = None  # (n_steps + 1, n_z)


@dataclass(frozen=True)
class ScenarioSolution:
    """Values from one solve of :class:`ScenarioShooting` (plain arrays) and IPOPT's verdict.

    Attributes
    ----------
    success : bool
        IPOPT's own success flag.
    return_status : str
        IPOPT's return status.
    objective : float
        J_design(p, x_0) plus the chosen trajectory term (without the tie-break).
    p, x0, u0 : ndarray
        The shared design, initial state and input before the first step.
    x : ndarray (n_scenarios, n_steps + 1, n_x)
        Each scenario's states (x[:, 0] = x0).
    u : ndarray (n_scenarios, n_steps, n_u)
        Each scenario's inputs (u[:, 0] shared).
    z : ndarray (n_scenarios, n_steps + 1, n_z)
        Each scenario's algebraic states at the nodes.
    trajectory : ndarray (n_scenarios,)
        Each scenario's trajectory terms sum_k L tau + Phi (0 without them).
    stats : dict
        IPOPT's ``return_status``, ``iter_count``, ``success``, ``t_wall_total``.
    """

    success: bool
    return_status: str
    objective: float
    p: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    x: np.ndarray
    u: np.ndarray
    z: np.ndarray
    trajectory: np.ndarray
    stats: dict


def one_scenario(sol: ScenarioSolution, s: int = 0) -> TranscriptionSolution:
    """Return the solution's scenario s as an OL CCD solution (one input trajectory)."""
    return TranscriptionSolution(success=sol.success, return_status=sol.return_status,
                                 objective=sol.objective, p=sol.p, x=sol.x[s], u=sol.u[s],
                                 u0=sol.u0, stats=sol.stats, z=sol.z[s])


class ScenarioShooting:
    """Build the multi-scenario co-design NLP once; :meth:`solve` may be called repeatedly.

    Parameters
    ----------
    problem : Problem
    F : casadi.Function
        One-step map (``ccd.model.plant.one_step_map``).
    profiles : sequence of arrays (n_steps, n_d)
        The scenarios' loads, each fully previewed; the first is the nominal one.
    ipopt_options : dict, optional
        Passed to IPOPT (``max_iter``, ``tol``, ``print_level`` ...).
    trajectory : {"nominal", "worst", "mean"}
        Which scenarios' trajectory terms enter the objective (module docstring).
    fixed : tuple (p, x0), optional
        Hold the design and the initial state at these values (the bound for that hardware).
    threads : int, optional
        Threads evaluating the shooting intervals (default: all cores).

    Raises
    ------
    ProblemDefinitionError
        For no profile, a profile of the wrong shape or an unknown trajectory term.
    """

    def __init__(self, problem: Problem, F: ca.Function, profiles: Sequence[np.ndarray],
                 ipopt_options: dict | None = None, trajectory: str = "nominal",
                 fixed: tuple[np.ndarray, np.ndarray] | None = None,
                 threads: int | None = None) -> None:
        if trajectory not in TRAJECTORY_TERMS:
            raise ProblemDefinitionError(
                f"trajectory = {trajectory!r}; expected one of {', '.join(TRAJECTORY_TERMS)}.")
        profiles = [np.asarray(D, float) for D in profiles]
        if not profiles:
            raise ProblemDefinitionError("profiles is empty; expected one scenario at least.")
        shape = (problem.n_steps, problem.n_d)
        for i, D in enumerate(profiles):
            if D.shape != shape:
                raise ProblemDefinitionError(
                    f"profiles[{i}] has shape {D.shape}; expected {shape}.")
        self.problem = pr = problem
        self.n_scenarios = S = len(profiles)
        self.trajectory = trajectory
        n, nx, nu, npar, nz = pr.n_steps, pr.n_x, pr.n_u, pr.n_p, pr.n_z
        x_lb, x_ub = pr.lb("states"), pr.ub("states")
        u_lb, u_ub = pr.lb("inputs"), pr.ub("inputs")
        p_lb, p_ub = pr.lb("params"), pr.ub("params")
        z_lb, z_ub = pr.lb("algebraic"), pr.ub("algebraic")
        # the scaling of OL CCD's transcription (IPOPT sees O(1) numbers)
        self._sx = _scale(np.minimum(x_lb, pr.x0_lb), np.maximum(x_ub, pr.x0_ub))
        self._su = _scale(u_lb, u_ub)
        self._sp = _scale(p_lb, p_ub)
        sz = np.maximum(_scale(z_lb, z_ub), np.abs(pr.z_guess))
        self._sz = np.where(sz > 0, sz, 1.0)

        opti = ca.Opti()
        Ps, X0s, U0s = opti.variable(npar), opti.variable(nx), opti.variable(nu)
        Ufirst = opti.variable(nu)  # u_0, shared by every scenario (non-anticipative)
        Xn = [opti.variable(nx, n) for _ in range(S)]           # x_1 .. x_n per scenario
        Ur = [opti.variable(nu, n - 1) if n > 1 else None for _ in range(S)]
        Zv = [opti.variable(nz, n + 1) if nz else None for _ in range(S)]
        P = self._sp * Ps
        X0 = self._sx * X0s
        sx, su = ca.diag(self._sx), ca.diag(self._su)
        Xs_all = [ca.horzcat(X0s, Xn[s]) for s in range(S)]     # scaled, (nx, n + 1)
        Us_all = [ca.horzcat(Ufirst, Ur[s]) if n > 1 else Ufirst for s in range(S)]
        X = [sx @ Xs_all[s] for s in range(S)]
        U = [su @ Us_all[s] for s in range(S)]
        Z = [ca.diag(self._sz) @ Zv[s] if nz else ca.MX(0, n + 1) for s in range(S)]
        D = [Dk.T for Dk in profiles]                              # (n_d, n)

        threads = threads or os.cpu_count() or 1
        m = S * n
        Fmap = F.map(m, "thread", threads) if threads > 1 else F.map(m)
        nxt = Fmap(ca.horzcat(*(X[s][:, :-1] for s in range(S))), ca.horzcat(*U),
                   np.hstack(D), ca.repmat(P, 1, m))
        # continuity, scaled like the states
        opti.subject_to(ca.horzcat(*Xn) == ca.diag(1 / self._sx) @ nxt)
        # shared variables' bounds (scaled, simple bounds for IPOPT)
        opti.subject_to(opti.bounded(pr.x0_lb / self._sx, X0s, pr.x0_ub / self._sx))
        opti.subject_to(opti.bounded(u_lb / self._su, U0s, u_ub / self._su))
        opti.subject_to(opti.bounded(u_lb / self._su, Ufirst, u_ub / self._su))
        opti.subject_to(opti.bounded(p_lb / self._sp, Ps, p_ub / self._sp))
        if fixed is not None:
            p_fix, x0_fix = (np.asarray(v, float).reshape(-1) for v in fixed)
            opti.subject_to(Ps == p_fix / self._sp)
            opti.subject_to(X0s == x0_fix / self._sx)
        du = pr.du_max
        fns = _node_functions(pr)
        hmap = (fns["h"].map(n) if nz else path_function(pr).map(n)) if pr.n_path else None
        stage = fns["L"].map(n) if pr.has_trajectory_cost else None
        traj_terms = []
        for s in range(S):
            for i in range(nx):
                if np.isfinite(x_lb[i]) or np.isfinite(x_ub[i]):
                    opti.subject_to(opti.bounded(x_lb[i] / self._sx[i], Xn[s][i, :],
                                                 x_ub[i] / self._sx[i]))
            if Ur[s] is not None:
                for i in range(nu):
                    opti.subject_to(opti.bounded(u_lb[i] / self._su[i], Ur[s][i, :],
                                                 u_ub[i] / self._su[i]))
            # rates: the first (u_0 - u_{-1}) is shared, so it is constrained once
            dU = Us_all[s][:, 1:] - Us_all[s][:, :-1] if n > 1 else None
            if s == 0:
                dU = ca.horzcat(Ufirst - U0s, dU) if dU is not None else Ufirst - U0s
            for i in range(nu):
                if np.isfinite(du[i]) and dU is not None:
                    opti.subject_to(opti.bounded(-du[i] / self._su[i], dU[i, :],
                                                 du[i] / self._su[i]))
            Prep = ca.repmat(P, 1, n)
            if nz:  # z at every node, g = 0 there (the last node holds the last u and d)
                U1 = ca.horzcat(U[s], U[s][:, -1])
                D1 = np.hstack([D[s], D[s][:, -1:]])
                opti.subject_to(ca.vec(fns["g"].map(n + 1)(X[s], Z[s], U1, D1,
                                                           ca.repmat(P, 1, n + 1))) == 0)
                for i in range(nz):
                    if np.isfinite(z_lb[i]) or np.isfinite(z_ub[i]):
                        opti.subject_to(opti.bounded(z_lb[i] / self._sz[i], Zv[s][i, :],
                                                     z_ub[i] / self._sz[i]))
            if hmap is not None:
                h = (hmap(X[s][:, :-1], Z[s][:, :-1], U[s], D[s], Prep) if nz
                     else hmap(X[s][:, :-1], U[s], D[s], Prep))
                opti.subject_to(ca.vec(h) >= 0)
            if pr.n_terminal:
                psi = fns["psi"](X[s][:, -1], Z[s][:, -1], P)
                t_lb, t_ub = pr.lb("terminal_rows"), pr.ub("terminal_rows")
                for i in range(pr.n_terminal):
                    opti.subject_to(opti.bounded(t_lb[i], psi[i], t_ub[i]))
            if stage is not None:
                traj_terms.append(pr.dt * ca.sum2(stage(X[s][:, :-1], Z[s][:, :-1], U[s], D[s],
                                                        Prep))
                                  + fns["Phi"](X[s][:, -1], Z[s][:, -1], P))
        cost = pr.design_objective(P, X0)
        self._epigraph = None
        if traj_terms:
            if trajectory == "nominal":
                cost = cost + traj_terms[0]
            elif trajectory == "mean":
                cost = cost + sum(traj_terms) / S
            else:  # the worst scenario's, through an epigraph variable
                t = opti.variable()
                for term in traj_terms:
                    opti.subject_to(t >= term)
                cost = cost + t
                self._epigraph = t
        opti.minimize(cost)
        opts = {"print_level": 0, "max_iter": 3000, "tol": 1e-9, "acceptable_tol": 1e-6,
                "mu_strategy": "adaptive", "bound_relax_factor": 0.0}
        opts.update(ipopt_options or {})
        opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes"}, opts)
        self.opti = opti
        self._vars = (Ps, X0s, U0s, Ufirst, Xn, Ur, Zv)
        self._profiles = profiles

    def default_guess(self) -> dict[str, np.ndarray]:
        """Guess from the bounds alone: midpoints held in time, the same for every scenario.

        Returns
        -------
        dict
            ``p``, ``u0`` (n_u,), ``x`` (n_steps + 1, n_x), ``u`` (n_steps, n_u) and ``z``
            (n_steps + 1, n_z); :meth:`solve` also takes per-scenario arrays (a leading axis).
        """
        pr = self.problem
        x0 = _midpoint(pr.x0_lb, pr.x0_ub)
        u = _midpoint(pr.lb("inputs"), pr.ub("inputs"))
        p = _midpoint(pr.lb("params"), pr.ub("params"))
        z = np.zeros(0)
        if pr.n_z:
            from ccd.model.plant import algebraic_function
            z = np.array(algebraic_function(pr)(x0, u, pr.d_nominal[0], p)[0]).ravel()
        return {"p": p, "x": np.tile(x0, (pr.n_steps + 1, 1)), "u": np.tile(u, (pr.n_steps, 1)),
                "u0": u, "z": np.tile(z, (pr.n_steps + 1, 1))}

    def _per_scenario(self, value, shape) -> np.ndarray:
        arr = np.asarray(value, float)
        if arr.ndim == len(shape):
            arr = np.broadcast_to(arr, (self.n_scenarios, *shape))
        return arr

    def solve(self, guess: dict[str, np.ndarray] | None = None) -> ScenarioSolution:
        """Solve from a guess (:meth:`default_guess`'s keys); never raises on failure."""
        pr, S = self.problem, self.n_scenarios
        n = pr.n_steps
        g = dict(self.default_guess())
        g.update(guess or {})
        Ps, X0s, U0s, Ufirst, Xn, Ur, Zv = self._vars
        x = self._per_scenario(g["x"], (n + 1, pr.n_x))
        u = self._per_scenario(g["u"], (n, pr.n_u))
        self.opti.set_initial(Ps, np.asarray(g["p"], float) / self._sp)
        self.opti.set_initial(X0s, x[0, 0] / self._sx)
        self.opti.set_initial(U0s, np.asarray(g["u0"], float) / self._su)
        self.opti.set_initial(Ufirst, u[0, 0] / self._su)
        for s in range(S):
            self.opti.set_initial(Xn[s], (x[s, 1:] / self._sx).T)
            if Ur[s] is not None:
                self.opti.set_initial(Ur[s], (u[s, 1:] / self._su).T)
            if pr.n_z:
                z = self._per_scenario(g["z"], (n + 1, pr.n_z))
                self.opti.set_initial(Zv[s], (z[s] / self._sz).T)
        try:
            sol = self.opti.solve()
            val, stats = sol.value, sol.stats()
        except RuntimeError:
            val, stats = self.opti.debug.value, self.opti.stats()
        status = str(stats.get("return_status", "unknown"))
        p = np.array(val(Ps)).ravel() * self._sp
        x0 = np.array(val(X0s)).ravel() * self._sx
        u0 = np.array(val(U0s)).ravel() * self._su
        u_first = np.array(val(Ufirst)).ravel() * self._su
        xs = np.empty((S, n + 1, pr.n_x))
        us = np.empty((S, n, pr.n_u))
        zs = np.zeros((S, n + 1, pr.n_z))
        for s in range(S):
            xs[s, 0] = x0
            xs[s, 1:] = np.array(val(Xn[s])).reshape(pr.n_x, n).T * self._sx
            us[s, 0] = u_first
            if Ur[s] is not None:
                us[s, 1:] = np.array(val(Ur[s])).reshape(pr.n_u, n - 1).T * self._su
            if pr.n_z:
                zs[s] = np.array(val(Zv[s])).reshape(pr.n_z, n + 1).T * self._sz
        traj = np.zeros(S)
        if pr.has_trajectory_cost:
            from ccd.model.cost import Costs
            costs = Costs(pr)
            traj = np.array([costs.trajectory(xs[s], zs[s], us[s], self._profiles[s], p)
                             for s in range(S)])
        term = {"nominal": traj[0], "worst": np.max(traj), "mean": np.mean(traj)}[self.trajectory]
        obj = float(pr.objective(ca.DM(p), ca.DM(x0))) + float(term)
        keep = {k: stats[k] for k in ("return_status", "iter_count", "success", "t_wall_total")
                if k in stats}
        return ScenarioSolution(success=bool(stats.get("success", False)), return_status=status,
                                objective=obj, p=p, x0=x0, u0=u0, x=xs, u=us, z=zs,
                                trajectory=traj, stats=keep)
