"""Sampled-data simulation: a controller at sample time Ts, its output held over each sample
(zero-order hold), the full-order plant integrated between samples by fixed-step RK4.

The whole run is one jitted ``lax.scan`` over the samples; a batch of runs is ``vmap`` of the
same function (:func:`simulate_batch`). The result is a :class:`Trajectory`: data only.

Row ``k`` of a trajectory holds ``t = k Ts``, the reference and the measured plant state at t,
the input u held over ``[t, t + Ts)`` and its spool opening x_v, the controller's log (the
estimates it used to compute u), and the true lumped disturbances of the reduced model at t.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .errors import ConfigError
from .params import DisturbanceParams, PlantParams, ValveParams, param, pytree_dataclass, _check_fields
from .plant import PlantArgs, chamber_volumes, equilibrium_state, vector_field
from .reduced import phi2, phi3, stroke_gradient, theta_true, x3_from_pressures
from .valve import dead_zone

__all__ = [
    "Limits",
    "Trajectory",
    "FLAGS",
    "FATAL_FLAGS",
    "rk4_sample",
    "simulate",
    "simulate_batch",
    "default_limits",
]

FLAGS = (
    "nonfinite",
    "pressure_below_Pr",
    "pressure_above_Ps",
    "pressure_out_of_range",
    "volume_nonpositive",
    "angle_out_of_range",
    "u_out_of_bound",
)
"""Diagnostic flags, in the order of ``Trajectory.first_flag_time``."""

FATAL_FLAGS = ("nonfinite", "pressure_out_of_range", "volume_nonpositive", "u_out_of_bound")
"""Flags that end the trust in a run: its first occurrence is the run's fault."""


@pytree_dataclass
@dataclass(frozen=True)
class Limits:
    """Physical range of a run and the fault thresholds (traced: changing them does not recompile).

    A pressure below P_r or above P_s, or an angle outside ``[q_min, q_max]``, is flagged; a
    pressure outside ``[P_r - margin, P_s + margin]``, a chamber volume <= 0, a non-finite
    state, or ``|u| > u_max`` is a fault.
    """

    q_min: float = param("rad", "smallest angle of the physical range", default=-0.5)
    q_max: float = param("rad", "largest angle of the physical range", default=1.6)
    pressure_margin: float = param("Pa", "how far outside [P_r, P_s] a pressure may go before it is a fault", nonnegative=True, default=1.0e6)
    u_max: float = param("V", "largest |u| that is not a fault", positive=True, default=100.0)

    def __post_init__(self):
        _check_fields(self)
        if not isinstance(self.q_min, jax.core.Tracer) and self.q_min >= self.q_max:
            raise ConfigError("q_min", self.q_min, f"an angle below q_max = {self.q_max:g} rad")

    def replace(self, **changes) -> "Limits":
        return dataclasses.replace(self, **changes)


def default_limits() -> Limits:
    return Limits()


@dataclass(frozen=True)
class Trajectory:
    """The logged result of a run (NumPy or JAX arrays; every row is one logged sample).

    Attributes
    ----------
    t : (N,) s
    reference : (N, 4) x1d, dx1d, ddx1d, dddx1d in rad, rad/s, rad/s^2, rad/s^3
    x : (N, 4) plant state q, qdot, P1, P2 at t (rad, rad/s, Pa, Pa)
    u : (N,) V, held over [t, t + Ts)
    x_v : (N,) spool opening DZ(u), V
    log : dict of (N, ...) arrays, the controller's log
    xe_true : (N, 2) true lumped disturbances of the reduced model (17) with the true theta:
        ``x2dot - dx_p/dx1 x3 - theta^T phi2`` (= Delta_1) and ``x3dot - theta^T phi3`` (=
        Delta_2 bar, dead-zone, leakage and P1 + P2 != P_s effects included)
    first_flag_time : (len(FLAGS),) s, the first time each flag was raised (inf: never)
    fault_time : s, the first time a fatal flag was raised (inf: no fault)
    final_controller_state : the controller state after the last sample
    Ts : s, sample time; log_every: samples between logged rows
    """

    t: Any
    reference: Any
    x: Any
    u: Any
    x_v: Any
    log: dict
    xe_true: Any
    first_flag_time: Any
    fault_time: Any
    final_controller_state: Any
    Ts: float
    log_every: int

    @property
    def error(self):
        """Tracking error z1 = q - x1d, rad."""
        return self.x[..., 0] - self.reference[..., 0]

    @property
    def faulted(self) -> bool:
        return bool(np.isfinite(np.asarray(self.fault_time)).any())

    @property
    def fault(self) -> str | None:
        """Name of the first fatal flag, or None."""
        ft = np.asarray(self.first_flag_time)
        if ft.ndim != 1 or not self.faulted:
            return None
        fatal = [FLAGS.index(f) for f in FATAL_FLAGS]
        return FLAGS[min(fatal, key=lambda i: ft[i])]

    def flags(self) -> dict[str, float]:
        """``{flag: first time}`` for every raised flag."""
        ft = np.asarray(self.first_flag_time)
        return {name: float(ft[i]) for i, name in enumerate(FLAGS) if np.isfinite(ft[i])}

    def to_numpy(self) -> "Trajectory":
        return jax.tree_util.tree_map(np.asarray, self)

    def valid_rows(self):
        """Boolean mask of the rows logged before the fault (all rows if there is none)."""
        return np.asarray(self.t) < np.asarray(self.fault_time)

    def select(self, index) -> "Trajectory":
        """The single run ``index`` of a batched trajectory."""
        return jax.tree_util.tree_map(lambda a: a[index], self)


def _traj_flatten(tr):
    children = (tr.t, tr.reference, tr.x, tr.u, tr.x_v, tr.log, tr.xe_true, tr.first_flag_time, tr.fault_time, tr.final_controller_state)
    return children, (tr.Ts, tr.log_every)


def _traj_unflatten(aux, children):
    return Trajectory(*children, Ts=aux[0], log_every=aux[1])


jax.tree_util.register_pytree_node(Trajectory, _traj_flatten, _traj_unflatten)


def rk4_sample(x, t, Ts, substeps: int, args: PlantArgs):
    """Advance the plant over one sample by ``substeps`` classical RK4 steps (input held)."""
    h = Ts / substeps

    def f(ti, xi):
        return vector_field(ti, xi, args)

    for i in range(substeps):  # unrolled: substeps is static and small
        ti = t + i * h
        k1 = f(ti, x)
        k2 = f(ti + 0.5 * h, x + 0.5 * h * k1)
        k3 = f(ti + 0.5 * h, x + 0.5 * h * k2)
        k4 = f(ti + h, x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _lumped_truth(t, x, u, x_v, plant, disturbance):
    """True lumped disturbances of (17) at (t, x, u): model residuals with the true theta."""
    xdot = vector_field(t, x, PlantArgs(x_v, plant, disturbance))
    theta = theta_true(plant)
    x1, x2 = x[0], x[1]
    x3 = x3_from_pressures(x[2], x[3], plant)
    x3dot = x3_from_pressures(xdot[2], xdot[3], plant)  # linear in (P1, P2)
    xe1 = xdot[1] - stroke_gradient(x1, plant) * x3 - theta @ phi2(x1, x2, plant)
    xe2 = x3dot - theta @ phi3(u, x1, x2, x3, plant)
    return jnp.stack([xe1, xe2])


def _flags(x, u, plant: PlantParams, limits: Limits):
    q, P1, P2 = x[0], x[2], x[3]
    V1, V2 = chamber_volumes(q, plant)
    P = jnp.stack([P1, P2])
    return jnp.stack(
        [
            ~jnp.all(jnp.isfinite(x)) | ~jnp.isfinite(u),
            jnp.any(P < plant.Pr),
            jnp.any(P > plant.Ps),
            jnp.any(P < plant.Pr - limits.pressure_margin) | jnp.any(P > plant.Ps + limits.pressure_margin),
            (V1 <= 0) | (V2 <= 0),
            (q < limits.q_min) | (q > limits.q_max),
            jnp.abs(u) > limits.u_max,
        ]
    )


_FATAL_MASK = np.array([name in FATAL_FLAGS for name in FLAGS])


@partial(jax.jit, static_argnames=("substeps", "log_every"))
def _run(controller, plant, valve, disturbance, limits, reference, x0, Ts, *, substeps: int, log_every: int):
    n = reference.shape[0]
    n_blocks = -(-n // log_every)
    pad = n_blocks * log_every - n
    ref = jnp.concatenate([reference, jnp.repeat(reference[-1:], pad, axis=0)]) if pad else reference
    ks = jnp.arange(n_blocks * log_every)
    t0 = jnp.zeros(())
    cstate0 = controller.init(t0, x0, ref[0])

    def sample(carry, inputs):
        x, cstate, first = carry
        k, r = inputs
        t = k * Ts
        u, cstate_next, clog = controller.step(cstate, t, x, r)
        u = jnp.asarray(u, dtype=float)
        x_v = dead_zone(u, valve)
        args = PlantArgs(x_v, plant, disturbance)
        x_next = rk4_sample(x, t, Ts, substeps, args)
        # u is checked at t (when it is applied), the state at t + Ts (when it is reached).
        flags_now = _flags(x_next, u, plant, limits)
        when = jnp.where(jnp.arange(len(FLAGS)) == FLAGS.index("u_out_of_bound"), t, t + Ts)
        in_run = k < n  # padded samples do not raise flags
        first = jnp.where(flags_now & jnp.isinf(first) & in_run, when, first)
        record = {
            "t": t,
            "reference": r,
            "x": x,
            "u": u,
            "x_v": x_v,
            "log": clog,
            "xe_true": _lumped_truth(t, x, u, x_v, plant, disturbance),
        }
        return (x_next, cstate_next, first), record

    def block(carry, inputs):
        ks_b, refs_b = inputs
        carry, rec0 = sample(carry, (ks_b[0], refs_b[0]))
        if log_every > 1:
            carry, _ = jax.lax.scan(lambda c, i: (sample(c, i)[0], None), carry, (ks_b[1:], refs_b[1:]))
        return carry, rec0

    first0 = jnp.full((len(FLAGS),), jnp.inf)
    carry0 = (x0, cstate0, first0)
    xs = (ks.reshape(n_blocks, log_every), ref.reshape(n_blocks, log_every, 4))
    (x_end, cstate_end, first), rec = jax.lax.scan(block, carry0, xs)
    fault_time = jnp.min(jnp.where(_FATAL_MASK, first, jnp.inf))
    return Trajectory(
        t=rec["t"], reference=rec["reference"], x=rec["x"], u=rec["u"], x_v=rec["x_v"], log=rec["log"],
        xe_true=rec["xe_true"], first_flag_time=first, fault_time=fault_time,
        final_controller_state=cstate_end, Ts=0.0, log_every=log_every,
    )


def _check_reference(reference) -> np.ndarray:
    ref = np.asarray(reference, dtype=float) if not isinstance(reference, jax.Array) else reference
    if ref.ndim != 2 or ref.shape[1] != 4 or ref.shape[0] < 1:
        raise ConfigError("reference", f"array of shape {tuple(ref.shape)}", "an (N, 4) array of x1d and its first three derivatives at t = k Ts")
    return ref


def simulate(
    controller,
    plant: PlantParams,
    reference,
    *,
    valve: ValveParams,
    disturbance: DisturbanceParams,
    Ts: float = 5.0e-4,
    substeps: int = 4,
    log_every: int = 1,
    x0=None,
    limits: Limits | None = None,
) -> Trajectory:
    """Simulate one closed-loop (or open-loop) run.

    Parameters
    ----------
    controller
        A controller pytree with ``init`` and ``step`` (:class:`hydrolift.controllers.ADRAC`,
        :class:`hydrolift.controllers.OpenLoop`).
    plant, valve, disturbance
        The simulated arm, its valve dead-zone and the disturbances.
    reference : (N, 4) array
        x1d and its first three derivatives at the sample instants ``t = k Ts``, k = 0..N-1;
        N is the number of samples simulated (see :mod:`hydrolift.reference`).
    Ts : float
        Sample time, s. The controller's own Ts should be the same.
    substeps : int
        RK4 steps per sample (static: a new value compiles anew).
    log_every : int
        Log every k-th sample (static).
    x0 : (4,) array, optional
        Initial plant state; default: the arm at rest at ``x1d(0)`` with static pressures (7)-(8).
    limits : Limits, optional
        Physical range and fault thresholds.

    Returns
    -------
    Trajectory
    """
    ref = _check_reference(reference)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ConfigError("substeps", substeps, "a whole number >= 1")
    if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
        raise ConfigError("log_every", log_every, "a whole number >= 1")
    if not (isinstance(Ts, (int, float)) and np.isfinite(Ts) and Ts > 0):
        raise ConfigError("Ts", Ts, "a positive sample time in s")
    if x0 is None:
        x0 = equilibrium_state(ref[0, 0], plant)
    limits = limits or Limits()
    tr = _run(controller, plant, valve, disturbance, limits, jnp.asarray(ref), jnp.asarray(x0, dtype=float),
              jnp.asarray(Ts, dtype=float), substeps=substeps, log_every=log_every)
    return dataclasses.replace(tr, Ts=float(Ts))


def simulate_batch(
    controllers,
    plants: PlantParams,
    references,
    *,
    valves: ValveParams,
    disturbances: DisturbanceParams,
    Ts: float = 5.0e-4,
    substeps: int = 4,
    log_every: int = 1,
    x0=None,
    limits: Limits | None = None,
    in_axes=(0, 0, None, 0, 0, None, 0),
) -> Trajectory:
    """Simulate a batch of runs in one compiled, ``vmap``-ped call.

    Every argument may carry a leading batch axis; ``in_axes`` says which do, in the order
    ``(controllers, plants, references, valves, disturbances, limits, x0)`` (0: batched,
    None: shared). The result is a :class:`Trajectory` whose arrays have a leading batch axis.
    """
    ref = jnp.asarray(references)
    limits = limits or Limits()
    if x0 is None:
        ref0 = ref[..., 0, 0]
        batched_plant = in_axes[1] == 0
        if batched_plant:
            x0 = jax.vmap(equilibrium_state)(jnp.broadcast_to(ref0, jnp.shape(plants.m)), plants)
        else:
            x0 = equilibrium_state(ref0, plants)
            if in_axes[6] == 0 and x0.ndim == 1:
                x0 = x0[None]
    ax_c, ax_p, ax_r, ax_v, ax_d, ax_l, ax_x = in_axes

    def one(c, p, r, v, d, lim, xi):
        return _run(c, p, v, d, lim, r, xi, jnp.asarray(Ts, dtype=float), substeps=substeps, log_every=log_every)

    tr = jax.vmap(one, in_axes=(ax_c, ax_p, ax_r, ax_v, ax_d, ax_l, ax_x))(controllers, plants, ref, valves, disturbances, limits, jnp.asarray(x0))
    return dataclasses.replace(tr, Ts=float(Ts))
