"""Does an instance's result depend on how the batch around it is laid out? Per operation
family of one closed-loop step, and for whole closed loops.

Run::

    python studies/benchmarks/layout_bits.py                 # families, then closed loops
    python studies/benchmarks/layout_bits.py --families      # per family only (~3 min)
    python studies/benchmarks/layout_bits.py --loops daqp structured_jit --laps 3
    python studies/benchmarks/layout_bits.py --probes        # small jitted probes of XLA ops

Each family is one instance's function (the loop's own code: refresh_plan, warm start,
linearisation, QP assembly, safe-set selection, plant step, lap rules, each QP backend's
solve), evaluated as the driver evaluates it: jitted and vmapped over a batch. The
reference is the instance alone (batch width 1); it is then put at lane 0 and at the last
lane of batches of width 2, 3, 4, 8, 16, 64 whose other lanes hold other instances, and the
table says whether its outputs are the same bits, with the largest difference in ulp and
relative terms over all its outputs. Inputs are real loop states of 16 instances (stadium,
``mu = linspace(0.6, 1.2, 16)``), taken in the follower laps and in the MPC phase.

The closed loops run ``run_batch`` with the instance alone and at lane 0 and the last lane
of wider batches (same other instances), and compare every field of its lap book and
record, and its sample count.

``--probes`` narrows a difference down to XLA operations: elementwise transcendental
functions at array lengths around the vector width, small batched matrix products,
reductions; each prints the widths at which one element's bits change.

Set ``XLA_FLAGS`` (e.g. ``--xla_cpu_max_isa=AVX``) before starting to measure another
instruction set; ``--dump FILE`` saves the closed loops' results (npz) for a comparison
across such runs (``--compare A.npz B.npz``).
"""

# ruff: noqa: E402
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import platform
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

import jaxdrift
from jaxdrift.control.layout import layout, stage_structure
from jaxdrift.params import broadcast
from jaxdrift.qp import get_backend
from jaxdrift.qp.lanes import LANE_WIDTH, group_rows
from jaxdrift.sim import driver, kernels, loop
from jaxdrift.sim.stop import StopRule
from jaxdrift.track import stadium

WIDTHS = (2, 3, 4, 8, 16, 64)
N_SRC = 16
TARGET = 5  # the instance followed through the layouts
GROUPED = False  # --grouped: every call on LANE_WIDTH rows, as the driver makes them
MU = (0.6, 1.2)


# ----------------------------------------------------------------------------- comparison
def ulp_diff(a, b) -> int:
    """Largest distance in units of the last place between two float64 arrays (NaN = NaN,
    equal infinities equal); exact for other dtypes (0 or 1)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != np.float64:
        return int(np.any(a != b))
    both_nan = np.isnan(a) & np.isnan(b)
    ia, ib = a.view(np.int64), b.view(np.int64)
    # map the sign-magnitude encoding onto a monotone integer line
    oa = np.where(ia < 0, np.int64(-(2**63)) - ia, ia)
    ob = np.where(ib < 0, np.int64(-(2**63)) - ib, ib)
    d = np.abs(oa.astype(object) - ob.astype(object)) if a.size else np.zeros(0)
    d = np.where(both_nan, 0, d)
    return int(np.max(d)) if np.size(d) else 0


def rel_diff(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    if not np.issubdtype(a.dtype, np.floating):
        return float(np.any(a != b))
    ok = np.isfinite(a) & np.isfinite(b)
    bad = ~ok & ~((a == b) | (np.isnan(a) & np.isnan(b)))
    if np.any(bad):
        return float("inf")
    if not ok.any():
        return 0.0
    den = np.maximum(np.abs(a[ok]), np.abs(b[ok]))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(den > 0, np.abs(a[ok] - b[ok]) / np.where(den > 0, den, 1.0), 0.0)
    return float(np.max(r))


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype == np.float64:
        return bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
    return bool(np.array_equal(a, b))


def compare_trees(ref, other):
    """(equal bits, max ulp, max relative difference, leaves that differ) over two pytrees."""
    la, lb = jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(other)
    eq, ulp, rel, n_bad = True, 0, 0.0, 0
    for a, b in zip(la, lb, strict=True):
        if not same_bits(a, b):
            eq, n_bad = False, n_bad + 1
            if np.shape(a) == np.shape(b):
                ulp, rel = max(ulp, ulp_diff(a, b)), max(rel, rel_diff(a, b))
            else:
                ulp, rel = -1, float("inf")
    return eq, ulp, rel, n_bad


# ----------------------------------------------------------------------------- inputs
def _take(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


def source_batch(n=N_SRC):
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, n))
    cp = jaxdrift.ControllerParams()
    return vp, cp, stadium()


def collect_states(n_laps=4, max_lap_steps=3000, mpc_after=(10,), follower_at=(300,)):
    """Loop states of the source batch (host numpy pytrees) at follower steps and at MPC
    steps (``mpc_after`` steps after the first one), with each step's QP solution (DAQP),
    driven by the driver's own phases. Returns ``{label: (state, z, status)}`` and the
    parameters."""
    vp, cp, track = source_batch()
    B = N_SRC
    plant, model, cp_b = broadcast(vp, B), broadcast(vp, B), broadcast(cp, B)
    codes = jnp.zeros(B, jnp.int32)
    rule = broadcast(StopRule(), B)
    K = loop.record_length(cp, n_laps, max_lap_steps)
    state = jax.vmap(lambda c: loop.init_state(track, c, n_laps, K))(cp_b)
    state = jax.tree_util.tree_map(lambda a: jnp.array(a, copy=True), state)
    fns = driver._compiled(n_laps, max_lap_steps, True, "scalar", True)
    prep, refresh = fns.prepare, fns.refresh
    solver = get_backend("daqp")
    structure = stage_structure(layout(cp).N, layout(cp).M)
    warm = solver.warm_starts(B, structure=structure)
    n_z = layout(cp).n
    solved_before, lap_before = np.zeros(B, bool), np.zeros(B, np.int64)
    out, first_mpc, k = {}, None, 0
    idle = (jnp.zeros((B, cp.N + 1, 6)), jnp.zeros((B, cp.N, 2)))
    last = max(mpc_after)
    while True:
        flags = np.asarray(driver._flags(state))
        need, active, laps = flags[:, 1] == 1, flags[:, 2] == 1, flags[:, 3]
        if np.any(need & active):
            state = refresh(state, model, cp_b, track)
        idx = np.flatnonzero(active)
        z, status = jnp.zeros((B, n_z)), np.full(B, -1, np.int32)
        Xw, Uw = idle
        if idx.size:
            if first_mpc is None:
                first_mpc = k
            (qp, rollout), Xw, Uw = prep(state, codes, model, cp_b, track)
            fresh = ~solved_before[idx] | need[idx] | (laps[idx] != lap_before[idx])
            arrays = type(qp)(
                *(None if a is None else np.asarray(a)[idx] for a in jax.device_get(qp))
            )
            sol = solver.solve_condensed_batch(arrays, idx, warm, fresh)
            y = np.zeros((B, sol.z.shape[1]))
            status[idx], y[idx] = sol.status, sol.z
            z = driver._expand(*rollout, y)
        snap = None
        if k in follower_at:
            snap = f"follower step {k}"
        if first_mpc is not None and k - first_mpc in mpc_after:
            snap = f"MPC step +{k - first_mpc}"
        if snap:
            out[snap] = (jax.device_get(state), np.asarray(z), status.copy())
        solved_before, lap_before = status == 0, laps
        state = fns.advance(
            state,
            jnp.asarray(z),
            jnp.asarray(status),
            Xw,
            Uw,
            codes,
            plant,
            model,
            cp_b,
            track,
            rule,
        )
        k += 1
        if first_mpc is not None and k - first_mpc > last:
            break
    return out, (plant, model, cp_b, codes, rule, track)


def layouts(widths=WIDTHS):
    """(width, lane) pairs: the reference (1, 0), then lane 0 and the last lane of each."""
    return [(1, 0)] + [(w, lane) for w in widths for lane in sorted({0, w - 1})]


def lane_indices(w, lane, target=TARGET, n=N_SRC):
    """Source rows of a batch of width ``w`` with ``target`` at ``lane``, others around it."""
    others = [i for i in range(n) if i != target]
    rows = [others[j % len(others)] for j in range(w - 1)]
    rows.insert(lane, target)
    return np.array(rows)


def measure(name, fn, batched_args, unbatched=(), widths=WIDTHS, show=True):
    """``fn(*lane_args, *unbatched)`` jitted and vmapped over batches of each layout; the
    target instance's outputs compared with its outputs alone and with those at lane 0 of
    the narrowest batch (``widths[0]``). Returns the table rows."""
    nb = len(batched_args)
    f = jax.jit(
        jax.vmap(lambda *a: fn(*a[:nb], *a[nb:]), in_axes=(0,) * nb + (None,) * len(unbatched))
    )
    outs = {}
    for w, lane in layouts(widths):
        idx = lane_indices(w, lane)
        if GROUPED:  # as the engine calls it: groups of LANE_WIDTH rows, the last padded
            idx = group_rows(idx).reshape(-1)
        args = [_take(a, idx) for a in batched_args]
        if GROUPED:
            parts = [
                f(*_take(args, slice(g, g + LANE_WIDTH)), *unbatched)
                for g in range(0, len(idx), LANE_WIDTH)
            ]
            out = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *jax.device_get(parts))
        else:
            out = jax.device_get(f(*args, *unbatched))
        outs[w, lane] = _take(out, lane)
    rows = table_rows(outs, widths)
    if show:
        print_rows(name, rows)
    return rows


def table_rows(outs, widths=WIDTHS):
    """Rows ``(w, lane, equal, ulp, rel, n_leaves, equal to the narrowest batch)``."""
    ref, wide = outs[1, 0], outs[widths[0], 0]
    return [
        (w, lane) + compare_trees(ref, out) + (compare_trees(wide, out)[0],)
        for (w, lane), out in outs.items()
        if w > 1
    ]


def print_rows(name, rows):
    eq = all(r[2] for r in rows)
    moved = [f"{w}/{lane}" for w, lane, e, *_ in rows if not e]
    ulp = max((r[3] for r in rows), default=0)
    rel = max((r[4] for r in rows), default=0.0)
    among = all(r[6] for r in rows)
    print(
        f"| {name} | {'yes' if eq else 'no'} | {ulp if not eq else 0} | {rel:.1e} | "
        f"{', '.join(moved) or '-'} | {'yes' if among else 'no'} |",
        flush=True,
    )


# ----------------------------------------------------------------------------- families
def families(states, params, backends=("daqp", "clarabel", "structured", "structured_jit")):
    plant, model, cp_b, codes, rule, track = params
    cp0 = _take(cp_b, 0)
    n_laps, mls = 4, 3000
    print(
        "\nper operation family: the target instance alone against lane 0 and the last "
        f"lane of batches of width {', '.join(map(str, WIDTHS))} (w/lane listed where its "
        "bits moved)\n"
    )
    print(
        "| family | equal bits | max ulp | max rel. diff | layouts that moved | "
        f"batches of width >= {WIDTHS[0]} equal |"
    )
    print("|---|---|---:|---:|---|---|")
    for label, (state, z, status) in states.items():
        S = state
        mpc = label.startswith("MPC")
        print(f"| **{label}** | | | | | |")
        if mpc:
            measure(
                "refresh_plan (follower rollout)",
                lambda s, m, c, t: (
                    loop.refresh_plan(
                        s._replace(ctrl=s.ctrl._replace(need_plan=jnp.array(True))), m, c, t
                    ).ctrl
                ),
                (S, model, cp_b),
                (track,),
            )
        else:
            measure(
                "follower input",
                lambda s, m, c, t: kernels.follower_input(
                    s.plant.x,
                    jnp.mod(s.plant.s_unw, t.length),
                    s.ctrl.delta_prev,
                    c.v_follow,
                    m,
                    c,
                    t,
                ),
                (S, model, cp_b),
                (track,),
            )
        measure(
            "plant step (RK4, 10 substeps)",
            lambda s, p, c: p.model.step(s.plant.x, jnp.array([0.3, 0.05]), p, c.Ts, c.n_substeps),
            (S, plant, cp_b),
        )
        measure(
            "track projection (windowed)",
            lambda s, t: t._project_windowed(
                s.plant.x[0] + 0.1, s.plant.x[1] - 0.05, jnp.mod(s.plant.s_unw, t.length), 3.0
            ),
            (S,),
            (track,),
        )
        measure(
            "plant step + projection",
            lambda s, p, c, t: kernels.step_and_project(
                s.plant.x, jnp.array([0.3, 0.05]), jnp.mod(s.plant.s_unw, t.length), p, c, t
            ),
            (S, plant, cp_b),
            (track,),
        )
        if not mpc:
            measure(
                "advance (follower step, whole)",
                lambda s, z, st, m, p, c, r, t: loop.advance(
                    s,
                    z,
                    st,
                    jnp.zeros((cp0.N + 1, 6)),
                    jnp.zeros((cp0.N, 2)),
                    0,
                    n_laps,
                    mls,
                    p,
                    m,
                    c,
                    t,
                    r,
                ),
                (S, z, status, model, plant, cp_b, rule),
                (track,),
            )
            continue

        def warm(s, m, c, t):
            st = s.plant
            return kernels.warm_start(
                s.ctrl.plan_X,
                s.ctrl.plan_U,
                s.ctrl.need_plan,
                st.x,
                m,
                c,
                t,
                jnp.mod(st.s_unw, t.length),
            )

        measure("warm start (plan shift)", warm, (S, model, cp_b), (track,))
        Xw, Uw = jax.jit(jax.vmap(warm, in_axes=(0, 0, 0, None)))(S, model, cp_b, track)
        W = (np.asarray(Xw), np.asarray(Uw))
        measure(
            "linearisation (jacfwd + ZOH expm)",
            lambda w, m, c: m.model.linearize(w[0][:-1], w[1], m, c.Ts),
            (W, model, cp_b),
        )
        from jaxdrift.vehicle.integrate import expm_taylor

        def jac(w, m):
            f = jax.jacfwd(jaxdrift.dynamics, argnums=(0, 1))
            return jax.vmap(lambda x, u: f(x, u, m))(w[0][:-1], w[1])

        measure("  jacfwd of the dynamics", jac, (W, model))
        Ms = jax.jit(
            jax.vmap(
                lambda w, m, c: jax.vmap(lambda x, u: _zoh_matrix(x, u, m, c.Ts))(w[0][:-1], w[1])
            )
        )(W, model, cp_b)
        measure(
            "  ZOH exponential (expm_taylor)", lambda M: jax.vmap(expm_taylor)(M), (np.asarray(Ms),)
        )
        lin = jax.jit(jax.vmap(lambda w, m, c: m.model.linearize(w[0][:-1], w[1], m, c.Ts)))
        ABc = jax.device_get(lin(W, model, cp_b))
        from jaxdrift.qp.condense import rollout_map

        measure(
            "  rollout map (condensing x = Gx u + gx)",
            lambda abc, s: rollout_map(*abc, s.plant.x),
            (ABc, S),
        )

        def select(s, c, t):
            L = t.length
            laps = loop.stored_laps(s.book)
            sig = s.plant.s_unw - s.book.lap.astype(jnp.float64) * L + 1.0
            parts = [
                loop.record_window(s, laps[j], sig, 0.3, c.n_ss, L) for j in range(laps.shape[0])
            ]
            return parts

        measure("safe-set selection", select, (S, cp_b), (track,))
        measure(
            "QP assembly + condensing (prepare, whole)",
            lambda s, code, m, c, t: loop.prepare(
                s, code, m, c, t, condensed=True, hessian="diagonal"
            ),
            (S, codes, model, cp_b),
            (track,),
        )
        measure(
            "advance (MPC step, whole)",
            lambda s, z, stt, w, m, p, c, r, t: loop.advance(
                s, z, stt, w[0], w[1], 0, n_laps, mls, p, m, c, t, r
            ),
            (S, z, status, W, model, plant, cp_b, rule),
            (track,),
        )
        measure(
            "lap rules (close a lap)",
            lambda s, c, r: loop._close_lap(
                s,
                s.plant.k + 1,
                s.plant.s_unw,
                False,
                0.05 * s.plant.k.astype(jnp.float64),
                0,
                n_laps,
                c,
                r,
            ),
            (S, cp_b, rule),
        )
        qps = _prepared(S, codes, model, cp_b, track)
        for name in backends:
            solver_rows(name, qps, S, cp0)


def _zoh_matrix(x, u, p, Ts):
    A, B = jax.jacfwd(jaxdrift.dynamics, argnums=(0, 1))(x, u, p)
    d = jaxdrift.dynamics(x, u, p) - A @ x - B @ u
    n, m = B.shape
    top = jnp.concatenate([A, B, d[:, None]], axis=1)
    return Ts * jnp.concatenate([top, jnp.zeros((m + 1, n + m + 1), A.dtype)], axis=0)


def _prepared(S, codes, model, cp_b, track):
    """Every source instance's condensed QP (lean and full) computed alone (width 1), so
    that the solvers' rows see one input per instance whatever the layout."""
    one = jax.jit(
        jax.vmap(
            lambda s, code, m, c, t: loop.prepare(
                s, code, m, c, t, condensed=True, hessian="diagonal"
            )[0],
            in_axes=(0, 0, 0, 0, None),
        )
    )
    full = jax.jit(
        jax.vmap(
            lambda s, code, m, c, t: loop.prepare(s, code, m, c, t, condensed=False)[0],
            in_axes=(0, 0, 0, 0, None),
        )
    )
    lean, dense = [], []
    for i in range(N_SRC):
        i1 = np.array([i])
        args = (_take(S, i1), codes[i1], _take(model, i1), _take(cp_b, i1), track)
        lean.append(_take(jax.device_get(one(*args)), 0))
        dense.append(_take(jax.device_get(full(*args)), 0))
    return lean, dense


def _jit_solve(solver, structure, qp, active, fresh, warm):
    return solver.jit_solve(qp, active, fresh, warm, structure)


def _stack(items, idx):
    return jax.tree_util.tree_map(lambda *a: np.stack(a), *[items[i] for i in idx])


def solver_rows(name, qps, S, cp0):
    """The backend's solve of the target instance's QP alone and in batches (host
    backends: as the driver calls them; structured_jit: its traced solve, jitted)."""
    lean, dense = qps
    lay = layout(cp0)
    structure = stage_structure(lay.N, lay.M)
    outs = {}
    for w, lane in layouts():
        idx = lane_indices(w, lane)
        if name in ("daqp", "structured"):
            solver = get_backend(name)
            warm = solver.warm_starts(w, structure=structure)
            qp = _stack(lean, idx)
            qp = qp._replace(Gx=None, gx=None, is_eq=lean[0].is_eq, c0=np.zeros(w))
            sol = solver.solve_condensed_batch(qp, np.arange(w), warm, np.ones(w, bool))
            out = (sol.z[lane], sol.status[lane], sol.iterations[lane])
        elif name == "clarabel":
            solver = get_backend(name)
            sols = [solver.solve(jaxdrift.qp.QPData(*dense[i])) for i in idx]
            out = (sols[lane].x, sols[lane].status, sols[lane].iterations)
        else:  # structured_jit: the fused step's traced solve at S = w lanes
            solver = get_backend(name)
            f = jax.jit(partial(_jit_solve, solver, structure))
            rows = group_rows(idx) if GROUPED else idx[None]
            ys, sts = [], []
            for r in rows:  # one call per group (the fused step's lanes)
                qp = _stack(lean, r)
                qp = qp._replace(Gx=None, gx=None, is_eq=lean[0].is_eq, c0=np.zeros(len(r)))
                jw = solver.jit_warm_starts(len(r), lay.N, lay.M)
                on = jnp.ones(len(r), bool)
                y, status, jw, _, back = jax.device_get(f(qp, on, on, jw))
                y, status, _ = solver.jit_fallback(
                    qp, y, status, jw, back, np.ones(len(r), bool), structure
                )
                ys.append(y)
                sts.append(status)
            out = (np.concatenate(ys)[lane], np.concatenate(sts)[lane])
        outs[w, lane] = out
    print_rows(f"QP solve: {name}", table_rows(outs))
    if name == "clarabel":  # history: one backend object, the target solved after others
        solver = get_backend(name)
        alone = get_backend(name).solve(jaxdrift.qp.QPData(*dense[TARGET]))
        for i in range(N_SRC):
            if i != TARGET:
                solver.solve(jaxdrift.qp.QPData(*dense[i]))
        after = solver.solve(jaxdrift.qp.QPData(*dense[TARGET]))
        eq, ulp, rel, _ = compare_trees(alone.x, after.x)
        print(
            f"| QP solve: clarabel, after 15 other QPs on the same object | "
            f"{'yes' if eq else 'no'} | {ulp} | {rel:.1e} | - | - |",
            flush=True,
        )


# ----------------------------------------------------------------------------- closed loops
def closed_loops(backends, n_laps, widths=(2, 3, 8, 16), dump=None):
    vp, cp, track = source_batch()
    mus = np.asarray(vp.mu)
    print(
        f"\nclosed loops: stadium, {n_laps} laps, instance mu = {mus[TARGET]:.3f} alone "
        "and at lane 0 / the last lane of wider batches of other instances\n"
    )
    print(
        "| backend | layout | equal bits (book, record, n) | max ulp | max rel. diff | "
        "lap times (s) | fields that moved | wall s |"
    )
    print("|---|---|---|---:|---:|---|---|---:|")
    saved = {}
    for name in backends:
        ref = None
        for w, lane in layouts(widths):
            idx = lane_indices(w, lane)
            t0 = time.perf_counter()
            run = driver.run_batch(
                jaxdrift.VehicleParams(mu=jnp.asarray(mus[idx])),
                cp,
                track,
                n_laps=n_laps,
                backend=name,
            )
            wall = time.perf_counter() - t0
            one = {"n_samples": run.n_samples[lane]}
            one.update({f"book.{k}": np.asarray(v[lane]) for k, v in run.book._asdict().items()})
            n = int(run.n_samples[lane])
            one.update(
                {
                    f"rec.{k}": np.asarray(v[lane, :n])
                    for k, v in run.rec._asdict().items()
                    if v is not None
                }
            )
            saved[f"{name}/{w}/{lane}"] = one
            laps = " ".join(f"{t:.9f}" for t in run.book.lap_time[lane])
            if ref is None:
                ref = one
                print(f"| {name} | alone | (reference) | | | {laps} | | {wall:.0f} |", flush=True)
                continue
            moved = [k for k in ref if k not in one or not same_bits(ref[k], one[k])]
            ulp = max(
                (ulp_diff(ref[k], one[k]) for k in moved if np.shape(ref[k]) == np.shape(one[k])),
                default=0,
            )
            rel = max(
                (rel_diff(ref[k], one[k]) for k in moved if np.shape(ref[k]) == np.shape(one[k])),
                default=0.0,
            )
            print(
                f"| {name} | B={w} lane {lane} | {'yes' if not moved else 'no'} | {ulp} | "
                f"{rel:.1e} | {laps} | {', '.join(moved[:6]) or '-'} | {wall:.0f} |",
                flush=True,
            )
    if dump:
        np.savez(dump, **{f"{k}|{f}": v for k, d in saved.items() for f, v in d.items()})
        print(f"\nsaved {dump}")


def compare_dumps(a_path, b_path):
    a, b = np.load(a_path), np.load(b_path)
    print(f"\n{a_path} against {b_path}: per run (backend/width/lane)\n")
    print("| run | equal bits | max ulp | max rel. diff | fields that moved |")
    print("|---|---|---:|---:|---|")
    runs = sorted({k.split("|")[0] for k in a.files} & {k.split("|")[0] for k in b.files})
    for r in runs:
        keys = [k for k in a.files if k.startswith(r + "|")]
        moved = [k for k in keys if k not in b.files or not same_bits(a[k], b[k])]
        ulp = max((ulp_diff(a[k], b[k]) for k in moved if a[k].shape == b[k].shape), default=0)
        rel = max((rel_diff(a[k], b[k]) for k in moved if a[k].shape == b[k].shape), default=0)
        names = ", ".join(k.split("|")[1] for k in moved[:6]) or "-"
        print(f"| {r} | {'yes' if not moved else 'no'} | {ulp} | {rel:.1e} | {names} |")


# ----------------------------------------------------------------------------- probes
PROBE_LENGTHS = (2, 3, 4, 5, 7, 8, 9, 16, 17, 64, 256, 1024)


def _probe(f, inputs, lengths=PROBE_LENGTHS):
    """(elements of f's vmapped output at length 1024 whose bits differ from the same
    input alone, lengths n >= 2 whose outputs differ from the first n rows at 1024)."""
    n_max = max(lengths)
    g = jax.jit(jax.vmap(f))
    full = jax.device_get(g(*(a[:n_max] for a in inputs)))
    leaves = jax.tree_util.tree_leaves(full)
    alone = 0
    for i in range(64):  # 64 inputs alone, each as a batch of one
        one = jax.tree_util.tree_leaves(jax.device_get(g(*(a[i : i + 1] for a in inputs))))
        alone += int(any(not same_bits(x[i : i + 1], y) for x, y in zip(leaves, one, strict=True)))
    moved = []
    for n in lengths[:-1]:
        part = jax.tree_util.tree_leaves(jax.device_get(g(*(a[:n] for a in inputs))))
        if any(not same_bits(x[:n], y) for x, y in zip(leaves, part, strict=True)):
            moved.append(n)
    return alone, moved


def probes():
    """Which XLA operations give an element other bits alone (a batch of one) than as a
    row of a batch, and whether batches of different widths >= 2 agree."""
    rng = np.random.default_rng(0)
    n = max(PROBE_LENGTHS)
    xs = rng.uniform(-2, 2, n)
    print(
        "\nprobes: each op vmapped over n inputs; 'alone' counts, of 64 inputs, those whose "
        "output alone (n = 1) has other bits than at row i of n = 1024; the last column "
        f"lists the widths n in {PROBE_LENGTHS[:-1]} whose rows differ from n = 1024\n"
    )
    print("| op | inputs that moved alone (of 64) | widths >= 2 that moved |")
    print("|---|---:|---|")
    ops = {
        "sin": jnp.sin, "cos": jnp.cos, "tan": lambda x: jnp.tan(0.5 * x), "tanh": jnp.tanh,
        "exp": jnp.exp, "log": lambda x: jnp.log(jnp.abs(x) + 0.1),
        "sqrt": lambda x: jnp.sqrt(jnp.abs(x)), "arctan": jnp.arctan,
        "arcsin": lambda x: jnp.arcsin(0.4 * x), "arctan2": lambda x: jnp.arctan2(x, 0.7 - x),
        "hypot": lambda x: jnp.hypot(x, 0.3), "mod": lambda x: jnp.mod(x, 0.7),
        "divide": lambda x: 1.0 / (x + 3.0), "pow": lambda x: jnp.abs(x) ** 1.7,
        "tanh of a (3,) row": lambda x: jnp.tanh(x * jnp.arange(1.0, 4.0)),
        "arctan of a (3,) row": lambda x: jnp.arctan(x * jnp.arange(1.0, 4.0)),
    }  # fmt: skip
    for name, op in ops.items():
        alone, moved = _probe(op, (xs,))
        print(f"| {name} | {alone} | {moved or '-'} |", flush=True)
    A = rng.standard_normal((n, 9, 9))
    G = rng.standard_normal((n, 6, 50))
    v = rng.standard_normal((n, 9))
    mats = {
        "matmul 9x9 @ 9x9": (lambda a: a @ a, (A,)),
        "matvec 9x9 @ 9": (lambda a, b: a @ b, (A, v)),
        "matmul 6x6 @ 6x50": (lambda a, g: a[:6, :6] @ g, (A, G)),
        "matmul 50x6 @ 6x50 (G'G)": (lambda g: g.T @ g, (G,)),
        "sum of 9": (jnp.sum, (v,)),
        "dot 9 . 9": (lambda b: b @ b, (v,)),
        "cumsum 9": (jnp.cumsum, (v,)),
        "argmin of 9": (jnp.argmin, (v,)),
    }
    for name, (op, args) in mats.items():
        alone, moved = _probe(op, args)
        print(f"| {name} | {alone} | {moved or '-'} |", flush=True)


def header():
    flags = os.environ.get("XLA_FLAGS", "(none)")
    with open("/proc/cpuinfo") as f:
        info = f.read()
    cpu = next((ln.split(":")[1].strip() for ln in info.splitlines() if "model name" in ln), "?")
    have = [x for x in ("avx512f", "avx2", "fma", "avx", "sse4_2") if f" {x} " in info]
    print(
        f"machine: {cpu} | {' '.join(have)} | python {platform.python_version()} | jax "
        f"{jax.__version__} | XLA_FLAGS {flags!r}"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", action="store_true", help="per operation family only")
    ap.add_argument(
        "--loops",
        nargs="*",
        default=None,
        help="closed loops only, with these backends (none: daqp structured_jit)",
    )
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument(
        "--widths",
        type=int,
        nargs="+",
        default=[2, 3, 8, 16, 64],
        help="batch widths of the closed loops",
    )
    ap.add_argument("--probes", action="store_true", help="small XLA op probes only")
    ap.add_argument("--grouped", action="store_true", help="families in groups of LANE_WIDTH rows")
    ap.add_argument("--dump", help="save the closed loops' results to this npz")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two dumps")
    args = ap.parse_args()
    global GROUPED
    GROUPED = args.grouped
    if args.compare:
        compare_dumps(*args.compare)
        return
    header()
    t0 = time.perf_counter()
    if args.probes:
        probes()
    everything = not (args.families or args.loops is not None or args.probes)
    if args.families or everything:
        states, params = collect_states()
        families(states, params)
    if args.loops is not None or everything:
        closed_loops(
            args.loops or ["daqp", "structured_jit"], args.laps, tuple(args.widths), args.dump
        )
    print(f"\nwall time {time.perf_counter() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
