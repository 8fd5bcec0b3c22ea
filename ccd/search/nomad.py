"""NOMAD 4 (mesh adaptive direct search, through PyNomadBBO) as an outer search.

Points are evaluated in blocks (BB_MAX_BLOCK_SIZE): the calling method dispatches a block to
its process pool. The block size does not depend on the number of workers, so a seed gives the
same result for any number of them. NOMAD's random generator is process-global: it is reset
and seeded before each run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccd.options import option
from ccd.search import SEED_MAX, SearchOptions, SearchOutcome, register_search

__all__ = ["NomadOptions", "Nomad"]


@dataclass(frozen=True)
class NomadOptions(SearchOptions):
    """Options of NOMAD (``search.*``; ``max_evals`` and ``seed`` from SearchOptions).

    Parameters
    ----------
    block_size : int
        Points per block (BB_MAX_BLOCK_SIZE), evaluated in parallel by the method.
    frame : float
        Initial frame size as a share of each variable's range.
    min_frame : float
        Minimum frame size as a share of each variable's range (convergence).
    params : tuple of str
        Extra NOMAD parameters, given after ccd's own (which they override), e.g.
        ``("QUAD_MODEL_SEARCH true",)`` to restore NOMAD's quadratic-model search.
    """

    block_size: int = option(8, lo=1, hi=SEED_MAX)  # a C int in NOMAD (2^31 segfaulted it)
    frame: float = option(0.05, lo=0.0, hi=1.0, lo_open=True)
    min_frame: float = option(1e-4, lo=0.0, hi=1.0, lo_open=True)
    params: tuple[str, ...] = ()

    def check(self) -> None:
        """Check ``params`` against NOMAD's names and by a trial run (``ccd.nomad_params``)."""
        if self.params:
            from ccd.nomad_params import check
            check(self.params, "option params")  # build() puts "search." in front


class Nomad:
    """The NOMAD search (see the module docstring)."""

    def __init__(self, options: NomadOptions) -> None:
        self.options = options

    def minimize(self, evaluate_block, start, lb, ub, budget, seed, *,
                 stop_if_feasible=False, extreme_barrier=False) -> SearchOutcome:
        """Run NOMAD from ``start`` inside [lb, ub] for at most ``budget`` evaluations."""
        import PyNomad
        opt = self.options
        stopped, raised = [], []

        def blackbox(block) -> list[bool]:
            points = []
            for i in range(block.size()):
                x = block.get_x(i)
                points.append(np.array([x.get_coord(j) for j in range(x.size())]))
            try:
                results = None if stopped else evaluate_block(points)
            except BaseException as exc:  # re-raised after NOMAD returns
                # an exception must not cross NOMAD's C++ callback (the process crashes or
                # hangs there): the search is stopped, and it is raised once NOMAD is out
                raised.append(exc)
                results = None
            if results is None:
                stopped.append(True)
                for i in range(block.size()):
                    block.get_x(i).setBBO(b"inf 1")
                return [False] * block.size()
            ok = []
            for i, r in enumerate(results):  # None: not evaluated (the method's budget)
                f, h = (np.inf, 1.0) if r is None else r
                block.get_x(i).setBBO(f"{float(f)!r} {float(h)!r}".encode())
                ok.append(r is not None)
            return ok

        rng = np.asarray(ub, float) - np.asarray(lb, float)
        fmt = " ".join
        params = [
            f"DIMENSION {len(start)}",
            "BB_OUTPUT_TYPE OBJ " + ("EB" if extreme_barrier else "PB"),
            f"MAX_BB_EVAL {budget}",
            f"BB_MAX_BLOCK_SIZE {opt.block_size}",
            f"SEED {seed}",
            "DISPLAY_DEGREE 0",
            f"INITIAL_FRAME_SIZE ( {fmt(f'{v:.6g}' for v in opt.frame * rng)} )",
            f"MIN_FRAME_SIZE ( {fmt(f'{v:.6g}' for v in opt.min_frame * rng)} )",
            # NOMAD's quadratic-model search does not pay on rCCD's nonsmooth constraint:
            # without it the dual tank's default run converges at the minimum frame after
            # 718 evaluations, with it it spends the whole budget, 1.6x longer, for the same J
            # to 4 digits (bench/run.py --only nomad_quad; docs/scenario.md).
            "QUAD_MODEL_SEARCH false",
        ]
        if stop_if_feasible:
            params.append("STOP_IF_FEASIBLE true")
        params += list(opt.params)
        PyNomad.resetRandomNumberGenerator()
        PyNomad.setSeed(seed)
        out = PyNomad.optimize(blackbox, list(map(float, start)), list(map(float, lb)),
                               list(map(float, ub)), params)
        if raised:
            raise raised[0]
        reason = str(out.get("stop_reason", ""))
        return SearchOutcome(
            stop_reason=reason,
            converged=int(out.get("run_flag", -99)) == 1 or "Min frame size" in reason,
            interrupted="ctrl-c" in reason.lower())  # NOMAD's own SIGINT handler


register_search("nomad", Nomad, NomadOptions)
