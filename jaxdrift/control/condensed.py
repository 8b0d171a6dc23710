"""The BE-LMPC QP assembled directly in condensed form (states eliminated), in JAX.

Same problem as :func:`jaxdrift.control.lmpc.build_qp`, but the 269-variable dense matrices
are never formed: the rollout map ``x = Gx u + gx`` (``jaxdrift.qp.condense.rollout_map``)
is applied to each constraint family where it is built, so a batch moves ~8x less memory.
Decision vector ``y = [u (2N), eps (N), lambda (M), e_N (6)]``; rows: steering rate,
track half-planes, terminal set, ``sum(lambda) = 1`` (equality), then the envelope rows
(v, r, beta of x_1..x_N). One instance, pure: vmap it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdrift.control.layout import layout
from jaxdrift.control.lmpc import (
    input_bounds,
    linearize_plan,
    rate_linear,
    rate_weights,
    track_rows,
)
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.qp.condense import CondensedQP, rollout_map
from jaxdrift.track.geometry import Track


def build_condensed_qp(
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
    hessian: str = "dense",
    a_prev=0.0,
    rate_cost: bool = True,
) -> CondensedQP:
    """Arguments as :func:`~jaxdrift.control.lmpc.build_qp`; returns a :class:`CondensedQP`.

    ``H`` is diagonal (BE-LMPC has no state cost, so eliminating the states adds nothing
    to it); ``hessian = "diagonal"`` (static) returns just that diagonal, ``(m,)``, which
    is what the batch solver takes (the dense ``(m, m)`` is 30 % of a batch's bytes). The
    input-rate cost, which couples neighbouring stages, is the ``rate`` field in either form,
    never part of ``H``. ``rate_cost`` (static) False: no such cost and ``rate = None``
    whatever ``cp`` holds (the driver's choice where no instance has one: the solvers then
    compile their rate-free graphs, which cost a Cholesky factor less per QP).
    """
    vm = vp.model
    lay = layout(cp, vm)
    N, M, NX, NU = lay.N, lay.M, lay.nx, lay.nu
    nu, m = NU * N, lay.m
    ie, il, ieN = nu, nu + N, nu + N + M  # blocks after the nu inputs
    A_k, B_k, c_k = linearize_plan(Xbar, Ubar, vp, cp.Ts, stage_mu, cp.speed_sensitivity)
    Gx, gx = rollout_map(A_k, B_k, c_k, x_t)
    G3 = Gx.reshape(N + 1, NX, nu)
    g3 = gx.reshape(N + 1, NX)
    kk = np.arange(N)
    inf = jnp.inf
    f64 = jnp.float64

    def rows(u_part, rest=None):
        """Rows on y from their u block (k, nu) and the rest (k, m - nu)."""
        rest = jnp.zeros((u_part.shape[0], m - nu), f64) if rest is None else rest
        return jnp.concatenate([u_part, rest], axis=1)

    # steering rate (first row from the last applied steering)
    rate = cp.ddelta_max * cp.Ts
    i_delta = lay.input("delta")
    R_rate = jnp.zeros((N, nu), f64).at[kk, NU * kk + i_delta].set(1.0)
    R_rate = R_rate.at[kk[1:], NU * kk[:-1] + i_delta].set(-1.0)
    lo_rate = jnp.full(N, -rate).at[0].add(delta_prev)
    hi_rate = jnp.full(N, rate).at[0].add(delta_prev)

    # track: n_k . p_{k+1} +- eps_k within [n . c - right, n . c + left]
    normals, offsets, s_rows = track_rows(Xbar, s_t, track, cp.Ts, vm)
    w_lo, w_hi = track.width_right(s_rows), track.width_left(s_rows)
    # the position (X, Y) is a neighbouring pair in every model's state
    pos = slice(lay.state("X"), lay.state("X") + 2)
    assert lay.state("Y") == lay.state("X") + 1, "X and Y must be neighbours in the state"
    Np = jnp.einsum("kj,kju->ku", normals, G3[1:, pos])
    np_off = jnp.sum(normals * g3[1:, pos], axis=1)
    eps_cols = jnp.zeros((N, m - nu), f64).at[kk, ie - nu + kk].set(1.0)
    T_lo = rows(Np, eps_cols)
    T_hi = rows(Np, -eps_cols)
    lo_tr = jnp.concatenate([offsets - w_lo - np_off, jnp.full(N, -inf)])
    hi_tr = jnp.concatenate([jnp.full(N, inf), offsets + w_hi - np_off])

    # terminal: -e <= x_N - Xs' lambda <= e
    lam = jnp.zeros((NX, m - nu), f64).at[:, il - nu : ieN - nu].set(-Xs.T)
    e = jnp.zeros((NX, m - nu), f64).at[np.arange(NX), ieN - nu + np.arange(NX)].set(1.0)
    Term_lo = rows(G3[N], lam + e)
    Term_hi = rows(G3[N], lam - e)
    lo_te = jnp.concatenate([-g3[N], jnp.full(NX, -inf)])
    hi_te = jnp.concatenate([jnp.full(NX, inf), -g3[N]])

    # sum(lambda) = 1
    Sum = jnp.zeros((1, m), f64).at[0, il:ieN].set(1.0)

    # envelope on the bounded states (v, r, beta) of x_1..x_N
    bs = np.array(lay.bounded)
    Env = G3[1:, bs].reshape(N * len(bs), nu)
    lo_of = {"v": jnp.asarray(0.0), "r": -r_bar, "beta": -beta_bar}
    hi_of = {"v": cp.v_max, "r": r_bar, "beta": beta_bar}
    env_lo = jnp.stack([lo_of[n] for n in vm.bounded_states])
    env_hi = jnp.stack([hi_of[n] for n in vm.bounded_states])
    g_env = g3[1:, bs].reshape(-1)
    lo_env = jnp.tile(env_lo, N) - g_env
    hi_env = jnp.tile(env_hi, N) - g_env

    Aineq = jnp.concatenate([rows(R_rate), T_lo, T_hi, Term_lo, Term_hi, Sum, rows(Env)])
    lo = jnp.concatenate([lo_rate, lo_tr, lo_te, jnp.ones(1), lo_env])
    hi = jnp.concatenate([hi_rate, hi_tr, hi_te, jnp.ones(1), hi_env])
    is_eq = np.zeros(Aineq.shape[0], bool)
    is_eq[3 * N + 2 * NX] = True

    diag = jnp.concatenate(
        [
            jnp.tile(jnp.stack(lay.per_input(a_cmd=cp.R_a, delta=cp.R_delta)), N),
            jnp.full(N, cp.q_s),
            jnp.zeros(M),
            jnp.full(NX, cp.q_N),
        ]
    )
    f = jnp.zeros(m, f64).at[il:ieN].set(Qt)
    if rate_cost:
        f = f.at[:NU].add(rate_linear(cp, a_prev, delta_prev, vm))
    u_lo, u_hi = input_bounds(Ubar, cp, vm)
    lb = jnp.concatenate([u_lo, jnp.zeros(N + M + NX)])
    ub = jnp.concatenate([u_hi, jnp.full(N, inf), jnp.ones(M), jnp.full(NX, inf)])
    if hessian not in ("dense", "diagonal"):
        raise ValueError(f"hessian = {hessian!r}; allowed: 'dense', 'diagonal'")
    H = jnp.diag(diag) if hessian == "dense" else diag
    return CondensedQP(
        H=H,
        f=f,
        Aineq=Aineq,
        lo=lo,
        hi=hi,
        is_eq=jnp.asarray(is_eq),
        lb=lb,
        ub=ub,
        Gx=Gx,
        gx=gx,
        c0=jnp.asarray(0.0),
        rate=rate_weights(cp, N, vm) if rate_cost else None,
    )
