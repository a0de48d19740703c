"""hydrolift's defaults, in one place: every module and the command line take them from here.

Changing one here changes it everywhere (the reproduction's numbers depend on ``TS_S``,
``SUBSTEPS``, ``FINAL_FRACTION`` and the dead-zone windows: a change moves them).
"""

from __future__ import annotations

__all__ = ["TS_S", "SUBSTEPS", "FIXED_SUBSTEPS", "AUTO_SUBSTEPS", "AUTO_STEP_BOUND", "AUTO_PRESSURE_TOL", "AUTO_MAX_SUBSTEPS", "FINAL_FRACTION",
           "DEAD_ZONE_WINDOW_S", "SENSITIVITY_WINDOWS_S", "SEED"]

TS_S = 5.0e-4
"""Sample time, s: Section 4's 0.5 ms."""

AUTO_SUBSTEPS = "auto"
"""The ``substeps`` value that asks for a count chosen per sample from the stiffness of the held
input (:func:`hydrolift.substeps.substep_count`, docs/convergence-study.md)."""

SUBSTEPS = AUTO_SUBSTEPS
"""RK4 steps per sample: chosen per sample (docs/convergence-study.md, "Adaptive substeps")."""

FIXED_SUBSTEPS = 4
"""The fixed RK4 step count where one is needed: the paper's reproduction (its numbers are those of
n = 4, checked against an independent implementation) and reverse-mode gradients (a loop of
traced length cannot be reverse-differentiated). The smallest fixed n with a factor-2 margin on
the spool opening (docs/convergence-study.md)."""

AUTO_STEP_BOUND = 1.0
"""Adaptive substeps: the largest ``h |lambda|`` allowed, where lambda bounds the plant's fastest
pole over the sample (RK4 is stable to 2.785 on the negative real axis: a factor 2.8 of margin)."""

AUTO_PRESSURE_TOL = 10.0
"""Adaptive substeps: the largest estimated RK4 error of a chamber pressure over one sample, Pa
(the fast pressure transients, where the stability bound alone would leave kPa errors)."""

AUTO_MAX_SUBSTEPS = 32
"""Adaptive substeps: the most RK4 steps in one sample (the convergence study's reference n)."""

FINAL_FRACTION = 0.25
"""Share of a run, at its end, over which the "final" metrics are taken."""

DEAD_ZONE_WINDOW_S = 0.1
"""Window before/after a dead-zone crossing episode for the error-jump analysis, s; fixed before
the runs (docs/claims.md)."""

SENSITIVITY_WINDOWS_S = (0.02, 0.05, 0.1, 0.2)
"""Windows of the dead-zone analysis's sensitivity check, s."""

SEED = 0
"""Seed of a run's PRNG key (sensor noise) when none is given."""
