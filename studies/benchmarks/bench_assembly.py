"""What one MPC step's QP assembly costs, piece by piece, on a state of the closed loop.

Run::

    python studies/benchmarks/bench_assembly.py              # paper80, B = 16 and 32
    python studies/benchmarks/bench_assembly.py --batches 16 --track stadium

The driver runs a batch (``mu = linspace(0.6, 1.2, B)``) through the follower laps into the
MPC phase and keeps the state of its 60th MPC step. Each piece of ``prepare`` (the jitted,
vmapped phase that builds the condensed QPs) is then jitted and vmapped on its own and
timed on that state (median of 30 calls, after one compiling call): the whole phase as the
driver calls it, the linearisation, the rollout map ``x = Gx u + gx``, the track rows, the
warm-start shift and the safe-set selection. Two rows time what this code replaced, in the
same process: the Horner evaluation of the ZOH exponential (10 products; now
Paterson-Stockmeyer, 5) and the windowed projection on all three shifts of every segment
(now one where two cannot meet the window). The last lines give the bytes a step sends the
batch solver, dense and lean (``H`` as its diagonal, ``Gx``/``gx`` kept on the JAX side).
"""

# ruff: noqa: E402
from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import jaxdrift
import jaxdrift.vehicle.integrate as integrate
from jaxdrift.control.lmpc import linearize_plan, track_rows
from jaxdrift.qp.condense import rollout_map
from jaxdrift.sim import driver, kernels, loop
from jaxdrift.sim.driver import run_batch
from jaxdrift.track import geometry, stadium

CAPTURE = 60  # the MPC step whose state is timed


def horner_expm(M, order: int = 10, squarings: int = 6):
    """The former evaluation: Horner's 10 products, squarings in a loop."""
    A = M / (2.0**squarings)
    eye = jnp.eye(M.shape[-1], dtype=M.dtype)
    E = eye
    for k in range(order, 0, -1):
        E = eye + (A @ E) / k
    return lax.fori_loop(0, squarings, lambda _, X: X @ X, E)


def capture(B: int, track):
    """The arguments of the driver's prepare call at MPC step CAPTURE of a B batch."""
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(0.6, 1.2, B))
    cp = jaxdrift.ControllerParams()
    run_batch(vp, cp, track, n_laps=4, backend="daqp", max_steps=5)  # compiles the phases
    # the host loop's phases for a batch solver: key (n_laps, max_lap_steps, condensed,
    # model_friction, lean, rate_cost), lean True
    key = next(k for k in driver._CACHE if k[0] != "fused" and len(k) == 6 and k[4])
    fns = driver._CACHE[key]
    prep = fns.prepare
    seen: dict = {}

    def grab(*args):
        seen["n"] = seen.get("n", 0) + 1
        if seen["n"] == CAPTURE:
            seen["args"] = jax.tree_util.tree_map(lambda a: jnp.array(a, copy=True), args)
        return prep(*args)

    driver._CACHE[key] = fns._replace(prepare=grab)
    try:
        follower = 2 * float(track.length) / float(cp.v_follow) / float(cp.Ts)
        run_batch(vp, cp, track, n_laps=4, backend="daqp", max_steps=int(follower) + 2 * CAPTURE)
    finally:
        driver._CACHE[key] = fns
    if "args" not in seen:
        raise RuntimeError(f"the batch reached only {seen.get('n', 0)} MPC steps")
    return prep, seen["args"]


def median_s(fn, *args, n: int = 30) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def rows(B: int, track) -> list[tuple[str, float]]:
    prep, (st, codes, model_b, cp_b, tr) = capture(B, track)
    qp, Xw, Uw = prep(st, codes, model_b, cp_b, tr)
    out = [("prepare, as the driver calls it", median_s(prep, st, codes, model_b, cp_b, tr))]

    def lin(X, U, m, c):
        return linearize_plan(X, U, m, c.Ts)

    lin_b = jax.jit(jax.vmap(lin))
    out.append(("  linearise (ZOH, Paterson-Stockmeyer)", median_s(lin_b, Xw, Uw, model_b, cp_b)))
    current = integrate.expm_taylor
    integrate.expm_taylor = horner_expm
    try:
        old = jax.jit(jax.vmap(lambda X, U, m, c: lin(X, U, m, c)))
        out.append(("  linearise, former Horner ZOH", median_s(old, Xw, Uw, model_b, cp_b)))
    finally:
        integrate.expm_taylor = current
    A, Bk, c = lin_b(Xw, Uw, model_b, cp_b)
    out.append(("  rollout map", median_s(jax.jit(jax.vmap(rollout_map)), A, Bk, c, Xw[:, 0])))
    s_t = jnp.mod(st.plant.s_unw, tr.length)

    def rows_of(single: bool):
        geometry._SINGLE_SHIFT = single  # read when traced
        try:
            f = jax.jit(jax.vmap(lambda X, s, c: track_rows(X, s, tr, c.Ts)))
            return median_s(f, Xw, s_t, cp_b)
        finally:
            geometry._SINGLE_SHIFT = True

    out.append(("  track rows (one shift per segment)", rows_of(True)))
    out.append(("  track rows, former three shifts", rows_of(False)))
    ws = jax.jit(jax.vmap(kernels.warm_start))
    plan = (st.ctrl.plan_X, st.ctrl.plan_U, st.ctrl.need_plan, st.plant.x, model_b, cp_b)
    out.append(("  warm-start shift", median_s(ws, *plan)))

    i_psi = model_b.model.index("psi")

    def select(st, cp):
        laps = loop.stored_laps(st.book)
        parts = [
            loop.record_window(st, laps[j], 3.0, 0.1, cp.n_ss, tr.length, i_psi)
            for j in range(laps.shape[0])
        ]
        return jnp.concatenate([p[0] for p in parts]), jnp.concatenate([p[1] for p in parts])

    out.append(("  safe-set selection", median_s(jax.jit(jax.vmap(select)), st, cp_b)))
    dense_prep = jax.jit(
        jax.vmap(partial(loop.prepare, condensed=True), in_axes=(0, 0, 0, 0, None))
    )
    dense = dense_prep(st, codes, model_b, cp_b, tr)[0]
    for name, q in (("MB to the host per step, dense QP", dense), ("MB, lean QP", qp[0])):
        out.append((name, sum(np.asarray(a).nbytes for a in jax.device_get(q) if a is not None)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--track", choices=["paper80", "stadium"], default="paper80")
    args = ap.parse_args()
    track = jaxdrift.paper80() if args.track == "paper80" else stadium()
    print(
        f"track {args.track} ({track.num_segments} segments), N = 25, state of MPC step "
        f"{CAPTURE}; us per instance (median of 30 calls)\n"
    )
    results = {B: rows(B, track) for B in args.batches}
    names = [name for name, _ in results[args.batches[0]]]
    print("| piece | " + " | ".join(f"B = {B}" for B in args.batches) + " |")
    print("|---|" + "---:|" * len(args.batches))
    for i, name in enumerate(names):
        if name.startswith("MB"):  # bytes of the whole batch
            cells = [f"{results[B][i][1] / 1e6:.1f}" for B in args.batches]
        else:  # seconds per batch -> us per instance
            cells = [f"{results[B][i][1] / B * 1e6:.1f}" for B in args.batches]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
