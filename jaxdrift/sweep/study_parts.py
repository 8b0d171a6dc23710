"""What every study kind builds on: chunk files and sizes, executor tasks, which stored
chunks can be used, the lap-time bounds, and saving the results.

:mod:`jaxdrift.sweep.study` runs a spec of any kind and dispatches to the boundary and
sensitivity runners (:mod:`~jaxdrift.sweep.boundary_study`,
:mod:`~jaxdrift.sweep.sensitivity_study`); all three take these pieces from here, so none of
them imports another's private names.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxdrift.storage import store
from jaxdrift.sweep.spec import SpecError, StudySpec
from jaxdrift.sweep.worker import (
    ChunkTask,
    error_text,
    parts_folder,
    stored_parts,
    stored_problem,
)

MAX_CHUNK = 16


MAX_QUEUE = 256  # instances of a continuously batched chunk (each is stored as it finishes)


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


def make_tasks(
    spec: StudySpec,
    names,
    instances,
    layout,
    paths,
    cache_dir=None,
    identity=None,
    first_index: int = 0,
) -> list[ChunkTask]:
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
                  track=spec.track, laps=spec.laps, backend=spec.backend, max_lap_steps=None,
                  path=str(paths[ci]), cache_dir=cache_dir, model=dict(spec.model) or None,
                  detector=dict(spec.detector), model_friction=spec.model_friction,
                  identity=digest, track_digest=track(idx), stop=tuple(spec.stop),
                  settle_tol=spec.settle_tol, slots=spec.slots)
        for ci, idx in enumerate(layout)
    ]


def load_study_track(name: str):
    """The spec's track (or a swept one) by name or path; a bad one is a SpecError."""
    from jaxdrift.track import load_track

    try:
        return load_track(name)
    except ValueError as err:
        raise SpecError(f"track: {err}") from None


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def unsound(task: ChunkTask) -> str | None:
    """Why ``task``'s stored chunk cannot be used ('' when there is none), None if sound."""
    path = Path(task.path)
    if not path.is_file():
        return ""
    try:
        ds = store.load_dataset(path)
    except Exception as err:  # noqa: BLE001  (whatever stops it loading, it is not a chunk)
        return f"does not open ({error_text(err).splitlines()[-1]})"
    return stored_problem(ds, task, task.instances, task.values)


def pending_tasks(tasks, log) -> list[ChunkTask]:
    pending = []
    for task in tasks:
        why = unsound(task)
        if why is None:
            continue
        if why:
            log(f"chunk {task.index}: the stored file {why}; computing it again")
            store.remove([task.path])
        if task.slots is not None:
            drop_unsound_parts(task, log)
        pending.append(task)
    return pending


def drop_unsound_parts(task: ChunkTask, log) -> None:
    """Name and delete each instance part that an interrupted, continuously batched chunk
    stored and that cannot be used: the worker would compute it again, but its words do not
    reach the study's log, and it runs after the others have been said."""
    _, rejected = stored_parts(task, parts_folder(task.path))
    out = Path(task.path).parents[1]
    for path, why in rejected.items():
        log(
            f"chunk {task.index}: the stored part {path.relative_to(out)} {why}; computing it again"
        )
        store.remove([path])


RECORD_FILE = "run_record.json"  # what the exports so far took, beside results.nc


def previous_record(out: Path, digest: str) -> dict:
    """What earlier runs of this identity recorded (``wall_time_s``, ``executor``): its run
    record (written with every results.nc, and by an interrupted run, which writes no
    results.nc), else the attrs of its results.nc (a study stored before run records
    existed); {} when there is neither."""
    record = read_json(out / RECORD_FILE) or {}
    if record.get("study_identity") == digest:
        return record
    try:
        attrs = store.load_attrs(out / "results.nc")
    except Exception:  # noqa: BLE001  (absent or unreadable: nothing was recorded)
        return {}
    return attrs if attrs.get("study_identity") == digest else {}


def add_to_record(out: Path, digest: str, seconds: float, executor: str, log) -> None:
    """Add ``seconds`` of simulation to the run record of this identity (an interrupted
    run: what it simulated is stored, and the next run's wall time counts it)."""
    before = previous_record(out, digest)
    record = {"study_identity": digest,
              "wall_time_s": float(before.get("wall_time_s", 0.0)) + seconds,
              "executor": before.get("executor") or executor}  # fmt: skip
    try:
        store.save_text(json.dumps(record), out / RECORD_FILE)
    except OSError as err:
        log(f"could not update {out / RECORD_FILE}: {error_text(err)}")


def attach_bounds(spec, names, rows, ds, log, provider, repeat: int = 1):
    """``ds`` (dim ``instance``, ``repeat`` entries per row) with each row's minimum-time
    lap from ``provider``, whatever ``spec.bound`` says. The replicates of a cell share the
    bound of its unperturbed plant: a perturbation of a plant's field by 1e-6 moves its
    bound by less than the solver's tolerance, and one solve per replicate would cost K."""
    times, notes = solve_bounds(spec, names, rows, log, provider)
    if repeat > 1:
        times = np.repeat(np.asarray(times, np.float64), repeat)
        notes = np.repeat(np.asarray(notes, dtype=object), repeat)
    return provider.attach(ds, times, notes, dims=("instance",))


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
            tracks[name] = load_study_track(name)
        return tracks[name]

    cases = []
    for row in instances:
        plant, _, cp, _ = axes.batch_params(names, [row], spec.vehicle, spec.controller, spec.model)
        cases.append((track_of(row), plant, cp))
    return cases


def solve_bounds(spec, names, instances, log, gap):
    """The minimum-time lap of each instance's plant on its track, from the provider
    ``gap`` (:mod:`jaxdrift.bound.gap`: solved once per distinct case, cached on disk)."""
    cases = bound_cases(spec, names, instances)
    solutions: dict = {}
    max_new = gap.AUTO_MAX_NEW if spec.bound == "auto" else None
    starts = "all" if spec.bound == "multistart" else None
    out = gap.lap_time_bounds(cases, log=log, max_new=max_new, solutions=solutions, starts=starts)
    # The profiles (v, beta, rho_r, inputs over s) beside the results, one file per plant.
    for key, b in solutions.items():
        mu = f"{float(b.attrs.get('mu_base', np.nan)):g}".replace(".", "p")
        store.save_dataset(b, Path(spec.output) / "bounds" / f"bound_mu{mu}_{key[:8]}.nc")
    return out


FAILED_FILE = "failed.json"


def record_failures(out: Path, failed: dict, log) -> None:
    """``<out>/failed.json``: the chunks that failed every try, with their errors; none
    when nothing failed (a stale one from an earlier run is removed, so that the file's
    presence means a failure). A storage error is logged, not raised."""
    path = out / FAILED_FILE
    try:
        if failed:
            store.save_text(json.dumps(failed, indent=1, sort_keys=True), path)
        elif path.exists():
            store.remove([path])
    except OSError as err:
        log(f"could not update {path}: {error_text(err)}")
