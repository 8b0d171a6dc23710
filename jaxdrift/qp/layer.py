"""The QP layer: solve one QP instance, or a batch of them in order, with a named backend.

Every solve returns a :class:`QPSolution` whose ``status`` says whether ``x`` may be
used; numerical failures never raise (SPEC §3 "QP failure"). The only exceptions are
for malformed input shapes or an unknown backend name: programming errors, caught on
the first call.

Parallelism is not this layer's business: studies and sweeps spread whole batches of
closed-loop instances over worker processes (:mod:`jaxdrift.sweep.executors`), which
parallelises the JAX work and the solves together.
"""

from __future__ import annotations

import numpy as np

from jaxdrift.qp.backends.registry import QPBackend, get_backend
from jaxdrift.qp.problem import QPData, QPSolution, as_qp_data

# One backend object per name, so that repeated solve_qp(data, "clarabel") calls keep
# their cached sparsity patterns. Pass your own object to change tolerances.
_DEFAULT_BACKENDS: dict[str, QPBackend] = {}


def _resolve(backend: str | QPBackend) -> QPBackend:
    if not isinstance(backend, str):
        return get_backend(backend)
    key = backend.lower()
    if key not in _DEFAULT_BACKENDS:
        _DEFAULT_BACKENDS[key] = get_backend(key)  # raises ValueError for bad names
    return _DEFAULT_BACKENDS[key]


def _check_shapes(data: QPData, batched: bool) -> tuple[int, ...]:
    """Raise ValueError unless the fields have consistent shapes; return the batch shape."""
    if data.q.ndim != (2 if batched else 1):
        raise ValueError(f"q must be {'(B, n)' if batched else '(n,)'}, got {data.q.shape}")
    lead = data.q.shape[:-1]
    n, me, mi = data.q.shape[-1], data.b.shape[-1], data.l.shape[-1]
    expected = dict(P=(n, n), q=(n,), A=(me, n), b=(me,), C=(mi, n), l=(mi,), u=(mi,))
    expected.update(lb=(n,), ub=(n,))
    for name, shape in expected.items():
        got = getattr(data, name).shape
        if got != lead + shape:
            raise ValueError(f"QPData.{name} has shape {got}, expected {lead + shape}")
    return lead


def solve_qp(data: QPData, backend: str | QPBackend = "clarabel") -> QPSolution:
    """Solve one QP instance.

    Args:
        data: :class:`QPData` without batch axis: ``P (n, n), q (n,), A (me, n),
            b (me,), C (mi, n), l (mi,), u (mi,), lb (n,), ub (n,)``; numpy or JAX
            arrays, converted to float64 numpy once.
        backend: a registered name (``"clarabel"``, ``"piqp"``) or a backend object
            (e.g. ``get_backend("clarabel", tol_feas=1e-9)``, reused across calls).

    Returns:
        :class:`QPSolution` with ``x (n,)`` (NaN unless ``status == QPStatus.SOLVED``),
        ``status``, ``objective``, ``iterations`` and ``solve_time_s``.

    Raises:
        ValueError: inconsistent shapes or an unknown backend name.
    """
    data = as_qp_data(data)
    _check_shapes(data, batched=False)
    return _resolve(backend).solve(data)


def _instance(data: QPData, i: int) -> QPData:
    return QPData(*(field[i] for field in data))


def _solve_chunk(backend: QPBackend, chunk: QPData) -> list[QPSolution]:
    """Solve the instances of ``chunk`` (leading axis) in order."""
    return [backend.solve(_instance(chunk, i)) for i in range(chunk.q.shape[0])]


def _stack(solutions: list[QPSolution], n: int) -> QPSolution:
    return QPSolution(
        x=np.stack([s.x for s in solutions]) if solutions else np.empty((0, n)),
        status=np.array([s.status for s in solutions], dtype=np.int64),
        objective=np.array([s.objective for s in solutions], dtype=np.float64),
        iterations=np.array([s.iterations for s in solutions], dtype=np.int64),
        solve_time_s=np.array([s.solve_time_s for s in solutions], dtype=np.float64),
    )


def solve_qp_batch(data: QPData, backend: str | QPBackend = "clarabel") -> QPSolution:
    """Solve ``B`` independent QP instances in order; one failure does not affect the others.

    Args:
        data: :class:`QPData` whose fields all carry a leading batch axis ``B``
            (``P (B, n, n), q (B, n), ...``).
        backend: as in :func:`solve_qp`.

    Returns:
        Batched :class:`QPSolution`: ``x (B, n)``, ``status (B,)`` int,
        ``objective (B,)``, ``iterations (B,)``, ``solve_time_s (B,)``; row ``i``
        equals ``solve_qp`` of instance ``i``.

    Raises:
        ValueError: inconsistent shapes or an unknown backend name.
    """
    data = as_qp_data(data)
    _check_shapes(data, batched=True)
    return _stack(_solve_chunk(_resolve(backend), data), data.q.shape[-1])
