"""Condensing of a stage-structured QP: eliminate the states through the dynamics rows.

The QP's layout is handed over as data (:class:`jaxdrift.qp.structure.StageStructure`):
``z = [x_0..x_N, y]`` with ``y = [u_0..u_{N-1}, rest]`` (for BE-LMPC, ``rest = [eps,
lambda, e_N]`` and ``m = 3N + M + 6``, 113 for N = 25, M = 32). Its first ``nx (N+1)``
equality rows are ``x_0 = x_t`` and ``x_{k+1} = A_k x_k + B_k u_k + c_k``; rolled forward
(a ``lax.scan``, no inverse) they give ``x = Gx u + gx``. Substituting yields, up to the
constant ``c0``,

    minimise    0.5 y'Hy + f'y  (+ an input-rate cost, ``rate``)
    subject to  lo <= Aineq y <= hi     (rows: C, other equalities, state bounds)
                lb <= y <= ub           (the variable bounds of y, kept as simple bounds)

Rows of ``Aineq`` flagged by ``is_eq`` are equalities (``lo == hi``; for BE-LMPC
``sum(lambda) = 1``). Only the state bounds named by the structure's ``state_idx`` become
rows (for BE-LMPC the speed, yaw rate and sideslip of x_1..x_N), a static choice, so the
shapes never depend on the data. Everything is for one instance and
pure: vmap it for a batch (:func:`condense_batch`).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.qp.structure import StageStructure


class CondensedQP(NamedTuple):
    """Condensed QP of one instance (any field may carry a leading batch axis).

    Attributes:
        H: ``(m, m)`` cost Hessian in ``y`` (PSD: zero on the lambda block).
        f: ``(m,)`` linear cost.
        Aineq: ``(k, m)`` general rows: the ``C`` rows, the equality rows beyond the
            dynamics (``is_eq``), then the state-bound rows.
        lo, hi: ``(k,)`` row bounds, ``+-inf`` where a side is absent.
        is_eq: ``(k,)`` bool, rows that are equalities.
        lb, ub: ``(m,)`` simple bounds on ``y``.
        Gx: ``(6(N+1), 2N)`` and gx: ``(6(N+1),)``: the states ``x = Gx u + gx``.
        c0: ``()`` constant, so that ``0.5 y'Hy + f'y + c0`` is the full objective.
        rate: ``(N, nu)`` weights of an input-rate cost ``0.5 sum_kj rate_kj (u_kj -
            u_(k-1)j)^2`` on the inputs ``u = y[:nu N]`` (stage 0 from an input fixed
            before the horizon, whose linear part is in ``f``), which ``H`` leaves out:
            the Hessian is ``H`` plus :func:`rate_hessian` on the u block. Kept apart so
            that ``H`` stays diagonal for the batch solvers (a rate cost couples
            neighbouring stages). None or zero: no such cost.
    """

    H: jax.Array
    f: jax.Array
    Aineq: jax.Array
    lo: jax.Array
    hi: jax.Array
    is_eq: jax.Array
    lb: jax.Array
    ub: jax.Array
    Gx: jax.Array
    gx: jax.Array
    c0: jax.Array
    rate: jax.Array | None = None


def _xp(*arrays):
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def rate_times(rate, u):
    """``E' diag(rate) E u``: the rate cost's Hessian (:func:`rate_hessian`) times the inputs
    ``u (nu N,)`` without forming it; ``rate (N, nu)``. numpy in -> numpy out, JAX -> JAX."""
    xp = _xp(rate, u)
    N, nu = rate.shape
    U = u.reshape(N, nu)
    w = rate * xp.concatenate([U[:1], U[1:] - U[:-1]])  # weighted changes, stage 0 from u_-1
    return (w - xp.concatenate([w[1:], xp.zeros_like(w[:1])])).reshape(-1)


def rate_hessian(rate):
    """The rate cost's Hessian on the inputs, ``(nu N, nu N)`` for ``rate (N, nu)``: per
    input j, ``rate_kj + rate_(k+1)j`` on the diagonal (the last stage has no successor) and
    ``-rate_(k+1)j`` between stages k and k+1, interleaved as ``u`` is (stage-major)."""
    xp = _xp(rate)
    N, nu = rate.shape
    nxt = xp.concatenate([rate[1:], xp.zeros_like(rate[:1])])
    Hr = xp.diag((rate + nxt).reshape(-1))
    off = xp.diag((-rate[1:]).reshape(-1), nu)  # stage k, input j -> stage k+1, input j
    return Hr + off + off.T


def hessian_times(qp: CondensedQP, y):
    """The condensed objective's Hessian times ``y``: ``H`` (diagonal or dense) and the
    rate cost. One instance; numpy or JAX as ``y``."""
    Hy = qp.H * y if qp.H.ndim == 1 else qp.H @ y
    if qp.rate is None:
        return Hy
    nu = qp.rate.shape[0] * qp.rate.shape[1]
    r = rate_times(qp.rate, y[:nu])
    if isinstance(Hy, jax.Array):
        return Hy.at[:nu].add(r)
    Hy = np.array(Hy, dtype=np.float64)
    Hy[:nu] += r
    return Hy


def dynamics_from_qp(A, b, s: StageStructure):
    """Read ``A_k (N, nx, nx), B_k (N, nx, nu), c_k (N, nx)`` and ``x_t (nx,)`` back out of
    the dynamics rows of a QP with structure ``s`` (static slices)."""
    N, NX, NU = s.N, s.nx, s.nu
    nx, kk = s.n_states, np.arange(N)
    rows = A[NX:nx]
    A_k = -rows[:, :nx].reshape(N, NX, N + 1, NX)[kk, :, kk, :]
    B_k = -rows[:, nx : nx + NU * N].reshape(N, NX, N, NU)[kk, :, kk, :]
    return A_k, B_k, b[NX:nx].reshape(N, NX), b[:NX]


def rollout_map(A_k, B_k, c_k, x_t):
    """States as an affine map of the inputs, ``x = Gx u + gx``.

    Args:
        A_k (N, nx, nx), B_k (N, nx, nu), c_k (N, nx): the linearised dynamics.
        x_t: ``(nx,)`` initial state.

    Returns:
        ``Gx (nx(N+1), nu N)``, ``gx (nx(N+1),)``; block row k is x_k.
    """
    N, NX, NU = A_k.shape[0], A_k.shape[1], B_k.shape[2]

    def step(carry, inputs):
        G, g = carry
        k, A, B, c = inputs
        G = jax.lax.dynamic_update_slice(A @ G, B, (0, NU * k))  # A G has zeros at col k
        g = A @ g + c
        return (G, g), (G, g)

    G0 = jnp.zeros((NX, NU * N), dtype=A_k.dtype)
    _, (G, g) = jax.lax.scan(step, (G0, x_t), (jnp.arange(N), A_k, B_k, c_k))
    Gx = jnp.concatenate([G0[None], G]).reshape(NX * (N + 1), NU * N)
    return Gx, jnp.concatenate([x_t[None], g]).reshape(-1)


def condense(qp, structure: StageStructure, dense_cost: bool = False) -> CondensedQP:
    """Condense one QP instance (a ``QPArrays`` or ``QPData``, no batch axis).

    Args:
        qp: fields ``P, q, A, b, C, l, u, lb, ub`` laid out as ``structure`` says.
        structure: static; sizes, and ``state_idx``, the flat indices into ``x_0..x_N``
            whose bounds become rows (bounds of other states are dropped).
        dense_cost: static; ``False`` (default) reads only ``diag(P)``, which is exact
            for a diagonal ``P`` (BE-LMPC's); ``True`` uses the full ``P``.

    Returns:
        :class:`CondensedQP` with ``structure.m`` variables.
    """
    P, q, A, b, C, l, u, lb, ub = (jnp.asarray(a) for a in qp)
    nx, nu = structure.n_states, structure.nu * structure.N
    m = q.shape[0] - nx
    assert q.shape[0] == structure.n, f"q has {q.shape[0]} entries; {structure} needs {structure.n}"
    idx = np.asarray(structure.state_idx, dtype=int)

    Gx, gx = rollout_map(*dynamics_from_qp(A, b, structure))
    # z = T y + t with T = [[Gx, 0], [I]], t = [gx, 0]; only the u columns of T are dense.
    if dense_cost:
        Pxx, Pxy, Pyy = P[:nx, :nx], P[:nx, nx:], P[nx:, nx:]
        cross = Gx.T @ Pxy  # (nu, m)
        H = Pyy.at[:nu, :].add(cross).at[:, :nu].add(cross.T).at[:nu, :nu].add(Gx.T @ Pxx @ Gx)
        H = 0.5 * (H + H.T)
        f = (q[nx:] + Pxy.T @ gx).at[:nu].add(Gx.T @ (Pxx @ gx + q[:nx]))
        c0 = 0.5 * gx @ (Pxx @ gx) + q[:nx] @ gx
    else:  # only diag(P) is read: the dense P is never touched (memory-bound otherwise)
        d = jnp.diagonal(P)
        dx = d[:nx]
        H = jnp.diag(d[nx:]).at[:nu, :nu].add(Gx.T @ (dx[:, None] * Gx))
        f = q[nx:].at[:nu].add(Gx.T @ (dx * gx + q[:nx]))
        c0 = 0.5 * gx @ (dx * gx) + q[:nx] @ gx

    # General rows: C, then the equalities beyond the dynamics, then the state bounds.
    # Mz z in [lo, hi]  ->  (Mz_y + Mz_x T) y in [lo, hi] - Mz_x gx, one product for all.
    Mz = jnp.concatenate([C, A[nx:]])
    Mx = Mz[:, :nx]
    rows_u = jnp.concatenate([Mz[:, nx : nx + nu] + Mx @ Gx, Gx[idx]])
    rows_rest = jnp.concatenate([Mz[:, nx + nu :], jnp.zeros((idx.size, m - nu), Gx.dtype)])
    Aineq = jnp.concatenate([rows_u, rows_rest], axis=1)
    shift = jnp.concatenate([Mx @ gx, gx[idx]])
    lo = jnp.concatenate([l, b[nx:], lb[idx]]) - shift
    hi = jnp.concatenate([u, b[nx:], ub[idx]]) - shift
    is_eq = np.zeros(Aineq.shape[0], bool)
    is_eq[C.shape[0] : Mz.shape[0]] = True
    return CondensedQP(
        H=H,
        f=f,
        Aineq=Aineq,
        lo=lo,
        hi=hi,
        is_eq=jnp.asarray(is_eq),
        lb=lb[nx:],
        ub=ub[nx:],
        Gx=Gx,
        gx=gx,
        c0=c0,
        # whatever P couples is in H (dense_cost), so no separate rate cost
        rate=jnp.zeros((structure.N, structure.nu), P.dtype),
    )


def expand(y, cqp: CondensedQP):
    """Full decision vector ``z = [Gx u + gx, y]`` (``(n,)``, ready for ``unpack``) from
    a condensed solution ``y (m,)``; one instance, numpy in -> numpy out, JAX -> JAX."""
    return expand_rollout(cqp.Gx, cqp.gx, y)


def expand_rollout(Gx, gx, y):
    """:func:`expand` from the rollout map alone (``Gx (nx(N+1), nu N)``, ``gx``)."""
    xp = jnp if isinstance(y, jax.Array) else np
    return xp.concatenate([xp.asarray(Gx) @ y[: Gx.shape[-1]] + xp.asarray(gx), y])


_STATIC = ("structure", "dense_cost")


@partial(jax.jit, static_argnames=_STATIC)
def condense_qp_arrays(qp, structure: StageStructure, dense_cost: bool = False) -> CondensedQP:
    """Jitted :func:`condense` of one instance (vmap it, or use :func:`condense_batch`)."""
    return condense(qp, structure, dense_cost)


@partial(jax.jit, static_argnames=_STATIC)
def condense_batch(qp, structure: StageStructure, dense_cost: bool = False) -> CondensedQP:
    """:func:`condense` vmapped over a leading batch axis ``B`` of every field of ``qp``."""
    return jax.vmap(partial(condense, structure=structure, dense_cost=dense_cost))(qp)
