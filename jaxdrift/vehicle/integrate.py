"""Time integration and linearisation of the plant (SPEC section 1)."""

from __future__ import annotations

import math
from functools import partial
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.vehicle.plant import NU, NX, check_shape

if TYPE_CHECKING:  # annotations only: the parameters live above the equations
    from jaxdrift.vehicle.params import VehicleParams


def _model(p, model):
    return p.model if model is None else model


def _check(x, u, model, where: str) -> None:
    """Static check that ``x`` is one state and ``u`` one input of ``model``'s layout."""
    check_shape("x", x, (model.nx,), where, f"[{', '.join(model.state_names)}]")
    check_shape("u", u, (model.nu,), where, f"[{', '.join(model.input_names)}]")


def rk4_step(x, u, p: VehicleParams, dt, model=None):
    """One classical Runge-Kutta step of the model's ``dynamics`` with ``u`` held constant.

    Args: x (nx,), u (nu,), dt [s]; ``model`` defaults to ``p.model``. Returns x (nx,).
    """
    model = _model(p, model)
    _check(x, u, model, "rk4_step")
    f = model.dynamics
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * dt * k1, u, p)
    k3 = f(x + 0.5 * dt * k2, u, p)
    k4 = f(x + dt * k3, u, p)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def plant_step(x, u, p: VehicleParams, Ts=0.05, n_substeps: int = 10, model=None):
    """Advance one control period ``Ts`` (s): ``n_substeps`` RK4 steps, zero-order hold.

    Args: x (nx,), u (nu,). Returns x (nx,). One instance: vmap it.
    """
    _check(x, u, _model(p, model), "plant_step")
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
        return sum(coef[j * chunk + i] * powers[i] for i in range(chunk) if j * chunk + i <= order)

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

    Args: x (nx,), u (nu,), Ts [s]. Returns ``(A (nx,nx), B (nx,nu), c (nx,))``.
    """
    model = _model(p, model)
    _check(x, u, model, "linearize_point")
    f = model.dynamics
    A, B = jax.jacfwd(f, argnums=(0, 1))(x, u, p)
    d = f(x, u, p) - A @ x - B @ u
    return zoh_discretize(A, B, d, Ts)


def linearize(X, U, p: VehicleParams, Ts=0.05, model=None):
    """Linearise along a trajectory: ``X (N, nx)``, ``U (N, nu)`` -> ``A (N,nx,nx),
    B (N,nx,nu), c (N,nx)``. Vmapped over the horizon; vmap again over instances."""
    nx, nu = _model(p, model).nx, _model(p, model).nu
    if jnp.ndim(X) != 2 or jnp.shape(X)[1] != nx:
        raise ValueError(f"linearize: X must have shape (N, {nx}), got {jnp.shape(X)}")
    check_shape("U", U, (jnp.shape(X)[0], nu), "linearize", "(one input per state in X)")
    one = partial(linearize_point, model=model)
    return jax.vmap(one, in_axes=(0, 0, None, None))(X, U, p, Ts)


__all__ = ["rk4_step", "plant_step", "expm_taylor", "zoh_discretize", "linearize", "NX", "NU"]
