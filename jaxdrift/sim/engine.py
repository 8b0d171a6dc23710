"""Batched BE-LMPC engine: fixed-shape per-instance state advanced one control step at a time.

The same rules as :func:`jaxdrift.sim.laps.run_laps` (the single-instance reference), written
as pure functions of an :class:`EngineState` for ONE instance; the driver vmaps them over a
batch. Every instance keeps its own lap counter, envelope level, lap boundaries, failure
state and trajectory buffers; a finished instance idles (its state stops changing).

A step is ``prepare`` (warm start, safe set, QP data) -> QP solves on the host ->
``advance`` (choose the input, plant step, bookkeeping). Fresh follower plans are made by
``refresh_plans`` only when an instance needs one, so the common step never pays for a
rollout.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.control.condensed import build_condensed_qp
from jaxdrift.control.lmpc import build_qp, unpack
from jaxdrift.control.safe_set import align_heading
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim import kernels
from jaxdrift.track.geometry import Track
from jaxdrift.vehicle.plant import axle_forces

# failure codes (EngineState.failed)
OK, FAIL_NONFINITE, FAIL_TIMEOUT, FAIL_INITIAL, FAIL_REJECTED = 0, 1, 2, 3, 4
FAIL_REASONS = {OK: "", FAIL_NONFINITE: "non-finite state",
                FAIL_TIMEOUT: "lap exceeded the step limit",
                FAIL_INITIAL: "initial laps were not accepted",
                FAIL_REJECTED: "consecutive laps rejected"}  # fmt: skip
# rejection bits (EngineState.reject)
R_NONFINITE, R_MARGIN, R_FAIL, R_RHO, R_ABORT = 1, 2, 4, 8, 16


class EngineState(NamedTuple):
    """One instance; every field gains a leading batch axis in the driver."""

    x: jax.Array  # (6,)
    k: jax.Array  # sample index of x
    s_unw: jax.Array  # unwrapped arc length of x (m)
    e_y: jax.Array  # lateral offset of x (m)
    delta_prev: jax.Array
    lap: jax.Array  # zero-based lap being driven
    eta: jax.Array
    plan_X: jax.Array  # (N+1, 6)
    plan_U: jax.Array  # (N, 2)
    need_plan: jax.Array  # bool: the next MPC step starts from a fresh follower plan
    fails_in_row: jax.Array
    fallback_left: jax.Array
    lap_fail: jax.Array
    lap_margin: jax.Array  # running min of the track margin on this lap
    lap_rho: jax.Array  # running max utilisation
    lap_finite: jax.Array  # bool
    rejected_in_row: jax.Array  # consecutive rejected learning laps
    t_cross_prev: jax.Array
    acc1: jax.Array  # most recent accepted lap (-1 none)
    acc2: jax.Array  # the one before
    done: jax.Array  # bool
    failed: jax.Array  # failure code
    lap_start: jax.Array  # (n_laps + 1,)
    lap_end: jax.Array  # (n_laps,)
    lap_time: jax.Array  # (n_laps,)
    accepted: jax.Array  # (n_laps,) bool
    reject: jax.Array  # (n_laps,) rejection bits
    eta_lap: jax.Array  # (n_laps,)
    buf_X: jax.Array  # (K, 6)
    buf_U: jax.Array  # (K, 2)
    buf_S: jax.Array  # (K,) +inf where not yet written
    buf_EY: jax.Array  # (K,)
    buf_status: jax.Array  # (K,) int
    buf_mode: jax.Array  # (K,) int


def init_state(track: Track, cp: ControllerParams, n_laps: int, K: int) -> EngineState:
    """Start at s = 0 on the centreline at the follower speed."""
    f, i = jnp.float64, jnp.int32
    x = jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]).at[3].set(cp.v_follow)
    N = cp.N
    z = lambda *shape: jnp.zeros(shape, f)  # noqa: E731
    return EngineState(
        x=x, k=jnp.array(0, i), s_unw=z(), e_y=track.project(0.0, 0.0)[1], delta_prev=z(),
        lap=jnp.array(0, i), eta=jnp.asarray(cp.eta0, f), plan_X=z(N + 1, 6), plan_U=z(N, 2),
        need_plan=jnp.array(True), fails_in_row=jnp.array(0, i), fallback_left=jnp.array(0, i),
        lap_fail=jnp.array(0, i), lap_margin=jnp.array(jnp.inf, f), lap_rho=z(),
        lap_finite=jnp.array(True), rejected_in_row=jnp.array(0, i), t_cross_prev=z(),
        acc1=jnp.array(-1, i), acc2=jnp.array(-1, i), done=jnp.array(False),
        failed=jnp.array(OK, i),
        lap_start=jnp.zeros(n_laps + 1, i), lap_end=jnp.zeros(n_laps, i), lap_time=z(n_laps),
        accepted=jnp.zeros(n_laps, bool), reject=jnp.zeros(n_laps, i),
        eta_lap=jnp.full(n_laps, jnp.nan), buf_X=z(K, 6), buf_U=z(K, 2),
        buf_S=jnp.full(K, jnp.inf), buf_EY=z(K), buf_status=jnp.full(K, -1, i),
        buf_mode=jnp.zeros(K, i),
    )  # fmt: skip


def mpc_active(st: EngineState):
    return (st.lap >= 2) & (st.fallback_left == 0) & ~st.done


def _select_from_run(st: EngineState, lap_idx, sigma_query, psi_query, overhang, n_ss, L):
    """Window of a stored lap read straight from the run buffers (sorted search on s)."""
    a_s = st.lap_start[lap_idx]
    a_e = st.lap_end[lap_idx]
    lim = jnp.minimum(a_e + overhang, st.k)
    q = sigma_query + lap_idx.astype(jnp.float64) * L
    K = st.buf_S.shape[0]
    i = jnp.clip(jnp.searchsorted(st.buf_S, q).astype(jnp.int32), 1, K - 1)
    lower = jnp.abs(st.buf_S[i - 1] - q) <= jnp.abs(st.buf_S[i] - q)
    i = jnp.clip(jnp.where(lower, i - 1, i), a_s, lim - 1)
    start = jnp.clip(i - (n_ss - 1) // 2, a_s, jnp.maximum(lim - n_ss, a_s))
    Xs = lax.dynamic_slice_in_dim(st.buf_X, start, n_ss, axis=0)
    Xs = Xs.at[:, 2].set(align_heading(Xs[:, 2], psi_query))
    Q = (a_e - 1 - (start + jnp.arange(n_ss, dtype=jnp.int32))).astype(jnp.float64)
    return Xs, Q - jnp.min(Q)


def prepare(st: EngineState, method_code, vp: VehicleParams, cp: ControllerParams,
            track: Track, condensed: bool = False):  # fmt: skip
    """QP data of this step (computed for every instance; only active ones are solved):
    the full QP (:class:`~jaxdrift.control.lmpc.QPArrays`) or, with ``condensed``, the
    condensed one assembled without dense matrices."""
    L = track.length
    x = st.x
    s_t = jnp.mod(st.s_unw, L)
    X_w, U_w = kernels.warm_start(st.plan_X, st.plan_U, st.need_plan, x, vp, cp)
    overhang = cp.N + cp.n_ss

    def select(sig, psi):
        parts = [
            _select_from_run(st, lap, sig, psi, overhang, cp.n_ss, L) for lap in (st.acc1, st.acc2)
        ]
        return (jnp.concatenate([p[0] for p in parts]), jnp.concatenate([p[1] for p in parts]))

    s_lap = st.s_unw - st.lap.astype(jnp.float64) * L
    build = build_condensed_qp if condensed else build_qp
    qp, X_w, U_w, _ = kernels._qp_from_warm(x, st.delta_prev, X_w, U_w, s_t, s_lap, st.eta,
                                            method_code, select, vp, cp, track, build)  # fmt: skip
    return qp, X_w, U_w


def refresh_plan(st: EngineState, vp, cp, track) -> EngineState:
    """Follower rollout from the current state where one is needed."""
    X, U = kernels.follower_rollout(st.x, jnp.mod(st.s_unw, track.length), st.delta_prev,
                                    cp.v_follow, vp, cp, track)  # fmt: skip
    use = st.need_plan & mpc_active(st)
    return st._replace(plan_X=jnp.where(use, X, st.plan_X), plan_U=jnp.where(use, U, st.plan_U))


def advance(st: EngineState, z, status, X_w, U_w, method_code, n_laps: int, max_lap_steps: int,
            vp: VehicleParams, cp: ControllerParams, track: Track) -> EngineState:  # fmt: skip
    """Apply this step's input, step the plant and do the lap bookkeeping."""
    L, Ts, N = track.length, cp.Ts, cp.N
    x, k = st.x, st.k
    learning = st.lap >= 2
    active = mpc_active(st)
    ok = status == 0
    Xp, Up, *_ = unpack(jnp.where(ok, z, 0.0), cp)
    new_X = jnp.where(active, jnp.where(ok, Xp, X_w), st.plan_X)
    new_U = jnp.where(active, jnp.where(ok, Up, U_w), st.plan_U)
    fails = jnp.where(active, jnp.where(ok, 0, st.fails_in_row + 1), st.fails_in_row)
    lap_fail = st.lap_fail + (active & ~ok).astype(jnp.int32)
    trigger = active & (fails >= N // 2)
    in_fb = learning & (st.fallback_left > 0) & ~st.done
    fallback_left = jnp.where(trigger, N, st.fallback_left - in_fb.astype(jnp.int32))
    fails = jnp.where(trigger, 0, fails)
    need_plan = jnp.where(active, False, st.need_plan) | (in_fb & (fallback_left == 0))

    u_follow = kernels.follower_input(
        x, jnp.mod(st.s_unw, L), st.delta_prev, cp.v_follow, vp, cp, track
    )
    u = jnp.where(active, new_U[0], u_follow)
    mode = jnp.where(active, 1, jnp.where(learning, 2, 0))
    F = axle_forces(x, u, vp)
    lap_margin = jnp.minimum(st.lap_margin, track.half_width - jnp.abs(st.e_y))
    lap_rho = jnp.maximum(st.lap_rho, jnp.maximum(F["rho_f"], F["rho_r"]))
    lap_finite = st.lap_finite & jnp.all(jnp.isfinite(x))

    x_next, ds, e_y = kernels.step_and_project(x, u, jnp.mod(st.s_unw, L), vp, cp, track)
    s_new = st.s_unw + ds
    k1 = k + 1
    nonfinite = ~jnp.all(jnp.isfinite(x_next))
    timeout = (k1 - st.lap_start[st.lap]) > max_lap_steps
    lap_f = (st.lap + 1).astype(jnp.float64)
    crossed = s_new >= lap_f * L
    end = crossed | nonfinite | timeout

    frac = jnp.clip((lap_f * L - st.s_unw) / jnp.maximum(s_new - st.s_unw, 1e-12), 0.0, 1.0)
    t_cross = (k.astype(jnp.float64) + frac) * Ts
    n_steps = (k1 - st.lap_start[st.lap]).astype(jnp.float64)
    rules = ((~lap_finite, R_NONFINITE), (~(lap_margin >= cp.accept_margin_min), R_MARGIN),
             (~(lap_fail.astype(jnp.float64) / n_steps <= cp.accept_fail_max), R_FAIL),
             (~(lap_rho <= cp.accept_rho_max), R_RHO), (nonfinite | timeout, R_ABORT))  # fmt: skip
    reject = sum(jnp.where(bad, jnp.int32(bit), jnp.int32(0)) for bad, bit in rules)
    acc = reject == 0
    lap = st.lap
    eta_next = jnp.where(acc, st.eta + cp.d_plus, st.eta - cp.d_minus)
    eta_next = jnp.where(method_code == 2, 0.0, jnp.clip(eta_next, 0.0, 1.0))
    eta_next = jnp.where(learning, eta_next, st.eta)
    acc1 = jnp.where(acc, lap, st.acc1)
    acc2 = jnp.where(acc, st.acc1, st.acc2)
    failed = jnp.where(nonfinite, FAIL_NONFINITE, jnp.where(timeout, FAIL_TIMEOUT, OK))
    initial_bad = (lap + 1 == 2) & (acc2 < 0)
    failed = jnp.where(initial_bad & (failed == OK), FAIL_INITIAL, failed)
    rej_row = jnp.where(learning, jnp.where(acc, 0, st.rejected_in_row + 1), 0).astype(jnp.int32)
    failed = jnp.where((rej_row >= cp.max_rejections) & (failed == OK), FAIL_REJECTED, failed)

    def on_lap_end(s: EngineState) -> EngineState:
        return s._replace(
            lap=lap + 1, eta=eta_next, acc1=acc1, acc2=acc2, rejected_in_row=rej_row,
            lap_start=s.lap_start.at[lap + 1].set(k1), lap_end=s.lap_end.at[lap].set(k1),
            lap_time=s.lap_time.at[lap].set(t_cross - st.t_cross_prev),
            accepted=s.accepted.at[lap].set(acc), reject=s.reject.at[lap].set(reject),
            eta_lap=s.eta_lap.at[lap].set(jnp.where(learning, st.eta, jnp.nan)),
            t_cross_prev=t_cross, lap_fail=jnp.array(0, jnp.int32),
            lap_margin=jnp.array(jnp.inf, jnp.float64),
            lap_rho=jnp.array(0.0), lap_finite=jnp.array(True),
            need_plan=s.need_plan | (lap + 1 == 2), failed=failed,
            done=(lap + 1 >= n_laps) | (failed != OK),
        )  # fmt: skip

    # Buffers are written once per step at index k, outside the selects below, so a donated
    # state updates them in place. A finished instance keeps rewriting its final sample.
    idle = st.done
    u_rec = jnp.where(idle, 0.0, u)
    bufs = dict(
        buf_X=st.buf_X.at[k].set(x), buf_U=st.buf_U.at[k].set(u_rec),
        buf_S=st.buf_S.at[k].set(st.s_unw), buf_EY=st.buf_EY.at[k].set(st.e_y),
        buf_status=st.buf_status.at[k].set(jnp.where(active & ~idle, status, -1).astype(jnp.int32)),
        buf_mode=st.buf_mode.at[k].set(jnp.where(idle, 0, mode).astype(jnp.int32)),
    )  # fmt: skip
    small = st._replace(**{name: None for name in bufs})
    stepped = small._replace(
        x=x_next, k=k1, s_unw=s_new, e_y=e_y, delta_prev=u[1], plan_X=new_X, plan_U=new_U,
        need_plan=need_plan, fails_in_row=fails, fallback_left=fallback_left, lap_fail=lap_fail,
        lap_margin=lap_margin, lap_rho=lap_rho, lap_finite=lap_finite,
    )  # fmt: skip
    pick = lambda c, a, b: jax.tree_util.tree_map(lambda p, q: jnp.where(c, p, q), a, b)  # noqa: E731
    new = pick(end, on_lap_end(stepped), stepped)
    new = pick(idle, small, new)
    return new._replace(**bufs)
