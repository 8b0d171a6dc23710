"""The driver: B instances of the closed loop (:mod:`jaxdrift.sim.loop`) advance together.

Every run goes through here, a batch of one included (``jaxdrift run``). The JAX side
(warm starts, linearisation, safe-set selection, QP assembly, plant steps, lap rules) is
one jitted, vmapped call per phase; the QPs of the active instances are solved by the
backend, in the form it declares (:func:`jaxdrift.qp.backends.registry.declared`).
A backend that runs on ``"jit"`` (``structured_jit``) is fused into the step instead:
refresh, prepare, solve and advance are one jitted step, a ``lax.while_loop`` runs up to
:data:`CHUNK_STEPS` of them per call, and the host only looks in between calls (lane
refills, progress, Ctrl-C, ``max_steps``); the run is the host loop's with the same
solver, bit for bit (tests/test_structured_qp.py).
Swept values are batched leaves of the ``plant``, ``model`` and ``controller`` pytrees, so
changing them never recompiles; the controller's static fields (``N``, ``n_ss``, ...) fix
shapes and compile once per value.

Every jitted phase runs on exactly :data:`~jaxdrift.qp.lanes.LANE_WIDTH` lanes. XLA on CPU
may round an instance's arithmetic otherwise as a batch of one than as a row of a batch,
and otherwise again at another batch width (its reductions, small products and ``atan``
are emitted per shape; measured by studies/benchmarks/layout_bits.py). So the lanes are
split into groups of ``LANE_WIDTH`` (the last one padded with idle lanes), and each group
is one call of the same compiled phase: an instance's bits are then the same whatever the
batch width, its lane, its chunk, a refill or a resume (tests/test_layout_independence.py).
"""

from __future__ import annotations

import copy
import signal
import threading
import time
from dataclasses import replace
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxdrift.control.layout import layout, stage_structure
from jaxdrift.params import ControllerParams, VehicleParams, batch_size, broadcast
from jaxdrift.qp import QPData, get_backend
from jaxdrift.qp.backends.registry import capabilities, declaration
from jaxdrift.qp.condense import expand_rollout
from jaxdrift.qp.lanes import COMPILER_OPTIONS, LANE_WIDTH
from jaxdrift.sim import loop, step
from jaxdrift.sim.rules import method_code
from jaxdrift.sim.step import Flags, Memory, Outcome
from jaxdrift.sim.stop import StopRule
from jaxdrift.sim.timings import Timings
from jaxdrift.track.geometry import Track

MODEL_FRICTION = ("scalar", "map")


class BatchRun(NamedTuple):
    """What a batch produced, as numpy arrays with a leading instance axis ``B``.

    ``book`` and ``rec`` are the final :class:`~jaxdrift.sim.loop.LapBook` and
    :class:`~jaxdrift.sim.loop.Record` (the record trimmed to the longest run);
    ``n_samples (B,)`` counts each instance's recorded samples; ``method (B,)`` codes.
    """

    book: loop.LapBook
    rec: loop.Record
    n_samples: np.ndarray
    method: np.ndarray
    timings: Timings


_CACHE: dict = {}


def _lean(qp):
    """What a batch solver is sent: the condensed QP with ``H`` as its diagonal and
    without ``Gx``/``gx``, which stay here to expand the solution (:func:`_expand`)."""
    return qp._replace(Gx=None, gx=None), (qp.Gx, qp.gx)


def _flag_cols(st: loop.LoopState):
    b = st.book
    cols = (b.done, st.ctrl.need_plan, loop.mpc_active(st), b.lap)
    return jnp.stack([c.astype(jnp.int32) for c in cols], axis=1)


# What the host loop reads each step, in one call and one transfer: ``(lanes, 4)`` int32
# columns done, need_plan, MPC active, lap (eager ops cost ~0.1 ms a step). Integer and
# boolean work only, so one call over every group (a list of states) is exact.
_flags = jax.jit(_flag_cols)
_flags_all = jax.jit(lambda groups: jnp.concatenate([_flag_cols(g) for g in groups]))


# Full decision vectors of a batch from the condensed ``y``, on the JAX side.
_expand = jax.jit(jax.vmap(expand_rollout), compiler_options=COMPILER_OPTIONS)


def has_rate_cost(cp) -> bool:
    """Whether any instance of ``cp`` (concrete leaves) weighs the change of its inputs."""
    return bool(np.any(np.asarray(cp.R_da) != 0.0) or np.any(np.asarray(cp.R_ddelta) != 0.0))


class HostPhaseFns(NamedTuple):
    """The host loop's jitted, vmapped phases of one group of lanes (:func:`_compiled`)."""

    prepare: object  # (st, codes, model, cp, track) -> (qp, Xw, Uw)
    refresh: object  # (st, model, cp, track) -> st
    # loop.advance: the step's sample, then take_step, in one call (_HostPhases.sample)
    advance: object  # (st, z, status, Xw, Uw, codes, plant, model, cp, track, rule) -> st


def _compiled(
    n_laps: int,
    max_lap_steps: int,
    condensed: bool,
    model_friction: str,
    lean: bool = False,
    rate_cost: bool = True,
):
    """Jitted, vmapped phases; every pytree argument is batched on all its leaves.
    ``lean``: prepare returns ``(_lean(qp), Xw, Uw)`` for a batch-solving backend.
    ``rate_cost`` False (no instance has one): the condensed QP has no ``rate`` field, so
    the solvers compile the graphs they had before the cost existed."""
    key = (n_laps, max_lap_steps, condensed, model_friction, lean, rate_cost)
    if key not in _CACHE:
        hessian = "diagonal" if lean else "dense"
        one = partial(
            loop.prepare,
            condensed=condensed,
            model_friction=model_friction,
            hessian=hessian,
            rate_cost=rate_cost,
        )

        def prep(*args):
            qp, Xw, Uw = one(*args)
            return (_lean(qp) if lean else qp), Xw, Uw

        def adv(st, z, status, Xw, Uw, method, plant, model, cp, track, rule):
            return loop.advance(
                st, z, status, Xw, Uw, method, n_laps, max_lap_steps, plant, model, cp, track, rule
            )

        refresh = partial(loop.refresh_plan, model_friction=model_friction)
        _CACHE[key] = HostPhaseFns(
            jax.jit(jax.vmap(prep, in_axes=(0, 0, 0, 0, None)), compiler_options=COMPILER_OPTIONS),
            jax.jit(
                jax.vmap(refresh, in_axes=(0, 0, 0, None)),
                donate_argnums=0,
                compiler_options=COMPILER_OPTIONS,
            ),
            # The state is donated so the record is updated in place, not copied.
            jax.jit(
                jax.vmap(adv, in_axes=(0,) * 9 + (None, 0)),
                donate_argnums=0,
                compiler_options=COMPILER_OPTIONS,
            ),
        )
    return _CACHE[key]


# Steps a fused chunk runs at most before the host looks in (Ctrl-C, progress, max_steps);
# a chunk also ends early where the host has work: a lane to refill, every lane done.
CHUNK_STEPS = 64


class _Fused(NamedTuple):
    """What the fused step carries besides the loop state (leading axis: lanes): the
    solver's warm starts, the host loop's per-lane memory (solved at the previous step,
    its lap then, done at the previous step) and counters (loop steps, busy lane-steps,
    QPs solved, the backend's counts in the order of its ``count_names``)."""

    warm: object  # the fused backend's warm-start state (its jit_warm_starts)
    solved_before: jax.Array
    lap_before: jax.Array
    was_done: jax.Array
    loop_steps: jax.Array
    busy: jax.Array
    steps: jax.Array
    counts: jax.Array
    pending: _Pending


class _Pending(NamedTuple):
    """The last fused step's QPs and what its held lanes need to finish the step after the
    host's fallback solve (:func:`_fused_finish`): the lean batch, the rollout that expands
    its solution, the warm-start plan, the lanes' ``fresh`` and the held lanes ``back``.
    Written at every step (the step makes them anyway), read only where ``back``."""

    qp: object
    Gx: jax.Array
    gx: jax.Array
    Xw: jax.Array
    Uw: jax.Array
    fresh: jax.Array
    back: jax.Array


def _held_advance(n_laps: int, max_lap_steps: int, step=loop.advance):
    """One lane's :func:`~jaxdrift.sim.loop.advance` (or ``step``: the fused chunk takes
    :func:`~jaxdrift.sim.loop.take_step`, its sample written before the solve) with its
    ``hold`` mask, as the fused chunk and its finishing step both vmap it."""

    def adv_one(st, z, status, Xw, Uw, method, plant, model, cp, track, rule, hold):
        return step(
            st,
            z,
            status,
            Xw,
            Uw,
            method,
            n_laps,
            max_lap_steps,
            plant,
            model,
            cp,
            track,
            rule,
            hold,
        )

    return adv_one


class _FusedPhases:
    """:class:`~jaxdrift.sim.step.Phases` traced into the fused chunk, for one group of
    lanes with the carry ``a`` (:class:`_Fused`): a branch is a ``lax.cond`` on whether
    any lane needs it, the solve is the backend's traceable ``jit_solve``, and a lane it
    sends to the host's fallback is held (``_Pending.back``) by :meth:`take_step`."""

    def __init__(self, a, solver, structure, prep_all, refresh_one, adv_one, n_z, args):
        self.a, self.solver, self.structure = a, solver, structure
        self.prep_all, self.refresh_one, self.adv_one = prep_all, refresh_one, adv_one
        self.n_z = n_z
        self.codes, self.plant, self.model, self.cp, self.track, self.rule = args

    any = staticmethod(jnp.any)

    @staticmethod
    def when(pred, yes, no, *args):
        return lax.cond(pred, yes, no, *args)

    def refresh(self, st, mask):
        # the record stays out of the branch's operands, which it would have copied
        ctrl = lax.cond(
            jnp.any(mask),
            lambda s: (
                jax.vmap(self.refresh_one, in_axes=(0, 0, 0, None))(
                    s, self.model, self.cp, self.track
                ).ctrl
            ),
            lambda s: s.ctrl,
            st._replace(rec=None),
        )
        return st._replace(ctrl=ctrl)

    def sample(self, st):
        return jax.vmap(loop.sample)(st)

    def solve(self, st, active, fresh):
        qp, Xw, Uw = self.prep_all(st, self.codes, self.model, self.cp, self.track)
        lean, (Gx, gx) = _lean(qp)
        y, status, warm, counts, back = self.solver.jit_solve(
            lean, active, fresh, self.a.warm, self.structure
        )
        # the QPs are kept only at a step that needs the host (copying them into the carry
        # at every step cost about a tenth of the step)
        pend = lax.cond(
            jnp.any(back),
            lambda p: _Pending(lean, Gx, gx, Xw, Uw, fresh, back),
            lambda p: p,
            self.a.pending,
        )
        z = jax.vmap(expand_rollout)(Gx, gx, y)
        return Outcome(status, (z, Xw, Uw, warm, counts, pend))

    def idle(self, st, active, fresh):  # follower laps: no QP, as on the host
        S, m = active.shape[0], self.plant.model
        return Outcome(
            jnp.full(S, -1, jnp.int32),
            (
                jnp.zeros((S, self.n_z)),
                jnp.zeros((S, self.cp.N + 1, m.nx)),
                jnp.zeros((S, self.cp.N, m.nu)),
                self.a.warm,
                jnp.zeros(len(self.solver.count_names), jnp.int32),
                self.a.pending,
            ),
        )

    def take_step(self, st, out):
        # the lanes in pend.back wait for the host (_fused_finish) and stay as they are;
        # pend.back is all False unless this step set it (finish clears it)
        z, Xw, Uw, _, _, pend = out.rest
        return jax.vmap(self.adv_one, in_axes=(0,) * 9 + (None, 0, 0))(
            st, z, out.status, Xw, Uw, self.codes, self.plant, self.model, self.cp, self.track,
            self.rule, pend.back,
        )  # fmt: skip


def _fused_compiled(
    n_laps: int, max_lap_steps: int, model_friction: str, solver, rate_cost: bool = True
):
    """One jitted call that runs up to ``n`` closed-loop steps of every lane, each step
    :func:`jaxdrift.sim.step.step` (as the host loop's, with the backend's traceable
    ``jit_solve``: :class:`_FusedPhases`) in a ``lax.while_loop``; it stops early where the
    host loop would act: every lane done with no instance left to start, or (``refill``) a
    ``live`` lane (one that holds an instance) done since the previous step. The state and
    the carry are donated (the record is updated in place). Compiled once per shape and backend
    settings; the driver calls it on one group of :data:`LANE_WIDTH` lanes at a time."""
    key = ("fused", n_laps, max_lap_steps, model_friction, repr(solver), rate_cost)
    if key in _CACHE:
        return _CACHE[key]
    prep_one = partial(
        loop.prepare,
        condensed=True,
        model_friction=model_friction,
        hessian="diagonal",
        rate_cost=rate_cost,
    )
    # jitted on its own so that its trace is made once: the driver asks it for the shapes
    # of the carried QPs (_pending_zeros) before the chunk is traced (0.8 s a trace)
    prep_all = jax.jit(jax.vmap(prep_one, in_axes=(0, 0, 0, 0, None)))
    refresh_one = partial(loop.refresh_plan, model_friction=model_friction)

    adv_one = _held_advance(n_laps, max_lap_steps, loop.take_step)

    def chunk(state, aux, n, refill, live, codes, plant, model, cp, track, rule):
        lay = layout(cp, plant.model)
        structure = stage_structure(lay.N, lay.M, lay.model)
        n_z = lay.n

        def cond(carry):
            st, a, i = carry
            done = st.book.done
            # live: the lanes that hold an instance (the others pad the group, idle)
            stop = (jnp.all(done) & ~refill) | (refill & jnp.any(done & a.was_done & live))
            # a lane held for the host's fallback solve ends the chunk
            return (i < n) & ~stop & ~jnp.any(a.pending.back)

        def body(carry):
            st, a, i = carry
            flags = step.flags_of(st)
            ph = _FusedPhases(
                a, solver, structure, prep_all, refresh_one, adv_one, n_z,
                (codes, plant, model, cp, track, rule),
            )  # fmt: skip
            st, mem, out = step.step(st, Memory(a.solved_before, a.lap_before), flags, ph)
            _, _, _, warm, counts, pend = out.rest
            a = _Fused(
                warm,
                mem.solved_before,
                mem.lap_before,
                flags.done,
                a.loop_steps + 1,
                a.busy + jnp.sum(~flags.done, dtype=jnp.int32),
                a.steps + jnp.sum(flags.active, dtype=jnp.int32),
                a.counts + counts,
                pend,
            )
            return st, a, i + 1

        state, aux, _ = lax.while_loop(cond, body, (state, aux, jnp.int32(0)))
        return state, aux

    _CACHE[key] = (jax.jit(chunk, donate_argnums=(0, 1), compiler_options=COMPILER_OPTIONS),
                   prep_all)  # fmt: skip
    return _CACHE[key]


def _fused_finish(n_laps: int, max_lap_steps: int):
    """A step of the lanes ``take`` outside the chunk, with the solution ``y``/``status``
    and warm-start plan ``Xw``/``Uw`` given (expanded with the carried rollout), every
    other lane held; the warm starts become ``warm`` and ``solved_before`` is stored for
    those lanes, and nothing is pending after. It finishes a chunk's step whose lanes
    ``aux.pending.back`` waited for the host's fallback (their record sample at ``k`` was
    written by the chunk; :func:`~jaxdrift.sim.loop.sample` writes the same values again),
    and takes the run's last, idle step. Donates the state (the record is updated in
    place); not the carry, of which parts come in as arguments."""
    key = ("fused_finish", n_laps, max_lap_steps)
    if key in _CACHE:
        return _CACHE[key]

    adv_one = _held_advance(n_laps, max_lap_steps)

    def finish(state, aux, y, status, warm, Xw, Uw, take, codes, plant, model, cp, track, rule):
        p = aux.pending
        z = jax.vmap(expand_rollout)(p.Gx, p.gx, y)
        state = jax.vmap(adv_one, in_axes=(0,) * 9 + (None, 0, 0))(
            state, z, status, Xw, Uw, codes, plant, model, cp, track, rule, ~take
        )
        return state, aux._replace(
            warm=warm,
            solved_before=jnp.where(take, status == 0, aux.solved_before),
            pending=p._replace(back=jnp.zeros_like(p.back)),
        )

    _CACHE[key] = jax.jit(finish, donate_argnums=0, compiler_options=COMPILER_OPTIONS)
    return _CACHE[key]


def _pending_zeros(prep_all, st, codes, model, cp, track, W: int) -> _Pending:
    """Zeros in the shapes of a group's :class:`_Pending` (no step taken yet)."""
    qp, Xw, Uw = jax.eval_shape(prep_all, st, codes, model, cp, track)
    lean, (Gx, gx) = _lean(qp)
    zero = lambda a: None if a is None else jnp.zeros(a.shape, a.dtype)  # noqa: E731
    return _Pending(
        type(lean)(*(zero(a) for a in lean)),
        zero(Gx),
        zero(gx),
        zero(Xw),
        zero(Uw),
        jnp.zeros(W, bool),
        jnp.zeros(W, bool),
    )


@jax.jit
def _fused_reset(aux: _Fused, lane):
    """A lane's host-loop memory when a new instance takes it (as the host loop resets
    ``solved_before`` and ``lap_before``)."""
    return aux._replace(
        solved_before=aux.solved_before.at[lane].set(False),
        lap_before=aux.lap_before.at[lane].set(0),
    )


def batch_of(plant: VehicleParams, model: VehicleParams | None, cp: ControllerParams):
    """``(B, plant, model, cp)`` with every leaf given the common leading axis ``B``."""
    model = plant if model is None else model
    sizes = {batch_size(t) for t in (plant, model, cp)} - {1}
    if len(sizes) > 1:
        raise ValueError(f"plant, model and controller batch sizes disagree: {sorted(sizes)}")
    B = sizes.pop() if sizes else 1
    return B, broadcast(plant, B), broadcast(model, B), broadcast(cp, B)


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


@partial(jax.jit, donate_argnums=0)
def _swap(state: loop.LoopState, lane, fresh: loop.LoopState):
    """``(what lane held, state with fresh in that lane)``: one compile for every lane."""
    old = jax.tree_util.tree_map(lambda a: a[lane], state)
    return old, jax.tree_util.tree_map(lambda a, f: a.at[lane].set(f), state, fresh)


def _host_one(lane_state: loop.LoopState):
    """A finished lane's book and record on the host, the record trimmed to its samples."""
    book, rec = jax.device_get((lane_state.book, lane_state.rec))
    n = int(lane_state.plant.k) + 1
    # tree_map: the fields a record does not keep (None) stay None
    trimmed = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], rec)
    return loop.LapBook(*map(np.asarray, book)), trimmed, n


class _HostPhases:
    """:class:`~jaxdrift.sim.step.Phases` of the host loop, over every group of lanes (a
    list of group states): each phase one jitted call per group, the active lanes' QPs
    solved on the host between prepare and take_step, the step's sample written by
    take_step's call (:meth:`sample`). Keeps the run's ``timings``: refresh and prepare
    under ``prepare``, the host solve under ``solve``, sample and take_step under
    ``advance``, a phase's first call (traced and compiled or loaded
    there) under ``warmup``. ``params`` is the driver's list of each group's parameters
    (updated in place when a lane is refilled)."""

    def __init__(self, fns, solver, warm, params, track, sizes, idle_warm, timings, first,
                 *, lean: bool, on_device: bool, condensed: bool):  # fmt: skip
        self.fns, self.solver, self.warm, self.params, self.track = fns, solver, warm, params, track
        self.G, self.W, self.S, self.n_z = sizes
        self.idle_warm, self.timings, self.first = idle_warm, timings, first
        self.lean, self.on_device, self.condensed = lean, on_device, condensed
        self.t_refresh = 0.0

    @staticmethod
    def any(mask) -> bool:
        return bool(np.any(mask))

    @staticmethod
    def when(pred, yes, no, *args):
        return yes(*args) if pred else no(*args)

    def _lanes(self, a, fill):
        """A per-lane host array (``S`` lanes) as its groups, padding lanes ``fill``."""
        G, W, S = self.G, self.W, self.S
        full = np.concatenate([a, np.full((G * W - S,) + a.shape[1:], fill, a.dtype)])
        return [full[g * W : (g + 1) * W] for g in range(G)]

    def refresh(self, groups, mask):
        t0 = time.perf_counter()
        # the padding lanes (done from the start) never need a plan nor run the MPC
        for g, m in enumerate(self._lanes(mask, False)):
            if m.any():
                groups[g] = self.fns.refresh(groups[g], self.params[g][1], self.params[g][2],
                                             self.track)  # fmt: skip
        self.t_refresh = time.perf_counter() - t0
        return groups

    def sample(self, groups):
        # left to take_step, whose jitted call writes it first (loop.advance): nothing in
        # between reads the record at the sample's index, and one call per group is one
        # dispatch and one compiled function fewer than two
        return groups

    def solve(self, groups, active, fresh):
        G, W, S, timings, solver = self.G, self.W, self.S, self.timings, self.solver
        t0 = time.perf_counter()
        idx = np.flatnonzero(active)
        p, track = self.params, self.track
        out = [self.fns.prepare(groups[g], p[g][3], p[g][1], p[g][2], track) for g in range(G)]
        qps, Xw_g, Uw_g = (list(t) for t in zip(*out, strict=True))
        if self.lean:
            rollouts = [q[1] for q in qps]
            qps = [q[0] for q in qps]
        if self.on_device:
            jax.block_until_ready(qps)  # so that "prepare" keeps its own time
        else:
            # one transfer for the whole QP batch
            parts = jax.device_get(qps)
            arrays = [
                None if f[0] is None else np.concatenate(f)[:S][idx]
                for f in zip(*parts, strict=True)
            ]
        z = np.zeros((G * W, self.n_z))
        status = np.full(G * W, -1, np.int32)
        t1 = time.perf_counter()
        z_g = None
        if self.warm is not None:
            if self.on_device:
                sol = solver.solve_condensed_lanes(qps, idx, self.warm, fresh[idx])
            else:
                sol = solver.solve_condensed_batch(
                    type(qps[0])(*arrays), idx, self.warm, fresh[idx]
                )
            y = np.zeros((G * W, sol.z.shape[1]))
            status[idx], y[idx] = sol.status, sol.z
            # on the JAX side: Gx never comes to the host
            z_g = [_expand(*rollouts[g], jnp.asarray(y[g * W : (g + 1) * W])) for g in range(G)]
        else:
            kind = type(qps[0])
            for j, i in enumerate(idx):
                one = kind(*(a[j] for a in arrays))
                sol = solver.solve_condensed(one) if self.condensed else solver.solve(QPData(*one))
                status[i] = int(sol.status)
                z[i] = np.where(np.isfinite(sol.x), sol.x, 0.0)
        t_solved = time.perf_counter()
        if self.first["prepare"]:  # refresh, prepare and solve compiled here
            timings.warmup += t_solved - t0 + self.t_refresh
            self.first["prepare"] = False
        else:
            timings.prepare += t1 - t0 + self.t_refresh
            timings.solve += t_solved - t1
            timings.timed_steps += idx.size
        timings.steps += idx.size
        z_g = [jnp.asarray(a) for a in self._lanes(z[:S], 0.0)] if z_g is None else z_g
        status_g = [jnp.asarray(a) for a in self._lanes(status[:S], -1)]
        return Outcome(status[:S], (z_g, status_g, Xw_g, Uw_g))

    def idle(self, groups, active, fresh):
        # nobody runs the MPC (follower laps, a fallback): no QP is assembled, and
        # take_step ignores the warm start of inactive instances
        G, W = self.G, self.W
        status = np.full(self.S, -1, np.int32)
        return Outcome(
            status,
            (
                [jnp.zeros((W, self.n_z))] * G,
                [jnp.asarray(a) for a in self._lanes(status, -1)],
                [self.idle_warm[0]] * G,
                [self.idle_warm[1]] * G,
            ),
        )

    def take_step(self, groups, out):
        t0 = time.perf_counter()
        z_g, status_g, Xw_g, Uw_g = out.rest
        for g in range(self.G):
            plant_g, model_g, cp_g, codes_g, rule_g = self.params[g]
            groups[g] = self.fns.advance(groups[g], z_g[g], status_g[g], Xw_g[g], Uw_g[g],
                                           codes_g, plant_g, model_g, cp_g, self.track,
                                           rule_g)  # fmt: skip
        # No sync here: the step runs while the loop goes on to read its flags (that wait
        # is counted under "host"); a first call is traced and compiled before it returns.
        spent = time.perf_counter() - t0
        if self.first["advance"]:
            self.timings.warmup += spent
            self.first["advance"] = False
        else:
            self.timings.advance += spent
            self.timings.timed_loop_steps += 1
        return groups


def run_batch(
    plant: VehicleParams,
    cp: ControllerParams,
    track: Track,
    methods="be_lmpc",
    n_laps: int = 12,
    backend="clarabel",
    model: VehicleParams | None = None,
    model_friction: str = "scalar",
    max_lap_steps: int | None = None,
    progress=None,
    max_steps: int | None = None,
    timings: Timings | None = None,
    on_interrupt: str = "raise",
    stop: StopRule | None = None,
    slots: int | None = None,
    on_finish=None,
    record_plans: bool = False,
) -> BatchRun:
    """Run every instance of a batch to its last lap (or its failure, or its stop rule).

    Args:
      plant: the world's vehicle and road (leading batch axis on swept leaves).
      cp: controller settings; float fields may be batched like ``plant``.
      methods: one method name for all, or one per instance.
      model: the controller's prediction model; None = ``plant`` (the matched case).
      model_friction: ``"scalar"`` (the model believes ``model.mu`` everywhere) or
        ``"map"`` (it knows the track's friction map); see :mod:`jaxdrift.sim.loop`.
      progress: ``progress(laps_done_total, B * n_laps)`` after steps that finished a lap.
      max_lap_steps: the most control steps any lap may take (the record's size); each
        instance's lap times out at the lower of this and its own
        :func:`loop.lap_step_limit` (at least 3000; twice what its path follower needs on
        this track). None: the largest of the batch's own limits.
      max_steps: stop after this many control steps (benchmarks; results are partial).
      timings: a :class:`~jaxdrift.sim.timings.Timings` this run's are added to (a
        caller may read it while the run goes on, as a progress bar does); None: a new
        one. The returned run holds a copy.
      on_interrupt: ``"raise"`` (Ctrl-C raises ``KeyboardInterrupt`` as usual) or
        ``"stop"``: Ctrl-C ends the loop after the step under way and the batch is
        returned as it stands, with ``timings.interrupted = True`` (its last lap is
        unfinished). Only in the main thread; elsewhere it acts as ``"raise"``.
      stop: the stop rule (:func:`jaxdrift.sim.stop.make_rule`, scalar or per-instance
        leaves); None = every instance runs its ``n_laps``.
      slots: run the ``B`` instances in this many lanes (continuous batching): when an
        instance is done, the next one not yet started takes its lane at the next step,
        with a fresh state (record, lap book, safe set, plan, the solver's warm start) and
        its own parameters, without recompiling. None = ``B`` lanes, all from the start.
        An instance gives the same bits whatever the lanes, its lane and when it started
        (the phases run on groups of :data:`LANE_WIDTH` lanes, module docstring).
      on_finish: ``on_finish(i, run_i)`` as instance ``i`` finishes, with ``run_i`` a
        :class:`BatchRun` of that instance alone (batch axis of one), e.g. to store it.
      record_plans: the record also keeps every step's plan (``rec.plan``, ``rec.plan_U``;
        NaN where the MPC did not drive) and the arc length its safe set was read at
        (``rec.sigma_N``): what the film draws (:mod:`jaxdrift.analysis.plans`). Off: the
        loop is the same computation, bit for bit.

    ``timings`` (:class:`~jaxdrift.sim.timings.Timings`): the host loop times ``prepare``
    (fresh follower plans, linearisation, assembly), ``solve`` and ``advance``; a fused
    run (``runs_on = "jit"``) its calls under ``fused`` (progress comes once per call, not
    per step); the phases' first calls under ``warmup``. ``slot_steps`` counts lane-steps
    (the lanes that pad the last group to :data:`LANE_WIDTH` not counted),
    ``busy_slot_steps`` those whose lane held an unfinished instance; ``lane_width`` and
    ``lane_groups`` say how the phases ran; ``qp`` holds the outcome counts of a backend
    whose warm-start state keeps them (``solves``, ``fallbacks`` of the structured one).
    """
    B, plant_b, model_b, cp_b = batch_of(plant, model, cp)
    if (plant_b.model.state_names, plant_b.model.input_names) != (
        model_b.model.state_names,
        model_b.model.input_names,
    ):
        raise ValueError(
            f"the plant's model {plant_b.model} and the controller's model "
            f"{model_b.model} lay out their states or inputs differently; the "
            "controller predicts the plant's state, so they must agree"
        )
    names = [methods] * B if isinstance(methods, str) else list(methods)
    if len(names) != B:
        raise ValueError(f"methods has {len(names)} entries; the batch has {B} instances")
    codes_all = jnp.array([method_code(m) for m in names], jnp.int32)
    if not (isinstance(n_laps, int) and n_laps >= 3):
        raise ValueError(f"n_laps = {n_laps!r}; allowed: integer >= 3")
    if model_friction not in MODEL_FRICTION:
        raise ValueError(f"model_friction = {model_friction!r}; allowed: {MODEL_FRICTION}")
    if slots is not None and (isinstance(slots, bool) or not isinstance(slots, int) or slots < 1):
        raise ValueError(f"slots = {slots!r}; allowed: integer >= 1 (or None)")
    S = B if slots is None else min(slots, B)
    # The S lanes run as G groups of W, the last one padded with idle lanes: lane j is
    # lane j % W of group j // W, and every phase is called once per group.
    W = LANE_WIDTH
    G = -(-S // W)
    S_pad = G * W
    groups_of = lambda a: [a[g * W : (g + 1) * W] for g in range(G)]  # noqa: E731
    rule_all = broadcast(StopRule() if stop is None else stop, B)
    solver = get_backend(backend) if isinstance(backend, str) else backend
    form, runs_on, solves = declaration(solver)  # refused here if it lacks what it declares
    caps = capabilities(solver)
    # A structure-exploiting backend is told the QP's stage structure as data (it knows
    # no controller): for full QPs it condenses, for batches it shifts its warm starts.
    lay = layout(cp, plant_b.model)
    structure = stage_structure(lay.N, lay.M, lay.model)
    if form == "full" and caps.takes_structure and solver.structure is None:
        solver = copy.copy(solver)
        solver.structure = structure
    # runs_on = "jit": prepare, the backend's traceable solve and advance are one jitted
    # step, and one call runs many of them (_fused_compiled); the host loop below only
    # refills lanes, reports progress and reads Ctrl-C between those calls.
    fused = runs_on == "jit"
    n_counts = len(caps.count_names)
    condensed = form == "condensed"
    # Lane j holds instance lane_of[j]; instances start in index order as lanes free up.
    lane_of = np.arange(S)

    def group_params(g):
        """Group g's (plant, model, cp, codes, rule); a padding lane takes lane 0's."""
        src = np.concatenate([lane_of, np.full(S_pad - S, lane_of[0])])[g * W : (g + 1) * W]
        return _take((plant_b, model_b, cp_b, codes_all, rule_all), jnp.asarray(src))

    next_up = S
    params = [group_params(g) for g in range(G)]
    # A batch-solving backend keeps each lane's last working set in `warm` (held here,
    # one slot per lane); a lane starts afresh when it was not solved at the previous step
    # (first MPC step, fallback, failure, a new occupant) or its plan or lap changed.
    warm = solver.warm_starts(S, structure=structure) if solves == "batch" else None
    # A batch solver with solve_condensed_lanes takes the batch as the JAX arrays prepare
    # returned (its QPs never come to the host unless it asks for them); the others get
    # numpy copies of the active instances.
    on_device = warm is not None and caps.lanes_on_device
    mem = Memory(np.zeros(S, bool), np.zeros(S, np.int64))
    if max_lap_steps is None:
        max_lap_steps = int(np.max(np.asarray(loop.lap_step_limit(track, cp))))
    K = loop.record_length(cp, n_laps, max_lap_steps)
    # Each lane starts from its own instance's parameters: the start speed (v_follow) and
    # the envelope level (eta0) are per-instance leaves that a sweep may batch.
    init_one = lambda c: loop.init_state(track, c, n_laps, K, plant.model, record_plans)  # noqa: E731
    # Padding lanes are done from the start: they idle, solve no QP and are never reported.
    live = np.arange(S_pad) < S
    groups = []
    for g, (_, _, cp_g, _, _) in enumerate(params):
        st = jax.vmap(init_one)(cp_g)
        groups.append(
            st._replace(
                book=st.book._replace(done=st.book.done | jnp.asarray(~live[g * W : (g + 1) * W]))
            )
        )
    live_g = [jnp.asarray(a) for a in groups_of(live)]
    fresh_lane = init_one(_take(cp_b, 0)) if S < B else None
    n_z = layout(cp, plant_b.model).n
    lean = warm is not None  # the batch solver takes H as its diagonal and no Gx (_lean)
    # the default controller (no rate cost anywhere) keeps the rate-free solver graphs
    rate_cost = has_rate_cost(cp_b)
    fns = _compiled(n_laps, max_lap_steps, condensed, model_friction, lean, rate_cost)
    if fused:
        chunk, prep_all = _fused_compiled(n_laps, max_lap_steps, model_friction, solver, rate_cost)
        finish = _fused_finish(n_laps, max_lap_steps)
        # (distinct buffers: the carry is donated)
        aux = [
            _Fused(
                solver.jit_warm_starts(W, lay.N, lay.M, structure),
                jnp.zeros(W, bool),
                jnp.zeros(W, jnp.int32),
                jnp.zeros(W, bool),
                *(jnp.zeros((), jnp.int32) for _ in range(3)),
                jnp.zeros(n_counts, jnp.int32),
                _pending_zeros(
                    prep_all, groups[g], params[g][3], params[g][1], params[g][2], track, W
                ),
            )
            for g in range(G)
        ]
        fused_seen = [(0, 0, 0, np.zeros(n_counts, np.int64)) for _ in range(G)]
        # each group's loop steps, and whether it has nothing left to do
        g_steps, g_over = np.zeros(G, np.int64), np.zeros(G, bool)
    # The vmapped init may hand back a parameter's own buffer (eta is cp.eta0): the donated
    # state must own its buffers, or the first donation deletes the parameter's (which the
    # host loop's phases then no longer hold).
    groups = [jax.tree_util.tree_map(lambda a: jnp.array(a, copy=True), st) for st in groups]
    timings = Timings() if timings is None else timings
    timings.lane_width, timings.lane_groups = W, G
    # the phases' first calls trace and compile them (or load them from the cache): that
    # time is warmup, and the steps it covered are not timed (Timings)
    first = {"advance": True, "prepare": True, "chunk": True, "finish": True}
    finished: dict[int, tuple] = {}  # instance -> (book, record, n_samples) on the host
    laps_finished = 0  # laps of the instances already handed over
    laps_done = 0

    def report(done, laps, always=False):
        """Progress, from one place for both loops: the laps of the instances handed over
        (their budget) and those of the lanes (a done lane counts its budget), when the
        count moved."""
        nonlocal laps_done
        total = laps_finished + int(
            np.sum(np.where(np.asarray(done, bool), n_laps, np.asarray(laps, np.int64)))
        )
        if total != laps_done or always:
            laps_done = total
            progress(laps_done, B * n_laps)

    if on_interrupt not in ("raise", "stop"):
        raise ValueError(f"on_interrupt = {on_interrupt!r}; allowed: 'raise', 'stop'")

    def hand_over(i, one):
        finished[i] = one
        if on_finish is not None:
            book, rec, n = one
            rec1 = jax.tree_util.tree_map(lambda a: a[None], rec)  # None fields stay None
            on_finish(
                i,
                BatchRun(
                    type(book)(*(a[None] for a in book)),
                    rec1,
                    np.array([n]),
                    np.asarray(codes_all[i : i + 1]),
                    Timings(),
                ),
            )

    def read_flags():
        return np.asarray(_flags_all(groups))[:S]

    def steps_left():
        if max_steps is None:
            return True
        if fused:  # the groups step apart: the one furthest behind decides
            behind = g_steps[~g_over]
            return behind.size == 0 or int(behind.min()) < max_steps
        return timings.loop_steps < max_steps

    # With "stop", Ctrl-C only sets a flag that the loop reads between steps: an exception
    # in the middle of a step could leave ``state`` pointing at buffers already donated to
    # the next phase, and the laps driven so far would be lost with it.
    interrupted: list[bool] = []
    previous = None
    if on_interrupt == "stop" and threading.current_thread() is threading.main_thread():

        def on_sigint(signum, frame):
            if interrupted:  # a second Ctrl-C: the user will not wait for the step
                raise KeyboardInterrupt
            interrupted.append(True)

        previous = signal.signal(signal.SIGINT, on_sigint) or signal.default_int_handler
    idle_warm = (jnp.zeros((W, cp.N + 1, plant.model.nx)), jnp.zeros((W, cp.N, plant.model.nu)))
    host = _HostPhases(
        fns, solver, warm, params, track, (G, W, S, n_z), idle_warm, timings, first,
        lean=lean, on_device=on_device, condensed=condensed,
    )  # fmt: skip
    try:
        was_done = np.zeros(S, bool)
        while steps_left() and not interrupted:
            th = time.perf_counter()
            flags = read_flags()
            done = flags[:, 0].astype(bool)
            # A lane done since the last step has had one idle step (which records its final
            # sample): its instance is handed over and the next one takes the lane.
            swap = np.flatnonzero(done & was_done) if next_up < B else ()
            for lane in swap:
                if next_up >= B:
                    break
                g, j = divmod(int(lane), W)
                old, groups[g] = _swap(groups[g], jnp.int32(j), init_one(_take(cp_b, next_up)))
                one = _host_one(old)
                laps_finished += n_laps  # progress counts a finished instance's budget
                hand_over(int(lane_of[lane]), one)
                lane_of[lane], next_up = next_up, next_up + 1
                mem.solved_before[lane], mem.lap_before[lane] = False, 0
                if fused:
                    aux[g] = _fused_reset(aux[g], jnp.int32(j))
            if len(swap):
                for g in sorted({int(lane) // W for lane in swap}):
                    params[g] = group_params(g)
                flags = read_flags()
                done = flags[:, 0].astype(bool)
            need, active = flags[:, 1].astype(bool), flags[:, 2].astype(bool)
            laps = flags[:, 3].astype(np.int64)
            was_done = done
            timings.host += time.perf_counter() - th
            if done.all() and next_up >= B:
                break
            if fused:
                t0 = time.perf_counter()
                compile_s = 0.0  # a finishing step compiled here, within this pass
                refill = jnp.asarray(next_up < B)
                gdone = np.concatenate([done, np.ones(S_pad - S, bool)]).reshape(G, W).all(1)
                g_over |= gdone & (next_up >= B)  # nothing left to run in these groups
                base = int(g_steps.max())
                for g in range(G):
                    left = (
                        CHUNK_STEPS
                        if max_steps is None
                        else min(CHUNK_STEPS, max_steps - int(g_steps[g]))
                    )
                    if g_over[g] or left <= 0:
                        continue
                    codes_g, plant_g, model_g, cp_g, rule_g = (params[g][3], *params[g][:3],
                                                               params[g][4])  # fmt: skip
                    groups[g], aux[g] = chunk(
                        groups[g],
                        aux[g],
                        jnp.int32(left),
                        refill,
                        live_g[g],
                        codes_g,
                        plant_g,
                        model_g,
                        cp_g,
                        track,
                        rule_g,
                    )
                    p = aux[g].pending
                    if bool(jnp.any(p.back)):  # the chunk ended at a step with fallbacks
                        # (the other lanes are held by finish: their y and status unused)
                        y, status, w = solver.jit_fallback(
                            p.qp,
                            np.zeros(p.qp.f.shape),
                            np.full(W, -1, np.int32),
                            jax.device_get(aux[g].warm),
                            np.asarray(p.back),
                            np.asarray(p.fresh),
                            structure,
                        )
                        tf = time.perf_counter()
                        groups[g], aux[g] = finish(
                            groups[g],
                            aux[g],
                            y,
                            status,
                            w,
                            p.Xw,
                            p.Uw,
                            p.back,
                            codes_g,
                            plant_g,
                            model_g,
                            cp_g,
                            track,
                            rule_g,
                        )
                        if first["finish"]:
                            jax.block_until_ready(aux[g].warm)
                            compile_s, first["finish"] = time.perf_counter() - tf, False
                    a = aux[g]
                    seen = jax.device_get((a.loop_steps, a.busy, a.steps, a.counts, a.was_done))
                    lanes = slice(g * W, min((g + 1) * W, S))
                    was_done[lanes] = np.asarray(seen[4], bool)[: lanes.stop - lanes.start]
                    delta = [
                        int(x) - int(y) for x, y in zip(seen[:3], fused_seen[g][:3], strict=True)
                    ]
                    if delta[0] <= 0:  # the chunk's stop rule and the loop's disagree
                        raise RuntimeError("a fused chunk made no step")
                    g_steps[g] += delta[0]
                    timings.slot_steps += (lanes.stop - lanes.start) * delta[0]
                    timings.busy_slot_steps += delta[1]
                    timings.steps += delta[2]
                    fused_seen[g] = tuple(int(x) for x in seen[:3]) + (np.asarray(seen[3]),)
                # the loop's steps are those of the group that ran longest
                made, spent = int(g_steps.max()) - base, time.perf_counter() - t0
                timings.loop_steps += made
                if first["chunk"]:  # the chunk was compiled by this pass's first call
                    timings.warmup += spent
                    first["chunk"] = False
                else:
                    timings.warmup += compile_s
                    timings.fused += spent - compile_s
                    timings.timed_loop_steps += made
                if progress is not None:
                    flags = read_flags()
                    report(flags[:, 0], flags[:, 3])
                continue
            timings.loop_steps += 1
            timings.slot_steps += S
            timings.busy_slot_steps += int(np.sum(~done))
            groups, mem, _ = step.step(groups, mem, Flags(done, need, active, laps), host)
            if progress is not None:
                report(done, laps)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if interrupted:
        timings.interrupted = True
    # A backend that counts its outcomes (the structured one: solves, structured,
    # fallbacks, kkt_failures, ...) reports them as qp_<name>, summed over runs like the
    # times, so that a run or a study states its fallback rate.
    if fused:
        total_counts = np.sum([f[3] for f in fused_seen], axis=0)
        counts = dict(zip(caps.count_names, map(int, total_counts), strict=True))
    else:
        counts = warm.counts if warm is not None else {}
    timings.count_qp(counts)
    # One idle step records every instance's final state (fused: with the chunk's finishing
    # step, so that no host-loop phase is compiled for it).
    Xw, Uw = idle_warm
    for g in range(G):
        codes_g, plant_g, model_g, cp_g, rule_g = params[g][3], *params[g][:3], params[g][4]
        if fused:
            groups[g], aux[g] = finish(
                groups[g],
                aux[g],
                jnp.zeros((W, n_z)),
                jnp.full(W, -1, jnp.int32),
                aux[g].warm,
                Xw,
                Uw,
                jnp.ones(W, bool),
                codes_g,
                plant_g,
                model_g,
                cp_g,
                track,
                rule_g,
            )
            continue
        groups[g] = fns.advance(
            groups[g],
            jnp.zeros((W, n_z)),
            jnp.full(W, -1, jnp.int32),
            Xw,
            Uw,
            codes_g,
            plant_g,
            model_g,
            cp_g,
            track,
            rule_g,
        )
    lanes_host = lambda leaf: np.concatenate([np.asarray(leaf(st)) for st in groups])[:S]  # noqa: E731
    if progress is not None:
        done_end, lap_end = lanes_host(lambda st: st.book.done), lanes_host(lambda st: st.book.lap)
        report(done_end, lap_end, always=True)
    codes_np = np.asarray(codes_all)
    if S == B:  # every instance sat in its own lane from the start
        n_samples = lanes_host(lambda st: st.plant.k) + 1
        used = int(n_samples.max())
        rec = jax.tree_util.tree_map(
            lambda *parts: np.concatenate([np.asarray(a)[:, :used] for a in parts])[:S],
            *(st.rec for st in groups),
        )
        book = loop.LapBook(
            *(lanes_host(lambda st, f=f: st.book[f]) for f in range(len(groups[0].book)))
        )
        if on_finish is not None:
            for i in range(B):
                one = (_take(book, slice(i, i + 1)), _take(rec, slice(i, i + 1)))
                on_finish(i, BatchRun(*one, n_samples[i : i + 1], codes_np[i : i + 1], Timings()))
        return BatchRun(book, rec, n_samples, codes_np, replace(timings, qp=dict(timings.qp)))
    for lane in range(S):  # the lanes' last occupants
        g, j = divmod(lane, W)
        hand_over(int(lane_of[lane]), _host_one(_take(groups[g], j)))
    # Instances never started (an interrupt, max_steps) are a fresh state: lap counter 0.
    empty = _host_one(fresh_lane)
    order = [finished.get(i, empty) for i in range(B)]
    n_samples = np.array([o[2] for o in order])
    used = int(n_samples.max())

    # Records are padded with what a fresh record holds (init_state's fill values).
    def pad(a, fill):
        return np.concatenate([a, np.broadcast_to(fill, (used - len(a),) + a.shape[1:])])

    rec = jax.tree_util.tree_map(
        lambda fill, *mine: np.stack([pad(a, fill[0]) for a in mine]),
        empty[1],
        *(o[1] for o in order),
    )
    book = loop.LapBook(*(np.stack([o[0][f] for o in order]) for f in range(len(order[0][0]))))
    return BatchRun(book, rec, n_samples, codes_np, replace(timings, qp=dict(timings.qp)))
