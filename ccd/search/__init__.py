"""Outer searches: derivative-free minimisation of a blackbox over a box, and their registry.

A search is ``minimize(evaluate_block, start, lb, ub, budget, seed) -> SearchOutcome``.
``evaluate_block(points)`` takes a list of decision vectors and returns one (objective,
violation) pair per point (violation 0: feasible; > 0: how far from it; ``None`` for a point
not evaluated because the budget ran out), or ``None`` when the method wants the search to stop
(an interruption, or the budget spent). The method that calls the search owns the
block loop's process pool, Ctrl-C, the trace, the best design so far and the result; a search
only proposes points and decides when it has converged.

Adding a search is one file: an options dataclass deriving from :class:`SearchOptions`, a
class with ``minimize`` and ``register_search(name, factory, options)`` where
``factory(options) -> search`` (docs/architecture.md). NOMAD is the first
(``ccd.search.nomad``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ccd.options import Options, PartRegistry, option

__all__ = ["Search", "SearchOptions", "SearchOutcome", "SEARCHES", "register_search",
           "search_names", "BlockFunction"]

BlockFunction = Callable[[Sequence[np.ndarray]], "list[tuple[float, float]] | None"]

SEED_MAX = 2**31 - 1  # NOMAD's SEED is a C int (and numpy's seeds take it too)


@dataclass(frozen=True)
class SearchOptions(Options):
    """Options every search has (``search.*``).

    Parameters
    ----------
    max_evals : int
        Evaluation budget (1 to 2^31 - 1: 2^31 made NOMAD segfault).
    seed : int
        Seed of the search's random choices (0 to 2^31 - 1).
    """

    max_evals: int = option(1000, lo=1, hi=SEED_MAX)  # NOMAD's MAX_BB_EVAL is a C int too
    seed: int = option(0, lo=0, hi=SEED_MAX)


@dataclass(frozen=True)
class SearchOutcome:
    """How a search ended.

    Attributes
    ----------
    stop_reason : str
        The search's own words.
    converged : bool
        The search's convergence test passed (not merely the budget spent).
    interrupted : bool
        The search saw an interruption of its own (NOMAD's SIGINT handler). When
        ``evaluate_block`` returned None the method knows why (its interruption or its
        budget) and decides the status itself.
    """

    stop_reason: str
    converged: bool
    interrupted: bool = False


class Search(Protocol):
    """Protocol of an outer search (see the module docstring)."""

    def minimize(self, evaluate_block: BlockFunction, start: np.ndarray, lb: np.ndarray,
                 ub: np.ndarray, budget: int, seed: int, *, stop_if_feasible: bool = False,
                 extreme_barrier: bool = False) -> SearchOutcome:
        """Minimise.

        ``stop_if_feasible``: stop at the first feasible point; ``extreme_barrier``: the
        violation is 0/1 and infeasible points are discarded.
        """


SEARCHES = PartRegistry("search")


def register_search(name: str, factory, options: type, *, replace: bool = False) -> None:
    """Register an outer search: ``factory(options) -> search``."""
    SEARCHES.register(name, factory, options, replace=replace)


def search_names() -> tuple[str, ...]:
    """Names of the registered searches."""
    return SEARCHES.names()
