"""The full-order plant: arm mechanics, cylinder geometry, two-chamber pressure dynamics and
turbulent valve flow (Section 2, eqs. 1-6), with the disturbances of Section 4.

The state is ``x = (q, qdot, P1, P2)`` in rad, rad/s, Pa, Pa. :func:`vector_field` is
``f(t, x, args)`` with ``args`` a :class:`PlantArgs` pytree (the held spool opening and the
parameters), so ``jit``, ``vmap`` and ``grad`` over the parameters apply directly. This is the
*simulated* plant; the reduced model (9)-(11), (17) that the controller is built on lives in
:mod:`hydrolift.reduced`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .errors import ConfigError
from .params import DisturbanceParams, PlantParams, pytree_dataclass

__all__ = [
    "PlantArgs",
    "cylinder_length",
    "cylinder_stroke",
    "stroke_gradient",
    "chamber_volumes",
    "friction_shape",
    "regularised_sqrt",
    "valve_flows",
    "disturbances",
    "vector_field",
    "equilibrium_pressures",
    "equilibrium_state",
    "load_pressure_needed",
    "check_feasibility",
    "Feasibility",
]


@pytree_dataclass
@dataclass(frozen=True)
class PlantArgs:
    """Arguments of :func:`vector_field`: the spool opening held over a sample, and parameters."""

    x_v: float
    plant: PlantParams
    disturbance: DisturbanceParams


def cylinder_length(q, p: PlantParams):
    """Cylinder length L = |O1'O2| from the law of cosines, eq. (2)."""
    return jnp.sqrt(p.L1**2 + p.L3**2 - 2.0 * p.L1 * p.L3 * jnp.cos(q + p.q0))


def cylinder_stroke(q, p: PlantParams):
    """Piston displacement x_p = L - L2, eq. (2)."""
    return cylinder_length(q, p) - p.L2


def stroke_gradient(q, p: PlantParams):
    """Lever arm dx_p/dq, eq. (3)."""
    return p.L1 * p.L3 * jnp.sin(q + p.q0) / cylinder_length(q, p)


def chamber_volumes(q, p: PlantParams):
    """Chamber volumes V1 = V01 + A1 x_p and V2 = V02 - A2 x_p (below eq. 4; the paper's x_s is x_p)."""
    xp = cylinder_stroke(q, p)
    return p.V01 + p.A1 * xp, p.V02 - p.A2 * xp


def friction_shape(qdot, p: PlantParams):
    """Coulomb-like friction shape S_f(qdot) = 2 arctan(900 qdot) / pi (Section 4)."""
    return 2.0 / jnp.pi * jnp.arctan(p.Sf_slope * qdot)


def regularised_sqrt(dp, p_transition):
    """Sign-preserving square root of a pressure drop, with optional laminar regularisation.

    ``dp / (dp^2 + p_t^2)^(1/4)``: the form of Modelica's ``regRoot`` and Simscape's orifice,
    turbulent (``sign(dp) sqrt(|dp|)``) for ``|dp| >> p_t`` and laminar (linear, slope
    ``1/sqrt(p_t)``) near zero. With ``p_t = 0`` it is the paper's turbulent law of eq. (5), made
    sign-preserving so that a reversed drop gives a reversed flow rather than NaN.
    """
    # The where-guards keep both the value and its derivative finite for p_t = 0 and dp = 0.
    laminar = p_transition > 0.0
    denom = jnp.where(laminar, dp * dp + p_transition * p_transition, 1.0)
    regular = dp * denom ** (-0.25)
    abs_dp = jnp.abs(dp)
    safe = jnp.where(abs_dp > 0.0, abs_dp, 1.0)
    turbulent = jnp.where(abs_dp > 0.0, jnp.sign(dp) * jnp.sqrt(safe), 0.0)
    return jnp.where(laminar, regular, turbulent)


def valve_flows(x_v, P1, P2, p: PlantParams):
    """Orifice flows Q1 (into chamber 1) and Q2 (out of chamber 2), eqs. (5)-(6).

    ``s(x_v)`` of eq. (6) selects the supply or the return edge of each chamber; the flow gain is
    k_q = k_t.
    """
    opening = x_v >= 0.0  # s(x_v); s(-x_v) = 1 - s(x_v) except at x_v = 0, where the flow is 0 anyway
    r1 = jnp.where(opening, regularised_sqrt(p.Ps - P1, p.p_transition), regularised_sqrt(P1 - p.Pr, p.p_transition))
    r2 = jnp.where(opening, regularised_sqrt(P2 - p.Pr, p.p_transition), regularised_sqrt(p.Ps - P2, p.p_transition))
    return p.kt * x_v * r1, p.kt * x_v * r2


class Disturbances(NamedTuple):
    d1: jnp.ndarray
    d21: jnp.ndarray
    d22: jnp.ndarray


def disturbances(t, d: DisturbanceParams) -> Disturbances:
    """The disturbances d1(t) [N m], d21(t) and d22(t) [m^3/s] (Section 4 by default)."""
    return Disturbances(
        d.d1_offset + d.d1_amplitude * jnp.sin(d.d1_frequency * t + d.d1_phase),
        d.d21_offset + d.d21_amplitude * jnp.sin(d.d21_frequency * t + d.d21_phase),
        d.d22_offset + d.d22_amplitude * jnp.sin(d.d22_frequency * t + d.d22_phase),
    )


def vector_field(t, x, args: PlantArgs):
    """The full-order plant dx/dt = f(t, x, args), eqs. (1)-(6).

    Mechanics (1): ``J qddot = dx_p/dq (P1 A1 - P2 A2) - m g L4 cos(q + beta0) - B qdot
    - Af S_f(qdot) + d1``. Pressures (4): ``P1dot = beta_e/V1 (-A1 dx_p/dq qdot - Ct (P1 - P2)
    + Q1 + d21)``, ``P2dot = beta_e/V2 (A2 dx_p/dq qdot + Ct (P1 - P2) - Q2 - d22)``.
    """
    p = args.plant
    q, qdot, P1, P2 = x[0], x[1], x[2], x[3]
    lever = stroke_gradient(q, p)
    V1, V2 = chamber_volumes(q, p)
    d = disturbances(t, args.disturbance)
    torque = (
        lever * (P1 * p.A1 - P2 * p.A2)
        - p.m * p.g * p.L4 * jnp.cos(q + p.beta0)
        - p.B * qdot
        - p.Af * friction_shape(qdot, p)
        + d.d1
    )
    Q1, Q2 = valve_flows(args.x_v, P1, P2, p)
    leak = p.Ct * (P1 - P2)
    P1dot = p.beta_e / V1 * (-p.A1 * lever * qdot - leak + Q1 + d.d21)
    P2dot = p.beta_e / V2 * (p.A2 * lever * qdot + leak - Q2 - d.d22)
    return jnp.stack([qdot, torque / p.J, P1dot, P2dot])


def load_pressure_needed(q, p: PlantParams, torque_offset=0.0):
    """Load pressure P_L = P1 - (A2/A1) P2 that holds the arm at rest at angle q, from eq. (1).

    ``torque_offset`` is a constant external torque (d1) acting with the cylinder.
    """
    return (p.m * p.g * p.L4 * jnp.cos(q + p.beta0) - torque_offset) / (stroke_gradient(q, p) * p.A1)


def equilibrium_pressures(q, p: PlantParams, torque_offset=0.0):
    """Static pressures holding the arm at rest at q with P1 + P2 = P_s, eqs. (7)-(8).

    ``P1 = (A_c P_s + P_L)/(1 + A_c)``, ``P2 = (P_s - P_L)/(1 + A_c)``, ``A_c = A2/A1``.
    """
    Ac = p.A2 / p.A1
    PL = load_pressure_needed(q, p, torque_offset)
    return (Ac * p.Ps + PL) / (1.0 + Ac), (p.Ps - PL) / (1.0 + Ac)


def equilibrium_state(q, p: PlantParams, torque_offset=0.0):
    """The arm at rest at angle q with static pressures (7)-(8): ``(q, 0, P1, P2)``."""
    P1, P2 = equilibrium_pressures(q, p, torque_offset)
    return jnp.stack([jnp.asarray(q, dtype=float), jnp.zeros(()), P1, P2])


@dataclass(frozen=True)
class Feasibility:
    """Result of :func:`check_feasibility`: the worst angle and the pressures involved."""

    feasible: bool
    worst_angle_rad: float
    required_load_pressure_Pa: float
    available_load_pressure_Pa: float
    required_supply_pressure_Pa: float


def check_feasibility(p: PlantParams, q_min_rad: float, q_max_rad: float, *, margin: float = 0.0, raise_error: bool = True) -> Feasibility:
    """Can the supply pressure hold the arm at rest anywhere in ``[q_min, q_max]``?

    At rest with P1 + P2 = P_s (7) and both pressures in [P_r, P_s], the load pressure
    P_L = P1 - A_c P2 ranges over ``[P_r - A_c (P_s - P_r), P_s - A_c P_r]``. The arm can be held
    at q if the load pressure of eq. (1) at rest lies inside that range, with a relative
    ``margin`` of it left over for motion. Raises :class:`ConfigError` naming the supply pressure
    that would be needed (or returns the verdict with ``raise_error=False``).
    """
    q = np.linspace(q_min_rad, q_max_rad, 721)
    PL = np.asarray(load_pressure_needed(q, p))
    Ac = p.A2 / p.A1
    hi = p.Ps - Ac * p.Pr
    lo = p.Pr - Ac * (p.Ps - p.Pr)
    PL_hi = PL * (1.0 + margin)
    i_hi = int(np.argmax(PL))
    i_lo = int(np.argmin(PL))
    # supply needed: P_s - A_c P_r >= PL_max (1 + margin) and P_r - A_c (P_s - P_r) <= PL_min (1 + margin)
    need_hi = PL_hi[i_hi] + Ac * p.Pr
    need_lo = ((p.Pr - PL_hi[i_lo]) / Ac + p.Pr) if PL_hi[i_lo] < p.Pr else 0.0
    need = float(max(need_hi, need_lo))
    feasible = bool(PL_hi[i_hi] <= hi and PL_hi[i_lo] >= lo)
    worst = i_hi if PL_hi[i_hi] - hi >= lo - PL_hi[i_lo] else i_lo
    result = Feasibility(feasible, float(q[worst]), float(PL[worst]), float(hi if worst == i_hi else lo), need)
    if not feasible and raise_error:
        raise ConfigError(
            "Ps",
            p.Ps,
            (
                f"a supply pressure of at least {need:.4g} Pa: holding the arm at "
                f"q = {math.degrees(q[worst]):.1f} deg needs a load pressure of {PL[worst]:.4g} Pa, "
                f"but P_s = {p.Ps:.4g} Pa allows only [{lo:.4g}, {hi:.4g}] Pa"
            ),
        )
    return result
