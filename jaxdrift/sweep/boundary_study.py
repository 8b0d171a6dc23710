"""``kind = "boundary"``: where a target crosses a level, found in rounds of batches.

A learner (:class:`~jaxdrift.sweep.boundary.BoundarySampler`) per combination of the
discrete axes asks a round of points over the continuous axes; the round's instances run
as ordinary chunks on the study's executor (one task per chunk, as for a grid), their
targets are read from the stored chunks, and each learner is told its values in the order
it asked them. The learners therefore see the same values in the same order whatever ran
the chunks and however many workers there were, and ask the same next round: a study is
deterministic, and an interrupted one rebuilds its learners by asking again (the points of
a stored round are the same, so its chunks are found on disk and skipped).

The results are one Dataset over a ``point`` dim (the axes, ``learner`` and ``round`` as
coordinates, ``target`` the value each learner was told); the report
(:mod:`jaxdrift.report.boundary`) interpolates maps and draws the boundary. What a stored
point answers (its target) and the record each learner leaves in the results' attrs are
:mod:`jaxdrift.analysis.boundary`'s; this module runs the rounds.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import numpy as np

from jaxdrift.analysis.boundary import band_record, sampler_record, targets
from jaxdrift.storage import store
from jaxdrift.sweep.boundary import Axis, BoundarySampler
from jaxdrift.sweep.progress import LapCounter
from jaxdrift.sweep.run import chunk_layout, combine_chunks, expand_grid
from jaxdrift.sweep.study_parts import (
    StudyError,
    attach_bounds,
    chunk_path,
    default_chunk_size,
    learn_costs,
    load_study_track,
    make_tasks,
    pending_tasks,
    record_failures,
    save_results,
    work_done,
)
from jaxdrift.sweep.worker import run_chunk


def boundary_axes(spec) -> list[Axis]:
    b = spec.boundary
    return [Axis(n, lo, hi, b["resolution"][n]) for n, (lo, hi) in b["ranges"].items()]


def learners(spec):
    """``(discrete names, their rows, the samplers)``: one sampler per discrete row."""
    names, rows = expand_grid(spec.sweep)
    b = spec.boundary
    samplers = [
        BoundarySampler(boundary_axes(spec), b["level"], b["budget"], b["batch"], b["method"])
        for _ in rows
    ]
    return names, rows, samplers


def _with_bounds(spec, names, rows, ds, log, provider):
    """``ds`` (dim ``instance``, one entry per row) with each plant's minimum-time lap
    from ``provider`` (a ``bound_ratio`` target needs them whatever ``bound`` says)."""
    return attach_bounds(spec, names, rows, ds, log, provider)


def run_boundary(spec, out: Path, ident: dict, executor, progress, log, bounds=None):
    """Run (or resume) a boundary study in rounds; returns the Dataset over ``point``."""
    if spec.replicates > 1:
        return run_band(spec, out, ident, executor, progress, log)
    names_d, rows_d, samplers = learners(spec)
    cont = list(spec.boundary["ranges"])
    names = names_d + cont
    track = None
    if spec.boundary["target"] == "reachability":
        track = load_study_track(spec.track)
    rows: list[tuple] = []  # every instance asked so far, in order
    learner_of, round_of = [], []
    parts, failed, tasks_all, ran = {}, {}, [], []
    total = spec.n_instances * spec.laps
    report = progress or (lambda done, total: None)
    resumed, wall, n_round = 0, 0.0, 0
    # An executor that can keep its workers between rounds does (ProcessExecutor), so each
    # loads the engine once rather than once a round.
    keep = executor if hasattr(executor, "__enter__") else contextlib.nullcontext()
    with keep:
        while True:
            asked = [(li, s.ask()) for li, s in enumerate(samplers) if not s.done]
            asked = [(li, pts) for li, pts in asked if pts]
            if not asked:
                break
            n_round += 1
            first = len(rows)
            for li, pts in asked:
                for p in pts:
                    rows.append(tuple(rows_d[li]) + tuple(float(x) for x in p))
                    learner_of.append(li)
                    round_of.append(n_round)
            idx = list(range(first, len(rows)))
            size = spec.chunk_size or default_chunk_size(len(idx), spec.slots)
            layout = [[first + j for j in c] for c in chunk_layout(names, rows[first:], size)]
            n0 = len(tasks_all)
            paths = [chunk_path(out, n0 + c) for c in range(len(layout))]
            tasks = make_tasks(
                spec, names, rows, layout, paths, executor.cache_dir, ident, first_index=n0
            )
            tasks_all += tasks
            pending = pending_tasks(tasks, log)
            ran += pending
            resumed += len(tasks) - len(pending)
            kept = sum(len(t.instances) for t in tasks if t not in pending)
            stored_laps = (first + kept) * spec.laps
            counter = LapCounter(pending, spec.laps, stored_laps, total, report)

            def gave_up(task, error):
                failed[task.index] = {"instances": list(task.instances), "error": error}
                log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

            def finished(task, summary, counter=counter):
                counter.chunk_done(task)

            t0 = time.perf_counter()
            with counter:
                stopped = (
                    executor.map(run_chunk, pending, finished, gave_up, log=log)
                    if pending
                    else None
                )
            wall += time.perf_counter() - t0
            if stopped:
                raise StudyError(
                    f"stopped: {stopped}; rounds 1-{n_round - 1} and the chunks of "
                    f"round {n_round} written so far are stored in {out / 'chunks'}; "
                    "free space (or fix the permissions) and run the same command "
                    "again"
                )
            values = np.full(len(rows), np.nan)
            for t in tasks:
                if t.index in failed:
                    continue
                part = store.load_dataset(t.path)
                if spec.boundary["target"] == "bound_ratio":  # the target needs the bound now
                    part = _with_bounds(
                        spec, names, [rows[i] for i in t.instances], part, log, bounds
                    )
                parts[t.index] = part
                values[list(t.instances)] = targets(spec, part, track)
            for li, pts in asked:
                mine = [i for i in idx if learner_of[i] == li]
                samplers[li].tell(pts, values[mine])
    if resumed:
        log(f"resumed: {resumed} of {len(tasks_all)} chunks were already stored")
    record_failures(out, failed, log)
    if not parts:
        raise StudyError(f"every chunk of the study failed; see {out / 'failed.json'}")
    ds = combine_chunks(list(parts.values()), len(rows))
    lost = sorted(i for f in failed.values() for i in f["instances"])
    ds = ds.assign_coords({n: ("instance", [r[j] for r in rows]) for j, n in enumerate(names)})
    ds = ds.assign_coords(learner=("instance", learner_of), round=("instance", round_of))
    told = np.full(len(rows), np.nan)
    for li, s in enumerate(samplers):
        told[[i for i in range(len(rows)) if learner_of[i] == li]] = s.values
    ds["target"] = ("instance", told)
    ds["target"].attrs.update(long_name=spec.boundary["target"], level=spec.boundary["level"])
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    if spec.bound in (True, "multistart") and "bound_ratio" not in ds:
        ds = ds if bounds is None else _with_bounds(spec, names, rows, ds, log, bounds)
    ds = ds.rename({"instance": "point"})
    runs = {
        str(t.index): json.loads(p.attrs["chunk_run"])
        for t in tasks_all
        if (p := parts.get(t.index)) is not None and "chunk_run" in p.attrs
    }
    ds.attrs.pop("chunk_run", None)
    learn_costs(spec, [t for t in tasks_all if t in ran], runs)
    ds.attrs.update(
        spec=json.dumps(spec.to_dict()),
        study=spec.name,
        executor=executor.name,
        wall_time_s=wall,
        chunk_runs=json.dumps(runs, sort_keys=True),
        failed_instances=json.dumps(lost),
        rounds=n_round,
        learner_axes=",".join(names_d),
        samplers=json.dumps([sampler_record(s) for s in samplers]),
        **work_done(ds.rename({"point": "instance"}), runs),
    )
    log(
        f"{len(rows)} points in {n_round} rounds; {ds.attrs['instance_laps']} instance-laps; "
        f"slot occupancy {ds.attrs['slot_occupancy']:.1%}"
    )
    return save_results(ds, out)


def band_learners(spec):
    """``(discrete names, their rows, the band samplers)``: one per discrete row."""
    from jaxdrift.sweep.boundary import BandSampler

    names, rows = expand_grid(spec.sweep)
    b = spec.boundary
    (axis,) = boundary_axes(spec)
    samplers = [
        BandSampler(
            axis,
            b["budget"],
            b["batch"],
            b["start"],
            spec.replicates,
            tuple(b["band"]),
            b["half_width"],
        )
        for _ in rows
    ]
    return names, rows, samplers


def band_rows(spec, names_d, row_d, x: float, k0: int, k1: int):
    """``(engine names, rows, perturbed values)`` of replicates ``k0 .. k1 - 1`` at ``x``
    of the learner ``row_d``: the discrete values, the range axis at ``x`` and the perturbed
    field (appended where it is neither), replicate 0 untouched."""
    from jaxdrift.sweep.run import Perturbation, base_value

    pert = Perturbation(**spec.perturbation)
    cont = list(spec.boundary["ranges"])
    names = list(names_d) + cont
    cell = tuple(row_d) + (float(x),)
    base = base_value(pert.field, names, cell, spec.vehicle, spec.model, spec.controller)
    factors = pert.factors(k1)
    eng = names + ([] if pert.field in names else [pert.field])
    at = eng.index(pert.field)
    rows, values = [], []
    for k in range(k0, k1):
        value = base if k == 0 else base * float(factors[k])
        r = list(cell) + ([] if pert.field in names else [value])
        r[at] = value
        rows.append(tuple(r))
        values.append(value)
    return eng, rows, values


def run_band(spec, out: Path, ident: dict, executor, progress, log):
    """A replicated boundary study (one range axis): the band where the probability of
    drift within the lap budget lies between two levels, asked in rounds of
    :class:`~jaxdrift.sweep.boundary.BandSampler` requests; returns the Dataset over
    ``point`` (one entry per point-replicate, ``replicate`` a coordinate)."""
    from jaxdrift.sweep.run import REPLICATE

    names_d, rows_d, samplers = band_learners(spec)
    rows: list[tuple] = []
    names: list[str] = []
    learner_of, round_of, replicate_of, site_of, values_of = [], [], [], [], []
    parts, failed, tasks_all, ran = {}, {}, [], []
    total = spec.n_instances * spec.laps
    report = progress or (lambda done, total: None)
    resumed, wall, n_round = 0, 0.0, 0
    keep = executor if hasattr(executor, "__enter__") else contextlib.nullcontext()
    with keep:
        while True:
            asked = [(li, s.ask()) for li, s in enumerate(samplers) if not s.done]
            asked = [(li, req) for li, req in asked if req]
            if not asked:
                break
            n_round += 1
            first = len(rows)
            spans = []  # (learner, request, instance indices)
            for li, req in asked:
                for x, k0, k1 in req:
                    eng, new, values = band_rows(spec, names_d, rows_d[li], x, k0, k1)
                    names = eng
                    spans.append((li, (x, k0, k1), list(range(len(rows), len(rows) + len(new)))))
                    rows += new
                    values_of += values
                    learner_of += [li] * len(new)
                    round_of += [n_round] * len(new)
                    replicate_of += list(range(k0, k1))
                    site_of += [float(x)] * len(new)
            size = spec.chunk_size or default_chunk_size(len(rows) - first, spec.slots)
            layout = [[first + j for j in c] for c in chunk_layout(names, rows[first:], size)]
            n0 = len(tasks_all)
            paths = [chunk_path(out, n0 + c) for c in range(len(layout))]
            tasks = make_tasks(
                spec, names, rows, layout, paths, executor.cache_dir, ident, first_index=n0
            )
            tasks_all += tasks
            pending = pending_tasks(tasks, log)
            ran += pending
            resumed += len(tasks) - len(pending)
            kept = sum(len(t.instances) for t in tasks if t not in pending)
            counter = LapCounter(pending, spec.laps, (first + kept) * spec.laps, total, report)

            def gave_up(task, error):
                failed[task.index] = {"instances": list(task.instances), "error": error}
                log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

            def finished(task, summary, counter=counter):
                counter.chunk_done(task)

            t0 = time.perf_counter()
            with counter:
                stopped = (
                    executor.map(run_chunk, pending, finished, gave_up, log=log)
                    if pending
                    else None
                )
            wall += time.perf_counter() - t0
            if stopped:
                raise StudyError(
                    f"stopped: {stopped}; rounds 1-{n_round - 1} and the chunks of "
                    f"round {n_round} written so far are stored in {out / 'chunks'}; "
                    "free space (or fix the permissions) and run the same command "
                    "again"
                )
            answers = np.full(len(rows), np.nan)
            for t in tasks:
                if t.index in failed:
                    continue
                part = store.load_dataset(t.path)
                parts[t.index] = part
                answers[list(t.instances)] = targets(spec, part)
            for li, _ in asked:
                mine = [(r, idx) for l2, r, idx in spans if l2 == li]
                samplers[li].tell([r for r, _ in mine], [answers[idx] for _, idx in mine])
            done = [s.describe() for li, s in enumerate(samplers) if s.done]
            log(
                f"round {n_round}: {len(rows) - first} instances; {len(rows)} in all"
                + (f"; {len(done)} of {len(samplers)} learners done" if done else "")
            )
    if resumed:
        log(f"resumed: {resumed} of {len(tasks_all)} chunks were already stored")
    record_failures(out, failed, log)
    if not parts:
        raise StudyError(f"every chunk of the study failed; see {out / 'failed.json'}")
    ds = combine_chunks(
        [p.drop_vars([n for n in names if n in p.coords]) for p in parts.values()], len(rows)
    )
    lost = sorted(i for f in failed.values() for i in f["instances"])
    cont = list(spec.boundary["ranges"])
    cells = list(names_d) + cont
    # the range axis holds each instance's point, never a perturbed value of it
    ds = ds.assign_coords(
        {
            n: ("instance", site_of if n == cont[0] else [r[j] for r in rows])
            for j, n in enumerate(cells)
        }
    )
    ds = ds.assign_coords(
        learner=("instance", learner_of),
        round=("instance", round_of),
        **{REPLICATE: ("instance", replicate_of)},
    )
    told = np.full(len(rows), np.nan)
    for li, s in enumerate(samplers):
        for x, ys in s.sites.items():
            at = [i for i in range(len(rows)) if learner_of[i] == li and site_of[i] == x]
            told[at] = np.asarray(ys)[[replicate_of[i] for i in at]]
    ds["target"] = ("instance", told)
    ds["target"].attrs.update(long_name=spec.boundary["target"], level=spec.boundary["level"])
    ds["perturbed_value"] = ("instance", np.asarray(values_of, np.float64))
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    ds = ds.rename({"instance": "point"})
    runs = {
        str(t.index): json.loads(p.attrs["chunk_run"])
        for t in tasks_all
        if (p := parts.get(t.index)) is not None and "chunk_run" in p.attrs
    }
    ds.attrs.pop("chunk_run", None)
    learn_costs(spec, [t for t in tasks_all if t in ran], runs)
    pert = spec.perturbation
    ds.attrs.update(
        spec=json.dumps(spec.to_dict()),
        study=spec.name,
        executor=executor.name,
        wall_time_s=wall,
        chunk_runs=json.dumps(runs, sort_keys=True),
        failed_instances=json.dumps(lost),
        rounds=n_round,
        learner_axes=",".join(names_d),
        perturbation_field=pert["field"],
        perturbation_size=pert["size"],
        perturbation_seed=pert["seed"],
        replicates=spec.replicates,
        samplers=json.dumps([band_record(s) for s in samplers]),
        **work_done(ds.rename({"point": "instance"}), runs),
    )
    log(
        f"{len(rows)} instances at {sum(len(s.sites) for s in samplers)} points in {n_round} "
        f"rounds; {ds.attrs['instance_laps']} instance-laps"
    )
    return save_results(ds, out)
