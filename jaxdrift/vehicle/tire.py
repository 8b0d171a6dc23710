"""Combined-slip Fiala lateral tyre force (paper eqs. 10-12), one axle, branch-free."""

from __future__ import annotations

import jax.numpy as jnp


def residual_capacity(Fz, Fx, mu, eps=1e-3):
    """Lateral capacity left after the longitudinal force, ``mubar * Fz`` (N).

    Floored at ``eps`` so ``h`` stays finite when the axle is fully used longitudinally.
    """
    return jnp.sqrt(jnp.maximum((mu * Fz) ** 2 - Fx**2, eps**2))


def fiala_h(alpha, C_alpha, cap):
    """Normalised slip ``h = C_alpha tan(alpha) / (3 mubar Fz)``; ``|h| >= 1`` is sliding."""
    return C_alpha * jnp.tan(alpha) / (3.0 * cap)


def fiala_lateral(alpha, Fz, Fx, mu, c_alpha, eps=1e-3):
    """Fiala lateral force of one axle (N) for slip angle ``alpha`` (rad).

    Args:
      alpha: slip angle (rad), scalar.
      Fz: normal load (N). Fx: longitudinal force on the axle (N).
      mu: friction coefficient. c_alpha: cornering stiffness per unit load (1/rad).

    Clipping ``h`` to [-1, 1] gives the saturated branch exactly (the cubic equals
    ``sgn(h)`` there) and keeps the force C1, since its slope ``3 (1-|h|)^2`` vanishes at
    the clip point. Scalar in, scalar out: vmap it.
    """
    cap = residual_capacity(Fz, Fx, mu, eps)
    hc = jnp.clip(fiala_h(alpha, c_alpha * Fz, cap), -1.0, 1.0)
    return -cap * (3.0 * hc - 3.0 * jnp.abs(hc) * hc + hc**3)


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
