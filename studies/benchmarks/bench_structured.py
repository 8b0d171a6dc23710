"""Per-QP time of the structured backend vs DAQP on recorded BE-LMPC QPs, same process.

Run::

    python studies/benchmarks/bench_structured.py [--steps 700]

Two recorded sets (condensed, lean: ``H`` as its diagonal, no ``Gx``, as the driver sends):

- ``follower``: the 50 QPs of ``bench_qp.record_sequence`` (paper80, mu = 0.6, a path
  follower's plans every 8th step; its safe set is one straight run stored twice);
- ``closed loop``: what the driver hands its batch solver on the stadium, two instances
  (mu = 0.6 and 1.0), from the first MPC step to ``--steps`` control steps.

For a batch of B slots, slot s follows one recorded instance's sequence from its own
offset, and each call advances every slot one recorded step (so warm starts see the
step-to-step change of the closed loop). Rows, per QP (call time / B, median of the calls):

- ``structured (jit)``: the jitted, vmapped solver alone on device-resident inputs,
  blocked (KKT check included, no fallback);
- ``structured (backend)``: ``StructuredBackend.solve_condensed_batch`` with numpy in,
  transfers and the DAQP fallback included (the host path);
- ``structured (lanes)``: ``StructuredBackend.solve_condensed_lanes`` on the same batches
  left on the device (what the driver pays: gather, solve, the solution to the host, the
  fallback); its solutions are asserted equal to the host path's, bit for bit;
- ``daqp cold`` / ``daqp warm``: ``DaqpBackend.solve_condensed_batch`` without and with
  warm starts over the same calls.

Fallbacks and KKT failures are the structured backend's counters over all its calls;
errors are against cold DAQP on the same QPs (relative objective, max |u - u_daqp|).

Then closed-loop runs (``--runs``, default B = 16 and 64; the set-up of bench_engine.py:
stadium, ``mu = linspace(0.6, 1.2, B)``, BE-LMPC, ``n_laps = 6``, stopped ``--mpc-steps``
control steps into the MPC phase), each backend in this process, one after the other:
``daqp`` (warm-started, the default), ``structured`` as the driver calls it (the batch
stays in JAX: ``solve_condensed_lanes``) and ``structured, host path`` (the same backend
handed numpy copies, ``solve_condensed_batch``). Each is run once up to a few MPC steps
first, so that its compiles (driver phases, solver buckets) are out of the window. Rows:
wall time per instance-step over the MPC window (from the ``SKIP``-th step with a solve to
the last; prepare, solve, plant and host work together), the solve phase's share of it
(the driver's ``timings``), the ratio to DAQP's, and the run's counters of the structured
backend (``timings.qp``: fallbacks / solves, KKT failures). Noisy on a shared machine:
the load is printed with each row.

``--fused [B ...]`` (default 16 64) prints only the fused-step rows (:func:`fused_rows`):
``structured_jit`` (prepare, solve and advance in one jitted while loop, no host round
trip per step) against the host loop with DAQP and with ``structured``, timed the same
way for all three (by difference of two runs, so every cost of a step is in it).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdrift
from jaxdrift.qp import get_backend
from jaxdrift.qp.backends import structured as st
from jaxdrift.qp.condense import CondensedQP, condense_batch
from jaxdrift.sim.timings import Timings

CALLS = 24


def follower_set():
    """The follower QPs (lean) and the instance sequences they form (one)."""
    from bench_qp import record_sequence

    from jaxdrift.control.layout import stage_structure
    from jaxdrift.qp import QPData

    qps, N, M = record_sequence()
    batch = QPData(*(jnp.stack(a) for a in zip(*qps, strict=True)))
    cqp = CondensedQP(
        *(np.asarray(a) for a in jax.device_get(condense_batch(batch, stage_structure(N, M))))
    )
    lean = cqp._replace(H=np.diagonal(cqp.H, axis1=1, axis2=2).copy(), Gx=None, gx=None)
    return lean, [np.arange(lean.f.shape[0])]


def closed_loop_set(steps: int):
    """The QPs the driver hands a batch solver (stadium, two instances), and each
    instance's sequence of indices into them."""
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.track import stadium

    daqp = get_backend("daqp")
    seen = []

    class Recorder:
        name, form, runs_on, solves = "daqp", "condensed", "host", "batch"
        solve, solve_condensed, warm_starts = daqp.solve, daqp.solve_condensed, daqp.warm_starts

        def solve_condensed_batch(self, cqp, slots, warm, fresh):
            if len(slots) == 2:
                seen.append(CondensedQP(*(None if a is None else np.array(a) for a in cqp)))
            return daqp.solve_condensed_batch(cqp, slots, warm, fresh)

    vp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0]))
    run_batch(
        vp, jaxdrift.ControllerParams(), stadium(), n_laps=4, backend=Recorder(), max_steps=steps
    )

    def batched(a, single_ndim):  # is_eq and c0 may come without the batch axis
        a = np.asarray(a)
        return np.broadcast_to(a, (2, *a.shape)) if a.ndim == single_ndim else a

    single = {"is_eq": 1, "c0": 0}
    names = ("H", "f", "Aineq", "lo", "hi", "is_eq", "lb", "ub", "c0")
    fields = {
        n: np.concatenate([batched(getattr(s, n), single.get(n, -1)) for s in seen]) for n in names
    }
    lean = CondensedQP(**fields, Gx=None, gx=None)
    k = lean.f.shape[0]
    return lean, [np.arange(0, k, 2), np.arange(1, k, 2)]


def calls(seqs, B: int):
    """Per call, the QP index of each of the B slots (slot s: sequence s % len, offset)."""
    out = []
    for t in range(CALLS):
        row = []
        for s in range(B):
            seq = seqs[s % len(seqs)]
            row.append(seq[(t + 3 * (s // len(seqs))) % len(seq)])
        out.append(np.array(row))
    return out


def take(qp: CondensedQP, rows) -> CondensedQP:
    return CondensedQP(
        *(None if a is None else np.ascontiguousarray(np.asarray(a)[rows]) for a in qp)
    )


def bench(lean: CondensedQP, seqs, B: int):
    sizes = st.Sizes.of(lean.f.shape[1], lean.Aineq.shape[1])
    N, M = sizes.N, sizes.M
    plan = calls(seqs, B)
    batches = [take(lean, rows) for rows in plan]
    solver = st.batch_solver(N, M)
    device = [jax.device_put(b._replace(is_eq=None)) for b in batches]
    on_device = [jax.device_put(b) for b in batches]  # as the driver's prepare leaves them
    jax.block_until_ready(solver(device[0]))  # compile
    t_jit = []
    for d in device:
        t0 = time.perf_counter()
        jax.block_until_ready(solver(d))
        t_jit.append(time.perf_counter() - t0)

    def run(backend, warm_state, lanes=False):
        times, sols = [], []
        slots = np.arange(B)
        for t, b in enumerate(on_device if lanes else batches):
            fresh = np.full(B, t == 0)
            t0 = time.perf_counter()
            call = backend.solve_condensed_lanes if lanes else backend.solve_condensed_batch
            sols.append(call(b, slots, warm_state, fresh))
            times.append(time.perf_counter() - t0)
        return times, sols

    sb = get_backend("structured")
    run(sb, sb.warm_starts(B))  # the batch call's own first-use costs
    warm = sb.warm_starts(B)
    t_sb, sol_sb = run(sb, warm)
    run(sb, sb.warm_starts(B), lanes=True)
    t_lanes, sol_lanes = run(sb, sb.warm_starts(B), lanes=True)
    assert all(np.array_equal(a.z, b.z) for a, b in zip(sol_lanes, sol_sb, strict=True))
    cold_daqp = get_backend("daqp", warm_start=False)
    t_cold, sol_cold = run(cold_daqp, cold_daqp.warm_starts(B))
    warm_daqp = get_backend("daqp")
    t_warm, _ = run(warm_daqp, warm_daqp.warm_starts(B))

    obj_err, u_err = 0.0, 0.0
    for b, s, r in zip(batches, sol_sb, sol_cold, strict=True):
        J = np.einsum("km,km->k", s.z, 0.5 * b.H * s.z + b.f) + b.c0
        Jr = np.einsum("km,km->k", r.z, 0.5 * b.H * r.z + b.f) + b.c0
        obj_err = max(obj_err, float(np.max(np.abs(J - Jr) / np.maximum(1.0, np.abs(Jr)))))
        u_err = max(u_err, float(np.abs(s.z[:, : 2 * N] - r.z[:, : 2 * N]).max()))
    per = {
        name: 1e3 * statistics.median(t) / B
        for name, t in (
            ("structured (jit)", t_jit),
            ("structured (backend)", t_sb),
            ("structured (lanes)", t_lanes),
            ("daqp cold", t_cold),
            ("daqp warm", t_warm),
        )
    }
    return per, warm.counts, obj_err, u_err


SKIP = 3  # MPC steps left out of each closed-loop window (first calls, plan refresh)


class _Stop(Exception):
    """Ends a warm-up run once its MPC steps have compiled what the timed run needs."""


class Timed:
    """Backend wrapper for the closed-loop rows: at each batch solve, the wall time, the
    driver's ``timings`` and the number of instances; ``host_path`` hides
    ``solve_condensed_lanes`` so that the driver sends numpy copies; ``stop_after``: raise
    :class:`_Stop` after that many solves (warm-up)."""

    def __init__(self, inner, timings, host_path=False, stop_after=None):
        self.inner, self.timings, self.stop_after, self.marks = inner, timings, stop_after, []
        self.name, self.form, self.runs_on, self.solves = inner.name, "condensed", "host", "batch"
        self.solve, self.solve_condensed = inner.solve, inner.solve_condensed
        self.warm_starts = inner.warm_starts
        if not host_path and hasattr(inner, "solve_condensed_lanes"):
            self.solve_condensed_lanes = lambda *a: self._mark(inner.solve_condensed_lanes, *a)

    def _mark(self, fn, qp, slots, *rest):
        if self.stop_after is not None and len(self.marks) >= self.stop_after:
            raise _Stop
        self.marks.append((time.perf_counter(), self.timings.as_dict(), len(slots)))
        return fn(qp, slots, *rest)

    def solve_condensed_batch(self, *args):
        return self._mark(self.inner.solve_condensed_batch, *args)


def closed_loop_rows(batches, mpc_steps: int):
    """Per instance-step wall time of closed-loop runs, structured vs DAQP (module doc)."""
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.track import stadium

    cp, track = jaxdrift.ControllerParams(), stadium()
    variants = (("daqp", "daqp", False), ("structured", "structured", False),
                ("structured, host path", "structured", True))  # fmt: skip
    print(
        f"\nclosed loop: stadium, BE-LMPC, mu = linspace(0.6, 1.2, B), {mpc_steps} MPC steps "
        f"(window from the {SKIP + 1}th), {os.cpu_count()} cores\n"
    )
    print(
        "| B | backend | ms / instance-step | solve % | vs daqp | fallbacks / solves | "
        "KKT failures | load |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for B in batches:
        vp = jaxdrift.VehicleParams(mu=jnp.linspace(0.6, 1.2, B))
        first_mpc, base = None, None
        for label, name, host_path in variants:
            warm_up = Timings()
            probe = Timed(get_backend(name), warm_up, host_path, stop_after=SKIP + 2)
            try:
                run_batch(vp, cp, track, n_laps=6, backend=probe, timings=warm_up)
            except _Stop:
                pass
            first_mpc = probe.marks[0][1]["loop_steps"] if first_mpc is None else first_mpc
            timings = Timings()
            solver = Timed(get_backend(name), timings, host_path)
            run_batch(
                vp,
                cp,
                track,
                n_laps=6,
                backend=solver,
                timings=timings,
                max_steps=first_mpc + mpc_steps,
            )
            (t0, a, _), (t1, b, _) = solver.marks[SKIP], solver.marks[-1]
            qps = sum(k for _, _, k in solver.marks[SKIP:-1])
            ms = 1e3 * (t1 - t0) / qps
            solve = 100 * (b["solve"] - a["solve"]) / (t1 - t0)
            base = ms if base is None else base
            if "qp_solves" in timings.as_dict():
                n, f = timings.qp["solves"], timings.qp["fallbacks"]
                fb = f"{f} / {n} ({100 * f / max(n, 1):.1f} %)"
                kkt = str(timings.qp["kkt_failures"])
            else:
                fb, kkt = "-", "-"
            print(
                f"| {B} | {label} | {ms:.3f} | {solve:.0f} | {base / ms:.2f}x | {fb} | {kkt} | "
                f"{os.getloadavg()[0]:.2f} |",
                flush=True,
            )


def _run_to(vp, cp, track, name, steps):
    """Wall time and timings of a run stopped after ``steps`` control steps."""
    from jaxdrift.sim.driver import run_batch

    timings = Timings()
    t0 = time.perf_counter()
    run_batch(vp, cp, track, n_laps=6, backend=get_backend(name), timings=timings, max_steps=steps)
    return time.perf_counter() - t0, timings.as_dict()


def fused_rows(batches, mpc_steps: int):
    """Per instance-step wall time of the fused step (``structured_jit``: prepare, solve
    and advance in one jitted while loop, ``runs_on = "jit"``) against the host loop with
    DAQP and with the structured backend, same process, one batch size after the other.

    Every variant is timed by difference: a run stopped ``SKIP`` steps into the MPC phase
    and one stopped ``mpc_steps`` later (both after a warm-up run that compiled what they
    use), so the window's wall time holds every cost of a step (prepare, solve, advance,
    host glue, transfers, the fallback's callbacks), divided by the QPs solved in it.
    """
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.track import stadium

    cp, track = jaxdrift.ControllerParams(), stadium()
    variants = (("daqp (host loop)", "daqp"), ("structured (host loop)", "structured"),
                ("structured_jit (fused)", "structured_jit"))  # fmt: skip
    print(
        f"\nfused step: stadium, BE-LMPC, mu = linspace(0.6, 1.2, B), {mpc_steps} MPC steps "
        f"timed by difference, {os.cpu_count()} cores\n"
    )
    print(
        "| B | backend | ms / instance-step | vs daqp | vs structured | fallbacks / solves | load |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|")
    for B in batches:
        vp = jaxdrift.VehicleParams(mu=jnp.linspace(0.6, 1.2, B))
        warm_up = Timings()
        probe = Timed(get_backend("daqp"), warm_up, stop_after=1)
        try:  # the first MPC step (the same for every backend: the follower drives before)
            run_batch(vp, cp, track, n_laps=6, backend=probe, timings=warm_up)
        except _Stop:
            pass
        first = probe.marks[0][1]["loop_steps"]
        per = {}
        for label, name in variants:
            _run_to(vp, cp, track, name, first + SKIP + 2)  # compiles
            t_a, a = _run_to(vp, cp, track, name, first + SKIP)
            t_b, b = _run_to(vp, cp, track, name, first + SKIP + mpc_steps)
            per[name] = 1e3 * (t_b - t_a) / (b["steps"] - a["steps"])
            if "qp_solves" in b:
                n, f = b["qp_solves"], b["qp_fallbacks"]
                fb = f"{f} / {n} ({100 * f / max(n, 1):.1f} %)"
            else:
                fb = "-"
            rel = [
                f"{per[k] / per[name]:.2f}x" if k in per else "-" for k in ("daqp", "structured")
            ]
            print(
                f"| {B} | {label} | {per[name]:.3f} | {rel[0]} | {rel[1]} | {fb} | "
                f"{os.getloadavg()[0]:.2f} |",
                flush=True,
            )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=700, help="closed-loop control steps")
    parser.add_argument(
        "--runs",
        type=int,
        nargs="*",
        default=[16, 64],
        help="batch sizes of the closed-loop runs (none: skip them)",
    )
    parser.add_argument("--mpc-steps", type=int, default=100, help="MPC steps of each run")
    parser.add_argument("--runs-only", action="store_true", help="only the closed-loop runs")
    parser.add_argument(
        "--fused",
        type=int,
        nargs="*",
        default=None,
        help="only the fused rows, at these batch sizes (none: 16 64)",
    )
    args = parser.parse_args()
    if args.fused is not None:
        fused_rows(args.fused or [16, 64], args.mpc_steps)
        return
    if args.runs_only:
        closed_loop_rows(args.runs, args.mpc_steps)
        return
    sets = {"follower": follower_set(), "closed loop": closed_loop_set(args.steps)}
    print(f"{jax.devices()[0].device_kind}; {CALLS} calls per row, median call time / B\n")
    print(
        "| set | B | structured (jit) ms | structured (backend) ms | structured (lanes) ms | "
        "daqp cold ms | daqp warm ms | fallbacks | KKT failures | max rel obj err | "
        "max u err |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, (lean, seqs) in sets.items():
        for B in (16, 64):
            per, counts, obj_err, u_err = bench(lean, seqs, B)
            fb = f"{counts['fallbacks']}/{counts['solves']} ({counts['flagged']} flagged)"
            print(
                f"| {name} ({lean.f.shape[0]} QPs) | {B} | "
                + " | ".join(f"{per[k]:.3f}" for k in per)
                + f" | {fb} | {counts['kkt_failures']} | "
                f"{obj_err:.1e} | {u_err:.1e} |"
            )
    if args.runs:
        closed_loop_rows(args.runs, args.mpc_steps)


if __name__ == "__main__":
    main()
