"""Inner controllers and deployed policies.

``protocol`` (the inner-controller protocol and registry), ``rmpc`` (the paper's robust MPC,
composed of ``gain``, ``rows``, ``tube`` and ``qp``), ``rmpc_nlp`` (its IPOPT reference) and
``policy`` (what a design runs online). docs/architecture.md shows who calls whom.
"""

from ccd.control.protocol import (
    CONTROLLERS,
    ControllerOptions,
    InnerController,
    StepOutcome,
    controller_names,
    register_controller,
)

__all__ = ["StepOutcome", "InnerController", "ControllerOptions", "CONTROLLERS",
           "register_controller", "controller_names"]
