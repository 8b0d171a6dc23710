"""Consecutive-lap BE-LMPC run for one instance (paper Algorithm 1, SPEC section 3).

The step kernels are jitted JAX (``sim.kernels``); this module keeps the bookkeeping of
one run: lap boundaries with hysteresis, acceptance, the envelope level, the safe-set
buffers and the failure fallback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.qp import QPData, QPStatus, get_backend
from jaxdrift.sim import kernels
from jaxdrift.track.geometry import Track
from jaxdrift.vehicle.plant import axle_forces

METHODS = {"be_lmpc": 0, "grip": 1, "fixed": 2}
MODE_FOLLOWER, MODE_MPC, MODE_FALLBACK = 0, 1, 2


@dataclass
class RunResult:
    """Everything one run produced (numpy; samples are global, laps index into them)."""

    X: np.ndarray  # (K, 6) state at each control instant
    U: np.ndarray  # (K, 2) input applied from that instant
    s_unwrapped: np.ndarray  # (K,) arc length since the start (m)
    e_y: np.ndarray  # (K,) lateral offset (m)
    qp_status: np.ndarray  # (K,) QPStatus, -1 where no QP was solved
    mode: np.ndarray  # (K,) 0 follower, 1 MPC, 2 fallback follower
    lap_start: np.ndarray  # (n_laps,) first sample of each lap
    lap_end: np.ndarray  # (n_laps,) one past the last sample
    lap_time: np.ndarray  # (n_laps,) s, finish-line crossings interpolated
    accepted: np.ndarray  # (n_laps,) bool
    reject_reason: list  # (n_laps,) "" or the rules that failed
    eta: np.ndarray  # (n_laps,) envelope level used on the lap (NaN for laps 1-2)
    method: str
    timings: dict = field(default_factory=dict)
    failed: str = ""  # why the run stopped early, "" if it completed

    @property
    def n_laps(self) -> int:
        return len(self.lap_time)


def lap_acceptance(e_y, fail_fraction, rho_peak, X, half_width, cp: ControllerParams):
    """Whole-lap acceptance (paper Sec. 4.2). Returns ``(accepted, reason)``."""
    reasons = []
    margin = float(np.min(half_width - np.abs(e_y))) if len(e_y) else np.nan
    if not np.all(np.isfinite(X)):
        reasons.append("non-finite state")
    if not margin >= float(cp.accept_margin_min):
        reasons.append(f"track margin {margin:.3f} m")
    if not fail_fraction <= float(cp.accept_fail_max):
        reasons.append(f"solver failures {fail_fraction:.2f}")
    if not rho_peak <= float(cp.accept_rho_max):
        reasons.append(f"utilisation {rho_peak:.3f}")
    return not reasons, "; ".join(reasons)


def next_eta(eta, accepted, cp: ControllerParams):
    """Envelope update of eq. (18)."""
    step = float(cp.d_plus) if accepted else -float(cp.d_minus)
    return float(np.clip(eta + step, 0.0, 1.0))


_forces = jax.jit(jax.vmap(axle_forces, in_axes=(0, 0, None)))


def peak_utilisation(X, U, vp):
    F = _forces(jnp.asarray(X), jnp.asarray(U), vp)
    return float(jnp.max(jnp.maximum(F["rho_f"], F["rho_r"])))


class _SafeSet:
    """Fixed-size buffers of the most recent accepted laps, with their overhang."""

    def __init__(self, cp: ControllerParams, K: int):
        self.n_laps, self.K = cp.n_ss_laps, K
        self.overhang = cp.N + cp.n_ss

    def build(self, laps, run_X, run_s, lap_start, lap_end, L, n_avail):
        X = np.zeros((self.n_laps, self.K, 6))
        sig = np.full((self.n_laps, self.K), np.inf)
        Q = np.zeros((self.n_laps, self.K))
        count = np.zeros(self.n_laps, dtype=np.int64)
        for slot, lap in enumerate(laps[-self.n_laps :][::-1]):
            a, b = lap_start[lap], lap_end[lap]
            idx = np.arange(a, min(b + self.overhang, n_avail))[: self.K]
            n = len(idx)
            X[slot, :n] = run_X[idx]
            sig[slot, :n] = run_s[idx] - lap * L
            Q[slot, :n] = (b - 1) - idx
            count[slot] = n
            X[slot, n:] = run_X[idx[-1]]
        return tuple(jnp.asarray(a) for a in (X, sig, Q, count))


def run_laps(vp: VehicleParams, cp: ControllerParams, track: Track, method="be_lmpc",
             n_laps=12, backend="clarabel", progress=None, max_lap_steps=3000):  # fmt: skip
    """Laps 1-2 by the path follower, then BE-LMPC laps 3..n_laps, consecutively.

    ``progress`` is called as ``progress(lap, info_dict)`` after every lap.
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}; allowed: {sorted(METHODS)}")
    if not (isinstance(n_laps, int) and n_laps >= 3):
        raise ValueError(f"n_laps = {n_laps!r}; allowed: integer >= 3")
    solver = get_backend(backend) if isinstance(backend, str) else backend
    code = METHODS[method]
    L = float(track.length)
    Ts = float(cp.Ts)
    K_total = n_laps * max_lap_steps + cp.N + cp.n_ss + 10
    X = np.zeros((K_total, 6))
    U = np.zeros((K_total, 2))
    S = np.zeros(K_total)
    EY = np.zeros(K_total)
    status = np.full(K_total, -1, dtype=np.int64)
    mode = np.zeros(K_total, dtype=np.int64)
    lap_start, lap_end, lap_time, accepted, reasons, etas = [0], [], [], [], [], []
    accepted_laps: list[int] = []
    safe = _SafeSet(cp, max_lap_steps + cp.N + cp.n_ss)
    timings = dict(prepare=0.0, solve=0.0, plant=0.0, steps=0)

    x = jnp.array([0.0, 0.0, 0.0, float(cp.v_follow), 0.0, 0.0])
    s_unw, delta_prev, k, t_cross_prev = 0.0, 0.0, 0, 0.0
    eta = float(cp.eta0)
    lap = 0  # zero-based index of the lap being driven
    plan = None
    fails_in_row, fallback_left, lap_fail, rejected_in_row = 0, 0, 0, 0
    ss = None
    failed = ""
    v_follow = jnp.asarray(cp.v_follow)
    _, e0 = track.project(0.0, 0.0)
    EY[0] = float(e0)

    while lap < n_laps:
        learning = lap >= 2
        s_t = s_unw % L
        X[k] = np.asarray(x)
        S[k] = s_unw
        if learning and ss is not None and k - lap_start[-1] == safe.overhang:
            ss = safe.build(accepted_laps, X, S, lap_start, lap_end, L, k)
        if not learning or fallback_left > 0:
            u = kernels.follow(x, s_t, delta_prev, v_follow, vp, cp, track)
            mode[k] = MODE_FALLBACK if learning else MODE_FOLLOWER
            if learning:
                fallback_left -= 1
                if fallback_left == 0:
                    plan = None  # the MPC restarts from a fresh follower plan
        else:
            fresh = plan is None
            if fresh:
                plan = kernels.follower_rollout(x, s_t, delta_prev, v_follow, vp, cp, track)
            t0 = time.perf_counter()
            qp, Xw, Uw, _ = kernels.prepare_mpc(
                x, delta_prev, plan[0], plan[1], fresh, s_t, s_unw - lap * L, eta, code, *ss,
                vp, cp, track,
            )  # fmt: skip
            data = QPData(*(np.asarray(a) for a in qp))
            t1 = time.perf_counter()
            sol = solver.solve(data)
            t2 = time.perf_counter()
            timings["prepare"] += t1 - t0
            timings["solve"] += t2 - t1
            timings["steps"] += 1
            status[k] = int(sol.status)
            mode[k] = MODE_MPC
            if sol.status == QPStatus.SOLVED:
                from jaxdrift.control.lmpc import unpack

                Xp, Up, *_ = unpack(sol.x, cp)
                plan = (jnp.asarray(Xp), jnp.asarray(Up))
                fails_in_row = 0
            else:
                plan = (Xw, Uw)
                fails_in_row += 1
                lap_fail += 1
                if fails_in_row >= cp.N // 2:
                    fallback_left, fails_in_row = cp.N, 0
            u = plan[1][0]
        u = jnp.asarray(u)
        U[k] = np.asarray(u)
        t0 = time.perf_counter()
        x, ds, e_y = kernels.advance(x, u, s_t, vp, cp, track)
        timings["plant"] += time.perf_counter() - t0
        delta_prev = float(u[1])
        s_new = s_unw + float(ds)
        k += 1
        EY[k] = float(e_y)
        if not np.all(np.isfinite(np.asarray(x))):
            failed = f"non-finite state on lap {lap + 1}"
        elif k - lap_start[-1] > max_lap_steps:
            failed = f"lap {lap + 1} exceeded {max_lap_steps} steps"
        if s_new >= (lap + 1) * L or failed:
            # finish-line crossing, interpolated between the two samples
            frac = ((lap + 1) * L - s_unw) / max(s_new - s_unw, 1e-12)
            t_cross = (k - 1 + float(np.clip(frac, 0.0, 1.0))) * Ts
            a = lap_start[-1]
            lap_end.append(k)
            lap_time.append(t_cross - t_cross_prev)
            t_cross_prev = t_cross
            n_steps = k - a
            fail_frac = lap_fail / n_steps
            rho = peak_utilisation(X[a:k], U[a:k], vp)
            ok, why = lap_acceptance(EY[a:k], fail_frac, rho, X[a:k], float(track.half_width), cp)
            if failed:
                ok, why = False, failed
            accepted.append(ok)
            reasons.append(why)
            etas.append(eta if learning else np.nan)
            if ok:
                accepted_laps.append(lap)
            if learning:
                eta = next_eta(eta, ok, cp) if code != 2 else 0.0
                rejected_in_row = 0 if ok else rejected_in_row + 1
                if rejected_in_row >= cp.max_rejections and not failed:
                    failed = f"{rejected_in_row} consecutive laps rejected"
            if progress is not None:
                progress(lap + 1, dict(time=lap_time[-1], accepted=ok, reason=why, eta=etas[-1]))
            lap += 1
            lap_start.append(k)
            lap_fail = 0
            if failed:
                break
            if lap >= 2:
                if len(accepted_laps) < cp.n_ss_laps:
                    failed = "initial laps were not accepted"
                    break
                ss = safe.build(accepted_laps, X, S, lap_start, lap_end, L, k)
        s_unw = s_new

    X[k] = np.asarray(x)
    S[k] = s_unw
    n = k + 1
    return RunResult(
        X=X[:n], U=U[:n], s_unwrapped=S[:n], e_y=EY[:n], qp_status=status[:n], mode=mode[:n],
        lap_start=np.array(lap_start[: len(lap_end)]), lap_end=np.array(lap_end),
        lap_time=np.array(lap_time), accepted=np.array(accepted, dtype=bool),
        reject_reason=reasons, eta=np.array(etas), method=method, timings=timings, failed=failed,
    )  # fmt: skip
