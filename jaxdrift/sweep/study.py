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
from jaxdrift.sweep.executors import TLSFiles, make_executor
from jaxdrift.sweep.progress import LapCounter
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
from jaxdrift.sweep.spec import REPORT_KEYS, SpecError, StudySpec
from jaxdrift.sweep.worker import (
    ChunkTask,
    default_cache_dir,
    error_text,
    parts_folder,
    run_chunk,
    stored_parts,
)

MAX_CHUNK = 16
MAX_QUEUE = 256  # instances of a continuously batched chunk (each is stored as it finishes)
IDENTITY_FILE = "identity.json"
RECOMPUTE_HINT = "--recompute"  # how a user asks run_study(recompute=True), named in refusals


class StudyError(SpecError):
    """A study that cannot start or go on (its inputs changed, its storage fails); the
    message is one line that says what to do."""


def chunk_path(out: Path, ci: int) -> Path:
    return out / "chunks" / f"chunk_{ci:05d}.nc"


def default_chunk_size(n_instances: int, slots: int | None = None) -> int:
    """At least two chunks (both cores of a laptop busy), at most 16 instances per batch;
    with ``slots`` lanes (continuous batching) a chunk is a queue for its lanes: half the
    study (at most ``MAX_QUEUE``), never fewer instances than lanes."""
    half = -(-n_instances // 2)
    if slots is not None:
        return max(1, min(n_instances, max(slots, min(MAX_QUEUE, half))))
    return max(1, min(MAX_CHUNK, half))


def study_tasks(spec: StudySpec, cache_dir: str | None = None,
                identity: dict | None = None) -> list[ChunkTask]:  # fmt: skip
    """The spec's chunks as executor tasks (all of them, stored or not); ``identity`` (from
    :func:`~jaxdrift.storage.identity.study_identity`) is stamped on each. A replicated
    spec's chunks hold its (cell, replicate) rows (:func:`~jaxdrift.sweep.run.study_grid`)."""
    _, _, names, instances, _ = study_grid(spec)
    size = spec.chunk_size or default_chunk_size(len(instances), spec.slots)
    layout = chunk_layout(names, instances, size)
    out = Path(spec.output).resolve()
    return make_tasks(spec, names, instances, layout, [chunk_path(out, ci) for ci in
                      range(len(layout))], cache_dir, identity)  # fmt: skip


def make_tasks(spec: StudySpec, names, instances, layout, paths, cache_dir=None,
               identity=None, first_index: int = 0) -> list[ChunkTask]:  # fmt: skip
    """Executor tasks for the chunks ``layout`` (lists of indices into ``instances``, the
    rows of swept values over ``names``), the chunk ``ci`` written to ``paths[ci]``."""
    digest = identity["digest"] if identity else ""
    simulation = identity["simulation"] if identity else {}
    swept = simulation.get("swept_tracks", {})
    at = names.index("track") if "track" in names else None

    def track(idx):  # digest of the track the chunk drives (one per chunk on a track axis)
        if at is None:
            return simulation.get("track", "")
        return swept.get(instances[idx[0]][at], "")

    # fmt: off
    return [
        ChunkTask(study=spec.name, index=first_index + ci, instances=tuple(idx),
                  names=tuple(names), values=tuple(tuple(instances[i]) for i in idx),
                  vehicle=dict(spec.vehicle), controller=dict(spec.controller),
                  track=spec.track, laps=spec.laps, backend=spec.backend, max_lap_steps=3000,
                  path=str(paths[ci]), cache_dir=cache_dir, model=dict(spec.model) or None,
                  detector=dict(spec.detector), model_friction=spec.model_friction,
                  identity=digest, track_digest=track(idx), stop=tuple(spec.stop),
                  settle_tol=spec.settle_tol, slots=spec.slots)
        for ci, idx in enumerate(layout)
    ]
    # fmt: on


def check_output(out: Path) -> None:
    """Raise :class:`SpecError` unless ``out`` is (or can become) a folder this process can
    write, with a ``chunks`` folder inside."""
    for folder in (out, out / "chunks"):
        problem = store.folder_problem(folder)
        if problem:
            raise SpecError(f"output {problem}")


def _load_track(name: str):
    """The spec's track (or a swept one) by name or path; a bad one is a SpecError."""
    from jaxdrift.track import load_track

    try:
        return load_track(name)
    except ValueError as err:
        raise SpecError(f"track: {err}") from None


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _settle_identity(out: Path, spec: StudySpec, ident: dict, recompute: bool, log) -> None:
    """Refuse (or, with ``recompute``, clear) stored results of another identity; record
    this one in ``identity.json`` and the resolved spec in ``spec.json``."""
    old = _read_json(out / IDENTITY_FILE)
    new_simulation = ident["simulation"]
    if old is None and (out / "spec.json").is_file():
        # A folder written before identities were recorded: its spec.json is all there is.
        # Its chunks carry no identity and are recomputed by the chunk check in any case.
        legacy = _read_json(out / "spec.json") or {}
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
                log(f"only report settings changed ({'; '.join(report)}): the stored chunks "
                    "are reused and the report is written again")  # fmt: skip
    store.save_text(json.dumps(ident, indent=1, sort_keys=True), out / IDENTITY_FILE)
    # Not sorted: the order of [sweep] is the grid's (its outer product, its dims).
    store.save_text(json.dumps(spec.to_dict()), out / "spec.json")


def _unsound(task: ChunkTask) -> str | None:
    """Why ``task``'s stored chunk cannot be used ('' when there is none), None if sound."""
    path = Path(task.path)
    if not path.is_file():
        return ""
    try:
        ds = store.load_dataset(path)
    except Exception as err:  # noqa: BLE001  (whatever stops it loading, it is not a chunk)
        return f"does not open ({error_text(err).splitlines()[-1]})"
    # A bit flipped on disk opens as a sound file: only the stored digest tells.
    broken = store.checksum_problem(ds)
    if broken:
        return broken
    got = ds.instance.values.tolist() if "instance" in ds.coords else None
    if got != list(task.instances):
        return f"holds instances {got}, not {list(task.instances)}"
    # By value too: the same indices mean other instances when the grid's axes were
    # reordered (the identity compares the spec's keys, not their order).
    for j, name in enumerate(task.names):
        if name in ds.coords:
            stored, wanted = ds[name].values.tolist(), [row[j] for row in task.values]
            if stored != wanted:
                return f"holds {name} = {stored}, not {wanted}"
    stamp = ds.attrs.get("study_identity")
    if task.identity and stamp != task.identity:
        return ("carries no study identity (written by an earlier version)" if not stamp
                else f"was computed under another study identity ({stamp})")  # fmt: skip
    return None


def _pending(tasks, log) -> list[ChunkTask]:
    pending = []
    for task in tasks:
        why = _unsound(task)
        if why is None:
            continue
        if why:
            log(f"chunk {task.index}: the stored file {why}; computing it again")
            store.remove([task.path])
        if task.slots is not None:
            _drop_unsound_parts(task, log)
        pending.append(task)
    return pending


def _drop_unsound_parts(task: ChunkTask, log) -> None:
    """Name and delete each instance part that an interrupted, continuously batched chunk
    stored and that cannot be used: the worker would compute it again, but its words do not
    reach the study's log, and it runs after the others have been said."""
    _, rejected = stored_parts(task, parts_folder(task.path))
    out = Path(task.path).parents[1]
    for path, why in rejected.items():
        log(f"chunk {task.index}: the stored part {path.relative_to(out)} {why}; computing "
            "it again")  # fmt: skip
        store.remove([path])


RECORD_FILE = "run_record.json"  # what the exports so far took, beside results.nc


def _previous(out: Path, digest: str) -> dict:
    """What earlier runs of this identity recorded (``wall_time_s``, ``executor``): the
    attrs of its results.nc, else its run record (a results.nc deleted and exported again
    from the chunks keeps its wall time); {} when there is neither."""
    try:
        attrs = store.load_attrs(out / "results.nc")
    except Exception:  # noqa: BLE001  (absent or unreadable: the record may still hold it)
        attrs = _read_json(out / RECORD_FILE) or {}
    return attrs if attrs.get("study_identity") == digest else {}


def run_study(spec: StudySpec, progress=None, log=print, executor=None, recompute=False,
              bounds=None):  # fmt: skip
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
    needs = asked[spec.bound] if spec.bound in (True, "multistart") else (
        'target = "bound_ratio"' if spec.kind == "boundary"
        and spec.boundary.get("target") == "bound_ratio" else None)  # fmt: skip
    if needs and bounds is None:
        raise SpecError(f"{needs}: this run has no bound provider; run the study through "
                        "jaxdrift.jobs.run_study or the command line, or pass "
                        "bounds=jaxdrift.bound.gap")  # fmt: skip
    track = _load_track(spec.track)
    check_output(out)
    ident = study_identity(spec, track, _load_track)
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
            executor = make_executor(spec.scheduler, spec.workers, spec.retries,
                                     default_cache_dir(), tls=tls)  # fmt: skip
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


def attach_bounds(spec, names, rows, ds, log, provider, repeat: int = 1):
    """``ds`` (dim ``instance``, ``repeat`` entries per row) with each row's minimum-time
    lap from ``provider``, whatever ``spec.bound`` says. The replicates of a cell share the
    bound of its unperturbed plant: a perturbation of a plant's field by 1e-6 moves its
    bound by less than the solver's tolerance, and one solve per replicate would cost K."""
    times, notes = _bounds(spec, names, rows, log, provider)
    if repeat > 1:
        times = np.repeat(np.asarray(times, np.float64), repeat)
        notes = np.repeat(np.asarray(notes, dtype=object), repeat)
    return provider.attach(ds, times, notes, dims=("instance",))


def _run(spec, out, ident, executor, progress, log, bounds=None):
    tasks = study_tasks(spec, executor.cache_dir, ident)
    cell_names, cells, names, instances, values = study_grid(spec)
    pending = _pending(tasks, log)
    if len(pending) < len(tasks):
        log(f"resuming: {len(tasks) - len(pending)} of {len(tasks)} chunks already stored")
    failed: dict[int, dict] = {}
    # Progress in instance-laps, from inside the chunks in flight (jaxdrift.sweep.progress).
    stored_laps = (len(instances) - sum(len(t.instances) for t in pending)) * spec.laps
    counter = LapCounter(pending, spec.laps, stored_laps, len(instances) * spec.laps,
                         progress or (lambda done, total: None))  # fmt: skip

    workers = getattr(executor, "workers", None) or getattr(executor, "n_workers", None) or 1
    first: list = []

    def finished(task, summary):
        counter.chunk_done(task)
        if not first and summary.get("steps"):  # the estimate, from this machine's figure
            first.append(summary)
            cost = summary["seconds"] / summary["steps"]
            per_lap = summary["steps"] / (len(task.instances) * spec.laps)
            left = counter.total - counter.count()
            log(f"first chunk: {cost * 1e3:.2f} ms per instance-step here (compilation "
                f"included); the rest: ~{max(left, 0) * per_lap * cost / workers / 60:.0f} "
                f"min on {workers} worker{'s' if workers > 1 else ''}")  # fmt: skip

    def gave_up(task, error):
        failed[task.index] = {"instances": list(task.instances), "error": error}
        log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

    t0 = time.perf_counter()
    with counter:
        stopped = executor.map(run_chunk, pending, finished, gave_up, log=log) if pending else None
    wall = time.perf_counter() - t0
    try:
        store.save_text(json.dumps(failed, indent=1, sort_keys=True), out / "failed.json")
    except OSError as err:
        log(f"could not update {out / 'failed.json'}: {error_text(err)}")
    if stopped:
        stored = sum(Path(t.path).is_file() for t in tasks)  # sound, or written since
        raise StudyError(
            f"stopped: {stopped}; {stored} of {len(tasks)} chunks are stored in "
            f"{out / 'chunks'}; free space (or fix the folder's permissions) and run the same "
            "command again"
        )
    previous = _previous(out, ident["digest"])
    replicated = None
    if spec.replicates > 1:
        replicated = (cell_names, cells, spec.replicates, Perturbation(**spec.perturbation),
                      values)  # fmt: skip
    ds, runs = _combine(out, tasks, names, instances, failed,
                        bound_attacher(spec, cell_names, cells, log, bounds, spec.replicates),
                        replicated)  # fmt: skip
    if replicated is not None:
        from jaxdrift.analysis.replicates import with_summary

        ds = with_summary(ds, spec)
    learn_costs(spec, pending, runs)
    if not pending and previous:  # nothing ran: what ran before still describes the results
        wall, executor_name = float(previous.get("wall_time_s", 0.0)), previous.get("executor")
    else:
        wall, executor_name = wall + float(previous.get("wall_time_s", 0.0)), executor.name
    ds.attrs.update(spec=json.dumps(spec.to_dict()), study=spec.name,
                    executor=executor_name or executor.name, wall_time_s=wall,
                    chunk_runs=json.dumps(runs, sort_keys=True),
                    **work_done(ds, runs))  # fmt: skip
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


def save_results(ds, out: Path):
    """Write ``results.nc``; a storage error is one line that says every chunk is kept."""
    try:
        store.save_dataset(ds, out / "results.nc")
    except OSError as err:
        raise StudyError(
            f"cannot write {out / 'results.nc'}: {error_text(err)}; every chunk is stored: "
            "free space and run the same command again to export them"
        ) from None
    return ds


def learn_costs(spec, ran, runs: dict) -> None:
    """Keep what the chunks that ran now cost per instance-step, for the next estimate
    (:mod:`jaxdrift.sweep.calibration`)."""
    from jaxdrift.sweep import calibration

    mine = {str(t.index): runs[str(t.index)] for t in ran if str(t.index) in runs}
    calibration.record(mine, spec.backend, {str(t.index): calibration.case_of(t) for t in ran})


def work_done(ds, runs: dict) -> dict:
    """What a study's chunks did: instance-laps driven and the slot occupancy (busy
    lane-steps over all lane-steps of the batches; NaN where no chunk recorded them)."""
    slot = sum(r.get("slot_steps", 0) for r in runs.values())
    busy = sum(r.get("busy_slot_steps", 0) for r in runs.values())
    laps = int(np.nansum(np.where(ds["laps_done"].values >= 0, ds["laps_done"].values, 0)))
    return {"instance_laps": laps, "slot_occupancy": busy / slot if slot else float("nan")}


def bound_cases(spec, names, instances) -> list:
    """``(track, plant, controller)`` of each instance, the cases its bound is solved for."""
    from jaxdrift.sweep import axes

    tracks: dict = {}

    def track_of(row):
        name = row[names.index("track")] if "track" in names else spec.track
        if name not in tracks:
            tracks[name] = _load_track(name)
        return tracks[name]

    cases = []
    for row in instances:
        plant, _, cp, _ = axes.batch_params(names, [row], spec.vehicle, spec.controller,
                                            spec.model)  # fmt: skip
        cases.append((track_of(row), plant, cp))
    return cases


def _bounds(spec, names, instances, log, gap):
    """The minimum-time lap of each instance's plant on its track, from the provider
    ``gap`` (:mod:`jaxdrift.bound.gap`: solved once per distinct case, cached on disk)."""
    cases = bound_cases(spec, names, instances)
    solutions: dict = {}
    max_new = gap.AUTO_MAX_NEW if spec.bound == "auto" else None
    starts = "all" if spec.bound == "multistart" else None
    out = gap.lap_time_bounds(cases, log=log, max_new=max_new, solutions=solutions,
                              starts=starts)  # fmt: skip
    # The profiles (v, beta, rho_r, inputs over s) beside the results, one file per plant.
    for key, b in solutions.items():
        mu = f"{float(b.attrs.get('mu_base', np.nan)):g}".replace(".", "p")
        store.save_dataset(b, Path(spec.output) / "bounds" / f"bound_mu{mu}_{key[:8]}.nc")
    return out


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
    runs = {str(t.index): json.loads(p.attrs["chunk_run"])
            for t, p in zip([t for t in tasks if t.index not in failed], parts, strict=True)
            if "chunk_run" in p.attrs}  # fmt: skip
    got = sorted(i for p in parts for i in p.instance.values.tolist())
    lost = sorted(i for f in failed.values() for i in f["instances"])
    if sorted(got + lost) != list(range(len(instances))):
        raise RuntimeError(f"stored chunks in {out} do not cover the study exactly once")
    ds = combine_chunks([p.drop_vars(names) for p in parts], len(instances))
    ds.attrs.pop("chunk_run", None)
    dims = names
    if replicated is None:
        ds = ds.assign_coords({n: ("instance", [v[j] for v in instances])
                               for j, n in enumerate(names)})  # fmt: skip
    else:
        cell_names, cells, k, pert, values = replicated
        ds = ds.assign_coords({n: ("instance", [cells[i // k][j] for i in range(len(instances))])
                               for j, n in enumerate(cell_names)})  # fmt: skip
        ds = with_replicates(ds, cell_names, k, pert, values)
        dims = list(cell_names) + [REPLICATE]
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    ds.attrs["failed_instances"] = json.dumps(lost)
    if attach_bounds is not None:
        ds = attach_bounds(ds)
    ds = with_track_axis(by_swept_dims(ds, dims), _load_track)
    if replicated is not None:
        ds = add_perturbation_z(ds, replicated[2], replicated[3])
    return ds, runs
