"""Second, independent QP backend: PIQP (proximal interior point) via its own API.

PIQP takes the problem in our form directly (two-sided ``l <= C z <= u`` rows and
variable bounds, infinities allowed), so nothing is stacked and no code is shared with
the qpsolvers path of the reference backend: a bug in one conversion cannot hide in
both. That is what makes it useful as a cross-check of Clarabel.
"""

from __future__ import annotations

import time

import numpy as np
import piqp

from jaxdrift.qp.problem import (
    CscConverter,
    QPData,
    QPSolution,
    QPStatus,
    failed_solution,
    finish_solution,
    nonfinite_input,
)

# PIQP status names -> QPStatus (names, so an unknown future status maps to OTHER).
_STATUS = {
    "PIQP_SOLVED": QPStatus.SOLVED,
    "PIQP_PRIMAL_INFEASIBLE": QPStatus.INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": QPStatus.OTHER,  # unbounded below: impossible if P > 0
    "PIQP_MAX_ITER_REACHED": QPStatus.MAX_ITER,
    "PIQP_NUMERICS": QPStatus.NUMERICAL,
}


class PiqpBackend:
    """Solve one :class:`QPData` instance with PIQP's sparse solver.

    Args:
        eps_abs: absolute primal/dual residual tolerance.
        eps_rel: relative primal/dual residual tolerance.
        eps_duality_gap_abs: absolute duality-gap tolerance.
        eps_duality_gap_rel: relative duality-gap tolerance.
        max_iter: iteration limit.

    The object is picklable (process pools) and safe to share between threads: a fresh
    PIQP solver is set up per call.
    """

    name = "piqp"
    form = "full"  # the QP it is handed (see registry.QPBackend)
    runs_on = "host"

    def __init__(
        self,
        eps_abs: float = 1e-8,
        eps_rel: float = 1e-9,
        eps_duality_gap_abs: float = 1e-8,
        eps_duality_gap_rel: float = 1e-9,
        max_iter: int = 250,
    ) -> None:
        self.settings = dict(
            eps_abs=float(eps_abs),
            eps_rel=float(eps_rel),
            eps_duality_gap_abs=float(eps_duality_gap_abs),
            eps_duality_gap_rel=float(eps_duality_gap_rel),
            max_iter=int(max_iter),
        )
        self._to_csc = {"P": CscConverter(), "A": CscConverter(), "C": CscConverter()}

    def __repr__(self) -> str:
        return f"PiqpBackend({self.settings})"

    def solve(self, data: QPData) -> QPSolution:
        """Solve one instance; never raises.

        Args:
            data: :class:`QPData` of float64 numpy arrays, no batch axis.

        Returns:
            :class:`QPSolution`; ``x`` is NaN unless PIQP reports ``PIQP_SOLVED`` and
            the iterate is finite.
        """
        start = time.perf_counter()
        P, q, A, b, C, l, u, lb, ub = data
        n = int(np.shape(q)[0])
        iterations = -1
        try:
            if nonfinite_input(data):
                return failed_solution(n, QPStatus.NONFINITE)
            solver = piqp.SparseSolver()
            solver.settings.verbose = False
            for key, value in self.settings.items():
                setattr(solver.settings, key, value)
            has_A, has_C = b.size > 0, l.size > 0
            solver.setup(
                self._to_csc["P"](P),
                q,
                self._to_csc["A"](A) if has_A else None,
                b if has_A else None,
                self._to_csc["C"](C) if has_C else None,
                l if has_C else None,
                u if has_C else None,
                lb,
                ub,
            )
            result = solver.solve()
            status = _STATUS.get(getattr(result, "name", str(result)), QPStatus.OTHER)
            iterations = int(solver.result.info.iter)
            x = np.array(solver.result.x)  # copy: the buffer belongs to the solver
        except Exception:  # noqa: BLE001  failure is a value, never an exception
            status, x = QPStatus.OTHER, None
        return finish_solution(data, x, status, iterations, time.perf_counter() - start)
