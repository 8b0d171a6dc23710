"""QP data containers and status codes shared by every QP backend.

The QP solved per control step is

    minimise    0.5 z' P z + q' z
    subject to  A z = b                (equalities, e.g. the dynamics)
                l <= C z <= u          (two-sided rows, +-inf for one-sided)
                lb <= z <= ub          (variable bounds, +-inf allowed)

``build_qp`` produces it in JAX with fixed shapes; it is converted to numpy once per
control step and handed to a backend. Every array may carry a leading batch axis ``B``
for :func:`jaxdrift.qp.solve_qp_batch`.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp


class QPStatus(enum.IntEnum):
    """Outcome of one QP solve. Failure is a value, never an exception."""

    SOLVED = 0
    INFEASIBLE = 1  # primal infeasible (certificate from the solver)
    MAX_ITER = 2  # iteration or time limit reached
    NUMERICAL = 3  # numerical trouble or only reduced accuracy reached
    NONFINITE = 4  # NaN/inf in the input data or in the returned solution
    OTHER = 5  # anything else (dual infeasible, solver error, not run)


class QPData(NamedTuple):
    """One QP instance as float64 numpy arrays (or a batch, leading axis ``B``).

    Attributes:
        P: ``(n, n)`` symmetric positive (semi)definite cost Hessian.
        q: ``(n,)`` linear cost.
        A: ``(me, n)`` equality matrix (``me`` may be 0).
        b: ``(me,)`` equality right-hand side.
        C: ``(mi, n)`` inequality matrix (``mi`` may be 0).
        l: ``(mi,)`` lower row bounds, ``-inf`` where the row has none.
        u: ``(mi,)`` upper row bounds, ``+inf`` where the row has none.
        lb: ``(n,)`` variable lower bounds, ``-inf`` allowed.
        ub: ``(n,)`` variable upper bounds, ``+inf`` allowed.
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    l: np.ndarray  # noqa: E741  (the standard name of the lower row bound)
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


class QPSolution(NamedTuple):
    """Result of one QP solve (or a batch, leading axis ``B`` on every field).

    Attributes:
        x: ``(n,)`` primal solution; NaN-filled unless ``status == SOLVED``.
        status: ``int``, a :class:`QPStatus` value.
        objective: ``0.5 x'Px + q'x`` at ``x`` (NaN when not solved).
        iterations: solver iterations, ``-1`` where the interface does not report them.
        solve_time_s: wall time of the backend call in seconds, conversion included
            (what the control loop pays).
    """

    x: np.ndarray
    status: int | np.ndarray
    objective: float | np.ndarray
    iterations: int | np.ndarray
    solve_time_s: float | np.ndarray


def as_qp_data(data: QPData) -> QPData:
    """Return ``data`` with every field as a float64 numpy array (JAX arrays accepted)."""
    return QPData(*(np.asarray(field, dtype=np.float64) for field in data))


def nonfinite_input(data: QPData) -> bool:
    """True if ``data`` holds a NaN, an infinite matrix/cost entry or a wrong-signed inf.

    Only ``l, lb = -inf`` and ``u, ub = +inf`` are meaningful infinities (an absent
    bound); anything else would reach the solver as garbage, so it is caught here.
    """
    P, q, A, b, C, l, u, lb, ub = data
    for arr in (P, q, A, b, C):
        if not np.isfinite(arr).all():
            return True
    for lower in (l, lb):
        if np.isnan(lower).any() or (lower == np.inf).any():
            return True
    for upper in (u, ub):
        if np.isnan(upper).any() or (upper == -np.inf).any():
            return True
    return False


def objective_value(data: QPData, x: np.ndarray) -> float:
    """Evaluate ``0.5 x'Px + q'x`` for one instance (``x`` is ``(n,)``)."""
    return float(0.5 * x @ (data.P @ x) + data.q @ x)


def failed_solution(
    n: int, status: QPStatus, iterations: int = -1, solve_time_s: float = 0.0
) -> QPSolution:
    """A :class:`QPSolution` for a failed solve: NaN ``x`` and objective."""
    return QPSolution(
        x=np.full(n, np.nan),
        status=int(status),
        objective=float("nan"),
        iterations=int(iterations),
        solve_time_s=float(solve_time_s),
    )


def finish_solution(
    data: QPData,
    x: np.ndarray | None,
    status: QPStatus,
    iterations: int,
    solve_time_s: float,
) -> QPSolution:
    """Build the result of a backend call, trusting ``x`` only if solved AND finite.

    A solver can report success with a NaN iterate (or fail with a plausible one), so
    both checks are needed before the plan is applied to the vehicle.
    """
    n = data.q.shape[0]
    if status != QPStatus.SOLVED:
        return failed_solution(n, status, iterations, solve_time_s)
    x = np.asarray(x, dtype=np.float64) if x is not None else np.full(n, np.nan)
    if x.shape != (n,) or not np.isfinite(x).all():
        return failed_solution(n, QPStatus.NONFINITE, iterations, solve_time_s)
    objective = objective_value(data, x)
    if not np.isfinite(objective):
        return failed_solution(n, QPStatus.NONFINITE, iterations, solve_time_s)
    return QPSolution(x, int(status), objective, int(iterations), float(solve_time_s))


class CscConverter:
    """Dense ``(r, c)`` -> ``scipy.sparse.csc_matrix`` with a cached sparsity pattern.

    The MPC matrices keep their structure from step to step, so the pattern is found
    once and later calls only gather the values: on the 270-variable MPC QP this takes
    ~75 us per matrix instead of ~450 us for ``csc_matrix(dense)`` (measured). The
    pattern is checked on every call (all nonzeros of the input must lie in it; an
    exact count, not a tolerance) and grown to the union when they do not, so a
    value that is sometimes exactly zero costs one slow call, never a wrong matrix.
    Entries of the pattern that are zero now are kept as explicit zeros.

    Safe to share between threads: the cache is one immutable tuple swapped whole.
    """

    def __init__(self) -> None:
        self._cache: tuple | None = None  # (shape, flat_idx, indices, indptr)

    def __call__(self, M: np.ndarray) -> sp.csc_matrix:
        """Convert ``M`` (2-D float64) to CSC, reusing the cached pattern if it fits."""
        M = np.ascontiguousarray(M, dtype=np.float64)
        cache = self._cache
        if cache is not None and cache[0] == M.shape:
            values = M.ravel().take(cache[1])
            if np.count_nonzero(values) == np.count_nonzero(M):
                return sp.csc_matrix((values, cache[2], cache[3]), shape=M.shape)
        cache = self._build(M, cache)
        self._cache = cache
        return sp.csc_matrix((M.ravel().take(cache[1]), cache[2], cache[3]), shape=M.shape)

    @staticmethod
    def _build(M: np.ndarray, old: tuple | None) -> tuple:
        mask = M != 0
        if old is not None and old[0] == M.shape:
            mask.ravel()[old[1]] = True  # union with the old pattern: it stabilises
        # nonzero() of the transpose walks column by column: exactly CSC order.
        cols, rows = np.nonzero(mask.T)
        counts = np.bincount(cols, minlength=M.shape[1])
        indptr = np.concatenate(([0], np.cumsum(counts))).astype(np.int32)
        flat_idx = rows.astype(np.int64) * M.shape[1] + cols
        return (M.shape, flat_idx, rows.astype(np.int32), indptr)
