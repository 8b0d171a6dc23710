"""Per-solve time of the QP backends on one recorded sequence of BE-LMPC QPs.

Run::

    python studies/benchmarks/bench_qp.py

The sequence: 50 QPs (N = 25, M = 32, n = 269) built by ``prepare_mpc`` every 8th step
of a 400-step path-follower run on paper80 (mu = 0.6), the set-up of ``tests/test_lmpc``.
Rows:

- ``clarabel`` / ``piqp``: ``backend.solve(QPData)`` on the full sparse QP, numpy in,
  conversion included (what the control loop pays);
- ``daqp (condensed)``: ``DaqpBackend.solve_condensed`` on one instance sliced out of a
  JAX-condensed batch (113 variables), expansion to the full z included;
- ``condense (JAX, vmap B=64)``: ``condense_batch`` over 64 instances (the 50, cycled),
  time per call / 64; inputs already on the device, outputs blocked and fetched;
- ``daqp (QPData)``: ``DaqpBackend.solve`` on the full QPData (condensed per call by a
  single-instance jit; the generic path, dispatch and transfers included).

Times: best of 5 repeats per QP, then median / mean / max over the sequence.
Errors: relative objective error ``|J - J_ref| / max(1, |J_ref|)`` and max state error
``|x - x_ref|`` vs Clarabel, maximum over the sequence. Noisy on a shared machine.
"""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdrift
from jaxdrift.control.layout import stage_structure
from jaxdrift.control.lmpc import layout
from jaxdrift.qp import QPData, QPStatus, get_backend
from jaxdrift.qp.condense import CondensedQP, condense_batch
from jaxdrift.sim import kernels

STEPS = range(6, 400, 8)  # 50 control steps
REPEATS = 5
B = 64


def record_sequence():
    """The recorded QPs as a list of numpy :class:`QPData`, and ``(N, M)``."""
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()

    x0 = jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0])
    X, S, U = kernels.follower_trajectory(x0, vp, cp, track, 400)
    safe_set = kernels.follower_safe_set(X, S, 420)

    @jax.jit
    def qp_at(k):
        return kernels.follower_mpc_problem(k, X, S, U, safe_set, vp, cp, track)[0]

    lay = layout(cp)
    return [QPData(*(np.asarray(a) for a in qp_at(k))) for k in STEPS], lay.N, lay.M


def best_time(fn):
    """(result, best wall time in s over REPEATS calls)."""
    best, out = np.inf, None
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main():
    qps, N, M = record_sequence()
    clarabel, piqp, daqp = (get_backend(name) for name in ("clarabel", "piqp", "daqp"))
    # a full QPData is condensed by its stage structure, as the driver hands it over
    # (without it DaqpBackend.solve refuses the QP, and the row timed that refusal)
    daqp.structure = stage_structure(N, M)

    # condensing in JAX: one vmapped call over B instances
    batch = QPData(*(jnp.stack(a)[np.arange(B) % len(qps)] for a in zip(*qps, strict=True)))
    jax.block_until_ready(condense_batch(batch, stage_structure(N, M)))  # compile
    cond_t = []
    for _ in range(20):
        t0 = time.perf_counter()
        cb = jax.device_get(condense_batch(batch, stage_structure(N, M)))
        cond_t.append((time.perf_counter() - t0) / B)
    cb = CondensedQP(*(np.asarray(a) for a in cb))

    names = ("clarabel", "piqp", "daqp (condensed)", "daqp (QPData)")
    rows = {name: ([], [], []) for name in names}
    for i, d in enumerate(qps):
        ref, t = best_time(lambda d=d: clarabel.solve(d))
        assert ref.status == QPStatus.SOLVED, f"clarabel failed on QP {i}"
        ci = CondensedQP(*(a[i] for a in cb))
        cases = {
            "clarabel": (ref, t),
            "piqp": best_time(lambda d=d: piqp.solve(d)),
            "daqp (condensed)": best_time(lambda ci=ci: daqp.solve_condensed(ci)),
            "daqp (QPData)": best_time(lambda d=d: daqp.solve(d)),
        }
        for name, (sol, dt) in cases.items():
            times, obj_err, x_err = rows[name]
            times.append(dt)
            if sol.status != QPStatus.SOLVED:
                obj_err.append(np.inf)
                x_err.append(np.inf)
                continue
            obj_err.append(abs(sol.objective - ref.objective) / max(1.0, abs(ref.objective)))
            x_err.append(np.abs(sol.x[: 6 * (N + 1)] - ref.x[: 6 * (N + 1)]).max())

    ms = 1e3
    print(
        f"{len(qps)} QPs, n = {qps[0].q.shape[0]} (full), {cb.f.shape[-1]} (condensed), "
        f"{cb.Aineq.shape[-2]} general rows; {jax.devices()[0].device_kind}\n"
    )
    print("| backend | median ms | mean ms | max ms | max rel obj err | max abs x err |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, (times, obj_err, x_err) in rows.items():
        print(
            f"| {name} | {ms * statistics.median(times):.3f} | {ms * np.mean(times):.3f} | "
            f"{ms * max(times):.3f} | {max(obj_err):.1e} | {max(x_err):.1e} |"
        )
    print(
        f"| condense (JAX, vmap B={B}), per instance | {ms * statistics.median(cond_t):.3f} | "
        f"{ms * np.mean(cond_t):.3f} | {ms * max(cond_t):.3f} | - | - |"
    )


if __name__ == "__main__":
    main()
