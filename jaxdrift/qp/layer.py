"""The QP layer: solve one QP instance, or a batch of them, with a named backend.

Every solve returns a :class:`QPSolution` whose ``status`` says whether ``x`` may be
used; numerical failures never raise (SPEC §3 "QP failure"). The only exceptions are
for malformed input shapes or an unknown backend name: programming errors, caught on
the first call.

Batches run instance by instance, in this process by default. With ``workers > 1``
they go to a persistent pool, of processes by default. Why not threads by default:
PIQP holds the GIL throughout, and Clarabel releases it only inside its interior-point
loop (~4.5 of ~7 ms per 270-variable MPC QP; its setup, qpsolvers and our conversion
hold it), so threads cannot beat ~x1.5 with any number of cores. Measured on 64 such
solves, 2 cores shared with other jobs: threads x0.75-1.9 (Clarabel), x0.95-1.2
(PIQP); processes x0.6-1.7 (Clarabel), x0.8-1.0 (PIQP), after ~3-4 s of start-up and
~0.6 ms per instance to ship the (compressed) data. No reliable gain on such a
machine, hence the sequential default. The process pool uses ``spawn`` because
forking a process that runs JAX's threads can deadlock, so scripts need the usual
``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from jaxdrift.qp.backends.registry import QPBackend, get_backend
from jaxdrift.qp.problem import QPData, QPSolution, QPStatus, as_qp_data, failed_solution

# One backend object per name, so that repeated solve_qp(data, "clarabel") calls keep
# their cached sparsity patterns. Pass your own object to change tolerances.
_DEFAULT_BACKENDS: dict[str, QPBackend] = {}
_POOLS: dict[tuple[str, int], Executor] = {}  # (executor kind, workers) -> pool
_CHUNKS_PER_WORKER = 4  # a few chunks per worker balance uneven solve times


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


def _pack(chunk: QPData) -> tuple:
    """Shrink a chunk for the pipe: each matrix field keeps only its union nonzeros.

    The dense MPC matrices are ~98 % zeros; pickling them whole cost ~2 ms per
    270-variable instance (~1.3 MB), a third of a solve. Exact: NaNs count as nonzero.
    """
    packed: list = []
    for field in chunk:
        if field.ndim == 3:
            flat = field.reshape(field.shape[0], -1)
            idx = np.flatnonzero((flat != 0).any(axis=0))
            packed.append((field.shape, idx, flat[:, idx]))
        else:
            packed.append(field)
    return tuple(packed)


def _unpack(packed: tuple) -> QPData:
    fields = []
    for item in packed:
        if isinstance(item, tuple):
            shape, idx, values = item
            full = np.zeros((shape[0], shape[1] * shape[2]))
            full[:, idx] = values
            item = full.reshape(shape)
        fields.append(item)
    return QPData(*fields)


def _solve_packed_chunk(backend: QPBackend, packed: tuple) -> list[QPSolution]:
    """Worker entry point: unpack a chunk made by :func:`_pack` and solve it."""
    return _solve_chunk(backend, _unpack(packed))


def _stack(solutions: list[QPSolution], n: int) -> QPSolution:
    return QPSolution(
        x=np.stack([s.x for s in solutions]) if solutions else np.empty((0, n)),
        status=np.array([s.status for s in solutions], dtype=np.int64),
        objective=np.array([s.objective for s in solutions], dtype=np.float64),
        iterations=np.array([s.iterations for s in solutions], dtype=np.int64),
        solve_time_s=np.array([s.solve_time_s for s in solutions], dtype=np.float64),
    )


def _pool(kind: str, workers: int) -> Executor:
    pool = _POOLS.get((kind, workers))
    if pool is None:
        if kind == "process":
            context = multiprocessing.get_context("spawn")
            pool = ProcessPoolExecutor(workers, mp_context=context)
        else:
            pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxdrift-qp")
        _POOLS[(kind, workers)] = pool
    return pool


def shutdown_pools() -> None:
    """Stop the worker processes and threads of :func:`solve_qp_batch` (also at exit)."""
    while _POOLS:
        _POOLS.popitem()[1].shutdown(wait=True, cancel_futures=True)


def _solve_in_pool(
    backend: QPBackend, data: QPData, workers: int, executor: str
) -> list[QPSolution]:
    B, n = data.q.shape
    bounds = np.linspace(0, B, min(B, workers * _CHUNKS_PER_WORKER) + 1).astype(int)
    spans = list(zip(bounds[:-1], bounds[1:], strict=True))
    pool = _pool(executor, workers)
    futures = []
    for a, b in spans:
        chunk = QPData(*(field[a:b] for field in data))
        if executor == "process":  # only processes need the data shipped compactly
            futures.append(pool.submit(_solve_packed_chunk, backend, _pack(chunk)))
        else:
            futures.append(pool.submit(_solve_chunk, backend, chunk))
    solutions: list[QPSolution] = []
    for (a, b), future in zip(spans, futures, strict=True):
        try:
            solutions.extend(future.result())
        except Exception as error:  # noqa: BLE001  a dead worker fails its chunk only
            if isinstance(error, BrokenProcessPool):
                _POOLS.pop((executor, workers), None)  # rebuilt on the next call
            solutions.extend(failed_solution(n, QPStatus.OTHER) for _ in range(a, b))
    return solutions


def solve_qp_batch(
    data: QPData,
    backend: str | QPBackend = "clarabel",
    workers: int | None = None,
    executor: str = "process",
) -> QPSolution:
    """Solve ``B`` independent QP instances; one failure does not affect the others.

    Args:
        data: :class:`QPData` whose fields all carry a leading batch axis ``B``
            (``P (B, n, n), q (B, n), ...``).
        backend: as in :func:`solve_qp`.
        workers: ``None`` or 1 solves in this process, in order; ``k > 1`` spreads the
            instances over a persistent pool of ``k`` workers.
        executor: ``"process"`` (spawned processes: scales with cores for every
            backend) or ``"thread"`` (no start-up or transfer cost, but only Clarabel's
            interior-point loop runs outside the GIL; see the module docstring).

    Returns:
        Batched :class:`QPSolution`: ``x (B, n)``, ``status (B,)`` int,
        ``objective (B,)``, ``iterations (B,)``, ``solve_time_s (B,)``; row ``i``
        equals ``solve_qp`` of instance ``i``.

    Raises:
        ValueError: inconsistent shapes, an unknown backend name, ``workers < 1`` or
            an unknown executor.
    """
    data = as_qp_data(data)
    (B,) = _check_shapes(data, batched=True)
    solver = _resolve(backend)
    workers = 1 if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor not in ("process", "thread"):
        raise ValueError(f"executor must be 'process' or 'thread', got {executor!r}")
    if workers == 1 or B <= 1:
        solutions = _solve_chunk(solver, data)
    else:
        solutions = _solve_in_pool(solver, data, workers, executor)
    return _stack(solutions, data.q.shape[-1])
