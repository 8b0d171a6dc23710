"""Fast QP backend: DAQP (dual active set) on the condensed QP.

The states are eliminated first (:mod:`jaxdrift.qp.condense`, in JAX: batched and
vmapped by the engine, or per call here for a plain :class:`QPData`), so DAQP sees 113
variables, 113 simple bounds and 163 general rows (one of them the equality
``sum(lambda) = 1``) instead of 269 variables. The result is expanded back to the full
``z`` and its objective is evaluated on the full QP, so it is comparable with Clarabel.

Singular Hessian. The condensed ``H`` has R on u, q_s on eps and q_N on e_N but zero
on lambda: PSD with 32 zero eigenvalues. Measured on 49 recorded paper80 QPs (relative
objective error vs Clarabel, max |x - x_ref| over the states):

- regularising lambda (``H + rho I`` there, no prox): rho = 1e-9 or 1e-8 gives spurious
  INFEASIBLE on 39/49 QPs (ill-conditioned dual), 1e-7 gives 6/49 infeasible/cycling,
  1e-4 solves all but moves x by 3e-4 (objective error 8e-9);
- DAQP's proximal-point iterations (``eps_prox < 0``: automatic, used because the
  Cholesky factorisation of H fails): all solved; with DAQP's default ``eta_prox =
  1e-6`` the objective error is 3.3e-9 but x is off by 1.1e-4, with ``eta_prox = 1e-8``
  (our default) the objective error is 3.3e-9 and x is within 1e-7 of PIQP and 5.9e-6
  of Clarabel, which is Clarabel's own distance to PIQP (objective 3.2e-9, x 5.9e-6).
  ~70 active-set iterations in ~4 proximal steps; 0.28 ms median per solve_condensed
  (studies/benchmarks/bench_qp.py; Clarabel 3.9 ms, PIQP 1.0 ms on the full QP).

Hence proximal iterations, no regularisation: the problem solved is the exact one.

Warm starts (:meth:`DaqpBackend.solve_condensed_batch`, what the closed-loop driver calls).
Consecutive MPC QPs of one instance share almost all their active constraints, so each
solve starts from the working set the instance's previous solve ended with, shifted one
stage where the rows are per stage (u and eps bounds, steering-rate, track and envelope
rows; the last stage keeps its own). The safe-set rows (lambda bounds, terminal rows) are
kept in place: the window slides by about one sample per step, and shifting lambda by one
(measured on recorded closed-loop sequences) needs more iterations than keeping it.
A warm solve can end on the right working set with its iterate a few 1e-9 off the active
rows (the initial working set is factorised in index order, and the terminal rows are
ill-conditioned with DAQP's 1e-6 proximal weight on lambda); with multipliers in the
hundreds that is up to 1e-8 relative in the objective. Each warm solution is therefore
checked: ``sum |lam_j (a_j'y - b_j)|`` over its active rows bounds the objective error, and
above ``warm_tol * max(1, |J|)`` the solve is repeated from the same working set with
DAQP refactorising often (``refactor_tol = 1e-3``, accurate, a few more iterations), then
from an empty one (the cold start, as without warm starts). A warm solve that does not
return SOLVED goes straight to the cold start, so robustness is the cold path's.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from typing import NamedTuple

import jax
import numpy as np

from jaxdrift.qp.condense import CondensedQP, condense_qp_arrays, expand, rate_hessian
from jaxdrift.qp.problem import (
    QPData,
    QPSolution,
    QPStatus,
    failed_solution,
    finish_solution,
    nonfinite_input,
)
from jaxdrift.qp.structure import StageStructure

# DAQP exit flags -> QPStatus. Unknown flags fall through to OTHER.
_STATUS = {
    1: QPStatus.SOLVED,
    2: QPStatus.OTHER,  # "soft optimal": a soft constraint is violated; we mark none soft
    -1: QPStatus.INFEASIBLE,
    -2: QPStatus.NUMERICAL,  # cycling
    -3: QPStatus.OTHER,  # unbounded: impossible for our PSD problem with bounded lambda
    -4: QPStatus.MAX_ITER,
    -5: QPStatus.NUMERICAL,  # "nonconvex": H not PSD to working precision
    -6: QPStatus.NUMERICAL,  # initial working set overdetermined (degenerate data)
}
_EQUALITY = 5  # DAQP sense flag of an equality row
WARM_START_ENV = "JAXDRIFT_DAQP_WARM_START"


def _import_daqp():
    import daqp  # optional dependency: imported on first use, not with jaxdrift.qp

    return daqp


@functools.lru_cache(maxsize=4)
def _pool(n_threads: int):
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(n_threads, thread_name_prefix="daqp")


def _writable(a) -> np.ndarray:
    # DAQP's Cython interface needs writable C-contiguous float64 buffers; JAX-backed
    # numpy views are read-only.
    return np.require(a, np.float64, ["C", "W"])


def _with_rate(H: np.ndarray, rate) -> np.ndarray:
    """The dense Hessian of one instance: ``H`` (diagonal ``(m,)`` or ``(m, m)``) with the
    input-rate cost added on the u block. ``H`` itself, untouched, when there is none, so
    that a QP without one is handed to DAQP exactly as before."""
    if rate is None or np.asarray(rate).dtype == object:  # np.asarray(None) of a copy
        return H
    r = np.asarray(rate, np.float64)
    if not r.any():
        return H
    out = np.diag(H) if H.ndim == 1 else np.array(H, np.float64)
    nu = r.size
    out[:nu, :nu] += rate_hessian(r)
    return out


@functools.lru_cache(maxsize=8)
def _dynamics_pattern(s: StageStructure) -> tuple[np.ndarray, np.ndarray]:
    """(free, eye) masks of the first nx(N+1) equality rows of a stage-structured QP:
    where A_k and B_k may be anything, and where the identity blocks of x_0 and x_{k+1}
    sit."""
    NX, NU, nx = s.nx, s.nu, s.n_states
    free, eye = np.zeros((nx, s.n), bool), np.zeros((nx, s.n), bool)
    eye[:NX, :NX] = np.eye(NX, dtype=bool)
    for k in range(s.N):
        r = slice(NX * (k + 1), NX * (k + 2))
        free[r, NX * k : NX * (k + 1)] = True
        free[r, nx + NU * k : nx + NU * k + NU] = True
        eye[r, NX * (k + 1) : NX * (k + 2)] = np.eye(NX, dtype=bool)
    return free, eye


def _has_structure(data: QPData, s: StageStructure | None) -> bool:
    # Condensing assumes the stage structure: x_0 = x_t, then one dynamics block per
    # step. Any other QP is refused (OTHER), never solved as something it is not.
    if s is None:
        return False
    n, nx = data.q.shape[0], s.n_states
    if s.N < 1 or n != s.n or data.A.shape[0] < nx:
        return False
    free, eye = _dynamics_pattern(s)
    rows = data.A[:nx]
    return bool(np.all(rows[eye] == 1.0) and not np.any(rows[~(free | eye)]))


_REFINE_REFACTOR_TOL = 1e-3  # the second try of an inaccurate warm solve (module docstring)


class WarmStarts:
    """Warm-start state of a batch, one slot per instance (see the module docstring).

    ``sense (B, n_con)``: DAQP sense codes of the working set each slot's last accepted
    solve ended with (0 inactive, 1 upper side, 3 lower side); ``valid (B,)``: whether
    that solve succeeded and the driver has not invalidated it since. Held by the caller
    (the driver), so the backend itself stays stateless and shareable.

    Only the working set is kept, not a ``daqp.Model`` per slot: measured in the closed
    loop (stadium, B = 32), 64 workspaces of ~0.3 MB each fall out of cache between
    steps and a solve took 16 % longer than a fresh ``daqp.solve``; one workspace shared
    by all slots was 7 % faster, but its last iterate (where DAQP's proximal iterations
    start) would make each instance's result depend on its neighbours in the batch.
    """

    def __init__(self, n_slots: int, structure: StageStructure | None = None) -> None:
        self.n_slots = int(n_slots)
        # the QP's stage structure, for the per-stage shift of the working set (none:
        # every constraint keeps its own)
        self.structure = structure
        self.sense: np.ndarray | None = None  # allocated at the first solve (shapes)
        self.valid = np.zeros(self.n_slots, bool)

    def invalidate(self, slots) -> None:
        self.valid[np.asarray(slots, dtype=np.intp)] = False

    @property
    def counts(self) -> dict:
        """Outcome counts: none kept (the structured backend's warm starts keep them)."""
        return {}


class BatchSolution(NamedTuple):
    """Result of :meth:`DaqpBackend.solve_condensed_batch` for ``k`` instances.

    ``z (k, n)`` full decision vectors (zeros where not solved; the condensed ``y (k, m)``
    when the batch came without ``Gx``, for the caller to expand), ``status (k,)``
    :class:`QPStatus` values, ``iterations (k,)`` active-set iterations of all tries,
    ``tries (k,)`` solves made (1 = the first was accepted), ``warm (k,)`` whether the
    first try was warm-started, ``solve_time_s (k,)`` wall time of each instance's tries.
    """

    z: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    tries: np.ndarray
    warm: np.ndarray
    solve_time_s: np.ndarray


def _contiguous(a) -> np.ndarray:
    # DAQP's Cython interface takes writable C-contiguous float64 buffers (JAX-backed
    # numpy arrays are read-only): one copy of the whole batch, then row views.
    return np.array(a, dtype=np.float64, order="C", copy=True)


class DaqpBackend:
    """Solve the BE-LMPC QP with DAQP after condensing (see the module docstring).

    Args:
        eta_prox: tolerance of DAQP's proximal-point iterations (used because H is
            singular on lambda); 1e-8 keeps x within ~1e-7 of an interior-point solve.
        eps_prox: DAQP proximal weight; negative (default) = automatic.
        primal_tol: primal feasibility tolerance of inactive rows.
        iter_limit: active-set iteration limit (a solve takes ~70).
        structure: for :meth:`solve` of a full QP, its stage structure: a
            :class:`~jaxdrift.qp.structure.StageStructure`, or a callable ``(n, n_eq) ->
            StageStructure`` of the QP's sizes (the controller's, e.g.
            ``jaxdrift.control.layout.structure_from_sizes``). None: :meth:`solve`
            refuses full QPs (``OTHER``); condensed ones need none.
        form: what the closed-loop driver hands over: ``"condensed"`` (assembled in JAX,
            the fast path) or ``"full"`` (condensed here per solve).
        warm_start: start each solve of :meth:`solve_condensed_batch` from the slot's
            previous working set (``False``: every solve cold, the baseline). ``None``:
            on unless the environment sets ``JAXDRIFT_DAQP_WARM_START=0`` (so that a
            sweep's worker processes can run the cold baseline from the command line).
        shift: shift the per-stage part of that working set by one stage.
        warm_tol: a warm solution is accepted if ``sum |lam_j (a_j'y - b_j)|`` over its
            active constraints (a bound on its objective error) is at most
            ``warm_tol * max(1, |J|)``; otherwise it is solved again (module docstring).
        threads: threads that share the instances of one batch (DAQP releases the GIL
            while it solves); 1 = the calling thread only.

    Only QPs with the given stage structure can be condensed; :meth:`solve` returns
    ``OTHER`` for any other QP without solving it. The backend knows no controller: the
    structure and the warm-start shift map are handed to it as data.
    The object is picklable and safe to share between threads: the warm-start state of a
    batch is a :class:`WarmStarts` its caller holds.
    """

    name = "daqp"
    form = "condensed"  # the QP it is handed (see registry.QPBackend)
    runs_on = "host"
    solves = "batch"  # the driver calls solve_condensed_batch (see registry.QPBackend)
    takes_structure = True  # a full QP is condensed with the structure set (Capabilities)

    def __init__(
        self,
        eta_prox: float = 1e-8,
        eps_prox: float = -1e-6,
        primal_tol: float = 1e-6,
        iter_limit: int = 2000,
        structure=None,
        form: str = "condensed",
        warm_start: bool | None = None,
        shift: bool = True,
        warm_tol: float = 1e-9,
        threads: int = 1,
    ) -> None:
        _import_daqp()  # fail at construction, not inside every solve
        if form not in ("condensed", "full"):
            raise ValueError(f"DaqpBackend form = {form!r}; allowed: condensed, full")
        # "full": the driver hands over the full QP and it is condensed here, on the host
        # (slower; what a generic caller of solve() gets), one instance at a time.
        self.form = form
        self.solves = "batch" if form == "condensed" else "each"
        self.settings = dict(
            eta_prox=float(eta_prox),
            eps_prox=float(eps_prox),
            primal_tol=float(primal_tol),
            iter_limit=int(iter_limit),
        )
        self.structure = structure
        if int(threads) < 1:
            raise ValueError(f"DaqpBackend threads = {threads!r}; allowed: integer >= 1")
        if warm_start is None:
            env = os.environ.get(WARM_START_ENV, "1").strip().lower()
            warm_start = env not in ("0", "off", "false", "no")
        self.warm_start, self.shift = bool(warm_start), bool(shift)
        self.warm_tol, self.threads = float(warm_tol), int(threads)
        self._refine = dict(self.settings, refactor_tol=_REFINE_REFACTOR_TOL)

    def __repr__(self) -> str:
        return (
            f"DaqpBackend({self.settings}, structure={self.structure}, warm_start="
            f"{self.warm_start}, shift={self.shift}, threads={self.threads})"
        )

    def warm_starts(self, n_slots: int, structure: StageStructure | None = None) -> WarmStarts:
        """An empty warm-start state for a batch of ``n_slots`` instances; ``structure``
        (the QP's stage structure) lets the working set shift by one stage per step."""
        return WarmStarts(n_slots, structure)

    def _structure(self, data: QPData) -> StageStructure | None:
        s = self.structure
        if s is None or isinstance(s, StageStructure):
            return s
        return s(int(np.shape(data.q)[0]), int(np.shape(data.b)[0]))

    def condense(self, data: QPData) -> CondensedQP:
        """Condense one :class:`QPData` (JAX, compiled once per pattern) to numpy.

        Every state with a finite bound becomes a row (the pattern is static: it is the
        envelope of ``build_qp``), and ``P`` is used densely only if it is not diagonal.
        """
        s = self._structure(data)
        nx = s.n_states
        bounded = np.isfinite(data.lb[:nx]) | np.isfinite(data.ub[:nx])
        P = data.P
        dense_cost = np.count_nonzero(P) != np.count_nonzero(np.diagonal(P))
        cqp = condense_qp_arrays(
            data,
            s._replace(state_idx=tuple(np.flatnonzero(bounded).tolist())),
            dense_cost=dense_cost,
        )
        return CondensedQP(*(np.asarray(a) for a in jax.device_get(cqp)))

    def solve(self, data: QPData) -> QPSolution:
        """Solve one full :class:`QPData` instance (condensed here); never raises."""
        start = time.perf_counter()
        n = int(np.shape(data.q)[0])
        try:
            if nonfinite_input(data):
                return failed_solution(n, QPStatus.NONFINITE)
            if not _has_structure(data, self._structure(data)):
                return failed_solution(n, QPStatus.OTHER)
            cqp = self.condense(data)
        except Exception:  # noqa: BLE001  failure is a value (e.g. inconsistent shapes)
            return failed_solution(n, QPStatus.OTHER, solve_time_s=time.perf_counter() - start)
        return self.solve_condensed(cqp, data, start=start)

    def solve_condensed(
        self, cqp: CondensedQP, data: QPData | None = None, start: float | None = None
    ) -> QPSolution:
        """Solve one condensed instance and return the solution of the FULL QP.

        Args:
            cqp: :class:`CondensedQP` of numpy (or JAX) arrays, no batch axis (slice
                one instance out of a :func:`~jaxdrift.qp.condense.condense_batch`).
            data: the full QP, if at hand: the objective is then evaluated on it;
                otherwise as ``0.5 y'Hy + f'y + c0`` (the same value up to rounding).
            start: ``time.perf_counter()`` at which the caller's timing began.

        Returns:
            :class:`QPSolution` with ``x`` the full ``z (n,)``; never raises.
        """
        start = time.perf_counter() if start is None else start
        n = int(np.shape(cqp.gx)[0] + np.shape(cqp.f)[0])
        iterations = -1
        try:
            H, f, Aineq, lo, hi, lb, ub = (
                _writable(a) for a in (cqp.H, cqp.f, cqp.Aineq, cqp.lo, cqp.hi, cqp.lb, cqp.ub)
            )
            H = _writable(_with_rate(H, cqp.rate))
            if not all(np.isfinite(a).all() for a in (H, f, Aineq)):
                return failed_solution(n, QPStatus.NONFINITE)
            m = f.shape[0]
            sense = np.zeros(m + lo.shape[0], dtype=np.int32)
            sense[m:][np.asarray(cqp.is_eq, bool)] = _EQUALITY
            y, _fval, flag, info = _import_daqp().solve(
                H,
                f,
                Aineq,
                np.concatenate([ub, hi]),
                np.concatenate([lb, lo]),
                sense,
                **self.settings,
            )
            status = _STATUS.get(int(flag), QPStatus.OTHER)
            iterations = int(info.get("iterations", -1))
            y = np.array(y, dtype=np.float64)
            z = expand(y, CondensedQP(*(np.asarray(a) for a in cqp)))
        except Exception:  # noqa: BLE001  failure is a value, never an exception
            status, z, y = QPStatus.OTHER, None, None
        elapsed = time.perf_counter() - start
        if data is not None:
            return finish_solution(data, z, status, iterations, elapsed)
        if status != QPStatus.SOLVED or not np.isfinite(z).all():
            bad = status if status != QPStatus.SOLVED else QPStatus.NONFINITE
            return failed_solution(n, bad, iterations, elapsed)
        objective = float(0.5 * y @ (H @ y) + f @ y + np.asarray(cqp.c0))
        return QPSolution(z, int(status), objective, iterations, elapsed)

    def solve_condensed_batch(
        self, cqp: CondensedQP, slots=None, warm: WarmStarts | None = None, fresh=None
    ) -> BatchSolution:
        """Solve ``k`` condensed instances, warm-started per slot; never raises.

        Args:
            cqp: :class:`CondensedQP` with a leading axis ``k`` on every field (numpy or
                JAX; copied once to contiguous float64, then handed to DAQP row by row).
                ``H`` may be ``(k, m)``: the diagonal of a diagonal Hessian (what the
                driver sends: BE-LMPC has no state cost, so the condensed ``H`` is
                diagonal). ``Gx`` and ``gx`` may be ``None``: ``z`` is then ``y``. An
                instance with a nonzero ``rate`` is given its dense Hessian.
            slots: ``(k,)`` the slot in ``warm`` of each instance (its index in the batch).
            warm: the batch's :class:`WarmStarts` (read and updated); ``None``, or
                ``warm_start=False``, solves every instance cold.
            fresh: ``(k,)`` bool, instances whose slot's warm start no longer applies (its
                first MPC step, the step after a fallback or a plan refresh, a new lap).

        Returns:
            :class:`BatchSolution`; ``z`` is the full decision vector of each instance.
        """
        start = time.perf_counter()
        daqp = _import_daqp()
        f = _contiguous(cqp.f)
        k, m = f.shape
        Hin = np.asarray(cqp.H, np.float64)
        diagonal = Hin.ndim == 2
        Hdense = None if diagonal else _contiguous(Hin)
        # instances with an input-rate cost get their own dense Hessian (it couples stages)
        rate = (
            None
            if cqp.rate is None or np.asarray(cqp.rate).dtype == object
            else np.asarray(cqp.rate, np.float64)
        )
        coupled = np.zeros(k, bool) if rate is None else rate.reshape(k, -1).any(axis=1)
        diag_idx = np.arange(m)
        A = _contiguous(cqp.Aineq)
        bu = np.concatenate([np.asarray(cqp.ub, np.float64), np.asarray(cqp.hi, np.float64)], 1)
        bl = np.concatenate([np.asarray(cqp.lb, np.float64), np.asarray(cqp.lo, np.float64)], 1)
        n_con = bu.shape[1]
        cold = np.zeros((k, n_con), np.int32)
        cold[:, m:][np.broadcast_to(np.asarray(cqp.is_eq, bool), (k, n_con - m))] = _EQUALITY
        c0 = np.broadcast_to(np.asarray(cqp.c0, np.float64), (k,))
        # NaN anywhere, or an infinity that is not an absent bound, is NONFINITE (as in
        # problem.nonfinite_input), never handed to DAQP
        finite = (
            np.isfinite(Hin).reshape(k, -1).all(axis=1)
            & np.isfinite(f).all(axis=1)
            & (True if rate is None else np.isfinite(rate).reshape(k, -1).all(axis=1))
            & np.isfinite(A).all(axis=(1, 2))
            & (bu > -np.inf).all(axis=1)
            & (bl < np.inf).all(axis=1)
        )

        scratch = threading.local()

        def dense_H(j):
            # DAQP reads H at each solve (it finds it diagonal and keeps 1/sqrt of it):
            # a diagonal one is written into a zeroed (m, m) buffer of this thread
            if coupled[j]:
                return _writable(_with_rate(Hin[j], rate[j]))
            if not diagonal:
                return Hdense[j]
            buf = getattr(scratch, "H", None)
            if buf is None:
                buf = scratch.H = np.zeros((m, m))
            buf[diag_idx, diag_idx] = Hin[j]
            return buf

        use_warm = self.warm_start and warm is not None and slots is not None
        if use_warm:
            slots = np.asarray(slots, dtype=np.intp)
            if warm.sense is None or warm.sense.shape[1] != n_con:
                warm.sense = np.zeros((warm.n_slots, n_con), np.int32)
                warm.valid[:] = False
            if fresh is not None:
                warm.valid[slots[np.asarray(fresh, bool)]] = False
            src = (
                np.arange(n_con)
                if warm.structure is None
                else warm.structure.shift_source(n_con - m, self.shift)
            )
            S = warm.sense[slots][:, src]
            # never start a side active that has no bound; equalities stay equalities
            S = np.where(((S == 1) & (bu < np.inf)) | ((S == 3) & (bl > -np.inf)), S, 0)
            S = np.where(cold != 0, cold, S).astype(np.int32)
            is_warm = warm.valid[slots].copy()
        else:
            S, is_warm = cold, np.zeros(k, bool)

        Y, L = np.zeros((k, m)), np.zeros((k, n_con))
        fval, flag = np.zeros(k), np.zeros(k, np.int64)
        iterations, tries = np.zeros(k, np.int64), np.zeros(k, np.int32)
        times = np.zeros(k)

        def solve_each(js, senses, settings):
            for j in js:
                t0 = time.perf_counter()
                try:
                    y, fval[j], flag[j], info = daqp.solve(
                        dense_H(j), f[j], A[j], bu[j], bl[j], senses[j], **settings
                    )
                    Y[j], L[j] = y, info["lam"]
                    iterations[j] += int(info.get("iterations", 0))
                except Exception:  # noqa: BLE001  failure is a value, never an exception
                    flag[j] = 0
                tries[j] += 1
                times[j] += time.perf_counter() - t0

        def solve(js, senses, settings):
            # DAQP releases the GIL while it solves: threads share the instances
            n = min(self.threads, len(js))
            if n <= 1:
                return solve_each(js, senses, settings)
            futures = [
                _pool(self.threads).submit(solve_each, part, senses, settings)
                for part in np.array_split(js, n)
            ]
            for fut in futures:
                fut.result()

        def rejected(js):
            """Of warm solves ``js``, those not SOLVED or not accurate (module docstring)."""
            ok = flag[js] == 1
            good = js[ok]
            bound = self.warm_tol * np.maximum(1.0, np.abs(fval[good] + c0[good]))
            return np.concatenate([js[~ok], good[complementarity(good) > bound]])

        def complementarity(js):
            # sum |lam_j (a_j'y - b_j)| over the active constraints, on the active rows only
            Lj, Yj = L[js], Y[js]
            Ls = Lj[:, :m]
            gap = np.where(Ls != 0, Yj - np.where(Ls > 0, bu[js, :m], bl[js, :m]), 0.0)
            comp = np.abs(Ls * gap).sum(axis=1)
            i, r = np.nonzero(Lj[:, m:])
            lam = Lj[i, m + r]
            ay = np.einsum("ij,ij->i", A[js[i], r], Yj[i])
            side = np.where(lam > 0, bu[js[i], m + r], bl[js[i], m + r])
            np.add.at(comp, i, np.abs(lam * (ay - side)))
            return comp

        todo = np.flatnonzero(finite)
        warm_js, cold_js = todo[is_warm[todo]], todo[~is_warm[todo]]
        solve(cold_js, cold, self.settings)
        solve(warm_js, S, self.settings)
        again = rejected(warm_js)
        # a SOLVED but inaccurate warm solution is refactorised from the same working set;
        # a failed one, or one still inaccurate, is solved cold
        refine, failed = again[flag[again] == 1], again[flag[again] != 1]
        solve(refine, S, self._refine)
        solve(np.concatenate([failed, rejected(refine)]), cold, self.settings)
        status = np.array([int(_STATUS.get(int(v), QPStatus.OTHER)) for v in flag], np.int32)
        status[~finite] = int(QPStatus.NONFINITE)
        Y[status != int(QPStatus.SOLVED)] = 0.0
        L[status != int(QPStatus.SOLVED)] = 0.0

        if cqp.Gx is None:
            z = Y
        else:
            Gx, gx = np.asarray(cqp.Gx, np.float64), np.asarray(cqp.gx, np.float64)
            # einsum, not matmul: no BLAS threads waking up for 64 tiny products on 2 cores
            z = np.concatenate([np.einsum("kij,kj->ki", Gx, Y[:, : Gx.shape[-1]]) + gx, Y], 1)
        solved = status == int(QPStatus.SOLVED)
        bad = solved & ~np.isfinite(z).all(axis=1)
        status[bad] = int(QPStatus.NONFINITE)
        solved &= ~bad
        z[~solved] = 0.0
        if use_warm:
            warm.sense[slots] = np.where(L > 0, 1, np.where(L < 0, 3, 0))
            warm.valid[slots] = solved
        if k:  # the shared set-up (copies, shift, expansion) spread over the instances
            times += max(0.0, time.perf_counter() - start - times.sum()) / k
        return BatchSolution(z, status, iterations, tries, is_warm, times)
