"""Extended state observers (ESO) of eqs. (24)-(25), discretised exactly for held inputs.

Both observers are linear systems driven by the measured state and a model term:

- ESO (24), third order: ``xhat = [x1hat, x2hat, xe1hat]``, input ``(x1, f2)`` with
  ``f2 = dx_p/dx1 x3 + theta_hat^T phi2``;
- ESO (25), second order: ``xhat = [x3hat, xe2hat]``, input ``(x3, f3)`` with
  ``f3 = theta_hat^T phi3``.

Each is ``d xhat/dt = A(w) xhat + B(w) [y, f]`` with gains ``n w, ..., w^n`` from the binomial
expansion of ``(s + w)^n``, so all poles of the error dynamics (28)-(29) lie at ``-w``.

Discretisation: the model term ``f`` is computed at the sample instants and held over a sample
(zero-order hold); the measurement ``y`` is a continuous signal known at the samples, and is
extrapolated linearly from the last two samples over the next one (a causal first-order hold,
exact for a ramp). Over each sample the observer is advanced by the *exact* solution of its
linear ODE for these inputs::

    xhat[k+1] = Phi xhat[k] + Gamma [y[k], y[k] - y[k-1], f[k]]

with ``Phi = expm(A Ts)``. The poles are ``exp(-w Ts)`` (0.905 at ``w Ts = 0.1``): stable for
every ``w >= 0`` and every Ts (forward Euler, by contrast, has poles ``1 - w Ts`` and is unstable
beyond ``w Ts = 2``). A zero-order hold of ``y`` would leave a velocity-dependent bias of about
``0.2 qdot`` rad/s^2 in ``xe1hat`` at ``w Ts = 0.1`` (the staircase of a moving measurement, seen
through the observer's double differentiation); the first-order hold removes it, leaving the
continuous observer's own lag. See docs/observers.md and tests/test_observers.py.
"""

from __future__ import annotations

from math import comb
from typing import NamedTuple

import jax.numpy as jnp
from jax.scipy.linalg import expm

__all__ = ["ESODiscretisation", "eso_matrices", "discretise", "eso_step", "eso_poles"]


class ESODiscretisation(NamedTuple):
    """``Phi`` (n x n) and ``Gamma`` (n x 3, for ``[y[k], y[k] - y[k-1], f[k]]``) of a discretised observer."""

    Phi: jnp.ndarray
    Gamma: jnp.ndarray


def eso_matrices(order: int, omega, input_row: int):
    """Continuous-time ``A`` (n x n) and ``B`` (n x 2, for ``[y, f]``) of an ESO with bandwidth ``omega``.

    Eq. (24) is ``order=3, input_row=1``; eq. (25) is ``order=2, input_row=0``. Row ``i`` gets the
    innovation gain ``C(n, i+1) omega^(i+1)`` (3w, 3w^2, w^3 and 2w, w^2 as in the paper).
    """
    omega = jnp.asarray(omega, dtype=float)
    gains = jnp.stack([comb(order, i + 1) * omega ** (i + 1) for i in range(order)])
    shift = jnp.eye(order, k=1)
    A = shift - gains[:, None] * jnp.eye(order)[0][None, :]
    B = jnp.zeros((order, 2)).at[:, 0].set(gains).at[input_row, 1].set(1.0)
    return A, B


def discretise(order: int, omega, input_row: int, Ts) -> ESODiscretisation:
    """Exact discretisation of :func:`eso_matrices` over one sample, ``y`` ramped, ``f`` held.

    The observer is augmented with the input generator ``dy/dt = r, dr/dt = 0, df/dt = 0`` and
    the augmented matrix is exponentiated. This is done in the scaled coordinates
    ``xhat_i / s^i`` with ``s = max(omega, 1)`` (the scaling of eq. 28), in which the system
    matrix is ``omega`` times a fixed matrix, so the exponential stays well conditioned even for
    ``omega Ts >> 1`` (the unscaled ``omega^3`` entries would overflow it).
    """
    A, B = eso_matrices(order, omega, input_row)
    scale = jnp.maximum(jnp.asarray(omega, dtype=float), 1.0) ** jnp.arange(order)
    n = order
    aug = jnp.zeros((n + 3, n + 3))
    aug = aug.at[:n, :n].set(A * scale[None, :] / scale[:, None])
    aug = aug.at[:n, n].set(B[:, 0] / scale).at[:n, n + 2].set(B[:, 1] / scale)
    aug = aug.at[n, n + 1].set(1.0)
    E = expm(aug * Ts)
    Phi = E[:n, :n] * scale[:, None] / scale[None, :]
    G = E[:n, n:] * scale[:, None]  # columns for (y[k], r[k], f[k])
    Gamma = jnp.stack([G[:, 0], G[:, 1] / Ts, G[:, 2]], axis=1)  # r[k] = (y[k] - y[k-1]) / Ts
    return ESODiscretisation(Phi, Gamma)


def eso_step(d: ESODiscretisation, xhat, y, y_prev, f):
    """One sample of the discretised observer: ``Phi xhat + Gamma [y, y - y_prev, f]``."""
    return d.Phi @ xhat + d.Gamma @ jnp.stack([y, y - y_prev, f])


def eso_poles(d: ESODiscretisation):
    """Eigenvalues of ``Phi`` (all inside the unit circle for a stable discretisation)."""
    return jnp.linalg.eigvals(d.Phi)
