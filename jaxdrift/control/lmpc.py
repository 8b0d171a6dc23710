"""BE-LMPC quadratic program (paper eqs. 17-20), assembled in JAX with fixed shapes.

Decision vector ``z = [x_0..x_N, u_0..u_{N-1}, eps_1..eps_N, lambda_1..lambda_M, e_N]``
(``nx(N+1) + nu N + N + M + nx`` entries; 269 for N = 25, M = 32 and the single-track
model's 6 states and 2 inputs). The QP is

    min  1/2 sum u'Ru + 1/2 sum du'R_d du + sum lambda_i Qt_i + q_s/2 sum eps^2
         + q_N/2 |e_N|^2
    s.t. x_0 = x_t,  x_{k+1} = A_k x_k + B_k u_k + c_k,  sum lambda = 1,
         steering rate (from the last applied steering), track half-planes with slack,
         -e_N <= x_N - sum lambda_i x_i <= e_N,
         envelope on x_1..x_N, input bounds, eps, lambda, e_N >= 0,

with ``du_k = u_k - u_{k-1}`` (``u_{-1}`` the input applied at the previous step; weights
``R_da``, ``R_ddelta``, zero by default) and the steering also within ``delta_trust`` of the
warm start's, where the model is linearised (inf by default).

Everything here is for one instance and pure: vmap it for a batch.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.control.layout import DEFAULT_MODEL, Layout, layout
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.qp.condense import rate_hessian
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


def track_rows(Xbar, s_t, track: Track, Ts, model=DEFAULT_MODEL):
    """Half-plane data of the corridor at the warm-start positions ``Xbar[1:]``.

    Returns normals ``(N, 2)``, centre offsets ``n . c (N,)`` and the projected arc
    lengths ``(N,)``. Each point is projected in a window around a guess that advances
    with the warm-start speed, so hairpins never snap to the wrong leg.
    """
    guess = s_t + jnp.cumsum(jnp.maximum(model.speed(Xbar[:-1]), 0.0)) * Ts
    s, _ = jax.vmap(track._project_windowed, in_axes=(0, 0, 0, None))(
        *model.position(Xbar[1:]), guess, 3.0
    )
    normals = jax.vmap(track.normal)(s)
    centres = jnp.stack(jax.vmap(track.centerline)(s), axis=-1)
    return normals, jnp.sum(normals * centres, axis=-1), s


def linearize_plan(Xbar, Ubar, vp: VehicleParams, Ts, stage_mu=None, speed_sensitivity=None):
    """Affine models ``(A (N,nx,nx), B (N,nx,nu), c (N,nx))`` along a plan ``Xbar (N+1, nx)``,
    ``Ubar (N, nu)``, with ``vp.mu`` or, given ``stage_mu (N,)``, that friction per stage
    (a model that knows the track's friction map). ``speed_sensitivity``: see
    :func:`scale_speed_row` (None: the models as linearised)."""
    if stage_mu is None:
        ABc = vp.model.linearize(Xbar[:-1], Ubar, vp, Ts)
    else:

        def one(x, u, mu):
            return vp.model.linearize_point(x, u, eqx.tree_at(lambda p: p.mu, vp, mu), Ts)

        ABc = jax.vmap(one)(Xbar[:-1], Ubar, stage_mu)
    if speed_sensitivity is None:
        return ABc
    return scale_speed_row(*ABc, Xbar[:-1], Ubar, speed_sensitivity, vp.model)


def scale_speed_row(A, B, c, X, U, k, model=DEFAULT_MODEL):
    """The affine models with the next speed's sensitivity to yaw rate, sideslip and
    steering scaled by ``k`` (``controller.speed_sensitivity``), the offset moved so that
    each still predicts the same next state at its linearisation point ``X (N, nx)``,
    ``U (N, nu)``. ``k = 0`` is the paper's ``v_dot = a_x`` speed row (no lateral terms) on
    the exact model's other rows; ``k = 1`` returns the models unchanged, bit for bit."""
    # the speed row's lateral entries: yaw rate and sideslip in the state, steering in the input
    _V = model.index("v")
    _LAT_X = np.array([model.index("r"), model.index("beta")])
    _LAT_U = np.array([model.input_index("delta")])
    A2 = A.at[:, _V, _LAT_X].multiply(k)
    B2 = B.at[:, _V, _LAT_U].multiply(k)
    shift = jnp.einsum("nj,nj->n", (A - A2)[:, _V], X) + jnp.einsum("nj,nj->n", (B - B2)[:, _V], U)
    c2 = c.at[:, _V].add(shift)
    keep = k == 1.0
    return (jnp.where(keep, A, A2), jnp.where(keep, B, B2), jnp.where(keep, c, c2))


def rate_weights(cp: ControllerParams, N: int, model=DEFAULT_MODEL):
    """``(N, nu)`` weights of the input-rate cost per stage and input."""
    w = Layout(N, 1, model).per_input(a_cmd=cp.R_da, delta=cp.R_ddelta)
    return jnp.broadcast_to(jnp.stack(w), (N, model.nu))


def input_bounds(Ubar, cp: ControllerParams, model=DEFAULT_MODEL):
    """``(lo, hi)``, each ``(2N,)``: the input limits, the steering also within
    ``delta_trust`` of the warm start's steering (an infinite trust region leaves the
    limits as they are, bit for bit, whatever ``Ubar`` holds, NaN included)."""
    N = Ubar.shape[0]
    lay = Layout(N, 1, model)
    # the centre clipped to the limits, so that lo <= hi for any warm start
    centre = jnp.clip(Ubar[:, lay.input("delta")], -cp.delta_max, cp.delta_max)
    none = jnp.isinf(cp.delta_trust)
    lo_d = jnp.where(none, -cp.delta_max, jnp.maximum(-cp.delta_max, centre - cp.delta_trust))
    hi_d = jnp.where(none, cp.delta_max, jnp.minimum(cp.delta_max, centre + cp.delta_trust))
    lo = lay.per_input(a_cmd=jnp.broadcast_to(-cp.a_b_max, (N,)), delta=lo_d)
    hi = lay.per_input(a_cmd=jnp.broadcast_to(cp.a_d_max, (N,)), delta=hi_d)
    lo, hi = (jnp.stack(b, axis=1).reshape(-1) for b in (lo, hi))
    return lo, hi


def rate_linear(cp: ControllerParams, a_prev, delta_prev, model=DEFAULT_MODEL):
    """``(nu,)``: the linear cost on u_0 of the first input change, ``-R u_{-1}``."""
    w = Layout(1, 1, model).per_input(a_cmd=cp.R_da * a_prev, delta=cp.R_ddelta * delta_prev)
    return -jnp.stack(w)


def build_qp(
    x_t,
    delta_prev,
    Xbar,
    Ubar,
    s_t,
    beta_bar,
    r_bar,
    Xs,
    Qt,
    vp: VehicleParams,
    cp: ControllerParams,
    track: Track,
    stage_mu=None,
    a_prev=0.0,
) -> QPArrays:
    """Assemble the BE-LMPC QP around the warm start.

    Args:
      x_t: measured state (nx,). delta_prev, a_prev: last applied steering (rad) and
        acceleration (m/s^2), where the steering-rate rows and the rate cost start.
      Xbar (N+1, nx), Ubar (N, nu): warm-start trajectory (Xbar[0] = x_t).
      s_t: arc length of x_t on the track (m). beta_bar, r_bar: envelope bounds (rad, rad/s).
      Xs (M, nx), Qt (M,): local safe set and its shifted cost-to-go.
      stage_mu: ``(N,)`` friction the model assumes at each stage, or None for ``vp.mu``.
    """
    vm = vp.model
    lay = layout(cp, vm)
    N, M, n = lay.N, lay.M, lay.n
    NX, NU = lay.nx, lay.nu
    A_k, B_k, c_k = linearize_plan(Xbar, Ubar, vp, cp.Ts, stage_mu, cp.speed_sensitivity)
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
    i_delta = lay.iu + NU * kk + lay.input("delta")
    C = C.at[kk, i_delta].set(1.0)
    C = C.at[kk[1:], i_delta[:-1]].set(-1.0)
    lo_rate = jnp.full(N, -rate).at[0].add(delta_prev)
    hi_rate = jnp.full(N, rate).at[0].add(delta_prev)

    normals, offsets, s_rows = track_rows(Xbar, s_t, track, cp.Ts, vm)
    # the corridor -right <= e_y <= left at each row's arc length (one scalar on a
    # constant-width track, the operands it always had)
    w_lo, w_hi = track.width_right(s_rows), track.width_left(s_rows)
    r0 = N
    rows_lo, rows_hi = r0 + kk, r0 + N + kk
    i_x = NX * (kk + 1)  # where x_{k+1} starts
    i_eps = lay.ie + kk
    for rows in (rows_lo, rows_hi):
        C = C.at[rows, i_x + lay.state("X")].set(normals[:, 0])
        C = C.at[rows, i_x + lay.state("Y")].set(normals[:, 1])
    C = C.at[rows_lo, i_eps].set(1.0)  # n.p + eps >= n.c - right
    C = C.at[rows_hi, i_eps].set(-1.0)  # n.p - eps <= n.c + left
    inf = jnp.inf
    lo_track = jnp.concatenate([offsets - w_lo, jnp.full(N, -inf)])
    hi_track = jnp.concatenate([jnp.full(N, inf), offsets + w_hi])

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
    x_lo = jnp.array(lay.per_state(-inf, v=0.0, r=-r_bar, beta=-beta_bar))
    x_hi = jnp.array(lay.per_state(inf, v=cp.v_max, r=r_bar, beta=beta_bar))
    u_lo, u_hi = input_bounds(Ubar, cp, vm)
    lb = jnp.concatenate([-big, jnp.tile(x_lo, N), u_lo, jnp.zeros(N + M + NX)])
    ub = jnp.concatenate(
        [big, jnp.tile(x_hi, N), u_hi, jnp.full(N, inf), jnp.ones(M), jnp.full(NX, inf)]
    )

    # ---- objective
    R_u = jnp.stack(lay.per_input(a_cmd=cp.R_a, delta=cp.R_delta))
    diag = jnp.concatenate(
        [
            jnp.zeros(NX * (N + 1)),
            jnp.tile(R_u, N),
            jnp.full(N, cp.q_s),
            jnp.zeros(M),
            jnp.full(NX, cp.q_N),
        ]
    )
    # the rate cost couples neighbouring stages; at zero weight it adds zeros (same bits)
    rate_H = rate_hessian(rate_weights(cp, N, vm))
    P = jnp.diag(diag).at[lay.iu : lay.ie, lay.iu : lay.ie].add(rate_H)
    q = jnp.zeros(n, f64).at[lay.il : lay.ieN].set(Qt)
    q = q.at[lay.iu : lay.iu + NU].add(rate_linear(cp, a_prev, delta_prev, vm))
    return QPArrays(P, q, Aeq, beq, C, l, u, lb, ub)


def unpack(z, cp: ControllerParams, model=DEFAULT_MODEL):
    """Split a solution vector into ``X (N+1, nx)``, ``U (N, nu)``, ``eps (N,)``,
    ``lam (M,)``, ``e_N (nx,)``."""
    lay = layout(cp, model)
    N = lay.N
    X = z[: lay.iu].reshape(N + 1, lay.nx)
    U = z[lay.iu : lay.ie].reshape(N, lay.nu)
    return X, U, z[lay.ie : lay.il], z[lay.il : lay.ieN], z[lay.ieN : lay.n]


def shift_plan(X, U, vp: VehicleParams, cp: ControllerParams, x_t):
    """Warm start for the next step: plan shifted by one step, last input repeated, the
    terminal state propagated through the plant, and ``x_t`` as the first state."""
    U_new = jnp.concatenate([U[1:], U[-1:]], axis=0)
    x_term = vp.model.step(X[-1], U[-1], vp, cp.Ts, cp.n_substeps)
    X_new = jnp.concatenate([x_t[None], X[2:], x_term[None]], axis=0)
    return X_new, U_new
