"""Time integration and linearisation of the plant (SPEC section 1)."""

from __future__ import annotations

import math
from functools import partial
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.vehicle.plant import NU, NX, check_shape, check_state_input, dynamics

if TYPE_CHECKING:  # annotations only: the parameters live above the equations
    from jaxdrift.params import VehicleParams


def rk4_step(x, u, p: VehicleParams, dt, model=None):
    """One classical Runge-Kutta step of ``dynamics`` with ``u`` held constant.

    Args: x (6,), u (2,), dt [s]; ``model`` defaults to ``p.model``. Returns x (6,).
    """
    check_state_input(x, u, "rk4_step")
    k1 = dynamics(x, u, p, model)
    k2 = dynamics(x + 0.5 * dt * k1, u, p, model)
    k3 = dynamics(x + 0.5 * dt * k2, u, p, model)
    k4 = dynamics(x + dt * k3, u, p, model)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def plant_step(x, u, p: VehicleParams, Ts=0.05, n_substeps: int = 10, model=None):
    """Advance one control period ``Ts`` (s): ``n_substeps`` RK4 steps, zero-order hold.

    Args: x (6,), u (2,). Returns x (6,). One instance: vmap it.
    """
    check_state_input(x, u, "plant_step")
    dt = Ts / n_substeps
    return lax.fori_loop(0, n_substeps, lambda _, xi: rk4_step(xi, u, p, dt, model), x)


def expm_taylor(M, order: int = 10, squarings: int = 6):
    """Matrix exponential by fixed-order Taylor series with scaling and squaring.

    Fixed order and squarings keep the graph static; with the plant's ``||Ts A|| <~ 10``
    the scaled norm is below 0.2, so order 10 is accurate to round-off.

    The polynomial is evaluated by Paterson-Stockmeyer (powers up to ``A^3``, then Horner
    in ``A^3``): 5 matrix products instead of Horner's 10, the same polynomial to
    round-off, and the squarings are unrolled. On a batch of B = 32 x 25 stages, XLA's
    cost here is per product, not per flop (a block-triangular form with a third of
    the flops was slower): 45 against 72 us per instance.
    """
    A = M / (2.0**squarings)
    eye = jnp.eye(M.shape[-1], dtype=M.dtype)
    chunk = 3
    powers = [eye, A]
    for _ in range(chunk - 1):
        powers.append(powers[-1] @ A)
    coef = [1.0 / math.factorial(k) for k in range(order + 1)]

    def block(j):  # sum_i coef[j*chunk + i] A^i: the j-th coefficient polynomial
        return sum(coef[j * chunk + i] * powers[i] for i in range(chunk)
                   if j * chunk + i <= order)  # fmt: skip

    n_blocks = order // chunk + 1
    E = block(n_blocks - 1)
    for j in range(n_blocks - 2, -1, -1):
        E = block(j) + powers[chunk] @ E
    for _ in range(squarings):
        E = E @ E
    return E


def zoh_discretize(A, B, d, Ts):
    """Exact ZOH discretisation of ``xdot = A x + B u + d`` over ``Ts``.

    The exponential of ``Ts [[A, B, d], [0, 0, 0]]`` holds ``A_k``, ``B_k`` and ``c_k`` in
    its top block row. Returns ``(Ad (n,n), Bd (n,m), cd (n,))``.
    """
    n, m = B.shape
    top = jnp.concatenate([A, B, d[:, None]], axis=1)
    M = jnp.concatenate([top, jnp.zeros((m + 1, n + m + 1), A.dtype)], axis=0)
    E = expm_taylor(Ts * M)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m]


def linearize_point(x, u, p: VehicleParams, Ts=0.05, model=None):
    """Affine ZOH model ``x+ = A x + B u + c`` of the plant around ``(x, u)``.

    Args: x (6,), u (2,), Ts [s]. Returns ``(A (6,6), B (6,2), c (6,))``.
    """
    check_state_input(x, u, "linearize_point")
    f = partial(dynamics, model=model)
    A, B = jax.jacfwd(f, argnums=(0, 1))(x, u, p)
    d = f(x, u, p) - A @ x - B @ u
    return zoh_discretize(A, B, d, Ts)


def linearize(X, U, p: VehicleParams, Ts=0.05, model=None):
    """Linearise along a trajectory: ``X (N, 6)``, ``U (N, 2)`` -> ``A (N,6,6), B (N,6,2),
    c (N,6)``. Vmapped over the horizon; vmap again over instances."""
    if jnp.ndim(X) != 2 or jnp.shape(X)[1] != NX:
        raise ValueError(f"linearize: X must have shape (N, {NX}), got {jnp.shape(X)}")
    check_shape("U", U, (jnp.shape(X)[0], NU), "linearize", "(one input per state in X)")
    one = partial(linearize_point, model=model)
    return jax.vmap(one, in_axes=(0, 0, None, None))(X, U, p, Ts)


__all__ = ["rk4_step", "plant_step", "expm_taylor", "zoh_discretize", "linearize", "NX", "NU"]
