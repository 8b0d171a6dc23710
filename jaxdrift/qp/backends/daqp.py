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
"""

from __future__ import annotations

import functools
import time

import jax
import numpy as np

from jaxdrift.qp.condense import CondensedQP, condense_qp_arrays, expand
from jaxdrift.qp.layout import NX, Layout
from jaxdrift.qp.problem import (
    QPData,
    QPSolution,
    QPStatus,
    failed_solution,
    finish_solution,
    nonfinite_input,
)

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


def _import_daqp():
    import daqp  # optional dependency: imported on first use, not with jaxdrift.qp

    return daqp


def _writable(a) -> np.ndarray:
    # DAQP's Cython interface needs writable C-contiguous float64 buffers; JAX-backed
    # numpy views are read-only.
    return np.require(a, np.float64, ["C", "W"])


@functools.lru_cache(maxsize=8)
def _dynamics_pattern(N: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(free, eye) masks of the first 6(N+1) equality rows of build_qp: where A_k and B_k
    may be anything, and where the identity blocks of x_0 and x_{k+1} sit."""
    nx = NX * (N + 1)
    free, eye = np.zeros((nx, n), bool), np.zeros((nx, n), bool)
    eye[:NX, :NX] = np.eye(NX, dtype=bool)
    for k in range(N):
        r = slice(NX * (k + 1), NX * (k + 2))
        free[r, NX * k : NX * (k + 1)] = True
        free[r, nx + 2 * k : nx + 2 * k + 2] = True
        eye[r, NX * (k + 1) : NX * (k + 2)] = np.eye(NX, dtype=bool)
    return free, eye


def _is_mpc_layout(data: QPData, N: int, M: int) -> bool:
    # Condensing assumes the layout of build_qp: x_0 = x_t, then one dynamics block per
    # step. Any other QP is refused (OTHER), never solved as something it is not.
    n, nx = data.q.shape[0], NX * (N + 1)
    if N < 1 or M < 1 or n != Layout(N, M).n or data.A.shape[0] < nx:
        return False
    free, eye = _dynamics_pattern(N, n)
    rows = data.A[:nx]
    return bool(np.all(rows[eye] == 1.0) and not np.any(rows[~(free | eye)]))


class DaqpBackend:
    """Solve the BE-LMPC QP with DAQP after condensing (see the module docstring).

    Args:
        eta_prox: tolerance of DAQP's proximal-point iterations (used because H is
            singular on lambda); 1e-8 keeps x within ~1e-7 of an interior-point solve.
        eps_prox: DAQP proximal weight; negative (default) = automatic.
        primal_tol: primal feasibility tolerance of inactive rows.
        iter_limit: active-set iteration limit (a solve takes ~70).
        N, M: horizon and safe-set size for :meth:`solve`; ``None`` infers them from the
            shapes (:meth:`jaxdrift.qp.layout.Layout.from_full_sizes`).
        form: what the closed-loop driver hands over: ``"condensed"`` (assembled in JAX,
            the fast path) or ``"full"`` (condensed here per solve).

    Only QPs with the layout of ``build_qp`` can be condensed; :meth:`solve` returns
    ``OTHER`` for any other QP without solving it.
    The object is picklable and safe to share between threads (no state per solve).
    """

    name = "daqp"
    form = "condensed"  # the QP it is handed (see registry.QPBackend)
    runs_on = "host"

    def __init__(
        self,
        eta_prox: float = 1e-8,
        eps_prox: float = -1e-6,
        primal_tol: float = 1e-6,
        iter_limit: int = 2000,
        N: int | None = None,
        M: int | None = None,
        form: str = "condensed",
    ) -> None:
        _import_daqp()  # fail at construction, not inside every solve
        if form not in ("condensed", "full"):
            raise ValueError(f"DaqpBackend form = {form!r}; allowed: condensed, full")
        # "full": the driver hands over the full QP and it is condensed here, on the host
        # (slower; what a generic caller of solve() gets).
        self.form = form
        self.settings = dict(
            eta_prox=float(eta_prox),
            eps_prox=float(eps_prox),
            primal_tol=float(primal_tol),
            iter_limit=int(iter_limit),
        )
        self.N, self.M = N, M

    def __repr__(self) -> str:
        return f"DaqpBackend({self.settings}, N={self.N}, M={self.M})"

    def _sizes(self, data: QPData) -> tuple[int, int]:
        lay = Layout.from_full_sizes(data.q.shape[0], data.b.shape[0])
        return (self.N if self.N is not None else lay.N), (self.M if self.M is not None else lay.M)

    def condense(self, data: QPData) -> CondensedQP:
        """Condense one :class:`QPData` (JAX, compiled once per pattern) to numpy.

        Every state with a finite bound becomes a row (the pattern is static: it is the
        envelope of ``build_qp``), and ``P`` is used densely only if it is not diagonal.
        """
        N, M = self._sizes(data)
        nx = NX * (N + 1)
        bounded = np.isfinite(data.lb[:nx]) | np.isfinite(data.ub[:nx])
        P = data.P
        dense_cost = np.count_nonzero(P) != np.count_nonzero(np.diagonal(P))
        cqp = condense_qp_arrays(
            data, N=N, M=M, state_idx=tuple(np.flatnonzero(bounded).tolist()),
            dense_cost=dense_cost,
        )  # fmt: skip
        return CondensedQP(*(np.asarray(a) for a in jax.device_get(cqp)))

    def solve(self, data: QPData) -> QPSolution:
        """Solve one full :class:`QPData` instance (condensed here); never raises."""
        start = time.perf_counter()
        n = int(np.shape(data.q)[0])
        try:
            if nonfinite_input(data):
                return failed_solution(n, QPStatus.NONFINITE)
            if not _is_mpc_layout(data, *self._sizes(data)):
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
            if not all(np.isfinite(a).all() for a in (H, f, Aineq)):
                return failed_solution(n, QPStatus.NONFINITE)
            m = f.shape[0]
            sense = np.zeros(m + lo.shape[0], dtype=np.int32)
            sense[m:][np.asarray(cqp.is_eq, bool)] = _EQUALITY
            y, _fval, flag, info = _import_daqp().solve(
                H, f, Aineq, np.concatenate([ub, hi]), np.concatenate([lb, lo]), sense,
                **self.settings,
            )  # fmt: skip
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
