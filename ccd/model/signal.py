"""Named, unit-carrying scalar signals.

They are the states, algebraic states, inputs, disturbances, design parameters and
terminal rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccd.errors import ProblemDefinitionError

__all__ = ["Signal", "frozen_array"]


@dataclass(frozen=True)
class Signal:
    """A named scalar signal with a unit and bounds.

    Parameters
    ----------
    name : str
        Identifier (a Python-like name, used as HDF5 string and in tables).
    unit : str
        Unit as printed (``"kg"``, ``"kJ/K"``, ``"C"``).
    lb, ub : float
        Bounds. For states: path bounds at every step; for inputs: actuator bounds; for
        design parameters: design bounds; for disturbances: physical range (may be infinite).
    init_lb, init_ub : float, optional
        States only: bounds on the initial value when it is a decision variable
        (defaults to ``lb``/``ub``).
    guess : float, optional
        Algebraic states only: where the solution of the algebraic equations is sought from
        (default: the middle of the finite bounds, else 0).
    rate : float, optional
        Inputs only: largest allowed change per sample, ``|u_k - u_{k-1}| <= rate``
        (defaults to infinite).
    description : str
        One line for tables and docs.
    """

    name: str
    unit: str
    lb: float = -math.inf
    ub: float = math.inf
    init_lb: float | None = None
    init_ub: float | None = None
    rate: float = math.inf
    description: str = ""
    guess: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ProblemDefinitionError(
                f"Signal name {self.name!r} is not an identifier; expected letters, digits, '_'."
            )
        for attr in ("lb", "ub", "init_lb", "init_ub", "rate", "guess"):
            value = getattr(self, attr)
            if value is None:
                continue
            if not isinstance(value, int | float | np.floating | np.integer) or math.isnan(value):
                raise ProblemDefinitionError(
                    f"Signal {self.name!r}: {attr} = {value!r}; expected a real number, not NaN."
                )
            object.__setattr__(self, attr, float(value))
        if self.lb > self.ub:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: lb = {self.lb} > ub = {self.ub}; expected lb <= ub."
            )
        init_lb = self.lb if self.init_lb is None else self.init_lb
        init_ub = self.ub if self.init_ub is None else self.init_ub
        if init_lb > init_ub:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: init_lb = {init_lb} > init_ub = {init_ub}; "
                "expected init_lb <= init_ub."
            )
        object.__setattr__(self, "init_lb", float(init_lb))
        object.__setattr__(self, "init_ub", float(init_ub))
        if self.guess is None:
            lo = self.lb if math.isfinite(self.lb) else (self.ub if math.isfinite(self.ub) else 0.0)
            hi = self.ub if math.isfinite(self.ub) else lo
            object.__setattr__(self, "guess", 0.5 * (lo + hi))
        if self.rate <= 0:
            raise ProblemDefinitionError(
                f"Signal {self.name!r}: rate = {self.rate}; expected a positive rate limit."
            )


def frozen_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a read-only float array of the given shape.

    Parameters
    ----------
    value : array_like
        The numbers to store.
    name : str
        The field's name, used in error messages.
    shape : tuple of int
        The expected shape.

    Returns
    -------
    ndarray
        A float copy of ``value`` with its write flag cleared.

    Raises
    ------
    ProblemDefinitionError
        If ``value`` is not numeric, has another shape or holds a non-finite value.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemDefinitionError(f"{name} = {value!r} is not numeric; {exc}") from exc
    if arr.shape != shape:
        raise ProblemDefinitionError(f"{name} has shape {arr.shape}; expected {shape}.")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        raise ProblemDefinitionError(
            f"{name} holds a non-finite value {arr[idx]} at index {idx}; expected finite numbers."
        )
    arr.setflags(write=False)
    return arr
