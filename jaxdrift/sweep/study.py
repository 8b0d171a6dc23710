"""Run a study spec on the batched engine with incremental, resumable storage.

(Just over 300 lines: the resume decision, the lock and the export are one concept, a
study folder's life cycle.)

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
and a rerun retries just those chunks. An error no retry can fix (a full disk, no
permission) stops the study at once, with earlier chunks and ``results.nc`` intact.

Nothing stored is trusted blindly. The study's identity (:mod:`jaxdrift.storage.identity`:
the simulation part of the spec, the track's contents, package versions) is kept in
``<output>/identity.json`` and in every chunk; a changed identity is refused naming what
changed (or, with ``recompute``, computed afresh), a change of report settings alone reuses
every chunk, and a chunk file that does not open, fails the checksum of its data stored
with it, holds other instances or another identity is computed again, and so is such an
instance part of an interrupted, continuously batched chunk; the log names each, and why.
One study at a time holds the folder (:mod:`jaxdrift.storage.lock`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from jaxdrift.storage import lock, store
from jaxdrift.storage.identity import changes, study_identity
from jaxdrift.sweep.executors import make_executor
from jaxdrift.sweep.progress import LapCounter, first_chunk_note
from jaxdrift.sweep.run import (
    REPLICATE,
    Perturbation,
    add_perturbation_z,
    by_swept_dims,
    chunk_layout,
    combine_chunks,
    study_grid,
    with_replicates,
    with_track_axis,
)
from jaxdrift.sweep.scheduler_checks import TLSFiles
from jaxdrift.sweep.spec import REPORT_KEYS, SpecError, StudySpec
from jaxdrift.sweep.study_parts import (
    RECORD_FILE,
    StudyError,
    add_to_record,
    attach_bounds,
    chunk_path,
    default_chunk_size,
    learn_costs,
    load_study_track,
    make_tasks,
    pending_tasks,
    previous_record,
    read_json,
    record_failures,
    save_results,
    work_done,
)
from jaxdrift.sweep.worker import (
    ChunkTask,
    default_cache_dir,
    error_text,
    run_chunk,
)

IDENTITY_FILE = "identity.json"
RECOMPUTE_HINT = "--recompute"  # how a user asks run_study(recompute=True), named in refusals


def study_tasks(
    spec: StudySpec, cache_dir: str | None = None, identity: dict | None = None
) -> list[ChunkTask]:
    """The spec's chunks as executor tasks (all of them, stored or not); ``identity`` (from
    :func:`~jaxdrift.storage.identity.study_identity`) is stamped on each. A replicated
    spec's chunks hold its (cell, replicate) rows (:func:`~jaxdrift.sweep.run.study_grid`)."""
    _, _, names, instances, _ = study_grid(spec)
    size = spec.chunk_size or default_chunk_size(len(instances), spec.slots)
    layout = chunk_layout(names, instances, size)
    out = Path(spec.output).resolve()
    return make_tasks(
        spec,
        names,
        instances,
        layout,
        [chunk_path(out, ci) for ci in range(len(layout))],
        cache_dir,
        identity,
    )

    # fmt: on


def check_output(out: Path) -> None:
    """Raise :class:`SpecError` unless ``out`` is (or can become) a folder this process can
    write, with a ``chunks`` folder inside."""
    for folder in (out, out / "chunks"):
        problem = store.folder_problem(folder)
        if problem:
            raise SpecError(f"output {problem}")


def _settle_identity(out: Path, spec: StudySpec, ident: dict, recompute: bool, log) -> None:
    """Refuse (or, with ``recompute``, clear) stored results of another identity; record
    this one in ``identity.json`` and the resolved spec in ``spec.json``."""
    old = read_json(out / IDENTITY_FILE)
    new_simulation = ident["simulation"]
    if old is None and (out / "spec.json").is_file():
        # A folder written before identities were recorded: its spec.json is all there is.
        # Its chunks carry no identity and are recomputed by the chunk check in any case.
        legacy = read_json(out / "spec.json") or {}
        old = {"simulation": {k: v for k, v in legacy.items()
                              if k not in REPORT_KEYS and k != "output"},
               "report": {k: legacy.get(k) for k in REPORT_KEYS}}  # fmt: skip
        new_simulation = spec.simulation_dict()
    stored = sorted((out / "chunks").glob("chunk_*.nc"))
    holds = stored or (out / "results.nc").exists()
    if old is not None:
        changed = changes(old.get("simulation", {}), new_simulation, track=spec.track)
        if changed and not holds:
            log(f"{out}: nothing is stored for its earlier spec; starting this one")
        elif changed and recompute:
            log(f"recomputing every chunk: the inputs changed ({'; '.join(changed)})")
            store.remove(stored)  # results.nc stays until the new one replaces it
        elif changed:
            raise StudyError(
                f"output {str(out)!r} holds results of a different study spec "
                f"({'; '.join(changed)}); choose another 'output', delete that folder, or "
                f"compute it afresh ({RECOMPUTE_HINT})"
            )
        else:
            report = changes(old.get("report", {}), ident["report"])
            if report:
                log(
                    f"only report settings changed ({'; '.join(report)}): the stored chunks "
                    "are reused and the report is written again"
                )
    store.save_text(json.dumps(ident, indent=1, sort_keys=True), out / IDENTITY_FILE)
    # Not sorted: the order of [sweep] is the grid's (its outer product, its dims).
    store.save_text(json.dumps(spec.to_dict()), out / "spec.json")


def run_study(
    spec: StudySpec, progress=None, log=print, executor=None, recompute=False, bounds=None
):
    """Run (or resume) ``spec``; returns the combined Dataset (also saved as results.nc).

    Args:
      progress: ``progress(done, total)`` in instance-laps, called as laps finish inside the
        chunks in flight (:mod:`jaxdrift.sweep.progress`), not only as chunks complete.
      executor: an executor from :func:`~jaxdrift.sweep.executors.make_executor`; default
        from the spec's ``scheduler``, ``workers`` and ``retries``.
      recompute: compute every chunk afresh where the folder holds results of another
        identity (default: refuse, naming what changed).
      bounds: where minimum-time laps come from: a provider with ``lap_time_bounds``,
        ``attach`` and ``AUTO_MAX_NEW`` (:mod:`jaxdrift.bound.gap`, which
        :func:`jaxdrift.jobs.run_study` and the command line pass). This runner imports
        no bound code; without a provider no bound is attached, and a spec with
        ``bound = true`` is refused before any work.
    The Dataset's attrs ``failed_instances`` lists instances whose chunk failed every try.

    Raises:
      SpecError: before any work, for an output folder that cannot be written, a track that
        does not load; :class:`~jaxdrift.storage.lock.FolderInUse` when another study holds
        the folder; :class:`StudyError` for a changed identity, or a storage error that
        stopped the study (no space, no permission).
    """
    out = Path(spec.output)
    asked = {True: "bound = true", "multistart": 'bound = "multistart"'}
    needs = (
        asked[spec.bound]
        if spec.bound in (True, "multistart")
        else (
            'target = "bound_ratio"'
            if spec.kind == "boundary" and spec.boundary.get("target") == "bound_ratio"
            else None
        )
    )
    if needs and bounds is None:
        raise SpecError(
            f"{needs}: this run has no bound provider; run the study through "
            "jaxdrift.jobs.run_study or the command line, or pass "
            "bounds=jaxdrift.bound.gap"
        )
    track = load_study_track(spec.track)
    check_output(out)
    ident = study_identity(spec, track, load_study_track)
    try:
        held = lock.acquire(out, log)
    except PermissionError as err:
        raise SpecError(f"output {str(out)!r} is not writable ({err.strerror})") from None
    with held:
        for tmp in store.remove_temporaries(out) + store.remove_temporaries(out / "chunks"):
            log(f"removed {tmp.name}, left by an interrupted write")
        try:
            _settle_identity(out, spec, ident, recompute, log)
        except OSError as err:
            raise StudyError(f"cannot write in {str(out)!r}: {error_text(err)}") from None
        if executor is None:
            tls = TLSFiles(spec.tls_ca_file, spec.tls_cert, spec.tls_key)
            executor = make_executor(
                spec.scheduler, spec.workers, spec.retries, default_cache_dir(), tls=tls
            )
        # the other kinds' runners are imported when asked for (the boundary sampler's
        # scipy modules cost 0.7 s of start-up)
        if spec.kind == "boundary":
            from jaxdrift.sweep.boundary_study import run_boundary

            return run_boundary(spec, out, ident, executor, progress, log, bounds)
        if spec.kind == "sensitivity":
            from jaxdrift.sweep.sensitivity_study import run_sensitivity

            return run_sensitivity(spec, out, ident, executor, progress, log, bounds)
        return _run(spec, out, ident, executor, progress, log, bounds)


def bound_attacher(spec, names, rows, log, provider, repeat: int = 1):
    """``attach(ds)`` adding each row's minimum-time lap to ``ds`` (dim ``instance``), or
    None when the spec asks for none or no provider is given. ``repeat``: each row stands
    for that many consecutive instances (a replicated cell's replicates share its bound)."""
    if not spec.bound or provider is None:
        if spec.bound and provider is None:
            log("bounds: not attached (no bound provider in this run)")
        return None

    return lambda ds: attach_bounds(spec, names, rows, ds, log, provider, repeat)


def _run(spec, out, ident, executor, progress, log, bounds=None):
    tasks = study_tasks(spec, executor.cache_dir, ident)
    cell_names, cells, names, instances, values = study_grid(spec)
    pending = pending_tasks(tasks, log)
    if len(pending) < len(tasks):
        log(f"resuming: {len(tasks) - len(pending)} of {len(tasks)} chunks already stored")
    failed: dict[int, dict] = {}
    # Progress in instance-laps, from inside the chunks in flight (jaxdrift.sweep.progress).
    stored_laps = (len(instances) - sum(len(t.instances) for t in pending)) * spec.laps
    counter = LapCounter(
        pending,
        spec.laps,
        stored_laps,
        len(instances) * spec.laps,
        progress or (lambda done, total: None),
    )

    workers = getattr(executor, "workers", None) or getattr(executor, "n_workers", None) or 1
    first: list = []

    def finished(task, summary):
        counter.chunk_done(task)
        if not first and summary.get("steps"):  # the estimate, from this machine's figure
            first.append(summary)
            per_lap = summary["steps"] / (len(task.instances) * spec.laps)
            log(
                first_chunk_note(
                    summary["seconds"],
                    summary["steps"],
                    counter.total - counter.count(),
                    per_lap,
                    workers,
                )
            )

    def gave_up(task, error):
        failed[task.index] = {"instances": list(task.instances), "error": error}
        log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

    t0 = time.perf_counter()
    try:
        with counter:
            stopped = None
            if pending:
                stopped = executor.map(run_chunk, pending, finished, gave_up, log=log)
    except KeyboardInterrupt:  # the chunks it stored keep their time in the run record
        add_to_record(out, ident["digest"], time.perf_counter() - t0, executor.name, log)
        raise
    wall = time.perf_counter() - t0
    record_failures(out, failed, log)
    if stopped:
        stored = sum(Path(t.path).is_file() for t in tasks)  # sound, or written since
        raise StudyError(
            f"stopped: {stopped}; {stored} of {len(tasks)} chunks are stored in "
            f"{out / 'chunks'}; free space (or fix the folder's permissions) and run the same "
            "command again"
        )
    previous = previous_record(out, ident["digest"])
    replicated = None
    if spec.replicates > 1:
        replicated = (cell_names, cells, spec.replicates, Perturbation(**spec.perturbation),
                      values)  # fmt: skip
    ds, runs = _combine(
        out,
        tasks,
        names,
        instances,
        failed,
        bound_attacher(spec, cell_names, cells, log, bounds, spec.replicates),
        replicated,
    )
    if replicated is not None:
        from jaxdrift.analysis.replicates import with_summary
        from jaxdrift.analysis.study_view import StudyView

        ds = with_summary(ds, StudyView(ds, spec))
    learn_costs(spec, pending, runs)
    if not pending and previous:  # nothing ran: what ran before still describes the results
        wall, executor_name = float(previous.get("wall_time_s", 0.0)), previous.get("executor")
    else:
        wall, executor_name = wall + float(previous.get("wall_time_s", 0.0)), executor.name
    ds.attrs.update(
        spec=json.dumps(spec.to_dict()),
        study=spec.name,
        executor=executor_name or executor.name,
        wall_time_s=wall,
        chunk_runs=json.dumps(runs, sort_keys=True),
        **work_done(ds, runs),
    )
    try:
        record = {"study_identity": ident["digest"], "wall_time_s": wall,
                  "executor": ds.attrs["executor"]}  # fmt: skip
        store.save_text(json.dumps(record), out / RECORD_FILE)
    except OSError as err:
        log(f"could not update {out / RECORD_FILE}: {error_text(err)}")
    if pending:
        log(
            f"{ds.attrs['instance_laps']} instance-laps driven; slot occupancy "
            f"{ds.attrs['slot_occupancy']:.1%} (busy lane-steps / all lane-steps)"
        )
    return save_results(ds, out)


def _combine(out: Path, tasks, names, instances, failed, attach_bounds=None, replicated=None):
    """Stored chunks -> one Dataset over the swept dims (failed instances missing, every
    variable padded by the schema: NaN, False, -1, ''), and where each chunk ran.
    ``attach_bounds(ds)``, if given, adds each instance's bound (:func:`bound_attacher`).
    ``replicated``: ``(cell names, cells, K, perturbation, perturbed values)`` of a
    replicated study, whose instances are (cell, replicate) rows over the engine's
    ``names``: the result is over the cells' dims and ``replicate``, the last."""
    parts = [store.load_dataset(t.path) for t in tasks if t.index not in failed]
    if not parts:
        raise StudyError(f"every chunk of the study failed; see {out / 'failed.json'}")
    runs = {
        str(t.index): json.loads(p.attrs["chunk_run"])
        for t, p in zip([t for t in tasks if t.index not in failed], parts, strict=True)
        if "chunk_run" in p.attrs
    }
    got = sorted(i for p in parts for i in p.instance.values.tolist())
    lost = sorted(i for f in failed.values() for i in f["instances"])
    if sorted(got + lost) != list(range(len(instances))):
        raise RuntimeError(f"stored chunks in {out} do not cover the study exactly once")
    ds = combine_chunks([p.drop_vars(names) for p in parts], len(instances))
    ds.attrs.pop("chunk_run", None)
    dims = names
    if replicated is None:
        ds = ds.assign_coords(
            {n: ("instance", [v[j] for v in instances]) for j, n in enumerate(names)}
        )
    else:
        cell_names, cells, k, pert, values = replicated
        ds = ds.assign_coords(
            {
                n: ("instance", [cells[i // k][j] for i in range(len(instances))])
                for j, n in enumerate(cell_names)
            }
        )
        ds = with_replicates(ds, cell_names, k, pert, values)
        dims = list(cell_names) + [REPLICATE]
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    ds.attrs["failed_instances"] = json.dumps(lost)
    if attach_bounds is not None:
        ds = attach_bounds(ds)
    ds = with_track_axis(by_swept_dims(ds, dims), load_study_track)
    if replicated is not None:
        ds = add_perturbation_z(ds, replicated[2], replicated[3])
    return ds, runs
