"""What one executor task does: run a chunk of a study on the batched engine, store it.

A :class:`ChunkTask` holds only plain Python values (no JAX arrays), and a task reaches a
fresh worker before its first computation. That gives :func:`prepare_worker` the chance to
pin XLA and the BLAS libraries to one thread -- a worker is one core's worth of work, and
two workers each spinning a thread pool over both cores only contend -- and to point JAX
at the shared persistent compilation cache, so that a worker started after the first one
loads the compiled engine from disk instead of compiling it again.

Each task writes its own chunk file (through :mod:`jaxdrift.storage.store`, atomically) and
returns only a small summary, so nothing large travels back to the scheduler. A task that
meets an error no retry can fix (a full disk, a folder it may not write, a track file that
changed under the study) returns an :class:`Unrecoverable` instead of raising, so that no
executor retries it (Dask retries whatever raises).
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

# The cache lives in cache.py (with its permission check); these names stay importable here.
from jaxdrift.storage.cache import CACHE_ENV as CACHE_ENV
from jaxdrift.storage.cache import default_cache_dir as default_cache_dir
from jaxdrift.storage.cache import enable_compilation_cache

# One thread per worker for XLA's CPU backend and for numpy's BLAS.
THREAD_ENV = {
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def worker_xla_flags(current: str | None) -> str:
    """A worker's ``XLA_FLAGS``: this process's (``current``; an instruction-set cap such
    as ``--xla_cpu_max_isa=AVX2`` changes results' last bits, so every worker must run
    with the caller's) and the one-thread flags of :data:`THREAD_ENV` that it does not set."""
    name = lambda f: f.lstrip("-").split("=")[0]  # noqa: E731
    flags = (current or "").split()
    named = {name(f) for f in flags}
    return " ".join(flags + [f for f in THREAD_ENV["XLA_FLAGS"].split() if name(f) not in named])


def worker_env(cache_dir: str | None) -> dict[str, str]:
    """Environment for a fresh worker process: one thread, this process's other XLA flags,
    and the compilation cache."""
    env = dict(THREAD_ENV, XLA_FLAGS=worker_xla_flags(os.environ.get("XLA_FLAGS")))
    if cache_dir:
        env.update(
            {
                "JAX_COMPILATION_CACHE_DIR": cache_dir,
                # Cache every compiled phase: the engine's are few, and all are worth keeping.
                "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1",
            }
        )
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
    os.environ["XLA_FLAGS"] = worker_xla_flags(os.environ.get("XLA_FLAGS"))
    enable_compilation_cache(cache_dir)


class Unrecoverable(NamedTuple):
    """What a task returns for an error that a retry cannot fix (and that every further
    chunk of the study would meet): ``error`` is its one-line text."""

    error: str


class InputChanged(RuntimeError):
    """An input of the study changed after it started (e.g. its track file was edited)."""


# Storage errors that stay until someone acts: no space, no quota, no permission, read-only.
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS}


def error_text(err: BaseException) -> str:
    return "".join(traceback.format_exception_only(type(err), err)).strip()


def is_unrecoverable(err: BaseException) -> bool:
    """True for errors a retry of the same task cannot fix."""
    if isinstance(err, InputChanged):
        return True
    return isinstance(err, OSError) and err.errno in _STORAGE_ERRNOS


def guarded(fn, task):
    """``fn(task)``, with an unrecoverable error returned as :class:`Unrecoverable`."""
    try:
        return fn(task)
    except Exception as err:
        if is_unrecoverable(err):
            return Unrecoverable(error_text(err))
        raise


def in_worker(fn, task):
    """``fn(task)`` in a prepared worker process (what executors other than serial run)."""
    prepare_worker(task.cache_dir)
    return guarded(fn, task)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _watch_parent(parent_pid: int, period_s: float) -> None:
    while os.getppid() == parent_pid:
        time.sleep(period_s)
    os._exit(1)


def die_with_parent(parent_pid: int, period_s: float = 1.0) -> None:
    """End this worker process when ``parent_pid`` dies, even by SIGKILL (a pool
    initializer: an orphaned worker holds its memory and waits forever for tasks).

    On Linux the kernel sends SIGKILL at once (``PR_SET_PDEATHSIG``). That signal follows
    the *thread* that spawned the worker and is not set on other systems, so a thread also
    polls the parent pid; it also catches a parent that died before the signal was set.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(1)
    # A terminal's Ctrl-C reaches the whole process group: the parent decides what it
    # means (finish the chunks in flight, or stop at once), so a worker does not die of it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(
        target=_watch_parent, args=(parent_pid, period_s), daemon=True, name="jaxdrift-parent-watch"
    ).start()


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of a study, in plain values (picklable without importing JAX).

    ``values[i]`` holds the swept values (in ``names`` order, namespaced axis names) of
    instance ``instances[i]``; ``vehicle``/``model``/``controller`` are the study's fixed
    overrides (``model`` only where the controller's model differs from the plant),
    ``detector`` its nominal thresholds; ``path`` is where the chunk is written.
    ``identity`` is the study's identity digest (written into the chunk's attrs) and
    ``track_digest`` that of the track it was started with (checked against the track the
    worker loads); empty strings skip both.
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
    max_lap_steps: int | None  # None: the largest loop.lap_step_limit of its instances
    path: str
    cache_dir: str | None = None
    model: dict | None = None
    detector: dict | None = None
    model_friction: str = "scalar"
    identity: str = ""
    track_digest: str = ""
    stop: tuple = ()  # stop rules (jaxdrift.sim.stop); () = the lap budget
    settle_tol: float = 1e-3
    slots: int | None = None  # lanes of the batch (None: one per instance)

    @property
    def key(self) -> str:
        return f"jaxdrift-{self.study}-chunk-{self.index:05d}"


def run_chunk(task: ChunkTask) -> dict:
    """Run ``task`` on the closed-loop driver, write its chunk file, return a summary."""
    t0 = time.perf_counter()
    import jaxdrift  # noqa: F401  (float64 on)
    from jaxdrift.storage import store
    from jaxdrift.sweep.chunk import simulate_chunk
    from jaxdrift.track import load_track

    # On a track axis the chunk drives its own track (one per chunk), not the spec's.
    name = task.values[0][task.names.index("track")] if "track" in task.names else task.track
    try:
        track = load_track(name)
    except ValueError as err:
        if not task.track_digest:
            raise
        # It loaded when the study started: a retry would meet the same file again.
        raise InputChanged(f"track {name!r} no longer loads ({err})") from None
    if task.track_digest:
        from jaxdrift.storage.identity import track_digest

        if track_digest(track) != task.track_digest:
            raise InputChanged(
                f"track {name!r} changed since the study started; run the study again"
            )
    from jaxdrift.sim.timings import Timings
    from jaxdrift.sweep import progress as lap_progress

    # Continuous batching hands each instance over as it finishes: it is stored at once
    # beside the chunk, so a rerun after an interruption runs only the instances not stored.
    parts = parts_folder(task.path) if task.slots is not None else None
    stored = stored_parts(task, parts)[0] if parts is not None else {}
    todo = [j for j, i in enumerate(task.instances) if i not in stored]
    n_all = len(task.instances) * task.laps

    timings = Timings()  # the driver's live counters: the marker carries its steps
    share = len(stored) / len(task.instances) if n_all else 1.0
    marker = lap_progress.ChunkMarker(task.path, lambda: timings.loop_steps, share)

    def laps_done(done, total):  # read by the study's lap counter (jaxdrift.sweep.progress)
        marker.laps((len(stored) * task.laps + done) / n_all if n_all else 1.0)

    def keep(part):
        part.attrs["study_identity"] = task.identity
        store.save_checked(part, parts / f"instance_{int(part.instance.values[0]):06d}.nc")

    steps, new = 0, []
    if todo:
        with marker:
            ds, steps = simulate_chunk(
                task.names,
                [task.values[j] for j in todo],
                [task.instances[j] for j in todo],
                track,
                task.laps,
                task.backend,
                task.vehicle,
                task.controller,
                task.model,
                task.detector,
                task.model_friction,
                task.max_lap_steps,
                progress=laps_done,
                stop=task.stop,
                settle_tol=task.settle_tol,
                slots=task.slots,
                on_instance=keep if parts is not None else None,
                timings=timings,
            )
        new = [ds]
    use = new[0].attrs.pop("slot_use", {}) if new else {}
    if stored:
        from jaxdrift.sweep.run import combine_chunks

        ds = combine_chunks(list(stored.values()) + new)
        for p in new:  # the attrs of what ran now (config, timings), not of an older part
            ds.attrs.update({k: v for k, v in p.attrs.items() if k != "study_identity"})
    if parts is not None:
        use["resumed_instances"] = len(stored)
    run = {"host": socket.gethostname(), "pid": os.getpid(), "steps": steps,
           "seconds": time.perf_counter() - t0, **use}  # fmt: skip
    # Kept in the chunk, so a study's record of where its chunks ran survives a resume.
    ds.attrs.update(study_identity=task.identity, chunk_run=json.dumps(run, sort_keys=True))
    store.save_checked(ds, Path(task.path))
    if parts is not None:
        store.remove_folder(parts)
    return {"index": task.index, "instances": list(task.instances), **run}


def parts_folder(chunk_path) -> Path:
    """Where the instances of a continuously batched chunk are stored as they finish."""
    return Path(chunk_path).with_suffix(".parts")


def stored_parts(task: ChunkTask, folder: Path) -> tuple[dict, dict]:
    """The instance parts of ``task`` stored in ``folder``: ``({instance: Dataset}, {path:
    why})``, the sound ones and, for each part file that is not used, why (it does not
    open, fails its checksum, holds another instance, other swept values or another study
    identity). The study names the rejected ones in its log before the chunk runs."""
    from jaxdrift.storage import store

    out, rejected = {}, {}
    for j, i in enumerate(task.instances):
        path = folder / f"instance_{i:06d}.nc"
        if not path.is_file():
            continue
        try:
            ds = store.load_dataset(path)
        except Exception as err:  # noqa: BLE001  (whatever stops it loading, it is not a part)
            rejected[path] = f"does not open ({error_text(err).splitlines()[-1]})"
            continue
        why = _part_problem(task, j, ds)
        if why is None:
            out[i] = ds
        else:
            rejected[path] = why
    return out, rejected


def _part_problem(task: ChunkTask, j: int, ds) -> str | None:
    """Why ``ds``, read as the part of instance ``task.instances[j]``, cannot be used."""
    return stored_problem(ds, task, [task.instances[j]], [task.values[j]])


def stored_problem(ds, task: ChunkTask, instances, rows) -> str | None:
    """Why a stored Dataset ``ds`` cannot stand for ``instances`` (their rows of swept
    values ``rows`` over ``task.names``) of ``task``'s study, None if it can: its checksum,
    its instances, each swept value (the same indices mean other instances when the grid's
    axes were reordered: the identity compares the spec's keys, not their order) and the
    study identity it was computed under. A whole chunk and an instance's part are judged
    alike."""
    from jaxdrift.storage import store

    # A bit flipped on disk opens as a sound file: only the stored digest tells.
    broken = store.checksum_problem(ds)
    if broken:
        return broken
    got = ds.instance.values.tolist() if "instance" in ds.coords else None
    if got != list(instances):
        return f"holds instances {got}, not {list(instances)}"
    for k, name in enumerate(task.names):
        if name in ds.coords:
            stored, wanted = ds[name].values.tolist(), [row[k] for row in rows]
            if stored != wanted:
                return f"holds {name} = {stored}, not {wanted}"
    stamp = ds.attrs.get("study_identity")
    if task.identity and stamp != task.identity:
        return (
            "carries no study identity (written by an earlier version)"
            if not stamp
            else f"was computed under another study identity ({stamp})"
        )
    return None


def dask_setup(worker) -> None:
    """Preload of the workers of a LocalCluster the engine starts (distributed calls it in
    the worker's main thread as the worker starts). A terminal's Ctrl-C reaches the whole
    process group; the study decides what it means, and a worker that takes it dies
    printing distributed's tracebacks, so it ignores the signal (as :func:`die_with_parent`
    makes the processes executor's workers do)."""
    del worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)
