"""What one executor task does: run a chunk of a study on the batched engine, store it.

A :class:`ChunkTask` holds only plain Python values (no JAX arrays), and a task reaches a
fresh worker before its first computation. That gives :func:`prepare_worker` the chance to
pin XLA and the BLAS libraries to one thread -- a worker is one core's worth of work, and
two workers each spinning a thread pool over both cores only contend -- and to point JAX
at the shared persistent compilation cache, so that a worker started after the first one
loads the compiled engine from disk instead of compiling it again.

Each task writes its own chunk file (through :mod:`jaxdrift.sweep.store`, atomically) and
returns only a small summary, so nothing large travels back to the scheduler.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

# The cache lives in cache.py (with its permission check); these names stay importable here.
from jaxdrift.sweep.cache import CACHE_ENV as CACHE_ENV
from jaxdrift.sweep.cache import default_cache_dir as default_cache_dir
from jaxdrift.sweep.cache import enable_compilation_cache

# One thread per worker for XLA's CPU backend and for numpy's BLAS.
THREAD_ENV = {
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def worker_env(cache_dir: str | None) -> dict[str, str]:
    """Environment for a fresh worker process: one thread, and the compilation cache."""
    env = dict(THREAD_ENV)
    if cache_dir:
        env.update({
            "JAX_COMPILATION_CACHE_DIR": cache_dir,
            # Cache every compiled phase: the engine's are few, and all are worth keeping.
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1",
        })  # fmt: skip
    return env


def prepare_worker(cache_dir: str | None) -> None:
    """Give this worker process one XLA thread and the shared compilation cache.

    A worker started by the local executor or a ``LocalCluster`` inherits the variables at
    spawn; a worker of an external Dask cluster gets them here, at its first task. XLA reads
    ``XLA_FLAGS`` when its CPU client starts (the first computation, not ``import jax``), so
    setting it now still takes effect in a fresh worker; the cache is set through
    ``jax.config`` because the environment variable is read at import.
    """
    for key, value in THREAD_ENV.items():
        os.environ.setdefault(key, value)
    enable_compilation_cache(cache_dir)


def in_worker(fn, task):
    """``fn(task)`` in a prepared worker process (what executors other than serial run)."""
    prepare_worker(task.cache_dir)
    return fn(task)


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of a study, in plain values (picklable without importing JAX).

    ``values[i]`` holds the swept values (in ``names`` order, namespaced axis names) of
    instance ``instances[i]``; ``vehicle``/``model``/``controller`` are the study's fixed
    overrides (``model`` only where the controller's model differs from the plant),
    ``detector`` its nominal thresholds; ``path`` is where the chunk is written.
    """

    study: str
    index: int
    instances: tuple[int, ...]
    names: tuple[str, ...]
    values: tuple[tuple, ...]
    vehicle: dict
    controller: dict
    track: str
    laps: int
    backend: str
    max_lap_steps: int
    path: str
    cache_dir: str | None = None
    model: dict | None = None
    detector: dict | None = None
    model_friction: str = "scalar"

    @property
    def key(self) -> str:
        return f"jaxdrift-{self.study}-chunk-{self.index:05d}"


def run_chunk(task: ChunkTask) -> dict:
    """Run ``task`` on the closed-loop driver, write its chunk file, return a summary."""
    t0 = time.perf_counter()
    import jaxdrift  # noqa: F401  (float64 on)
    from jaxdrift.sweep import store
    from jaxdrift.sweep.chunk import simulate_chunk
    from jaxdrift.track import load_track

    track = load_track(task.track)
    ds, steps = simulate_chunk(task.names, task.values, task.instances, track, task.laps,
                               task.backend, task.vehicle, task.controller, task.model,
                               task.detector, task.model_friction, task.max_lap_steps)  # fmt: skip
    store.save_dataset(ds, Path(task.path))
    return {
        "index": task.index,
        "instances": list(task.instances),
        "steps": steps,
        "seconds": time.perf_counter() - t0,
        "pid": os.getpid(),
        "host": socket.gethostname(),
    }
