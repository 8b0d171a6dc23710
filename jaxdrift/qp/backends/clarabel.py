"""Reference QP backend: Clarabel (interior point) through ``qpsolvers``.

Conversion per solve: ``P, A`` and the stacked ``G = [C_u; -C_l]`` go dense -> CSC
with cached sparsity patterns (:class:`~jaxdrift.qp.problem.CscConverter`); rows of
``C`` whose bound is infinite are dropped from ``G`` (they constrain nothing). The
variable bounds go to qpsolvers as ``lb, ub``; qpsolvers appends them to ``G`` as
identity rows and Clarabel's presolve removes the infinite ones.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import qpsolvers

from jaxdrift.qp.problem import (
    CscConverter,
    QPData,
    QPSolution,
    QPStatus,
    failed_solution,
    finish_solution,
    nonfinite_input,
)

# qpsolvers warns on every unsuccessful Clarabel solve. Here the status is returned as
# a value and counted by the controller, so the warning is only noise. A narrow filter
# (this message only) rather than ``warnings.catch_warnings`` around each solve, which
# is not thread-safe; re-installed when missing because test runners reset filters.
_QUIET = r"Clarabel\.rs terminated with status"


def _silence_status_warning() -> None:
    for _action, message, *_ in warnings.filters:
        if message is not None and message.pattern == _QUIET:
            return
    warnings.filterwarnings("ignore", message=_QUIET)


# Clarabel status names (str(SolverStatus)) -> QPStatus. Names, not enum members, so a
# Clarabel release that adds a status falls through to OTHER instead of failing.
_STATUS = {
    "Solved": QPStatus.SOLVED,
    "AlmostSolved": QPStatus.NUMERICAL,  # reduced accuracy only; see accept_almost_solved
    "PrimalInfeasible": QPStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": QPStatus.INFEASIBLE,
    "DualInfeasible": QPStatus.OTHER,  # unbounded below: impossible if P > 0
    "AlmostDualInfeasible": QPStatus.OTHER,
    "MaxIterations": QPStatus.MAX_ITER,
    "MaxTime": QPStatus.MAX_ITER,
    "NumericalError": QPStatus.NUMERICAL,
    "InsufficientProgress": QPStatus.NUMERICAL,
}


class ClarabelBackend:
    """Solve one :class:`QPData` instance with Clarabel via ``qpsolvers.solve_problem``.

    Args:
        tol_gap_abs: absolute duality-gap tolerance.
        tol_gap_rel: relative duality-gap tolerance.
        tol_feas: primal and dual feasibility tolerance.
        tol_infeas_abs: absolute tolerance of the infeasibility certificate.
        tol_infeas_rel: relative tolerance of the infeasibility certificate.
        max_iter: interior-point iteration limit.
        time_limit_s: wall-clock limit per solve in seconds (``inf``: none).
        accept_almost_solved: count Clarabel's ``AlmostSolved`` (reduced accuracy,
            ~5e-5) as ``SOLVED``; off by default so that a solve is judged by the
            tolerances above.

    The object is picklable (process pools) and safe to share between threads.
    """

    name = "clarabel"
    form = "full"  # the QP it is handed (see registry.QPBackend)
    runs_on = "host"

    def __init__(
        self,
        tol_gap_abs: float = 1e-8,
        tol_gap_rel: float = 1e-8,
        tol_feas: float = 1e-8,
        tol_infeas_abs: float = 1e-8,
        tol_infeas_rel: float = 1e-8,
        max_iter: int = 200,
        time_limit_s: float = float("inf"),
        accept_almost_solved: bool = False,
    ) -> None:
        self.settings = dict(
            tol_gap_abs=float(tol_gap_abs),
            tol_gap_rel=float(tol_gap_rel),
            tol_feas=float(tol_feas),
            tol_infeas_abs=float(tol_infeas_abs),
            tol_infeas_rel=float(tol_infeas_rel),
            max_iter=int(max_iter),
            time_limit=float(time_limit_s),
        )
        self.accept_almost_solved = bool(accept_almost_solved)
        self._to_csc = {"P": CscConverter(), "A": CscConverter(), "G": CscConverter()}

    def __repr__(self) -> str:
        return f"ClarabelBackend({self.settings}, accept_almost_solved={self.accept_almost_solved})"

    def to_problem(self, data: QPData) -> qpsolvers.Problem:
        """Convert one instance to a sparse ``qpsolvers.Problem`` (``G z <= h`` form)."""
        P, q, A, b, C, l, u, lb, ub = data
        upper, lower = np.isfinite(u), np.isfinite(l)
        G_dense = np.concatenate((C[upper], -C[lower]))
        h = np.concatenate((u[upper], -l[lower]))
        has_G, has_A = h.size > 0, b.size > 0
        has_lb, has_ub = np.isfinite(lb).any(), np.isfinite(ub).any()
        if not (has_G or has_A or has_lb or has_ub):
            # qpsolvers would hand an unconstrained QP to LSQR (other statuses and
            # tolerances); an all-inf bound keeps it in Clarabel.
            has_ub = True
        return qpsolvers.Problem(
            self._to_csc["P"](P),
            q,
            self._to_csc["G"](G_dense) if has_G else None,
            h if has_G else None,
            self._to_csc["A"](A) if has_A else None,
            b if has_A else None,
            lb if has_lb else None,
            ub if has_ub else None,
        )

    def solve(self, data: QPData) -> QPSolution:
        """Solve one instance; never raises.

        Args:
            data: :class:`QPData` of float64 numpy arrays, no batch axis.

        Returns:
            :class:`QPSolution`; ``x`` is NaN unless the solver reports ``Solved``
            (``found``) and the iterate is finite.
        """
        start = time.perf_counter()
        n = int(np.shape(data.q)[0])
        try:
            if nonfinite_input(data):
                return failed_solution(n, QPStatus.NONFINITE)
            _silence_status_warning()
            solution = qpsolvers.solve_problem(
                self.to_problem(data), solver="clarabel", **self.settings
            )
            name = str(solution.extras.get("status"))
            status = _STATUS.get(name, QPStatus.OTHER)
            if name == "AlmostSolved" and self.accept_almost_solved:
                status = QPStatus.SOLVED
            elif status == QPStatus.SOLVED and not solution.found:
                status = QPStatus.OTHER  # the two disagree: trust neither
            x = solution.x
        except Exception:  # noqa: BLE001  failure is a value: a solver panic or
            # qpsolvers' ProblemError must not take down a lap or a batch.
            status, x = QPStatus.OTHER, None
        # qpsolvers does not pass Clarabel's iteration count on (extras has s, status,
        # solve_time only), hence -1.
        return finish_solution(data, x, status, -1, time.perf_counter() - start)
