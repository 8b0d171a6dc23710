"""Run a study spec on the batched engine with incremental, resumable storage.

Instances are grouped in chunks (``chunk_size``); each chunk is one task for an executor
(:mod:`jaxdrift.sweep.executors`: this process, local worker processes, or a Dask cluster)
and its worker writes it to ``<output>/chunks/chunk_NNNNN.nc`` (atomically: temporary file,
then rename), so an interrupted study (Ctrl-C, kill -9, a lost worker) loses at most the
chunks in flight. Started again with the same spec it skips the chunks on disk, runs the
rest, and exports one ``<output>/results.nc`` whose dims are the swept names.

The chunk layout depends on the spec alone (never on the executor or the worker count),
so a study gives bit-for-bit the same results serial, on local processes or on Dask: each
chunk is the same vmapped batch, and the engine is deterministic for a given batch.
(A different ``chunk_size`` changes which instances share a batch, which changes the
rounding of the vectorised kernels: ~1e-8 m in the states after three laps, measured.)

A chunk that keeps failing is recorded in ``<output>/failed.json`` with its error; the
others finish, ``results.nc`` holds the failed instances as missing (``chunk_failed`` = True),
and a rerun retries just those chunks. The resolved spec is kept in ``<output>/spec.json``
and in the result's attrs; a different spec in the same folder is refused.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from jaxdrift.sweep import store
from jaxdrift.sweep.executors import TLSFiles, make_executor
from jaxdrift.sweep.run import by_swept_dims, chunk_layout, combine_chunks, expand_grid
from jaxdrift.sweep.spec import SpecError, StudySpec
from jaxdrift.sweep.worker import ChunkTask, default_cache_dir, run_chunk

MAX_CHUNK = 16


def chunk_path(out: Path, ci: int) -> Path:
    return out / "chunks" / f"chunk_{ci:05d}.nc"


def default_chunk_size(n_instances: int) -> int:
    """At least two chunks (both cores of a laptop busy), at most 16 instances per batch."""
    return max(1, min(MAX_CHUNK, -(-n_instances // 2)))


def study_tasks(spec: StudySpec, cache_dir: str | None = None) -> list[ChunkTask]:
    """The spec's chunks as executor tasks (all of them, stored or not)."""
    names, instances = expand_grid(spec.sweep)
    size = spec.chunk_size or default_chunk_size(len(instances))
    out = Path(spec.output).resolve()
    # fmt: off
    return [
        ChunkTask(study=spec.name, index=ci, instances=tuple(idx), names=tuple(names),
                  values=tuple(tuple(instances[i]) for i in idx), vehicle=dict(spec.vehicle),
                  controller=dict(spec.controller), track=spec.track, laps=spec.laps,
                  backend=spec.backend, max_lap_steps=3000, path=str(chunk_path(out, ci)),
                  cache_dir=cache_dir, model=dict(spec.model) or None,
                  detector=dict(spec.detector), model_friction=spec.model_friction)
        for ci, idx in enumerate(chunk_layout(names, instances, size))
    ]
    # fmt: on


def run_study(spec: StudySpec, progress=None, log=print, executor=None):
    """Run (or resume) ``spec``; returns the combined Dataset (also saved as results.nc).

    Args:
      executor: an executor from :func:`~jaxdrift.sweep.executors.make_executor`; default
        from the spec's ``scheduler``, ``workers`` and ``retries``.
    The Dataset's attrs ``failed_instances`` lists instances whose chunk failed every try.
    """
    out = Path(spec.output)
    resolved = json.dumps(spec.to_dict(), sort_keys=True)
    spec_file = out / "spec.json"
    if spec_file.exists() and spec_file.read_text() != resolved:
        raise SpecError(
            f"output {str(out)!r} holds results of a different study spec; choose another "
            "'output' or delete that folder"
        )
    store.save_text(resolved, spec_file)
    if executor is None:
        tls = TLSFiles(spec.tls_ca_file, spec.tls_cert, spec.tls_key)
        executor = make_executor(spec.scheduler, spec.workers, spec.retries, default_cache_dir(),
                                 tls=tls)  # fmt: skip
    tasks = study_tasks(spec, executor.cache_dir)
    names, instances = expand_grid(spec.sweep)
    pending = [t for t in tasks if not Path(t.path).is_file()]
    if len(pending) < len(tasks):
        log(f"resuming: {len(tasks) - len(pending)} of {len(tasks)} chunks already stored")
    done = [len(instances) - sum(len(t.instances) for t in pending)]
    failed: dict[int, dict] = {}
    runs: dict[int, dict] = {}  # where and how long each chunk ran in this invocation
    if progress:
        progress(done[0], len(instances))

    def finished(task, summary):
        runs[task.index] = {k: summary[k] for k in ("host", "pid", "seconds", "steps")}
        done[0] += len(task.instances)
        if progress:
            progress(done[0], len(instances))

    def gave_up(task, error):
        failed[task.index] = {"instances": list(task.instances), "error": error}
        log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

    t0 = time.perf_counter()
    if pending:
        executor.map(run_chunk, pending, finished, gave_up, log=log)
    wall = time.perf_counter() - t0
    store.save_text(json.dumps(failed, indent=1, sort_keys=True), out / "failed.json")
    ds = _combine(out, tasks, names, instances, failed)
    ds.attrs.update(spec=resolved, study=spec.name, executor=executor.name, wall_time_s=wall,
                    chunk_runs=json.dumps(runs, sort_keys=True))  # fmt: skip
    store.save_dataset(ds, out / "results.nc")
    return ds


def _combine(out: Path, tasks, names, instances, failed):
    """Stored chunks -> one Dataset over the swept dims; failed instances are missing,
    every variable padded by the schema (NaN, False, -1, '')."""
    parts = [store.load_dataset(t.path) for t in tasks if t.index not in failed]
    if not parts:
        raise RuntimeError(f"every chunk of the study failed; see {out / 'failed.json'}")
    got = sorted(i for p in parts for i in p.instance.values.tolist())
    lost = sorted(i for f in failed.values() for i in f["instances"])
    if sorted(got + lost) != list(range(len(instances))):
        raise RuntimeError(f"stored chunks in {out} do not cover the study exactly once")
    ds = combine_chunks([p.drop_vars(names) for p in parts], len(instances))
    ds = ds.assign_coords({n: ("instance", [v[j] for v in instances])
                           for j, n in enumerate(names)})  # fmt: skip
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    ds.attrs["failed_instances"] = json.dumps(lost)
    return by_swept_dims(ds, names)
