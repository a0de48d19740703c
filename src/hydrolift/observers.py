"""Extended state observers (ESO) of eqs. (24)-(25), discretised exactly for held inputs.

Both observers are linear systems driven by the measured state and a model term:

- ESO (24), third order: ``xhat = [x1hat, x2hat, xe1hat]``, input ``(x1, f2)`` with
  ``f2 = dx_p/dx1 x3 + theta_hat^T phi2``;
- ESO (25), second order: ``xhat = [x3hat, xe2hat]``, input ``(x3, f3)`` with
  ``f3 = theta_hat^T phi3``.

Each is ``d xhat/dt = A(w) xhat + B(w) [y, f]`` with gains ``n w, ..., w^n`` from the binomial
expansion of ``(s + w)^n``, so all poles of the error dynamics (28)-(29) lie at ``-w``.

Discretisation: the controller holds ``y`` and ``f`` over a sample (they are computed at the
sample instants), so the observer is advanced by the *exact* zero-order-hold discretisation
``xhat[k+1] = Phi xhat[k] + Gamma [y[k], f[k]]`` with ``Phi = expm(A Ts)`` and
``Gamma = int_0^Ts expm(A s) ds B``. Its poles are ``exp(-w Ts)`` (0.905 at ``w Ts = 0.1``):
stable for every ``w >= 0`` and every Ts, and exact for held inputs (forward Euler, by contrast,
has poles ``1 - w Ts`` and is unstable beyond ``w Ts = 2``). See docs/observers.md.
"""

from __future__ import annotations

from math import comb
from typing import NamedTuple

import jax.numpy as jnp
from jax.scipy.linalg import expm

__all__ = ["ESODiscretisation", "eso_matrices", "discretise", "eso_step", "eso_poles"]


class ESODiscretisation(NamedTuple):
    """``Phi`` (n x n) and ``Gamma`` (n x 2) of a discretised observer."""

    Phi: jnp.ndarray
    Gamma: jnp.ndarray


def eso_matrices(order: int, omega, input_row: int):
    """Continuous-time ``A`` (n x n) and ``B`` (n x 2) of an ESO of ``order`` with bandwidth ``omega``.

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
    """Exact zero-order-hold discretisation of :func:`eso_matrices` over one sample ``Ts``."""
    A, B = eso_matrices(order, omega, input_row)
    aug = jnp.zeros((order + 2, order + 2)).at[:order, :order].set(A).at[:order, order:].set(B)
    E = expm(aug * Ts)
    return ESODiscretisation(E[:order, :order], E[:order, order:])


def eso_step(d: ESODiscretisation, xhat, y, f):
    """One sample of the discretised observer: ``Phi xhat + Gamma [y, f]``."""
    return d.Phi @ xhat + d.Gamma @ jnp.stack([y, f])


def eso_poles(d: ESODiscretisation):
    """Eigenvalues of ``Phi`` (all inside the unit circle for a stable discretisation)."""
    return jnp.linalg.eigvals(d.Phi)
