"""Scalar helpers around the Fiala tyre (:mod:`jaxdrift.vehicle.tires.fiala`), for figures
and tests: the force with its constants as arguments, its incremental stiffness (paper
eq. 12) and its sliding onset. The plant itself reads the law through its model."""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp

from jaxdrift.vehicle.ops import JAX
from jaxdrift.vehicle.tires import fiala


def residual_capacity(Fz, Fx, mu, eps=1e-3):
    """Lateral capacity left after the longitudinal force, ``mubar * Fz`` (N)."""
    return fiala.residual_capacity(JAX, Fz, Fx, mu, eps)


def fiala_h(alpha, C_alpha, cap):
    """Normalised slip ``h = C_alpha tan(alpha) / (3 mubar Fz)``; ``|h| >= 1`` is sliding."""
    return fiala.normalised_slip(JAX, alpha, C_alpha, cap)


def fiala_lateral(alpha, Fz, Fx, mu, c_alpha, eps=1e-3):
    """Fiala lateral force of one axle (N) for slip angle ``alpha`` (rad); ``c_alpha`` is
    the cornering stiffness per unit load (1/rad). Scalar in, scalar out: vmap it."""
    return fiala.lateral(JAX, alpha, Fz, Fx, mu, c_alpha, SimpleNamespace(eps_lat=eps))


def incremental_stiffness(alpha, Fz, Fx, mu, c_alpha, eps=1e-3):
    """Incremental cornering stiffness ``-dFy/dalpha`` (N/rad), paper eq. 12.

    ``C_alpha sec^2(alpha) (1 - |h|)^2`` on the adhesion branch, zero once sliding.
    """
    cap = residual_capacity(Fz, Fx, mu, eps)
    C = c_alpha * Fz
    h = fiala_h(alpha, C, cap)
    return C / jnp.cos(alpha) ** 2 * jnp.maximum(1.0 - jnp.abs(h), 0.0) ** 2


def sliding_onset(Fz, Fx, mu, c_alpha, eps=1e-3):
    """Slip angle (rad) at which the axle enters the sliding branch (``|h| = 1``)."""
    cap = residual_capacity(Fz, Fx, mu, eps)
    return jnp.arctan(3.0 * cap / (c_alpha * Fz))
