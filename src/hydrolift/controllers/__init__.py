"""Controllers: ADRAC (Section 3) and its baselines ADRC and AC (Section 4), and an open-loop player.

A controller is a pytree with ``init(t0, measurement, reference) -> state`` and
``step(state, t, measurement, reference) -> (u, state, log)``; :func:`controller` makes one from
a pair of plain functions.
"""

from .adrac import ADRAC, ADRACGains, ADRACState, ac, adrac, adrc, projected_update, projection
from .functions import FunctionController, controller
from .open_loop import OpenLoop

CONTROLLERS = {"adrac": adrac, "adrc": adrc, "ac": ac}
"""The three controllers of Section 4 by name: ``CONTROLLERS[name](gains, model, Ts)``."""

__all__ = ["ADRAC", "ADRACGains", "ADRACState", "OpenLoop", "FunctionController", "controller", "adrac", "adrc", "ac", "projection", "projected_update", "CONTROLLERS"]
