"""The BE-LMPC closed loop, written once: a pure, single-instance step over a composed state.

(Over 300 lines because it is one idea: the state, its two phases and the rules that
tie them; splitting the phases apart would separate code that must change together.)

The state has four named parts, and each rule reads and writes its own:

- :class:`PlantState`: the world (state, unwrapped arc length, lateral offset, sample index);
- :class:`ControllerState`: the plan, the envelope level, the fallback counters;
- :class:`LapBook`: lap counter and boundaries, per-lap acceptance, eta, rejection bits,
  the stored-lap indices of the safe set, the failure code;
- :class:`Record`: trajectory buffers written at the sample index ``plant.k``.

Two parameter sets enter: ``plant`` (the road and the car the world is made of) and
``model`` (what the controller predicts with: warm-start shift, linearisation, follower
rollouts). By default the driver passes the same object for both.

Friction maps. With a map on the track the plant uses ``track.friction(s, plant.mu)`` at
the car's arc length at the start of each control period, held over the period's RK4
substeps (like the zero-order-held input); the sample's value is recorded, so metrics use
the friction in force. The model uses ``model.mu`` (``model_friction="scalar"``, a scalar
belief) or the map along the predicted arc lengths (``"map"``).

A step is ``refresh_plan`` (where the MPC needs one) -> ``sample`` -> ``prepare`` (QP
data; computed for every instance, solved only for the active ones) -> host or jitted
solve -> ``take_step`` (input, plant step, bookkeeping), in the order
:func:`jaxdrift.sim.step.step` fixes for both of the driver's loops; the driver
(:mod:`jaxdrift.sim.driver`) vmaps these over a batch, and nothing here knows of it.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from jaxdrift.control.condensed import build_condensed_qp
from jaxdrift.control.follower import follower_input
from jaxdrift.control.lmpc import build_qp, unpack
from jaxdrift.control.safe_set import align_heading
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim import kernels, rules
from jaxdrift.sim import stop as stop_rules
from jaxdrift.sim.rules import Failure, Method
from jaxdrift.sim.stop import StopReason, StopRule
from jaxdrift.track.geometry import Track
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import VehicleModel

_F, _I = jnp.float64, jnp.int32


class PlantState(NamedTuple):
    x: jax.Array  # (nx,) state at sample k
    k: jax.Array  # sample index of x (the record's write index)
    s_unw: jax.Array  # unwrapped arc length of x (m)
    e_y: jax.Array  # lateral offset of x (m)


class ControllerState(NamedTuple):
    plan_X: jax.Array  # (N+1, nx) plan applied at the last MPC step
    plan_U: jax.Array  # (N, nu)
    need_plan: jax.Array  # bool: the next MPC step starts from a fresh follower plan
    delta_prev: jax.Array  # last applied steering (rad)
    a_prev: jax.Array  # last applied acceleration (m/s^2), where its rate cost starts
    eta: jax.Array  # envelope level
    fails_in_row: jax.Array  # consecutive failed QPs
    fallback_left: jax.Array  # follower steps left after repeated failures


class LapBook(NamedTuple):
    lap: jax.Array  # zero-based lap being driven
    lap_fail: jax.Array  # failed QPs on this lap
    lap_margin: jax.Array  # running min of the track margin on this lap (m)
    lap_rho: jax.Array  # running max axle utilisation on this lap
    lap_finite: jax.Array  # bool
    rejected_in_row: jax.Array  # consecutive rejected learning laps
    t_cross_prev: jax.Array  # time of the last finish-line crossing (s)
    acc: jax.Array  # (n_ss_laps,) stored laps of the safe set, newest first (-1 none)
    done: jax.Array  # bool: the instance idles from here on
    failed: jax.Array  # Failure code
    lap_start: jax.Array  # (n_laps + 1,) first sample of each lap
    lap_end: jax.Array  # (n_laps,) one past its last sample
    lap_time: jax.Array  # (n_laps,) s
    accepted: jax.Array  # (n_laps,) bool
    reject: jax.Array  # (n_laps,) rejection bits
    eta_lap: jax.Array  # (n_laps,) envelope level used on the lap (NaN on follower laps)
    # The stop rules' part (jaxdrift.sim.stop); defaults let hand-made books omit it.
    drift_run: jax.Array = 0  # consecutive drift-set samples up to now on this lap
    lap_drift: jax.Array = False  # bool: this lap has held the drift set for T_d
    stop: jax.Array = 0  # StopReason of a finished instance


class Record(NamedTuple):
    X: jax.Array  # (K, nx)
    U: jax.Array  # (K, nu) input applied from each sample (0 where idle)
    S: jax.Array  # (K,) unwrapped arc length, +inf where not yet written
    EY: jax.Array  # (K,)
    status: jax.Array  # (K,) QPStatus, -1 where no QP was solved
    mode: jax.Array  # (K,) rules.MODE_*
    mu: jax.Array  # (K,) road friction in force over the sample's control period
    # Kept only when asked (init_state's record_plans; None otherwise, so the default loop
    # carries and compiles nothing more): the plan the MPC made at each sample, NaN where it
    # did not drive, and the lap arc length its local safe set was read at.
    plan: jax.Array | None = None  # (K, N+1, nx)
    plan_U: jax.Array | None = None  # (K, N, nu)
    sigma_N: jax.Array | None = None  # (K,)


class LoopState(NamedTuple):
    plant: PlantState
    ctrl: ControllerState
    book: LapBook
    rec: Record


# A lap that takes longer than this many steps times out (150 s at the default Ts), or
# longer on a long track (lap_step_limit).
LAP_STEPS_MIN = 3000


def lap_step_limit(track: Track, cp: ControllerParams) -> jax.Array:
    """Control steps an instance's lap may take before it times out: :data:`LAP_STEPS_MIN`,
    or on a long track twice what its path follower needs at its ``v_follow``, so the
    initial laps finish on a real circuit too. Each instance's own (batched leaves give one
    per instance), so a lap's timeout never depends on the batch it runs in; the driver
    sizes the record for the largest."""
    steps = jnp.ceil(2.0 * track.length / (cp.v_follow * cp.Ts))
    return jnp.maximum(float(LAP_STEPS_MIN), steps)


def record_length(cp: ControllerParams, n_laps: int, max_lap_steps: int) -> int:
    """Samples the record holds: every lap at its step limit plus the safe-set overhang."""
    return n_laps * max_lap_steps + cp.N + cp.n_ss + 10


def init_state(
    track: Track,
    cp: ControllerParams,
    n_laps: int,
    K: int,
    model: VehicleModel = DEFAULT_MODEL,
    record_plans: bool = False,
) -> LoopState:
    """Start at s = 0 on the centreline, heading along it, at the follower speed; the plan
    and the record are laid out as ``model`` (the plant's, which the controller shares).
    ``record_plans``: the record also keeps each step's plan and safe-set query
    (:class:`Record`'s ``plan``, ``plan_U`` and ``sigma_N``)."""
    x = model.initial_state(cp.v_follow)
    N, nx, nu = cp.N, model.nx, model.nu
    z = lambda *shape: jnp.zeros(shape, _F)  # noqa: E731
    plant = PlantState(x=x, k=jnp.array(0, _I), s_unw=z(), e_y=track.project(0.0, 0.0)[1])
    ctrl = ControllerState(
        plan_X=z(N + 1, nx),
        plan_U=z(N, nu),
        need_plan=jnp.array(True),
        delta_prev=z(),
        a_prev=z(),
        eta=jnp.asarray(cp.eta0, _F),
        fails_in_row=jnp.array(0, _I),
        fallback_left=jnp.array(0, _I),
    )
    book = LapBook(
        lap=jnp.array(0, _I),
        lap_fail=jnp.array(0, _I),
        lap_margin=jnp.array(jnp.inf, _F),
        lap_rho=z(),
        lap_finite=jnp.array(True),
        rejected_in_row=jnp.array(0, _I),
        t_cross_prev=z(),
        acc=jnp.full(cp.n_ss_laps, -1, _I),
        done=jnp.array(False),
        failed=jnp.array(Failure.OK, _I),
        lap_start=jnp.zeros(n_laps + 1, _I),
        lap_end=jnp.zeros(n_laps, _I),
        lap_time=z(n_laps),
        accepted=jnp.zeros(n_laps, bool),
        reject=jnp.zeros(n_laps, _I),
        eta_lap=jnp.full(n_laps, jnp.nan),
        drift_run=jnp.array(0, _I),
        lap_drift=jnp.array(False),
        stop=jnp.array(0, _I),
    )
    rec = Record(
        X=z(K, nx),
        U=z(K, nu),
        S=jnp.full(K, jnp.inf),
        EY=z(K),
        status=jnp.full(K, -1, _I),
        mode=jnp.zeros(K, _I),
        mu=jnp.full(K, jnp.nan),
    )
    if record_plans:
        rec = rec._replace(
            plan=jnp.full((K, N + 1, nx), jnp.nan),
            plan_U=jnp.full((K, N, nu), jnp.nan),
            sigma_N=jnp.full(K, jnp.nan),
        )
    return LoopState(plant, ctrl, book, rec)


def mpc_active(st: LoopState):
    """The MPC drives this step: a learning lap, no fallback in progress, not done."""
    return (st.book.lap >= 2) & (st.ctrl.fallback_left == 0) & ~st.book.done


def road(plant: VehicleParams, track: Track, s):
    """The plant with the friction in force at arc length ``s`` (unchanged without a map)."""
    if not track.has_friction_map:
        return plant
    return eqx.tree_at(lambda p: p.mu, plant, track.friction(s, plant.mu))


# ------------------------------------------------------------------ safe set from the record
def record_window(st: LoopState, lap_idx, sigma_query, psi_query, n_ss: int, L, i_psi: int):
    """Window of ``n_ss`` samples of a stored lap, read straight from the record (``i_psi``:
    the heading's position in the state)."""
    overhang = st.ctrl.plan_U.shape[0] + n_ss  # N + n_ss samples past the lap's end
    a_s = st.book.lap_start[lap_idx]
    a_e = st.book.lap_end[lap_idx]
    lim = jnp.minimum(a_e + overhang, st.plant.k)
    S = st.rec.S
    q = sigma_query + lap_idx.astype(_F) * L
    K = S.shape[0]
    i = jnp.clip(jnp.searchsorted(S, q).astype(_I), 1, K - 1)
    lower = jnp.abs(S[i - 1] - q) <= jnp.abs(S[i] - q)
    i = jnp.clip(jnp.where(lower, i - 1, i), a_s, lim - 1)
    start = jnp.clip(i - (n_ss - 1) // 2, a_s, jnp.maximum(lim - n_ss, a_s))
    Xs = lax.dynamic_slice_in_dim(st.rec.X, start, n_ss, axis=0)
    Xs = Xs.at[:, i_psi].set(align_heading(Xs[:, i_psi], psi_query))
    Q = (a_e - 1 - (start + jnp.arange(n_ss, dtype=_I))).astype(_F)
    return Xs, Q - jnp.min(Q)


def stored_laps(book: LapBook):
    """The laps the safe set reads, newest first; slots not yet filled repeat the newest
    (a repeated point changes neither the convex hull nor the cheapest cost-to-go)."""
    return jnp.where(book.acc >= 0, book.acc, book.acc[0])


# ------------------------------------------------------------------------------- the phases
def prepare(
    st: LoopState,
    method,
    model: VehicleParams,
    cp: ControllerParams,
    track: Track,
    condensed: bool = False,
    model_friction: str = "scalar",
    hessian: str = "dense",
    rate_cost: bool = True,
):
    """QP data of this step from the controller's view: the full QP
    (:class:`~jaxdrift.control.lmpc.QPArrays`) or, with ``condensed``, the condensed one
    (``hessian="diagonal"``: its ``H`` as the diagonal; ``rate_cost`` False: no input-rate
    cost, whatever ``cp`` says; see ``build_condensed_qp``).
    Returns ``(qp, X_warm, U_warm)``."""
    L = track.length
    x, s_unw = st.plant.x, st.plant.s_unw
    s_t = jnp.mod(s_unw, L)
    X_w, U_w = kernels.warm_start(
        st.ctrl.plan_X, st.ctrl.plan_U, st.ctrl.need_plan, x, model, cp, track, s_t, model_friction
    )
    laps = stored_laps(st.book)
    i_psi = model.model.index("psi")

    def select(sig, psi):
        parts = [
            record_window(st, laps[j], sig, psi, cp.n_ss, L, i_psi) for j in range(laps.shape[0])
        ]
        return jnp.concatenate([p[0] for p in parts]), jnp.concatenate([p[1] for p in parts])

    s_lap = s_unw - st.book.lap.astype(_F) * L
    build = (
        partial(build_condensed_qp, hessian=hessian, rate_cost=rate_cost) if condensed else build_qp
    )
    qp, X_w, U_w, _ = kernels.qp_from_warm(
        x,
        st.ctrl.delta_prev,
        X_w,
        U_w,
        s_t,
        s_lap,
        st.ctrl.eta,
        method,
        select,
        model,
        cp,
        track,
        build,
        model_friction,
        a_prev=st.ctrl.a_prev,
    )
    return qp, X_w, U_w


def refresh_plan(
    st: LoopState,
    model: VehicleParams,
    cp: ControllerParams,
    track: Track,
    model_friction: str = "scalar",
) -> LoopState:
    """A follower rollout from the current state where the MPC needs a fresh plan, predicted
    with the friction the model believes (``model_friction``, as in :func:`prepare`)."""
    X, U = kernels.follower_rollout(
        st.plant.x,
        jnp.mod(st.plant.s_unw, track.length),
        st.ctrl.delta_prev,
        cp.v_follow,
        model,
        cp,
        track,
        model_friction,
    )
    use = st.ctrl.need_plan & mpc_active(st)
    ctrl = st.ctrl._replace(
        plan_X=jnp.where(use, X, st.ctrl.plan_X), plan_U=jnp.where(use, U, st.ctrl.plan_U)
    )
    return st._replace(ctrl=ctrl)


def _control(st: LoopState, z, status, X_w, U_w, model, cp, track):
    """This step's input and the controller's next state (plan, failure fallback)."""
    c, N = st.ctrl, cp.N
    learning = st.book.lap >= 2
    active = mpc_active(st)
    ok = status == 0
    Xp, Up, *_ = unpack(jnp.where(ok, z, 0.0), cp, model.model)
    plan_X = jnp.where(active, jnp.where(ok, Xp, X_w), c.plan_X)
    plan_U = jnp.where(active, jnp.where(ok, Up, U_w), c.plan_U)
    # QP failure: apply the shifted plan; after N/2 in a row the follower drives N steps.
    fails = jnp.where(active, jnp.where(ok, 0, c.fails_in_row + 1), c.fails_in_row)
    trigger = active & (fails >= N // 2)
    in_fb = learning & (c.fallback_left > 0) & ~st.book.done
    fallback_left = jnp.where(trigger, N, c.fallback_left - in_fb.astype(_I))
    fails = jnp.where(trigger, 0, fails)
    need_plan = jnp.where(active, False, c.need_plan) | (in_fb & (fallback_left == 0))
    s_t = jnp.mod(st.plant.s_unw, track.length)
    u_follow = follower_input(st.plant.x, s_t, c.delta_prev, cp.v_follow, model, cp, track)
    u = jnp.where(active, plan_U[0], u_follow)
    i_a, i_delta = model.model.input_index("a_cmd"), model.model.input_index("delta")
    mode = jnp.where(
        active, rules.MODE_MPC, jnp.where(learning, rules.MODE_FALLBACK, rules.MODE_FOLLOWER)
    )
    ctrl = c._replace(
        plan_X=plan_X,
        plan_U=plan_U,
        need_plan=need_plan,
        delta_prev=u[i_delta],
        a_prev=u[i_a],
        fails_in_row=fails,
        fallback_left=fallback_left,
    )
    failed_qp = active & ~ok
    return u, mode, ctrl, failed_qp


def _close_lap(
    st: LoopState,
    k1,
    s_new,
    aborted,
    t_cross,
    method,
    n_laps: int,
    cp: ControllerParams,
    rule: StopRule,
) -> tuple[LapBook, ControllerState]:
    """Lap rules at a finish-line crossing (or an abort): acceptance, eta, safe-set laps,
    failure codes, stop rules. Returns the book and controller state after the lap."""
    b, lap = st.book, st.book.lap
    learning = lap >= 2
    n_steps = (k1 - b.lap_start[lap]).astype(_F)
    reject = rules.reject_bits(
        b.lap_finite, b.lap_margin, b.lap_fail.astype(_F) / n_steps, b.lap_rho, aborted, cp
    )
    acc_ok = reject == 0
    eta = jnp.where(learning, rules.next_eta(st.ctrl.eta, acc_ok, method, cp), st.ctrl.eta)
    acc = jnp.where(acc_ok, jnp.concatenate([lap[None], b.acc[:-1]]), b.acc)
    rej_row = jnp.where(learning, jnp.where(acc_ok, 0, b.rejected_in_row + 1), 0).astype(_I)
    failed = b.failed
    need = min(2, cp.n_ss_laps) - 1  # the initial laps must fill this many slots
    failed = jnp.where(
        (lap + 1 == 2) & (acc[need] < 0) & (failed == Failure.OK), Failure.INITIAL, failed
    )
    failed = jnp.where(
        (rej_row >= cp.max_rejections) & (failed == Failure.OK), Failure.REJECTED, failed
    )
    lap_time = b.lap_time.at[lap].set(t_cross - b.t_cross_prev)
    accepted = b.accepted.at[lap].set(acc_ok)
    # Stop rules (off: both False, and the lap rules are the budget's, bit for bit).
    drifted = rule.first_drift & b.lap_drift & acc_ok
    calm = rule.settled & stop_rules.settled(lap_time, accepted, lap, rule)
    stop = jnp.where(
        failed != Failure.OK,
        StopReason.FAILED,
        jnp.where(
            drifted, StopReason.FIRST_DRIFT, jnp.where(calm, StopReason.SETTLED, StopReason.BUDGET)
        ),
    )
    book = b._replace(
        lap=lap + 1,
        acc=acc,
        rejected_in_row=rej_row,
        failed=failed,
        lap_start=b.lap_start.at[lap + 1].set(k1),
        lap_end=b.lap_end.at[lap].set(k1),
        lap_time=lap_time,
        accepted=accepted,
        reject=b.reject.at[lap].set(reject),
        eta_lap=b.eta_lap.at[lap].set(jnp.where(learning, st.ctrl.eta, jnp.nan)),
        t_cross_prev=t_cross,
        lap_fail=jnp.array(0, _I),
        lap_margin=jnp.array(jnp.inf, _F),
        lap_rho=jnp.array(0.0, _F),
        lap_finite=jnp.array(True),
        drift_run=jnp.array(0, _I),
        lap_drift=jnp.array(False),
        stop=stop.astype(_I),
        done=(lap + 1 >= n_laps) | (stop != StopReason.BUDGET),
    )
    # The first learning lap starts the MPC from a fresh follower plan.
    ctrl = st.ctrl._replace(eta=eta, need_plan=st.ctrl.need_plan | (lap + 1 == 2))
    return book, ctrl


def sample(st: LoopState) -> LoopState:
    """Write this step's sample of the state into the record: ``X``, ``S`` and ``EY`` at
    ``k``, the plant as the step finds it. The first half of a closed-loop step (then
    :func:`prepare`, the solve and :func:`take_step`); nothing that a step reads from the
    record lies at ``k`` (the safe set's windows end at or before it), so writing the
    sample first or last gives the same bits. Both loops write it first: in the fused loop
    that makes it the step's only write before :func:`prepare` reads the record, so XLA
    updates the carried record in place instead of copying it at every step. A held or
    finished lane writes the same values again (its plant has not moved)."""
    p, k, r = st.plant, st.plant.k, st.rec
    return st._replace(
        rec=r._replace(X=r.X.at[k].set(p.x), S=r.S.at[k].set(p.s_unw), EY=r.EY.at[k].set(p.e_y))
    )


def advance(st: LoopState, *args, **kwargs) -> LoopState:
    """One closed-loop step after the solve: :func:`sample`, then :func:`take_step` (whose
    arguments these are)."""
    return take_step(sample(st), *args, **kwargs)


def take_step(
    st: LoopState,
    z,
    status,
    X_w,
    U_w,
    method,
    n_laps: int,
    max_lap_steps: int,
    plant: VehicleParams,
    model: VehicleParams,
    cp: ControllerParams,
    track: Track,
    rule: StopRule | None = None,
    hold=None,
) -> LoopState:
    """Apply this step's input to the plant and do the lap bookkeeping; the state's own
    sample at ``k`` is :func:`sample`'s, already in the record.

    Args:
      z, status: the QP solution of this step (ignored unless the MPC was active).
      X_w, U_w: the warm start from :func:`prepare` (applied when the QP failed).
      rule: the stop rule (:mod:`jaxdrift.sim.stop`); None = the lap budget alone.
      hold: True where the step is not taken now (the fused step's lanes whose QP waits
        for the host's fallback solve): state and record stay exactly as they are, and the
        step is taken later from the same state. None = no lane is held.
    """
    rule = StopRule() if rule is None else rule
    L, Ts = track.length, cp.Ts
    p, k = st.plant, st.plant.k
    u, mode, ctrl, failed_qp = _control(st, z, status, X_w, U_w, model, cp, track)
    s_t = jnp.mod(p.s_unw, L)
    world = road(plant, track, s_t)
    F = world.model.diagnostics(p.x, u, world)
    # The detector's persistence count, from the values the offline detector reads.
    run = jnp.where(stop_rules.member(p.x, F["rho_r"], rule, world.model), st.book.drift_run + 1, 0)
    book = st.book._replace(
        drift_run=run.astype(_I),
        lap_drift=st.book.lap_drift | (run >= rule.n_persist),
        lap_fail=st.book.lap_fail + failed_qp.astype(_I),
        lap_margin=jnp.minimum(st.book.lap_margin, track.side_margin(s_t, p.e_y)),
        lap_rho=jnp.maximum(st.book.lap_rho, jnp.maximum(F["rho_f"], F["rho_r"])),
        lap_finite=st.book.lap_finite & jnp.all(jnp.isfinite(p.x)),
    )
    x_next, ds, e_y = kernels.step_and_project(p.x, u, s_t, world, cp, track)
    s_new = p.s_unw + ds
    k1 = k + 1
    stepped = st._replace(
        plant=PlantState(x=x_next, k=k1, s_unw=s_new, e_y=e_y), ctrl=ctrl, book=book
    )

    nonfinite = ~jnp.all(jnp.isfinite(x_next))
    # max_lap_steps sizes the record; an instance's own limit may be lower (lap_step_limit)
    limit = jnp.minimum(float(max_lap_steps), lap_step_limit(track, cp)).astype(k1.dtype)
    timeout = (k1 - book.lap_start[book.lap]) > limit
    lap_f = (book.lap + 1).astype(_F)
    end = (s_new >= lap_f * L) | nonfinite | timeout
    frac = jnp.clip((lap_f * L - p.s_unw) / jnp.maximum(s_new - p.s_unw, 1e-12), 0.0, 1.0)
    t_cross = (k.astype(_F) + frac) * Ts
    closed_book, closed_ctrl = _close_lap(
        stepped, k1, s_new, nonfinite | timeout, t_cross, method, n_laps, cp, rule
    )
    aborted = jnp.where(nonfinite, Failure.NONFINITE, Failure.TIMEOUT).astype(_I)
    closed_book = closed_book._replace(
        failed=jnp.where(nonfinite | timeout, aborted, closed_book.failed),
        done=closed_book.done | nonfinite | timeout,
        stop=jnp.where(nonfinite | timeout, StopReason.FAILED, closed_book.stop).astype(_I),
    )

    # The record is written once per step at index k, outside the selects below, so a
    # donated state updates it in place. A finished instance keeps rewriting its last sample.
    idle = st.book.done
    active = mpc_active(st)
    r = st.rec
    # a held lane writes back what its record holds at k (read, not copied: one sample)
    kept = (lambda a, v: v) if hold is None else (lambda a, v: jnp.where(hold, a[k], v))
    rec = r._replace(
        U=r.U.at[k].set(kept(r.U, jnp.where(idle, 0.0, u))),
        status=r.status.at[k].set(kept(r.status, jnp.where(active & ~idle, status, -1).astype(_I))),
        mode=r.mode.at[k].set(kept(r.mode, jnp.where(idle, 0, mode).astype(_I))),
        mu=r.mu.at[k].set(kept(r.mu, world.mu)),
    )
    if r.plan is not None:  # static: the record's layout, not a traced value
        drove = active & ~idle
        sigma_N = kernels.terminal_query(
            X_w, s_t, p.s_unw - st.book.lap.astype(_F) * L, cp, track, model.model
        )
        rec = rec._replace(
            plan=r.plan.at[k].set(kept(r.plan, jnp.where(drove, ctrl.plan_X, jnp.nan))),
            plan_U=r.plan_U.at[k].set(kept(r.plan_U, jnp.where(drove, ctrl.plan_U, jnp.nan))),
            sigma_N=r.sigma_N.at[k].set(kept(r.sigma_N, jnp.where(drove, sigma_N, jnp.nan))),
        )
    pick = lambda c, a, b: jax.tree_util.tree_map(lambda q, w: jnp.where(c, q, w), a, b)  # noqa: E731
    new = stepped._replace(rec=None)
    new = pick(end, new._replace(book=closed_book, ctrl=closed_ctrl), new)
    new = pick(idle if hold is None else idle | hold, st._replace(rec=None), new)
    return new._replace(rec=rec)


__all__ = [
    "ControllerState", "LapBook", "LoopState", "Method", "PlantState", "Record", "advance",
    "init_state", "mpc_active", "prepare", "record_length", "refresh_plan", "road", "sample",
    "take_step",
]  # fmt: skip
