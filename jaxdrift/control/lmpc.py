"""BE-LMPC quadratic program (paper eqs. 17-20), assembled in JAX with fixed shapes.

Decision vector ``z = [x_0..x_N, u_0..u_{N-1}, eps_1..eps_N, lambda_1..lambda_M, e_N]``
(``6(N+1) + 2N + N + M + 6`` entries; 269 for N = 25, M = 32). The QP is

    min  1/2 sum u'Ru + sum lambda_i Qt_i + q_s/2 sum eps^2 + q_N/2 |e_N|^2
    s.t. x_0 = x_t,  x_{k+1} = A_k x_k + B_k u_k + c_k,  sum lambda = 1,
         steering rate (from the last applied steering), track half-planes with slack,
         -e_N <= x_N - sum lambda_i x_i <= e_N,
         envelope on x_1..x_N, input bounds, eps, lambda, e_N >= 0.

Everything here is for one instance and pure: vmap it for a batch.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxdrift.control.layout import NU, NX, layout
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.track.geometry import Track


class QPArrays(NamedTuple):
    """Dense QP data of one instance (see :class:`jaxdrift.qp.QPData`)."""

    P: jax.Array
    q: jax.Array
    A: jax.Array
    b: jax.Array
    C: jax.Array
    l: jax.Array
    u: jax.Array
    lb: jax.Array
    ub: jax.Array


def track_rows(Xbar, s_t, track: Track, Ts):
    """Half-plane data of the corridor at the warm-start positions ``Xbar[1:]``.

    Returns normals ``(N, 2)``, centre offsets ``n . c (N,)`` and the projected arc
    lengths ``(N,)``. Each point is projected in a window around a guess that advances
    with the warm-start speed, so hairpins never snap to the wrong leg.
    """
    guess = s_t + jnp.cumsum(jnp.maximum(Xbar[:-1, 3], 0.0)) * Ts
    s, _ = jax.vmap(track._project_windowed, in_axes=(0, 0, 0, None))(
        Xbar[1:, 0], Xbar[1:, 1], guess, 3.0
    )
    normals = jax.vmap(track.normal)(s)
    centres = jnp.stack(jax.vmap(track.centerline)(s), axis=-1)
    return normals, jnp.sum(normals * centres, axis=-1), s


def linearize_plan(Xbar, Ubar, vp: VehicleParams, Ts, stage_mu=None):
    """Affine models ``(A (N,6,6), B (N,6,2), c (N,6))`` along a plan ``Xbar (N+1, 6)``,
    ``Ubar (N, 2)``, with ``vp.mu`` or, given ``stage_mu (N,)``, that friction per stage
    (a model that knows the track's friction map)."""
    if stage_mu is None:
        return vp.model.linearize(Xbar[:-1], Ubar, vp, Ts)
    one = lambda x, u, mu: vp.model.linearize_point(x, u, eqx.tree_at(lambda p: p.mu, vp, mu), Ts)  # noqa: E731
    return jax.vmap(one)(Xbar[:-1], Ubar, stage_mu)


def build_qp(x_t, delta_prev, Xbar, Ubar, s_t, beta_bar, r_bar, Xs, Qt,
             vp: VehicleParams, cp: ControllerParams, track: Track,
             stage_mu=None) -> QPArrays:  # fmt: skip
    """Assemble the BE-LMPC QP around the warm start.

    Args:
      x_t: measured state (6,). delta_prev: last applied steering (rad).
      Xbar (N+1, 6), Ubar (N, 2): warm-start trajectory (Xbar[0] = x_t).
      s_t: arc length of x_t on the track (m). beta_bar, r_bar: envelope bounds (rad, rad/s).
      Xs (M, 6), Qt (M,): local safe set and its shifted cost-to-go.
      stage_mu: ``(N,)`` friction the model assumes at each stage, or None for ``vp.mu``.
    """
    lay = layout(cp)
    N, M, n = lay.N, lay.M, lay.n
    A_k, B_k, c_k = linearize_plan(Xbar, Ubar, vp, cp.Ts, stage_mu)
    f64 = jnp.float64
    kk = jnp.arange(N)

    # ---- equalities: x_0 = x_t; x_{k+1} - A x_k - B u_k = c_k; sum(lambda) = 1
    Aeq = jnp.zeros((lay.n_eq, n), f64)
    Aeq = Aeq.at[:NX, :NX].set(jnp.eye(NX))
    dyn = jnp.zeros((N, NX, N + 1, NX), f64)
    dyn = dyn.at[kk, :, kk, :].set(-A_k)
    dyn = dyn.at[kk, :, kk + 1, :].set(jnp.broadcast_to(jnp.eye(NX), (N, NX, NX)))
    dyn_u = jnp.zeros((N, NX, N, NU), f64).at[kk, :, kk, :].set(-B_k)
    Aeq = Aeq.at[NX : NX * (N + 1), : lay.iu].set(dyn.reshape(NX * N, NX * (N + 1)))
    Aeq = Aeq.at[NX : NX * (N + 1), lay.iu : lay.ie].set(dyn_u.reshape(NX * N, NU * N))
    Aeq = Aeq.at[-1, lay.il : lay.ieN].set(1.0)
    beq = jnp.concatenate([x_t, c_k.reshape(-1), jnp.ones(1)])

    # ---- inequalities l <= C z <= u
    C = jnp.zeros((lay.n_ineq, n), f64)
    rate = cp.ddelta_max * cp.Ts
    i_delta = lay.iu + NU * kk + 1
    C = C.at[kk, i_delta].set(1.0)
    C = C.at[kk[1:], i_delta[:-1]].set(-1.0)
    lo_rate = jnp.full(N, -rate).at[0].add(delta_prev)
    hi_rate = jnp.full(N, rate).at[0].add(delta_prev)

    normals, offsets, _ = track_rows(Xbar, s_t, track, cp.Ts)
    w = track.half_width
    r0 = N
    rows_lo, rows_hi = r0 + kk, r0 + N + kk
    i_X = NX * (kk + 1)
    i_eps = lay.ie + kk
    for rows in (rows_lo, rows_hi):
        C = C.at[rows, i_X].set(normals[:, 0])
        C = C.at[rows, i_X + 1].set(normals[:, 1])
    C = C.at[rows_lo, i_eps].set(1.0)  # n.p + eps >= n.c - w
    C = C.at[rows_hi, i_eps].set(-1.0)  # n.p - eps <= n.c + w
    inf = jnp.inf
    lo_track = jnp.concatenate([offsets - w, jnp.full(N, -inf)])
    hi_track = jnp.concatenate([jnp.full(N, inf), offsets + w])

    r1 = 3 * N
    jj = jnp.arange(NX)
    for sgn, off in ((1.0, 0), (-1.0, NX)):  # x_N - Xs'lambda + e >= 0 ; x_N - Xs'lambda - e <= 0
        C = C.at[r1 + off + jj, NX * N + jj].set(1.0)
        C = C.at[r1 + off : r1 + off + NX, lay.il : lay.ieN].set(-Xs.T)
        C = C.at[r1 + off + jj, lay.ieN + jj].set(sgn)
    lo_term = jnp.concatenate([jnp.zeros(NX), jnp.full(NX, -inf)])
    hi_term = jnp.concatenate([jnp.full(NX, inf), jnp.zeros(NX)])
    l = jnp.concatenate([lo_rate, lo_track, lo_term])
    u = jnp.concatenate([hi_rate, hi_track, hi_term])

    # ---- variable bounds (envelope never on x_0: a measured state may sit outside it)
    big = jnp.full(NX, inf)
    x_lo = jnp.array([-inf, -inf, -inf, 0.0, -r_bar, -beta_bar])
    x_hi = jnp.array([inf, inf, inf, cp.v_max, r_bar, beta_bar])
    lb = jnp.concatenate([-big, jnp.tile(x_lo, N),
                          jnp.tile(jnp.stack([-cp.a_b_max, -cp.delta_max]), N),
                          jnp.zeros(N + M + NX)])  # fmt: skip
    ub = jnp.concatenate([big, jnp.tile(x_hi, N),
                          jnp.tile(jnp.stack([cp.a_d_max, cp.delta_max]), N),
                          jnp.full(N, inf), jnp.ones(M), jnp.full(NX, inf)])  # fmt: skip

    # ---- objective
    diag = jnp.concatenate([jnp.zeros(NX * (N + 1)), jnp.tile(jnp.stack([cp.R_a, cp.R_delta]), N),
                            jnp.full(N, cp.q_s), jnp.zeros(M), jnp.full(NX, cp.q_N)])  # fmt: skip
    P = jnp.diag(diag)
    q = jnp.zeros(n, f64).at[lay.il : lay.ieN].set(Qt)
    return QPArrays(P, q, Aeq, beq, C, l, u, lb, ub)


def unpack(z, cp: ControllerParams):
    """Split a solution vector into ``X (N+1, 6)``, ``U (N, 2)``, ``eps (N,)``,
    ``lam (M,)``, ``e_N (6,)``."""
    lay = layout(cp)
    N = lay.N
    X = z[: lay.iu].reshape(N + 1, NX)
    U = z[lay.iu : lay.ie].reshape(N, NU)
    return X, U, z[lay.ie : lay.il], z[lay.il : lay.ieN], z[lay.ieN : lay.n]


def shift_plan(X, U, vp: VehicleParams, cp: ControllerParams, x_t):
    """Warm start for the next step: plan shifted by one step, last input repeated, the
    terminal state propagated through the plant, and ``x_t`` as the first state."""
    U_new = jnp.concatenate([U[1:], U[-1:]], axis=0)
    x_term = vp.model.step(X[-1], U[-1], vp, cp.Ts, cp.n_substeps)
    X_new = jnp.concatenate([x_t[None], X[2:], x_term[None]], axis=0)
    return X_new, U_new
