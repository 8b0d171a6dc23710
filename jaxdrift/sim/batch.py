"""Driver of the batched engine: B instances advance together, one control step at a time.

The JAX side (warm starts, linearisation, safe-set selection, QP assembly, plant steps and
bookkeeping) is one jitted, vmapped call per phase; the QPs of the active instances are
solved on the host by a per-instance backend. Swept values are leaves of the batched
parameter pytrees, so changing them never recompiles.
"""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.control.lmpc import layout
from jaxdrift.params import ControllerParams, VehicleParams, batch_size, broadcast, in_axes_of
from jaxdrift.qp import QPData, get_backend
from jaxdrift.sim import engine
from jaxdrift.sim.laps import METHODS, RunResult
from jaxdrift.track.geometry import Track

_REJECT_TEXT = ((engine.R_NONFINITE, "non-finite state"), (engine.R_MARGIN, "track margin"),
                (engine.R_FAIL, "solver failures"), (engine.R_RHO, "utilisation"),
                (engine.R_ABORT, "run aborted"))  # fmt: skip


_CACHE: dict = {}


def _compiled(vp_axes, n_laps, max_lap_steps, condensed=False):
    """Jitted, vmapped phases; cached so repeated runs of one shape compile once."""
    leaves, treedef = jax.tree_util.tree_flatten(vp_axes, is_leaf=lambda a: a is None)
    key = (str(treedef), tuple(leaves), n_laps, max_lap_steps, condensed)
    if key in _CACHE:
        return _CACHE[key]
    prep = jax.jit(jax.vmap(partial(engine.prepare, condensed=condensed),
                            in_axes=(0, 0, vp_axes, None, None)))  # fmt: skip
    refresh = jax.jit(jax.vmap(engine.refresh_plan, in_axes=(0, vp_axes, None, None)),
                      donate_argnums=0)  # fmt: skip

    def adv(st, z, status, Xw, Uw, code, vp, cp, track):
        return engine.advance(st, z, status, Xw, Uw, code, n_laps, max_lap_steps, vp, cp, track)

    # The state is donated so its trajectory buffers are updated in place, not copied.
    advance = jax.jit(jax.vmap(adv, in_axes=(0, 0, 0, 0, 0, 0, vp_axes, None, None)),
                      donate_argnums=0)  # fmt: skip
    _CACHE[key] = (prep, refresh, advance)
    return _CACHE[key]


def run_batch(vp: VehicleParams, cp: ControllerParams, track: Track, methods="be_lmpc",
              n_laps: int = 12, backend="clarabel", max_lap_steps: int = 3000,
              progress=None, max_steps: int | None = None,
              timings: dict | None = None) -> list[RunResult]:  # fmt: skip
    """Run every instance of a batch (leading axis of the batched leaves of ``vp``).

    Args:
      methods: one method name for all, or a sequence with one name per instance.
      progress: called as ``progress(laps_done_total, n_instances * n_laps)`` after steps
        on which some instance finished a lap.
      max_steps: stop after this many control steps (benchmarks); results are then partial.
      timings: dict to accumulate per-phase wall times into (prepare, solve, advance).
    Returns one :class:`RunResult` per instance, equal to what :func:`run_laps` gives.
    """
    B = batch_size(vp)
    names = [methods] * B if isinstance(methods, str) else list(methods)
    if len(names) != B:
        raise ValueError(f"methods has {len(names)} entries; the batch has {B} instances")
    for m in names:
        if m not in METHODS:
            raise ValueError(f"method = {m!r}; allowed: {sorted(METHODS)}")
    if not (isinstance(n_laps, int) and n_laps >= 3):
        raise ValueError(f"n_laps = {n_laps!r}; allowed: integer >= 3")
    codes = jnp.array([METHODS[m] for m in names], jnp.int32)
    vp_b = broadcast(vp, B) if B > 1 or batch_size(vp) == 1 else vp
    vp_axes = in_axes_of(vp_b)
    solver = get_backend(backend) if isinstance(backend, str) else backend
    K = n_laps * max_lap_steps + cp.N + cp.n_ss + 10
    state = jax.vmap(lambda _: engine.init_state(track, cp, n_laps, K))(jnp.arange(B))
    condensed = hasattr(solver, "solve_condensed")
    n_z = layout(cp).n
    prep, refresh, advance = _compiled(vp_axes, n_laps, max_lap_steps, condensed)
    timings = timings if timings is not None else {}
    for key in ("prepare", "solve", "advance", "host", "steps", "loop_steps"):
        timings.setdefault(key, 0)
    laps_done = 0
    while max_steps is None or timings["loop_steps"] < max_steps:
        th = time.perf_counter()
        host = jax.device_get((state.done, state.need_plan, engine.mpc_active(state), state.lap))
        done, need, active, laps = host
        timings["host"] += time.perf_counter() - th
        if done.all():
            break
        timings["loop_steps"] += 1
        if np.any(need & active):
            state = refresh(state, vp_b, cp, track)
        t0 = time.perf_counter()
        qp, Xw, Uw = prep(state, codes, vp_b, cp, track)
        z = np.zeros((B, n_z))
        status = np.full(B, -1, np.int32)
        idx = np.flatnonzero(active)
        arrays = [np.asarray(a)[idx] for a in qp] if idx.size else []
        t1 = time.perf_counter()
        timings["prepare"] += t1 - t0
        if idx.size:
            kind = type(qp)
            for j, i in enumerate(idx):
                one = kind(*(a[j] for a in arrays))
                sol = solver.solve_condensed(one) if condensed else solver.solve(QPData(*one))
                status[i] = int(sol.status)
                z[i] = np.where(np.isfinite(sol.x), sol.x, 0.0)
            timings["solve"] += time.perf_counter() - t1
            timings["steps"] += idx.size
        t2 = time.perf_counter()
        state = advance(state, jnp.asarray(z), jnp.asarray(status), Xw, Uw, codes, vp_b, cp, track)
        state.k.block_until_ready()
        timings["advance"] += time.perf_counter() - t2
        if progress is not None:
            total = int(np.sum(laps))
            if total != laps_done:
                laps_done = total
                progress(laps_done, B * n_laps)
    # one idle step records every instance's final state
    qp, Xw, Uw = prep(state, codes, vp_b, cp, track)
    zeros = jnp.zeros((B, n_z))
    state = advance(state, zeros, jnp.full(B, -1, jnp.int32), Xw, Uw, codes, vp_b, cp, track)
    return [_to_result(state, i, names[i], timings) for i in range(B)]


def _to_result(state, i, method, timings) -> RunResult:
    s = jax.tree_util.tree_map(lambda a: np.asarray(a[i]), state)
    n_done = int(s.lap)
    n = int(s.k) + 1
    reasons = []
    for lap in range(n_done):
        bits = int(s.reject[lap])
        reasons.append("; ".join(t for b, t in _REJECT_TEXT if bits & b))
    return RunResult(
        X=s.buf_X[:n], U=s.buf_U[:n], s_unwrapped=s.buf_S[:n], e_y=s.buf_EY[:n],
        qp_status=s.buf_status[:n], mode=s.buf_mode[:n], lap_start=s.lap_start[:n_done],
        lap_end=s.lap_end[:n_done], lap_time=s.lap_time[:n_done],
        accepted=s.accepted[:n_done].astype(bool), reject_reason=reasons,
        eta=s.eta_lap[:n_done], method=method, timings=dict(timings),
        failed=engine.FAIL_REASONS[int(s.failed)],
    )  # fmt: skip
