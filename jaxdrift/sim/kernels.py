"""Per-step kernels of the closed loop (one instance; :mod:`jaxdrift.sim.loop` composes them,
the driver vmaps them), and follower-run helpers for tests and benchmarks."""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.control.follower import follower_input
from jaxdrift.control.lmpc import build_qp, shift_plan, track_rows
from jaxdrift.control.safe_set import select_local
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim.rules import envelope
from jaxdrift.track.geometry import Track


def wrap_delta(ds, L):
    """Arc-length difference wrapped to [-L/2, L/2)."""
    return jnp.mod(ds + 0.5 * L, L) - 0.5 * L


def step_and_project(x, u, s_prev, vp: VehicleParams, cp: ControllerParams, track: Track):
    """Plant step plus projection: ``(x_next, ds_along, e_y)``; ``ds_along`` is the signed
    arc-length progress since ``s_prev`` (so the caller can keep an unwrapped count)."""
    x_next = vp.model.step(x, u, vp, cp.Ts, cp.n_substeps)
    s, e_y = track._project_windowed(*vp.model.position(x_next), jnp.mod(s_prev, track.length), 3.0)
    return x_next, wrap_delta(s - s_prev, track.length), e_y


def believed(vp, track, s, model_friction: str):
    """The model ``vp`` with the friction it believes at arc length ``s``: the track's map
    (``model_friction="map"``; ``vp.mu`` where the map is silent) or ``vp.mu`` itself."""
    if model_friction != "map" or not track.has_friction_map:
        return vp
    return eqx.tree_at(lambda p: p.mu, vp, track.friction(s, vp.mu))


@partial(jax.jit, static_argnames="model_friction")
def follower_rollout(x, s, delta_prev, v_ref, vp, cp, track, model_friction: str = "scalar"):
    """Predicted plan ``(X (N+1, nx), U (N, nu))`` of the path follower from ``x``; each step
    predicted with the friction the model believes where it starts (``model_friction``)."""

    def body(carry, _):
        xk, sk, dk = carry
        u = follower_input(xk, sk, dk, v_ref, vp, cp, track)
        vk = believed(vp, track, jnp.mod(sk, track.length), model_friction)
        xn = vk.model.step(xk, u, vk, cp.Ts, cp.n_substeps)
        sn, _ = track._project_windowed(*vp.model.position(xn), jnp.mod(sk, track.length), 3.0)
        sn = sk + wrap_delta(sn - sk, track.length)
        return (xn, sn, u[vp.model.input_index("delta")]), (xn, u)

    _, (Xn, U) = lax.scan(body, (x, s, delta_prev), None, length=cp.N)
    return jnp.concatenate([x[None], Xn], axis=0), U


@jax.jit
def prepare_mpc(
    x_t,
    delta_prev,
    X_plan,
    U_plan,
    fresh,
    s_t,
    sigma_t,
    eta,
    method_code,
    ss_X,
    ss_sigma,
    ss_Q,
    ss_count,
    vp,
    cp,
    track,
):
    """Warm start, local safe set and QP data for one control step.

    Args:
      X_plan, U_plan: the plan applied at the previous step (N+1, nx), (N, nu), or, when
        ``fresh``, a plan computed from ``x_t`` at this step (used as it is, not shifted).
      s_t: wrapped arc length of x_t (m); sigma_t: its arc length in this lap's frame.
    Returns ``(qp, X_warm, U_warm, sigma_N)``.
    """
    X_w, U_w = warm_start(X_plan, U_plan, fresh, x_t, vp, cp)
    return qp_from_warm(
        x_t,
        delta_prev,
        X_w,
        U_w,
        s_t,
        sigma_t,
        eta,
        method_code,
        lambda sig, psi: select_local(ss_X, ss_sigma, ss_Q, ss_count, sig, psi, cp.n_ss),
        vp,
        cp,
        track,
    )


def warm_start(
    X_plan, U_plan, fresh, x_t, vp, cp, track=None, s_t=None, model_friction: str = "scalar"
):
    """Shifted previous plan, or the plan itself when it was computed at this step. With
    ``model_friction="map"`` (and ``track``, ``s_t``: the wrapped arc length of ``x_t``)
    the new terminal state is predicted with the friction believed at the old one's."""
    if model_friction == "map" and track is not None and track.has_friction_map:
        guess = s_t + jnp.sum(vp.model.speed(X_plan[1:-1])) * cp.Ts
        s_end, _ = track._project_windowed(
            *vp.model.position(X_plan[-1]), jnp.mod(guess, track.length), 6.0
        )
        vp = believed(vp, track, s_end, model_friction)
    X_s, U_s = shift_plan(X_plan, U_plan, vp, cp, x_t)
    X_f = X_plan.at[0].set(x_t)
    return jnp.where(fresh, X_f, X_s), jnp.where(fresh, U_plan, U_s)


def terminal_query(X_w, s_t, sigma_t, cp, track, vm):
    """The lap arc length ``sigma_N`` at which the local safe set is read: the warm start's
    terminal state projected near where its speeds carry it from ``s_t`` (``sigma_t``: the
    arc length of ``x_t`` on its lap), never behind ``sigma_t``."""
    s_N, _ = track._project_windowed(
        *vm.position(X_w[-1]), s_t + jnp.sum(vm.speed(X_w[:-1])) * cp.Ts, 6.0
    )
    return sigma_t + jnp.maximum(wrap_delta(s_N - s_t, track.length), 0.0)


def qp_from_warm(
    x_t,
    delta_prev,
    X_w,
    U_w,
    s_t,
    sigma_t,
    eta,
    method_code,
    select,
    vp,
    cp,
    track,
    builder=build_qp,
    model_friction: str = "scalar",
    a_prev=0.0,
):
    """Terminal arc length, local safe set (``select(sigma_N, psi_N)``) and QP data.

    ``vp`` is the controller's model. ``model_friction`` (static): ``"scalar"`` predicts
    with ``vp.mu`` everywhere; ``"map"`` with the track's friction map at each stage's
    predicted arc length (the warm start's projections), ``vp.mu`` where the map is silent.
    """
    vm = vp.model
    sigma_N = terminal_query(X_w, s_t, sigma_t, cp, track, vm)
    Xs, Qt = select(sigma_N, vm.heading(X_w[-1]))
    beta_bar, r_bar = envelope(eta, method_code, cp)
    stage_mu = None
    if model_friction == "map" and track.has_friction_map:
        _, _, s_pred = track_rows(X_w, s_t, track, cp.Ts, vm)  # s of x_1..x_N
        s_stage = jnp.concatenate([jnp.reshape(s_t, (1,)), s_pred[:-1]])  # s of x_0..x_{N-1}
        stage_mu = jax.vmap(track.friction, in_axes=(0, None))(s_stage, vp.mu)
    qp = builder(
        x_t,
        delta_prev,
        X_w,
        U_w,
        s_t,
        beta_bar,
        r_bar,
        Xs,
        Qt,
        vp,
        cp,
        track,
        stage_mu=stage_mu,
        a_prev=a_prev,
    )
    return qp, X_w, U_w, sigma_N


@partial(jax.jit, static_argnames="n_steps")
def follower_trajectory(x0, vp, cp, track, n_steps: int):
    """Closed-loop path-follower run of ``n_steps`` from ``x0`` at s = 0 (test data, demos).

    Returns ``X (n, nx)``, unwrapped ``s (n,)`` and ``U (n, nu)`` at each control instant.
    """

    def body(c, _):
        x, s, d = c
        u = follower_input(x, s, d, cp.v_follow, vp, cp, track)
        xn = vp.model.step(x, u, vp, cp.Ts, cp.n_substeps)
        sn, _ = track._project_windowed(*vp.model.position(xn), jnp.mod(s, track.length), 3.0)
        return (xn, s + wrap_delta(sn - s, track.length), u[vp.model.input_index("delta")]), (
            x,
            s,
            u,
        )

    zero = jnp.zeros((), x0.dtype)
    return lax.scan(body, (x0, zero, zero), None, length=n_steps)[1]


def follower_safe_set(X, S, K: int):
    """Safe-set buffers holding one follower run twice (test data, benchmarks).

    ``X (n, nx)``, ``S (n,)`` from :func:`follower_trajectory`, ``K >= n`` the buffer length.
    Returns ``(ss_X (2, K, nx), ss_sigma (2, K), ss_Q (2, K), ss_count (2,))``: the last state
    repeated as padding, sigma = inf and cost-to-go 0 past the run, cost-to-go = steps left.
    """
    n = X.shape[0]
    ss_X = jnp.concatenate([X, jnp.repeat(X[-1:], K - n, axis=0)])[None].repeat(2, axis=0)
    ss_sigma = jnp.full((2, K), jnp.inf).at[:, :n].set(S)
    ss_Q = jnp.zeros((2, K)).at[:, :n].set(n - 1.0 - jnp.arange(n, dtype=jnp.float64))
    return ss_X, ss_sigma, ss_Q, jnp.array([n, n])


def follower_mpc_problem(k, X, S, U, safe_set, vp, cp, track, dx=0.0, dQ=0.0):
    """:func:`prepare_mpc` at sample ``k - 4`` of a follower run (test data, benchmarks).

    The warm start is the follower's plan from one sample earlier; ``dx`` perturbs the
    measured state and ``dQ`` the safe set's cost-to-go. Returns what prepare_mpc returns.
    """
    i_delta = vp.model.input_index("delta")
    plan = follower_rollout(
        X[k - 5], S[k - 5] % track.length, U[k - 6, i_delta], cp.v_follow, vp, cp, track
    )
    ss_X, ss_sigma, ss_Q, ss_count = safe_set
    return prepare_mpc(
        X[k - 4] + dx,
        U[k - 5, i_delta],
        plan[0],
        plan[1],
        False,
        S[k - 4],
        S[k - 4],
        0.0,
        0,
        ss_X,
        ss_sigma,
        ss_Q + dQ,
        ss_count,
        vp,
        cp,
        track,
    )
