"""The driver: B instances of the closed loop (:mod:`jaxdrift.sim.loop`) advance together.

Every run goes through here, a batch of one included (``jaxdrift run``). The JAX side
(warm starts, linearisation, safe-set selection, QP assembly, plant steps, lap rules) is
one jitted, vmapped call per phase; the QPs of the active instances are solved by the
backend, in the form it declares (:func:`jaxdrift.qp.backends.registry.declared`).
Swept values are batched leaves of the ``plant``, ``model`` and ``controller`` pytrees, so
changing them never recompiles; the controller's static fields (``N``, ``n_ss``, ...) fix
shapes and compile once per value.
"""

from __future__ import annotations

import signal
import threading
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.params import ControllerParams, VehicleParams, batch_size, broadcast
from jaxdrift.qp import QPData, get_backend
from jaxdrift.qp.backends.registry import declaration
from jaxdrift.qp.condense import expand_rollout
from jaxdrift.qp.layout import layout
from jaxdrift.sim import loop
from jaxdrift.sim.rules import method_code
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
    timings: dict


_CACHE: dict = {}


def _lean(qp):
    """What a batch solver is sent: the condensed QP with ``H`` as its diagonal and
    without ``Gx``/``gx``, which stay here to expand the solution (:func:`_expand`)."""
    return qp._replace(Gx=None, gx=None), (qp.Gx, qp.gx)


@jax.jit
def _flags(st: loop.LoopState):
    """What the host loop reads each step, in one call and one transfer: ``(B, 4)``
    int32 columns done, need_plan, MPC active, lap (eager ops cost ~0.1 ms a step)."""
    b = st.book
    cols = (b.done, st.ctrl.need_plan, loop.mpc_active(st), b.lap)
    return jnp.stack([c.astype(jnp.int32) for c in cols], axis=1)


# Full decision vectors of a batch from the condensed ``y``, on the JAX side.
_expand = jax.jit(jax.vmap(expand_rollout))


def _compiled(n_laps: int, max_lap_steps: int, condensed: bool, model_friction: str,
              lean: bool = False):  # fmt: skip
    """Jitted, vmapped phases; every pytree argument is batched on all its leaves.
    ``lean``: prepare returns ``(_lean(qp), Xw, Uw)`` for a batch-solving backend."""
    key = (n_laps, max_lap_steps, condensed, model_friction, lean)
    if key not in _CACHE:
        hessian = "diagonal" if lean else "dense"
        one = partial(loop.prepare, condensed=condensed, model_friction=model_friction,
                      hessian=hessian)  # fmt: skip

        def prep(*args):
            qp, Xw, Uw = one(*args)
            return (_lean(qp) if lean else qp), Xw, Uw

        def adv(st, z, status, Xw, Uw, method, plant, model, cp, track):
            return loop.advance(st, z, status, Xw, Uw, method, n_laps, max_lap_steps, plant,
                                model, cp, track)  # fmt: skip

        _CACHE[key] = (
            jax.jit(jax.vmap(prep, in_axes=(0, 0, 0, 0, None))),
            jax.jit(jax.vmap(loop.refresh_plan, in_axes=(0, 0, 0, None)), donate_argnums=0),
            # The state is donated so the record is updated in place, not copied.
            jax.jit(jax.vmap(adv, in_axes=(0,) * 9 + (None,)), donate_argnums=0),
        )
    return _CACHE[key]


def batch_of(plant: VehicleParams, model: VehicleParams | None, cp: ControllerParams):
    """``(B, plant, model, cp)`` with every leaf given the common leading axis ``B``."""
    model = plant if model is None else model
    sizes = {batch_size(t) for t in (plant, model, cp)} - {1}
    if len(sizes) > 1:
        raise ValueError(f"plant, model and controller batch sizes disagree: {sorted(sizes)}")
    B = sizes.pop() if sizes else 1
    return B, broadcast(plant, B), broadcast(model, B), broadcast(cp, B)


def run_batch(plant: VehicleParams, cp: ControllerParams, track: Track, methods="be_lmpc",
              n_laps: int = 12, backend="clarabel", model: VehicleParams | None = None,
              model_friction: str = "scalar", max_lap_steps: int = 3000, progress=None,
              max_steps: int | None = None, timings: dict | None = None,
              on_interrupt: str = "raise") -> BatchRun:  # fmt: skip
    """Run every instance of a batch to its last lap (or its failure).

    Args:
      plant: the world's vehicle and road (leading batch axis on swept leaves).
      cp: controller settings; float fields may be batched like ``plant``.
      methods: one method name for all, or one per instance.
      model: the controller's prediction model; None = ``plant`` (the matched case).
      model_friction: ``"scalar"`` (the model believes ``model.mu`` everywhere) or
        ``"map"`` (it knows the track's friction map); see :mod:`jaxdrift.sim.loop`.
      progress: ``progress(laps_done_total, B * n_laps)`` after steps that finished a lap.
      max_steps: stop after this many control steps (benchmarks; results are partial).
      timings: dict to accumulate per-phase wall times into.
      on_interrupt: ``"raise"`` (Ctrl-C raises ``KeyboardInterrupt`` as usual) or
        ``"stop"``: Ctrl-C ends the loop after the step under way and the batch is
        returned as it stands, with ``timings["interrupted"] = True`` (its last lap is
        unfinished). Only in the main thread; elsewhere it acts as ``"raise"``.
    """
    B, plant_b, model_b, cp_b = batch_of(plant, model, cp)
    names = [methods] * B if isinstance(methods, str) else list(methods)
    if len(names) != B:
        raise ValueError(f"methods has {len(names)} entries; the batch has {B} instances")
    codes = jnp.array([method_code(m) for m in names], jnp.int32)
    if not (isinstance(n_laps, int) and n_laps >= 3):
        raise ValueError(f"n_laps = {n_laps!r}; allowed: integer >= 3")
    if model_friction not in MODEL_FRICTION:
        raise ValueError(f"model_friction = {model_friction!r}; allowed: {MODEL_FRICTION}")
    solver = get_backend(backend) if isinstance(backend, str) else backend
    form, runs_on, solves = declaration(solver)
    if runs_on != "host":
        raise NotImplementedError(f"backend {solver.name!r} runs on {runs_on!r}; the driver "
                                  "has only the host loop so far")  # fmt: skip
    condensed = form == "condensed"
    # A batch-solving backend keeps each instance's last working set in `warm` (held here,
    # one slot per instance); an instance starts afresh when it was not solved at the
    # previous step (first MPC step, fallback, failure) or its plan or lap changed.
    warm = solver.warm_starts(B) if solves == "batch" else None
    solved_before, lap_before = np.zeros(B, bool), np.zeros(B, np.int64)
    K = loop.record_length(cp, n_laps, max_lap_steps)
    state = jax.vmap(lambda _: loop.init_state(track, cp, n_laps, K))(jnp.arange(B))
    n_z = layout(cp).n
    lean = warm is not None  # the batch solver takes H as its diagonal and no Gx (_lean)
    prep, refresh, advance = _compiled(n_laps, max_lap_steps, condensed, model_friction, lean)
    timings = timings if timings is not None else {}
    for key in ("prepare", "solve", "advance", "host", "steps", "loop_steps"):
        timings.setdefault(key, 0)
    laps_done = 0
    if on_interrupt not in ("raise", "stop"):
        raise ValueError(f"on_interrupt = {on_interrupt!r}; allowed: 'raise', 'stop'")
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
    try:
        idle_warm = (jnp.zeros((B, cp.N + 1, 6)), jnp.zeros((B, cp.N, 2)))
        while (max_steps is None or timings["loop_steps"] < max_steps) and not interrupted:
            th = time.perf_counter()
            flags = np.asarray(_flags(state))
            done, need, active = (flags[:, i].astype(bool) for i in range(3))
            laps = flags[:, 3].astype(np.int64)
            timings["host"] += time.perf_counter() - th
            if done.all():
                break
            timings["loop_steps"] += 1
            if np.any(need & active):
                state = refresh(state, model_b, cp_b, track)
            t0 = time.perf_counter()
            idx = np.flatnonzero(active)
            if idx.size:
                qp, Xw, Uw = prep(state, codes, model_b, cp_b, track)
                if lean:
                    qp, rollout = qp
                # one transfer for the whole QP batch; no copy when every instance solves
                arrays = [a if idx.size == B or a is None else a[idx] for a in jax.device_get(qp)]
            else:
                # Nobody runs the MPC (follower laps, a fallback): no QP is assembled, and
                # advance ignores the warm start of inactive instances.
                Xw, Uw = idle_warm
            z = np.zeros((B, n_z))
            status = np.full(B, -1, np.int32)
            t1 = time.perf_counter()
            timings["prepare"] += t1 - t0
            if idx.size and warm is not None:
                fresh = ~solved_before[idx] | need[idx] | (laps[idx] != lap_before[idx])
                sol = solver.solve_condensed_batch(type(qp)(*arrays), idx, warm, fresh)
                y = np.zeros((B, sol.z.shape[1]))
                status[idx], y[idx] = sol.status, sol.z
                z = _expand(*rollout, y)  # on the JAX side: Gx never comes to the host
                timings["solve"] += time.perf_counter() - t1
                timings["steps"] += idx.size
            elif idx.size:
                kind = type(qp)
                for j, i in enumerate(idx):
                    one = kind(*(a[j] for a in arrays))
                    sol = solver.solve_condensed(one) if condensed else solver.solve(QPData(*one))
                    status[i] = int(sol.status)
                    z[i] = np.where(np.isfinite(sol.x), sol.x, 0.0)
                timings["solve"] += time.perf_counter() - t1
                timings["steps"] += idx.size
            solved_before, lap_before = status == 0, laps
            t2 = time.perf_counter()
            state = advance(state, jnp.asarray(z), jnp.asarray(status), Xw, Uw, codes, plant_b,
                            model_b, cp_b, track)  # fmt: skip
            # No sync here: the step runs while the loop goes on to read its flags (that wait
            # is counted under "host").
            timings["advance"] += time.perf_counter() - t2
            if progress is not None:
                total = int(np.sum(laps))
                if total != laps_done:
                    laps_done = total
                    progress(laps_done, B * n_laps)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if interrupted:
        timings["interrupted"] = True
    # One idle step records every instance's final state.
    Xw, Uw = idle_warm
    state = advance(state, jnp.zeros((B, n_z)), jnp.full(B, -1, jnp.int32), Xw, Uw, codes,
                    plant_b, model_b, cp_b, track)  # fmt: skip
    if progress is not None:
        progress(int(np.sum(np.asarray(state.book.lap))), B * n_laps)
    n_samples = np.asarray(state.plant.k) + 1
    used = int(n_samples.max())
    rec = loop.Record(*(np.asarray(a[:, :used]) for a in state.rec))
    book = loop.LapBook(*(np.asarray(a) for a in state.book))
    return BatchRun(book, rec, n_samples, np.asarray(codes), dict(timings))
