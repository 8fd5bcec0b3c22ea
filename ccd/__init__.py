"""ccd: control co-design with CasADi.

Public API::

    import ccd
    result = ccd.solve("dual_tank", method="olccd")      # or method="rccd"
    result.save("olccd.h5"); ccd.load("olccd.h5")

Reference: A. L. Nash, H. C. Pangborn, N. Jain, "Robust Control Co-Design with
Receding-Horizon MPC".
"""

from __future__ import annotations

__version__ = "0.1.0"

from ccd import problems
from ccd.analysis.adversarial import adversarial
from ccd.analysis.robustness import robustness
from ccd.analysis.simulate import simulate
from ccd.control import register_controller
from ccd.errors import (
    CCDError,
    NotStabilizableError,
    ProblemDefinitionError,
    SolverFailure,
    UnknownNameError,
)
from ccd.methods import method_names, solve
from ccd.model.problem import Problem, Signal
from ccd.plot import plot
from ccd.result import Result, Schedule, Status, load
from ccd.search import register_search
from ccd.study import study  # the function (the module stays in sys.modules)
from ccd.sweep import sweep  # the function (the module stays in sys.modules)

__all__ = [
    "__version__", "solve", "load", "simulate", "robustness", "adversarial", "method_names",
    "plot", "register_controller", "register_search", "sweep", "study",
    "problems", "Problem", "Signal", "Result",
    "Schedule", "Status", "CCDError", "ProblemDefinitionError", "UnknownNameError",
    "SolverFailure", "NotStabilizableError",
]
