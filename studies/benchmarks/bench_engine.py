"""End-to-end throughput of the batched engine vs the single-instance loop and a sequential
research-code baseline: per-step split, CPU use, peak memory.

Run::

    python studies/benchmarks/bench_engine.py                # B = 1 8 64, both backends
    python studies/benchmarks/bench_engine.py --quick        # B = 1 8, a third of the steps
    python studies/benchmarks/bench_engine.py --batches 8 64
    python studies/benchmarks/bench_engine.py --fused --quick   # the fused step's rows
    python studies/benchmarks/bench_engine.py --layout --quick  # what the lane groups cost
    python studies/benchmarks/bench_engine.py --device          # B = 1024, 4096 on a GPU

Track: a 17.4 m stadium (4 m straights, two half circles of radius 1.5 m), so the follower
laps 1-2 take ~580 steps and the MPC steps come soon; the QP has the paper80 size (N = 25,
M = 32, 269 variables), so per-step costs carry over. Batches: ``mu = linspace(0.6, 1.2,
B)``, warmed up (``max_steps=5`` compiles the shapes), then run from the start with
``n_laps=6``, stopped by ``max_steps`` ``n_mpc`` steps into the MPC phase. Only the MPC
phase is in the table: from the ``SKIP``-th step with a QP solve to the last one (marked by
a wrapper of the backend; ``timings`` cover exactly those steps). An instance-step is one
control step of one instance with a QP solve (fallback steps cost time, are not counted).

Rows. baseline: per step what research code does, on 50 states and warm starts recorded
from the single-instance run: numpy dynamics (asserted equal to the JAX plant), central
differences and ``scipy.linalg.expm`` ZOH at the 25 points, the dense QP rebuilt with
Python loops (asserted equal to ``build_qp``; track half-planes and safe set are read from
the recorded QP, so no projection is timed: this favours the baseline), OSQP with default
settings set up every step, a numpy RK4 plant step; "assemble" includes the warm-start
shift. single instance: the driver with B = 1, Clarabel, mu = 0.9, 4 laps, lap-end work
included. batch: ``run_batch`` in this process; 2 processes: two spawned workers with B/2
instances each, released by a barrier; their rates and CPU shares add.

Split: linearise = a separately jitted ``vmap(linearize)`` over B recorded warm starts
(median of 20 calls); assemble+condense = prepare (warm start, safe set, QP, copy to the
host) minus linearise; solve = host QP solves; plant+bookkeeping = the rest (plant, laps,
flags, Python). CPU % = process CPU time / wall over the window (200 % = two busy cores).
``--fused [B ...]`` prints only the fused step's rows (``structured_jit``: prepare, solve
and advance in one jitted loop, issue 25) against DAQP warm on the host loop in the same
benchmark: B = 64, 256, 1024 in one process and B = 64 on two (``--fused-two``), each timed
by difference of two runs (no host solver to mark), with the structured solver's fallbacks
and KKT failures per 10,000 QPs.

``--device [B ...]`` prints only the fused step's rows on JAX's default device (B = 1024,
4096): ms per instance-step timed by difference, fallbacks, and the structured solver's
simplex iterations per lane as a vmapped group of ``LANE_WIDTH`` lanes runs them (mean,
each group's slowest, and the share of the lanes' work that is not waiting for the
slowest). Where the default device is the CPU the rows are skipped with a line saying so;
``--allow-cpu`` runs them anyway (at small B, to try them).

``--layout [B ...]`` prints only what layout-independent results cost: DAQP warm on the host
loop (the default) at B = 1, 8, 9, 64 (default), each in groups of ``LANE_WIDTH`` = 8 lanes as
the driver runs them (the last group padded with idle lanes) and, in the same process right
after, as one group of exactly B lanes (the layout before the lane groups, whose bits
depend on B), timed by difference of two runs like the fused rows.

Memory: EngineState bytes of B = 64 on paper80, 12 laps, K = 12*3000 + 51 samples (full
trajectories), and ru_maxrss of a fresh process running that batch for 5 steps (buffers
are allocated at init; results are copied out at the end). Noisy on a shared machine.
"""

# ruff: noqa: E402
from __future__ import annotations

import os

# One BLAS thread: the baseline is sequential, and OpenBLAS threads spinning on two cores
# made it up to 10x slower from run to run. Nothing in the engine calls BLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import multiprocessing as mp
import platform
import resource
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

try:  # only the baseline row needs it: pip install jaxdrift[bench]
    import osqp
except ImportError:
    osqp = None
from scipy.linalg import expm

import jaxdrift
from jaxdrift.control.layout import stage_structure
from jaxdrift.control.lmpc import layout
from jaxdrift.params import batch_size, in_axes_of
from jaxdrift.qp import get_backend
from jaxdrift.qp.condense import dynamics_from_qp
from jaxdrift.qp.lanes import LANE_WIDTH
from jaxdrift.sim import loop
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.timings import Timings
from jaxdrift.track import track_from_segments

SKIP = 3  # MPC steps left out of each window (first solver calls, plan-refresh compile)
N_BASE = 50  # recorded states for the baseline
MU = (0.6, 1.2)


def stadium():
    arc = math.pi * 1.5
    return track_from_segments([4.0, arc, 4.0, arc], [0, 1 / 1.5, 0, 1 / 1.5], name="stadium")


def time_linearise(vp, cp, Xw, Uw):
    """Median wall time (s) of one jitted, vmapped ``linearize`` over B warm starts."""
    idx = np.arange(batch_size(vp)) % len(Xw)
    X, U = jnp.asarray(Xw[idx, :-1]), jnp.asarray(Uw[idx])
    lin = jax.jit(jax.vmap(jaxdrift.linearize, in_axes=(0, 0, in_axes_of(vp), None)))
    ts = []
    for _ in range(21):
        t0 = time.perf_counter()
        jax.block_until_ready(lin(X, U, vp, cp.Ts))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts[1:])


# The DAQP variants of the rows: (label, backend name, options)
DAQP_COLD = ("daqp cold", "daqp", {"warm_start": False})
DAQP_WARM = ("daqp warm", "daqp", {"warm_start": True})
DAQP_WARM_THREADS = ("daqp warm, 2 threads", "daqp", {"warm_start": True, "threads": 2})
CLARABEL = ("clarabel", "clarabel", {})


class Marked:
    """Backend wrapper: (wall, CPU, copy of ``timings``) at each step's first solve, and the
    per-instance results of a batch-solving backend (iterations, tries, times)."""

    def __init__(self, inner, timings):
        self.inner, self.timings, self.marks, self._last = inner, timings, [], None
        self.batches = []
        # the driver dispatches on the declaration: pass the inner backend's through
        self.name = getattr(inner, "name", "marked")
        self.form = getattr(inner, "form", "full")
        self.runs_on = getattr(inner, "runs_on", "host")
        self.solves = getattr(inner, "solves", "each")
        if self.form == "condensed":
            self.solve_condensed = lambda cqp: self._mark(inner.solve_condensed, cqp)
        if self.solves == "batch":
            self.warm_starts = inner.warm_starts

    def _mark(self, fn, *args):
        if self.timings.loop_steps != self._last:
            self._last = self.timings.loop_steps
            self.marks.append((time.perf_counter(), time.process_time(), self.timings.as_dict()))
        return fn(*args)

    def solve(self, d):
        return self._mark(self.inner.solve, d)

    def solve_condensed_batch(self, *args):
        sol = self._mark(self.inner.solve_condensed_batch, *args)
        self.batches.append(sol)
        return sol


def measure_batch(B, spec, n_steps, Xw, Uw, barrier=None, mu=None):
    """Window stats of one ``run_batch`` (in this process or in a worker); ``spec`` is
    ``(label, backend name, options)``."""
    _, name, options = spec
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, B) if mu is None else jnp.asarray(mu))
    cp, track = jaxdrift.ControllerParams(), stadium()
    lin_s = time_linearise(vp, cp, Xw, Uw)
    run_batch(vp, cp, track, n_laps=6, backend=get_backend(name, **options), max_steps=5)
    if barrier is not None:
        barrier.wait()
    timings = Timings()
    solver = Marked(get_backend(name, **options), timings)
    t0 = time.perf_counter()
    run_batch(vp, cp, track, n_laps=6, backend=solver, max_steps=n_steps, timings=timings)
    (w0, c0, a), (w1, c1, b) = solver.marks[SKIP], solver.marks[-1]
    d = {k: b[k] - a[k] for k in ("prepare", "solve", "steps", "loop_steps")}
    out = dict(
        wall=w1 - w0,
        cpu=c1 - c0,
        qps=d["steps"],
        lin=lin_s * d["loop_steps"],
        prep=d["prepare"],
        solve=d["solve"],
        total=time.perf_counter() - t0,
        loop_steps=timings.loop_steps,
    )
    # the window's solves: from the SKIP-th step with a QP to the one before the last mark
    window = solver.batches[SKIP : len(solver.marks) - 1]
    if window:
        keys = ("iterations", "tries", "solve_time_s", "warm", "status")
        out["dist"] = {k: np.concatenate([getattr(s, k) for s in window]) for k in keys}
    return out


def qp_pieces(d, cp, w):
    """What the baseline takes from a recorded QP: x_t, last steering, track normals and
    offsets, safe set, its cost-to-go, envelope bounds (beta, r)."""
    N, il, ieN, k = cp.N, layout(cp).il, layout(cp).ieN, np.arange(cp.N)
    nrm = np.stack([d.C[N + k, 6 * (k + 1)], d.C[N + k, 6 * (k + 1) + 1]], 1)
    return (
        d.b[:6].copy(),
        d.l[0] + float(cp.ddelta_max * cp.Ts),
        nrm,
        d.l[N : 2 * N] + w,
        -d.C[3 * N : 3 * N + 6, il:ieN].T,
        d.q[il:ieN].copy(),
        d.ub[11],
        d.ub[10],
    )


def measure_single(vp, cp, track):
    """Window stats of one instance (the driver with B = 1, Clarabel), and the recorded
    steps (the trajectory around each MPC step, QP pieces)."""
    recs, ref = [], []
    inner = get_backend("clarabel")

    class Rec:
        name, form, runs_on = "clarabel", "full", "host"

        def solve(self, d):
            sol = inner.solve(d)
            recs.append(qp_pieces(d, cp, float(track.half_width)))
            if len(recs) == SKIP + 1:
                ref.append(d)  # one full QP for the equality check
            return sol

    timings = Timings()
    solver = Marked(Rec(), timings)
    t0 = time.perf_counter()
    run = run_batch(vp, cp, track, n_laps=4, backend=solver, timings=timings)
    (w0, c0, a), (w1, c1, b) = solver.marks[SKIP], solver.marks[-1]
    d = {k: b[k] - a[k] for k in ("prepare", "solve", "steps")}
    stats = dict(
        wall=w1 - w0,
        cpu=c1 - c0,
        qps=d["steps"],
        prep=d["prepare"],
        solve=d["solve"],
        total=time.perf_counter() - t0,
        loop_steps=int(run.n_samples[0]) - 1,
    )
    X, U, mode = run.rec.X[0], run.rec.U[0], run.rec.mode[0]
    N = cp.N
    # the record ends with the run: the last N MPC steps have no full trajectory after them
    mpc = np.flatnonzero(mode == 1)[: len(recs)]
    mpc = mpc[mpc + N + 1 <= len(X)]
    recs = recs[: len(mpc)]
    Xw = np.array([X[k : k + N + 1] for k in mpc])
    Uw = np.array([U[k : k + N] for k in mpc])
    return stats, Xw, Uw, recs, ref[0], int(mpc[0])


def _fiala(alpha, Fz, Fx, mu, c, eps):
    cap = math.sqrt(max((mu * Fz) ** 2 - Fx**2, eps**2))
    h = min(max(c * Fz * math.tan(alpha) / (3.0 * cap), -1.0), 1.0)
    return -cap * (3.0 * h - 3.0 * abs(h) * h + h**3)


def np_dynamics(x, u, p):
    """``jaxdrift.vehicle.plant.dynamics`` in plain Python (p: dict of floats)."""
    psi, v, r, beta = x[2], x[3], x[4], x[5]
    a_cmd, delta = u[0], u[1]
    m, g, lf, lr, mu = p["m"], p["g"], p["lf"], p["lr"], p["mu"]
    L, F_req = lf + lr, m * a_cmd
    if a_cmd >= 0.0:
        Fx = min(F_req, p["F_d_max"], p["P_max"] / max(v, p["v_eps"]), mu * m * g)
    else:
        Fx = max(F_req, -p["F_b_max"], -mu * m * g)
    a_x = (Fx - p["c_rr"] * m * g * math.tanh(v / p["v_rr"]) - p["c_d"] * v * abs(v)) / m
    Fzf = max(m * (g * lr - a_x * p["h"]) / L, p["load_floor"] * m * g)
    Fzr = max(m * (g * lf + a_x * p["h"]) / L, p["load_floor"] * m * g)
    v_d = max(v, p["v_blend_lo"])
    vx, vy, lam, eps = v_d * math.cos(beta), v_d * math.sin(beta), p["lambda_x"], p["eps_lat"]
    Fyf = _fiala(math.atan2(vy + lf * r, vx) - delta, Fzf, lam * Fx, mu, p["c_alpha_f"], eps)
    Fyr = _fiala(math.atan2(vy - lr * r, vx), Fzr, (1 - lam) * Fx, mu, p["c_alpha_r"], eps)
    cd = math.cos(delta)
    r_dyn = (lf * Fyf * cd - lr * Fyr) / p["Iz"]
    b_dyn = (Fyf * cd + Fyr) / (m * v_d) - r
    b_kin = math.atan(lr * math.tan(delta) / L)
    r_kin = v * math.sin(b_kin) / lr
    t = min(max((v - p["v_blend_lo"]) / (p["v_blend_hi"] - p["v_blend_lo"]), 0.0), 1.0)
    w, tau = t * t * (3.0 - 2.0 * t), p["tau_kin"]
    return np.array(
        [
            v * math.cos(psi + beta),
            v * math.sin(psi + beta),
            r,
            a_x,
            w * r_dyn + (1 - w) * (r_kin - r) / tau,
            w * b_dyn + (1 - w) * (b_kin - beta) / tau,
        ]
    )


def np_plant_step(x, u, p, Ts, n_sub=10):
    dt = Ts / n_sub
    for _ in range(n_sub):
        k1 = np_dynamics(x, u, p)
        k2 = np_dynamics(x + 0.5 * dt * k1, u, p)
        k3 = np_dynamics(x + 0.5 * dt * k2, u, p)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + np_dynamics(x + dt * k3, u, p))
    return x


def np_linearise(X, U, p, Ts, h=1e-6):
    """Central differences and ``scipy.linalg.expm`` ZOH at each point: A, B, c."""
    N = len(U)
    Ad, Bd, cd = np.empty((N, 6, 6)), np.empty((N, 6, 2)), np.empty((N, 6))
    for k in range(N):
        M = np.zeros((9, 9))
        for i in range(8):
            e = np.zeros(8)
            e[i] = h
            M[:6, i] = (
                np_dynamics(X[k] + e[:6], U[k] + e[6:], p)
                - np_dynamics(X[k] - e[:6], U[k] - e[6:], p)
            ) / (2 * h)
        M[:6, 8] = np_dynamics(X[k], U[k], p) - M[:6, :6] @ X[k] - M[:6, 6:8] @ U[k]
        E = expm(Ts * M)
        Ad[k], Bd[k], cd[k] = E[:6, :6], E[:6, 6:8], E[:6, 8]
    return Ad, Bd, cd


def np_assemble(x_t, dprev, Ad, Bd, cd, nrm, off, Xs, Qt, beta_bar, r_bar, c, w, lay):
    """The dense QP of ``build_qp``, written element by element."""
    N, M, n, iu, ie, il, ieN, inf = lay.N, lay.M, lay.n, lay.iu, lay.ie, lay.il, lay.ieN, np.inf
    Aeq, beq = np.zeros((lay.n_eq, n)), np.zeros(lay.n_eq)
    Aeq[:6, :6], beq[:6], Aeq[-1, il:ieN], beq[-1] = np.eye(6), x_t, 1.0, 1.0
    for k in range(N):
        for i in range(6):
            row = 6 + 6 * k + i
            Aeq[row, 6 * (k + 1) + i], beq[row] = 1.0, cd[k, i]
            for j in range(6):
                Aeq[row, 6 * k + j] = -Ad[k, i, j]
            for j in range(2):
                Aeq[row, iu + 2 * k + j] = -Bd[k, i, j]
    C, lo, hi = np.zeros((lay.n_ineq, n)), np.zeros(lay.n_ineq), np.zeros(lay.n_ineq)
    rate = c["ddelta_max"] * c["Ts"]
    for k in range(N):
        C[k, iu + 2 * k + 1] = 1.0
        if k:
            C[k, iu + 2 * k - 1] = -1.0
        lo[k], hi[k] = (dprev - rate, dprev + rate) if k == 0 else (-rate, rate)
        for row, s in ((N + k, 1.0), (2 * N + k, -1.0)):
            C[row, 6 * (k + 1)], C[row, 6 * (k + 1) + 1], C[row, ie + k] = *nrm[k], s
        lo[N + k], hi[N + k], lo[2 * N + k], hi[2 * N + k] = off[k] - w, inf, -inf, off[k] + w
    for s, o in ((1.0, 0), (-1.0, 6)):
        for i in range(6):
            row = 3 * N + o + i
            C[row, 6 * N + i], C[row, ieN + i] = 1.0, s
            for j in range(M):
                C[row, il + j] = -Xs[j, i]
            lo[row], hi[row] = (0.0, inf) if s > 0 else (-inf, 0.0)
    lb, ub, P, q = np.full(n, -inf), np.full(n, inf), np.zeros((n, n)), np.zeros(n)
    for k in range(N):
        j = 6 * (k + 1)
        lb[j + 3 : j + 6] = 0.0, -r_bar, -beta_bar
        ub[j + 3 : j + 6] = c["v_max"], r_bar, beta_bar
        lb[iu + 2 * k : iu + 2 * k + 2] = -c["a_b_max"], -c["delta_max"]
        ub[iu + 2 * k : iu + 2 * k + 2] = c["a_d_max"], c["delta_max"]
        P[iu + 2 * k, iu + 2 * k], P[iu + 2 * k + 1, iu + 2 * k + 1] = c["R_a"], c["R_delta"]
        P[ie + k, ie + k] = c["q_s"]
    lb[ie:], ub[il:ieN], q[il:ieN] = 0.0, 1.0, Qt
    for i in range(6):
        P[ieN + i, ieN + i] = c["q_N"]
    return P, q, Aeq, beq, C, lo, hi, lb, ub


def np_osqp(P, q, Aeq, beq, C, lo, hi, lb, ub):
    A = sp.csc_matrix(np.vstack([Aeq, C, np.eye(len(q))]))
    prob = osqp.OSQP()
    prob.setup(
        sp.triu(sp.csc_matrix(P), format="csc"),
        q,
        A,
        np.concatenate([beq, lo, lb]),
        np.concatenate([beq, hi, ub]),
        verbose=False,
    )
    res = prob.solve()
    return res.x, res.info.status == "solved"


def measure_baseline(vp, cp, track, Xw, Uw, recs, qp_ref):
    """Phases of the sequential baseline over N_BASE recorded steps."""
    p = {f.name: float(getattr(vp, f.name)) for f in fields(vp) if f.name != "model"}
    c = {
        k: float(getattr(cp, k))
        for k in (
            "Ts",
            "ddelta_max",
            "v_max",
            "a_b_max",
            "a_d_max",
            "delta_max",
            "R_a",
            "R_delta",
            "q_s",
            "q_N",
        )
    }
    lay, w, N, Ts = layout(cp), float(track.half_width), cp.N, c["Ts"]
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform([-5, -5, -3, 0.2, -4, -0.6], [5, 5, 3, 6, 4, 0.6])
        u = rng.uniform([-5, -0.4], [4, 0.4])
        ref = np.asarray(jaxdrift.dynamics(jnp.asarray(x), jnp.asarray(u), vp))
        assert np.allclose(np_dynamics(x, u, p), ref, rtol=1e-10, atol=1e-10), (x, u)
    # The recorded trajectory is where the plant went, not the warm start the recorded QP
    # was linearised about, so the two halves are checked apart: the linearisation against
    # jaxdrift.linearize at the same points, the assembly against build_qp's QP from that
    # QP's own dynamics.
    r = recs[SKIP]
    ours_lin = np_linearise(Xw[SKIP, :-1], Uw[SKIP], p, Ts)
    ref_lin = jaxdrift.linearize(jnp.asarray(Xw[SKIP, :-1]), jnp.asarray(Uw[SKIP]), vp, Ts)
    err_lin = max(float(np.max(np.abs(a - np.asarray(b)))) for a, b in zip(ours_lin, ref_lin))  # noqa: B905
    A_k, B_k, c_k, _ = dynamics_from_qp(qp_ref.A, qp_ref.b, stage_structure(N, lay.M))
    ours = np_assemble(*r[:2], A_k, B_k, c_k, *r[2:], c, w, lay)
    with np.errstate(invalid="ignore"):  # inf - inf where both bounds are infinite
        err = max(np.max(np.abs(np.nan_to_num(a - b))) for a, b in zip(ours, qp_ref))  # noqa: B905
    err = max(err, err_lin)
    assert err < 1e-4, f"baseline QP differs from build_qp by {err:g}"
    ph, n_ok, log = np.zeros(5), 0, []
    t_start, c_start = time.perf_counter(), time.process_time()
    for k in np.linspace(SKIP, len(recs) - 1, N_BASE).astype(int):
        t0 = time.perf_counter()
        Ad, Bd, cd = np_linearise(Xw[k, :-1], Uw[k], p, Ts)
        t1 = time.perf_counter()
        X_shift = np.vstack([Xw[k, 2:], np_plant_step(Xw[k, -1], Uw[k, -1], p, Ts)])
        qp = np_assemble(*recs[k][:2], Ad, Bd, cd, *recs[k][2:], c, w, lay)
        t2 = time.perf_counter()
        z, ok = np_osqp(*qp)
        t3 = time.perf_counter()
        U = z[lay.iu : lay.ie].reshape(N, 2) if ok else Uw[k]
        x_next = np_plant_step(recs[k][0], U[0], p, Ts)
        t4 = time.perf_counter()
        log.append((x_next, U[0], np.vstack([x_next, X_shift]), U))  # trajectory, next plan
        n_ok += ok
        ph += np.array([t1 - t0, t2 - t1, t3 - t2, t4 - t3, time.perf_counter() - t4])
    return dict(
        wall=time.perf_counter() - t_start,
        cpu=time.process_time() - c_start,
        qps=N_BASE,
        lin=ph[0],
        prep=ph[0] + ph[1],
        solve=ph[2],
        ok=n_ok,
        err=err,
    )


def peak_rss(B):
    """ru_maxrss (bytes) of this fresh process after a B-instance, 12-lap paper80 batch."""
    vp, cp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, B)), jaxdrift.ControllerParams()
    run_batch(vp, cp, jaxdrift.paper80(), n_laps=12, backend="daqp", max_steps=5)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def state_bytes(B):
    cp = jaxdrift.ControllerParams()
    K = 12 * 3000 + cp.N + cp.n_ss + 10
    st = jax.eval_shape(lambda: loop.init_state(jaxdrift.paper80(), cp, 12, K))
    return B * sum(a.size * a.dtype.itemsize for a in jax.tree_util.tree_leaves(st))


def cpu_seconds():
    """(busy CPU seconds of the whole machine, of this process and its ended children)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    t = os.times()
    own = t.user + t.system + t.children_user + t.children_system
    return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK"), own


def row(name, s, base_ms):
    ms, wall = 1e3 * s["wall"] / s["qps"], s["wall"]
    parts = [s["lin"], s["prep"] - s["lin"], s["solve"], wall - s["prep"] - s["solve"]]
    pct = " | ".join(f"{100 * v / wall:.0f}" for v in parts)
    vs = f"{base_ms / ms:.1f}x" if base_ms else "-"
    return f"| {name} | {1e3 / ms:,.0f} | {ms:.3f} | {vs} | {pct} | {100 * s['cpu'] / wall:.0f} |"


def two_processes(B, spec, n_steps, Xw, Uw):
    """Two spawned workers with B/2 instances each, released together by a barrier."""
    ctx, mus = mp.get_context("spawn"), np.array_split(np.linspace(*MU, B), 2)
    with ctx.Manager() as man, ProcessPoolExecutor(2, mp_context=ctx) as pool:
        bar = man.Barrier(2)
        ws = [
            f.result()
            for f in [
                pool.submit(measure_batch, len(m), spec, n_steps, Xw, Uw, bar, m) for m in mus
            ]
        ]
    # the workers run side by side: rates and CPU shares add, phase shares are averaged
    s2 = {k: statistics.mean(w[k] / w["wall"] for w in ws) for k in ("lin", "prep", "solve")}
    s2.update(
        wall=1.0,
        qps=sum(w["qps"] / w["wall"] for w in ws),
        cpu=sum(w["cpu"] / w["wall"] for w in ws),
        total=max(w["total"] for w in ws),
        loop_steps=ws[0]["loop_steps"],
    )
    if all("dist" in w for w in ws):
        s2["dist"] = {k: np.concatenate([w["dist"][k] for w in ws]) for k in ws[0]["dist"]}
    return s2


def window_by_difference(B, name, n_mpc, first_mpc, barrier=None, mu=None):
    """Wall time, QPs and counters of ``n_mpc`` MPC steps of backend ``name``, timed by
    difference of two runs (one stopped ``SKIP`` steps into the MPC phase, one ``n_mpc``
    later, after a run that compiled what they use), so every cost of a step is in it:
    the fused step (``runs_on = "jit"``) calls no host solver a wrapper could mark."""
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, B) if mu is None else jnp.asarray(mu))
    cp, track = jaxdrift.ControllerParams(), stadium()

    def run(steps):
        timings = Timings()
        c0, t0 = time.process_time(), time.perf_counter()
        run_batch(
            vp, cp, track, n_laps=6, backend=get_backend(name), max_steps=steps, timings=timings
        )
        return time.perf_counter() - t0, time.process_time() - c0, timings.as_dict()

    run(first_mpc + SKIP + 2)  # compiles
    if barrier is not None:
        barrier.wait()
    (wa, ca, a), (wb, cb, b) = run(first_mpc + SKIP), run(first_mpc + SKIP + n_mpc)
    counts = {k: b[k] - a.get(k, 0) for k in b if k.startswith("qp_")}
    return dict(wall=wb - wa, cpu=cb - ca, qps=b["steps"] - a["steps"], counts=counts)


def _window_pair(B, name, n_mpc, first_mpc):
    """``window_by_difference`` in two spawned workers with B/2 instances each."""
    ctx, mus = mp.get_context("spawn"), np.array_split(np.linspace(*MU, B), 2)
    with ctx.Manager() as man, ProcessPoolExecutor(2, mp_context=ctx) as pool:
        bar = man.Barrier(2)
        ws = [
            f.result()
            for f in [
                pool.submit(window_by_difference, len(m), name, n_mpc, first_mpc, bar, m)
                for m in mus
            ]
        ]
    counts = {k: sum(w["counts"].get(k, 0) for w in ws) for k in ws[0]["counts"]}
    # side by side: the rates and CPU shares add
    return dict(
        wall=1.0,
        qps=sum(w["qps"] / w["wall"] for w in ws),
        cpu=sum(w["cpu"] / w["wall"] for w in ws),
        counts=counts,
    )


def first_mpc_step(B=2, max_steps=900):
    """The first control step with a QP (the follower laps end there), on the benchmark's
    track and batch (the earliest of its instances)."""
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, B))
    run = run_batch(
        vp, jaxdrift.ControllerParams(), stadium(), n_laps=6, backend="daqp", max_steps=max_steps
    )
    return min(int(np.flatnonzero(np.asarray(m) == 1)[0]) for m in run.rec.mode)


def fused_rows(batches, n_mpc, first_mpc, two=(64,)):
    """The fused step (``structured_jit``) against the host loop with DAQP warm (the
    default) in the same benchmark, one process per batch and two for the sizes in ``two``;
    the structured solver's fallbacks and KKT failures per 10,000 QPs."""
    print(
        f"\nfused step: stadium, BE-LMPC, mu = linspace({MU[0]}, {MU[1]}, B), {n_mpc} MPC "
        "steps timed by difference (every cost of a step)\n"
    )
    print(
        "| B | processes | backend | ms wall / instance-step | vs daqp warm | CPU % | "
        "fallbacks per 10,000 QPs | KKT failures per 10,000 QPs | load |"
    )
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    jobs = [(B, 1) for B in batches] + [(B, 2) for B in two]
    for B, procs in jobs:
        base = None
        for name in ("daqp", "structured_jit"):
            w = (
                window_by_difference(B, name, n_mpc, first_mpc)
                if procs == 1
                else _window_pair(B, name, n_mpc, first_mpc)
            )
            ms = 1e3 * w["wall"] / w["qps"]
            base = ms if base is None else base
            c = w["counts"]
            n = max(c.get("qp_solves", 0), 1)
            fb = f"{1e4 * c['qp_fallbacks'] / n:.1f}" if "qp_fallbacks" in c else "-"
            kkt = f"{1e4 * c['qp_kkt_failures'] / n:.1f}" if "qp_kkt_failures" in c else "-"
            print(
                f"| {B} | {procs} | {name} | {ms:.3f} | {base / ms:.2f}x | "
                f"{100 * w['cpu'] / w['wall']:.0f} | {fb} | {kkt} | "
                f"{os.getloadavg()[0]:.2f} |",
                flush=True,
            )


def lane_iterations(B, n_mpc, first_mpc):
    """The structured solver's simplex iterations per lane, grouped as a vmapped call runs
    them: the host loop's ``structured`` backend solves the same QPs as the fused step (the
    two runs are equal bit for bit) in groups of ``LANE_WIDTH`` lanes on the JAX device,
    and returns each instance's iterations. A group's loop runs as long as its slowest
    lane, so ``sum(iterations) / sum(lanes x slowest)`` is the share of the lanes' work
    that is not waiting. Returns ``(mean, mean of each group's slowest, that share)``."""
    vp = jaxdrift.VehicleParams(mu=jnp.linspace(*MU, B))
    backend, seen = get_backend("structured"), []
    solve = backend.solve_condensed_lanes

    def logged(qp, lanes, warm=None, fresh=None):
        sol = solve(qp, lanes, warm, fresh)
        seen.append(np.asarray(sol.iterations))
        return sol

    backend.solve_condensed_lanes = logged  # the instance's method, this run only
    run_batch(
        vp,
        jaxdrift.ControllerParams(),
        stadium(),
        n_laps=6,
        backend=backend,
        max_steps=first_mpc + SKIP + n_mpc,
    )
    done, waited, lanes, slow = 0, 0, 0, []
    for call in seen[SKIP:]:  # each call's lanes, in the groups the solver runs
        for g in range(0, len(call), LANE_WIDTH):
            group = call[g : g + LANE_WIDTH]
            done, waited = done + int(group.sum()), waited + int(group.max()) * len(group)
            lanes += len(group)
            slow.append(int(group.max()))
    return done / max(lanes, 1), float(np.mean(slow)) if slow else 0.0, done / max(waited, 1)


DEVICE_BATCHES = (1024, 4096)


def device_rows(batches, n_mpc, first_mpc_of, allow_cpu=False):
    """The fused step at large batches on JAX's default device, with its lanes' iterations
    (:func:`lane_iterations`); ``first_mpc_of()`` finds the first MPC step. Skipped, with a
    line saying so, where that device is the CPU (``allow_cpu``: run them anyway, at small
    B, to try the rows)."""
    kind = jax.default_backend()
    if kind == "cpu" and not allow_cpu:
        print(
            f"\ndevice rows (B = {', '.join(map(str, batches))}) not measured: JAX's default "
            f"backend here is the CPU ({jax.devices()[0]}). On a machine with an accelerator "
            "and its jaxlib, `bench_engine.py --device` runs them unchanged."
        )
        return
    print(
        f"\nfused step on {kind} ({jax.devices()[0].device_kind}): stadium, BE-LMPC, "
        f"{n_mpc} MPC steps timed by difference; simplex iterations per lane in groups of "
        f"{LANE_WIDTH} (host-loop structured run, the same QPs)\n"
    )
    print(
        "| B | device | ms wall / instance-step | fallbacks per 10,000 QPs | iterations per "
        "lane | slowest lane per group | lanes' work not waiting | load |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    first_mpc = first_mpc_of()
    for B in batches:
        w = window_by_difference(B, "structured_jit", n_mpc, first_mpc)
        c, n = w["counts"], max(w["counts"].get("qp_solves", 0), 1)
        mean, slowest, share = lane_iterations(B, n_mpc, first_mpc)
        print(
            f"| {B} | {kind} | {1e3 * w['wall'] / w['qps']:.4f} | "
            f"{1e4 * c.get('qp_fallbacks', 0) / n:.1f} | {mean:.2f} | {slowest:.2f} | "
            f"{100 * share:.0f} % | {os.getloadavg()[0]:.2f} |",
            flush=True,
        )


class one_group:
    """The driver's lane width set to ``width`` for the block: ``width = B`` runs a batch
    as one vmapped call of B lanes, the unpadded layout whose bits depend on B. Only this
    benchmark does it, to price the fixed groups; results are never taken this way."""

    def __init__(self, width):
        self.width = width

    def __enter__(self):
        from jaxdrift.sim import driver

        self.saved, driver.LANE_WIDTH = driver.LANE_WIDTH, self.width

    def __exit__(self, *exc):
        from jaxdrift.sim import driver

        driver.LANE_WIDTH = self.saved


def layout_rows(batches, n_mpc, first_mpc):
    """Per instance-step, DAQP warm on the host loop: the driver's groups of LANE_WIDTH
    lanes against one group of B lanes, the two timed one after the other in this process
    (``window_by_difference``: every cost of a step)."""
    from jaxdrift.qp.lanes import LANE_WIDTH

    print(
        f"\nlane groups: stadium, BE-LMPC, DAQP warm on the host loop, 1 process, "
        f"{n_mpc} MPC steps timed by difference\n"
    )
    print(
        f"| B | groups of {LANE_WIDTH} (lanes stepped) | ms / instance-step, groups | "
        "ms / instance-step, one group of B | groups vs one group | load |"
    )
    print("|---:|---|---:|---:|---:|---:|")
    for B in batches:
        g = -(-B // LANE_WIDTH)
        grouped = window_by_difference(B, "daqp", n_mpc, first_mpc)
        with one_group(B):
            single = window_by_difference(B, "daqp", n_mpc, first_mpc)
        a, b = (1e3 * w["wall"] / w["qps"] for w in (grouped, single))
        print(
            f"| {B} | {g} ({g * LANE_WIDTH}) | {a:.3f} | {b:.3f} | {a / b:.2f}x | "
            f"{os.getloadavg()[0]:.2f} |",
            flush=True,
        )


def distribution_rows(rows):
    """Iterations and solve times per QP on the closed loop (the window's solves)."""
    print(
        "\nper QP on the closed loop (the window's solves; a retry's iterations and time "
        "are added to its QP):\n"
    )
    print(
        "| run | QPs | iterations p50 / p90 / p99 / max (mean) | tries 1 / 2 / 3 % | "
        "warm-started % | solve ms p50 / p90 / p99 (mean) | not solved |"
    )
    print("|---|---:|---|---|---:|---|---:|")
    for name, s in rows:
        d = s.get("dist")
        if d is None or not len(d["iterations"]):
            continue
        it, ms = d["iterations"], 1e3 * d["solve_time_s"]
        q_it = " / ".join(f"{v:.0f}" for v in np.percentile(it, [50, 90, 99, 100]))
        q_ms = " / ".join(f"{v:.3f}" for v in np.percentile(ms, [50, 90, 99]))
        tries = np.bincount(d["tries"], minlength=4)[1:4] / len(it) * 100
        print(
            f"| {name} | {len(it)} | {q_it} ({it.mean():.1f}) | "
            f"{' / '.join(f'{v:.1f}' for v in tries)} | {100 * d['warm'].mean():.0f} | "
            f"{q_ms} ({ms.mean():.3f}) | {int(np.sum(d['status'] != 0))} |"
        )


def sweep_rows(out_root):
    """Wall time of ``jaxdrift sweep --mu 0.4:1.2:64 --yes --no-bound`` (12 laps, paper80),
    cold and warm DAQP, compiles included (no XLA cache), and how far their lap times differ."""
    import subprocess

    import xarray as xr

    times, laps, events = {}, {}, {}
    for label, warm in (("cold", "0"), ("warm", "1")):
        out = os.path.join(out_root, f"sweep_{label}")
        env = dict(os.environ, JAXDRIFT_XLA_CACHE="off", JAXDRIFT_DAQP_WARM_START=warm)
        # --no-bound: the engine's time alone (lap-time bounds are solved once per plant
        # and cached on disk, so they would be timed on the first run only)
        cmd = [sys.executable, "-m", "jaxdrift", "sweep", "--mu", "0.4:1.2:64", "--yes",
               "--recompute", "--no-bound", "--out", out]  # fmt: skip
        load0, t0 = os.getloadavg()[0], time.perf_counter()
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        times[label] = (time.perf_counter() - t0, load0, os.getloadavg()[0])
        if done.returncode != 0:
            print(f"sweep ({label}) failed ({done.returncode}):\n{done.stderr[-2000:]}")
            return
        with xr.open_dataset(os.path.join(out, "results.nc")) as ds:
            laps[label] = np.asarray(ds["lap_time"].values, dtype=float)
            events[label] = np.asarray(ds["event"].values) if "event" in ds else None
    print(
        "\n`jaxdrift sweep --mu 0.4:1.2:64 --yes --no-bound` (12 laps, paper80, 2 workers, "
        "compiles included, JAXDRIFT_XLA_CACHE=off):\n"
    )
    for label, (wall, l0, l1) in times.items():
        print(
            f"- DAQP {label}: {wall:.0f} s wall (load {l0:.2f} at the start, {l1:.2f} at the end)"
        )
    a, b = laps["cold"], laps["warm"]
    both = np.isfinite(a) & np.isfinite(b)
    rel = np.abs(a[both] - b[both]) / np.abs(a[both])
    print(
        f"- lap times warm vs cold: max relative difference {rel.max():.1e} over {both.sum()} "
        f"laps; laps finished in one run only: {int(np.sum(np.isfinite(a) != np.isfinite(b)))}"
    )
    if events["cold"] is not None:
        same = np.asarray(events["cold"] == events["warm"])
        print(f"- lap events warm vs cold: {int(same.sum())} of {same.size} equal")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B = 1 8, a third of the steps")
    ap.add_argument("--batches", type=int, nargs="+", help="batch sizes (default 1 8 64 256)")
    ap.add_argument(
        "--sweep",
        action="store_true",
        help="also time the 64-point 12-lap sweep, cold and warm (~10 min)",
    )
    ap.add_argument("--sweep-only", action="store_true", help="only the sweep rows")
    ap.add_argument("--out", default="/tmp/jaxdrift_bench", help="sweep output folders")
    ap.add_argument(
        "--fused",
        type=int,
        nargs="*",
        default=None,
        help="only the fused-step rows (structured_jit vs daqp warm) at these batch "
        "sizes in one process (none: 64 256 1024)",
    )
    ap.add_argument(
        "--layout",
        type=int,
        nargs="*",
        default=None,
        help="only the lane-group rows (groups of LANE_WIDTH vs one group of B, "
        "DAQP warm) at these batch sizes (none: 1 8 9 64)",
    )
    ap.add_argument(
        "--fused-two",
        type=int,
        nargs="*",
        default=[64],
        help="batch sizes of the fused rows on 2 processes (default 64)",
    )
    ap.add_argument(
        "--device",
        type=int,
        nargs="*",
        default=None,
        help="only the fused step's rows on JAX's default device at these batch sizes "
        "(none: 1024 4096); skipped, saying so, where that device is the CPU",
    )
    ap.add_argument(
        "--allow-cpu",
        action="store_true",
        help="run the --device rows on the CPU too (small B, to try them)",
    )
    args = ap.parse_args()
    batches = args.batches or ([1, 8] if args.quick else [1, 8, 64, 256])
    n_mpc, t_run, cpu0 = (100 if args.quick else 300), time.perf_counter(), cpu_seconds()
    with open("/proc/cpuinfo") as f:
        cpu = next((ln.split(":")[1].strip() for ln in f if "model name" in ln), "?")
    print(
        f"machine: {cpu} | {len(os.sched_getaffinity(0))} cores | load "
        f"{os.getloadavg()[0]:.2f} | python {platform.python_version()} | jax "
        f"{jax.__version__} | osqp {osqp.__version__ if osqp else 'not installed'} | "
        f"XLA_FLAGS {os.environ.get('XLA_FLAGS', '(none)')!r}"
    )
    if args.sweep_only:
        sweep_rows(args.out)
        return
    if args.layout is not None:
        layout_rows(args.layout or [1, 8, 9, 64], n_mpc, first_mpc_step())
        return
    if args.device is not None:
        batches = args.device or list(DEVICE_BATCHES)
        device_rows(batches, n_mpc, first_mpc_step, allow_cpu=args.allow_cpu)
        return
    if args.fused is not None:
        fused_rows(args.fused or [64, 256, 1024], n_mpc, first_mpc_step(), two=args.fused_two)
        return
    cp, track, vp1 = jaxdrift.ControllerParams(), stadium(), jaxdrift.VehicleParams(mu=0.9)
    single, Xw, Uw, recs, qp_ref, first_mpc = measure_single(vp1, cp, track)

    class Rows(list):
        def append(self, item):  # progress on stderr: the table comes at the end
            name, s = item
            print(
                f"{name}: {1e3 * s['wall'] / s['qps']:.3f} ms / instance-step "
                f"(load {os.getloadavg()[0]:.2f})",
                file=sys.stderr,
                flush=True,
            )
            super().append(item)

    rows = Rows()
    if osqp is None:
        base = None
        print("baseline row skipped: osqp is not installed (pip install 'jaxdrift[bench]')")
    else:
        base = measure_baseline(vp1, cp, track, Xw, Uw, recs, qp_ref)
        rows.append(("baseline (numpy FD + scipy expm + OSQP)", base))
    single["lin"] = time_linearise(jaxdrift.VehicleParams(mu=jnp.full(1, 0.9)), cp, Xw, Uw)
    single["lin"] *= single["qps"]
    rows.append(("single-instance loop (clarabel)", single))
    for B in batches:
        specs = ([CLARABEL] if B <= 64 else []) + [DAQP_COLD, DAQP_WARM]
        for spec in specs:
            steps = n_mpc if spec[1] == "daqp" else min(n_mpc, max(30, 6000 // B))
            rows.append(
                (
                    f"batch B={B} {spec[0]}, 1 process",
                    measure_batch(B, spec, first_mpc + steps, Xw, Uw),
                )
            )
    if not args.quick:
        for B in [b for b in batches if b >= 64]:
            threads = measure_batch(B, DAQP_WARM_THREADS, first_mpc + n_mpc, Xw, Uw)
            rows.append((f"batch B={B} {DAQP_WARM_THREADS[0]}, 1 process", threads))
            for spec in (DAQP_COLD, DAQP_WARM):
                rows.append(
                    (
                        f"batch B={B} {spec[0]}, 2 processes ({B // 2} each)",
                        two_processes(B, spec, first_mpc + n_mpc, Xw, Uw),
                    )
                )
    base_ms = 1e3 * base["wall"] / base["qps"] if base else 0.0
    print(
        f"\nMPC phase, stadium track, N = {cp.N}"
        + (
            f"; baseline on {N_BASE} recorded steps (OSQP solved {base['ok']}/{N_BASE}; its QP "
            f"vs build_qp: max diff {base['err']:.1e})"
            if base
            else ""
        )
        + "\n"
    )
    print(
        "| run | instance-steps/s | ms wall / instance-step | vs baseline | linearise % | "
        "assemble+condense % | solve % | plant+bookkeeping % | CPU % |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, s in rows:
        print(row(name, s, base_ms))
    distribution_rows(rows)
    totals = [
        f"{n.split(',')[0]} {s['total']:.1f} s / {s['loop_steps']} steps"
        for n, s in rows
        if n.startswith("single") or n.startswith("batch")
    ]
    print("\nwhole runs, follower laps included, warm-up not: " + "; ".join(totals))
    print(
        f"\nmemory, B = 64, paper80, 12 laps, full trajectories: EngineState "
        f"{state_bytes(64) / 2**30:.3f} GiB (analytic)"
    )
    if not args.quick:
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            rss = pool.submit(peak_rss, 64).result()
        print(
            f"peak RSS of a fresh process running it for 5 steps: {rss / 2**30:.2f} GiB "
            "(target < 4 GiB)"
        )
    if args.sweep:
        sweep_rows(args.out)
    wall, cpu1 = time.perf_counter() - t_run, cpu_seconds()
    other = (cpu1[0] - cpu0[0] - cpu1[1] + cpu0[1]) / wall
    print(f"\nbenchmark wall time {wall:.0f} s; other processes used {other:.2f} cores on average")


if __name__ == "__main__":
    main()
