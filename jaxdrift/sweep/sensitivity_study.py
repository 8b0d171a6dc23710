"""``kind = "sensitivity"``: the SALib design's points run as one study, then its indices.

The design (:func:`~jaxdrift.sweep.sensitivity_spec.design_of`) is drawn from the spec
alone (method, samples, seed, ranges), so the points, their chunks and the chunk files are
the same on every run: the points run as ordinary chunks on the study's executor, an
interrupted study finds its stored chunks and runs the rest, and a chunk computed under
other points (another SALib, say) is computed again by the chunk check.

The results are one Dataset over ``sample`` (the factors, ``group`` and the discrete axes
as coordinates): every run's laps and trajectories as in any study, the design
(``sample_x`` in SALib's space, ``factor_value`` in the factors' units), each output per
sample (``output_value``) and the indices over ``(output, factor)`` with their intervals
(``mu_star``/``mu_star_conf``, ``mu_signed``, ``sigma`` for Morris; ``S1``, ``ST`` and their
``*_conf``, ``S2`` over ``(output, factor, factor_j)`` for Sobol).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import xarray as xr

from jaxdrift.storage import store
from jaxdrift.sweep.progress import LapCounter
from jaxdrift.sweep.run import chunk_layout, combine_chunks, expand_grid
from jaxdrift.sweep.sensitivity import CONFIDENCE_OF, INDICES, analyse
from jaxdrift.sweep.sensitivity_spec import OUTPUTS, design_of
from jaxdrift.sweep.study_parts import (
    StudyError,
    attach_bounds,
    chunk_path,
    default_chunk_size,
    learn_costs,
    make_tasks,
    pending_tasks,
    previous_record,
    record_failures,
    save_results,
    work_done,
)
from jaxdrift.sweep.worker import run_chunk

LEARNING_FROM = 3  # laps 1-2 follow the path: they never explore the envelope
UNITS = {"lap_time": "s", "bound_ratio": "1", "max_abs_beta_deg": "deg", "share_above": "1",
         "first_drift_lap": "1"}  # fmt: skip


def design_rows(spec):
    """``(design, engine names, rows, X)``: each point as an engine row (the discrete
    axes' one value each, then the factors' values) and SALib's points ``X``."""
    design = design_of(spec.sensitivity)
    names_d, rows_d = expand_grid(spec.sweep)
    X, values = design.sample()
    rows = [tuple(rows_d[0]) + tuple(float(v) for v in vals) for vals in values]
    return design, list(names_d) + design.names, rows, X


def outputs(ds, laps: int, lap: int, level_deg: float, names) -> dict[str, np.ndarray]:
    """Each output of :data:`~jaxdrift.sweep.sensitivity_spec.OUTPUTS` named in ``names``
    per instance of ``ds`` (dim ``instance``, ``lap``, ``step``), NaN where the run cannot
    say: its chunk failed, the run failed, or (lap time) the lap was not driven."""
    n = ds.sizes["instance"]
    ok = np.asarray(ds["failure"].values) == 0
    if "chunk_failed" in ds:
        ok &= ~np.asarray(ds["chunk_failed"].values, bool)
    at = np.asarray(ds["lap"].values)
    learning = at >= LEARNING_FROM
    driven = np.asarray(ds["n_steps"].values) >= 0  # (instance, lap)
    out = {}
    for name in names:
        if name in ("lap_time", "bound_ratio"):
            if name not in ds or lap not in at:
                y = np.full(n, np.nan)
            else:
                j = int(np.flatnonzero(at == lap)[0])
                y = np.where(driven[:, j], np.asarray(ds[name].values, float)[:, j], np.nan)
        elif name == "max_abs_beta_deg":
            per_lap = np.where(driven & learning, ds["max_abs_beta_deg"].values, -np.inf)
            y = np.max(per_lap, axis=1)
            y = np.where(np.isfinite(y), y, np.nan)
        elif name == "share_above":
            valid = np.asarray(ds["valid"].values, bool) & learning[None, :, None]
            above = valid & (np.abs(np.degrees(ds["beta"].values)) > level_deg)
            count = valid.sum(axis=(1, 2))
            y = np.where(count > 0, above.sum(axis=(1, 2)) / np.maximum(count, 1), np.nan)
        else:  # first_drift_lap: laps + 1 where none, as a boundary study's target
            first = np.asarray(ds["first_drift_lap"].values)
            y = np.where(first > 0, first.astype(float), laps + 1.0)
        out[name] = np.where(ok, np.asarray(y, float), np.nan)
    return out


def indices_dataset(design, X, Y: dict, confidence: float, resamples: int) -> xr.Dataset:
    """The indices of each output in ``Y`` (name -> ``(n_runs,)``) over ``(output,
    factor)``, with ``groups_used`` and ``index_note`` per output."""
    names = list(Y)
    per = {o: analyse(design, X, Y[o], confidence, resamples) for o in names}
    keys = [k for k in next(iter(per.values())) if k not in ("groups_used", "index_note")]
    data = {}
    for k in keys:
        stack = np.stack([per[o][k] for o in names])
        dims = ("output", "factor", "factor_j") if stack.ndim == 3 else ("output", "factor")
        data[k] = (dims, stack)
    data["groups_used"] = ("output", np.array([per[o]["groups_used"] for o in names]))
    data["index_note"] = ("output", np.array([per[o]["index_note"] for o in names], dtype=object))
    coords = {"output": names, "factor": design.names}
    if "S2" in data:
        coords["factor_j"] = design.names
    ds = xr.Dataset(data, coords=coords)
    for k, v in CONFIDENCE_OF.items():
        if v in ds:
            ds[v].attrs.update(
                long_name=f"half-width of the {confidence:.0%} bootstrap "
                f"interval of {k} ({resamples} resamples)"
            )
    long = {"mu_star": "Morris mu*: mean |elementary effect| per whole range of the factor",
            "mu_signed": "Morris mu: mean signed elementary effect per whole range",
            "sigma": "Morris sigma: spread of the elementary effects",
            "S1": "first-order Sobol' index", "ST": "total-order Sobol' index",
            "S2": "second-order Sobol' index (upper triangle)"}  # fmt: skip
    for k, text in long.items():
        if k in ds:
            ds[k].attrs["long_name"] = text
    ds["groups_used"].attrs["long_name"] = (
        f"{'trajectories' if design.method == 'morris' else 'blocks'} with every point's "
        f"output, of {design.samples}"
    )
    return ds


def with_analysis(spec, ds, design, X) -> xr.Dataset:
    """``ds`` (dim ``sample``) with the design, the outputs and their indices."""
    sens = spec.sensitivity
    Y = outputs(
        ds.rename({"sample": "instance"}),
        spec.laps,
        sens["lap"],
        sens["beta_level_deg"],
        sens["outputs"],
    )
    idx = indices_dataset(design, X, Y, sens["confidence"], sens["resamples"])
    values = np.stack([ds[n].values for n in design.names], axis=1).astype(float)
    ds = ds.assign_coords(factor=design.names, output=list(Y))
    ds["sample_x"] = (("sample", "factor"), np.asarray(X, float))
    ds["sample_x"].attrs["long_name"] = "the point in SALib's space (log10 for a log factor)"
    ds["factor_value"] = (("sample", "factor"), values)
    ds["output_value"] = (("sample", "output"), np.stack([Y[o] for o in Y], axis=1))
    ds["output_value"].attrs["long_name"] = "each output per sample (NaN: the run cannot say)"
    ds["output_units"] = ("output", np.array([UNITS[o] for o in Y], dtype=object))
    ds["output_meaning"] = ("output", np.array([OUTPUTS[o] for o in Y], dtype=object))
    ds = ds.merge(idx.drop_vars([c for c in ("output", "factor") if c in idx.coords]))
    ds.attrs.update(
        sensitivity_method=design.method,
        sensitivity_samples=design.samples,
        sensitivity_group_size=design.group_size,
        sensitivity_indices=",".join(INDICES[design.method] + (("S2",) if "S2" in idx else ())),
        factor_scales=json.dumps({f.name: f.scale for f in design.factors}),
    )
    return ds


def run_sensitivity(spec, out: Path, ident: dict, executor, progress, log, bounds=None):
    """Run (or resume) a sensitivity study; returns the Dataset over ``sample``."""
    design, names, rows, X = design_rows(spec)
    size = spec.chunk_size or default_chunk_size(len(rows), spec.slots)
    layout = chunk_layout(names, rows, size)
    paths = [chunk_path(out, ci) for ci in range(len(layout))]
    tasks = make_tasks(spec, names, rows, layout, paths, executor.cache_dir, ident)
    pending = pending_tasks(tasks, log)
    if len(pending) < len(tasks):
        log(f"resuming: {len(tasks) - len(pending)} of {len(tasks)} chunks already stored")
    failed: dict[int, dict] = {}
    stored_laps = (len(rows) - sum(len(t.instances) for t in pending)) * spec.laps
    counter = LapCounter(
        pending,
        spec.laps,
        stored_laps,
        len(rows) * spec.laps,
        progress or (lambda done, total: None),
    )

    def gave_up(task, error):
        failed[task.index] = {"instances": list(task.instances), "error": error}
        log(f"chunk {task.index} failed (instances {list(task.instances)}): {error}")

    def finished(task, summary):
        counter.chunk_done(task)

    t0 = time.perf_counter()
    with counter:
        stopped = executor.map(run_chunk, pending, finished, gave_up, log=log) if pending else None
    wall = time.perf_counter() - t0
    record_failures(out, failed, log)
    if stopped:
        done = sum(Path(t.path).is_file() for t in tasks)
        raise StudyError(
            f"stopped: {stopped}; {done} of {len(tasks)} chunks are stored in "
            f"{out / 'chunks'}; free space (or fix the folder's permissions) and "
            "run the same command again"
        )
    parts = {t.index: store.load_dataset(t.path) for t in tasks if t.index not in failed}
    if not parts:
        raise StudyError(f"every chunk of the study failed; see {out / 'failed.json'}")
    runs = {
        str(i): json.loads(p.attrs["chunk_run"]) for i, p in parts.items() if "chunk_run" in p.attrs
    }
    ds = combine_chunks(
        [p.drop_vars([n for n in names if n in p.coords]) for p in parts.values()], len(rows)
    )
    ds.attrs.pop("chunk_run", None)
    lost = sorted(i for f in failed.values() for i in f["instances"])
    ds = ds.assign_coords({n: ("instance", [r[j] for r in rows]) for j, n in enumerate(names)})
    ds = ds.assign_coords(group=("instance", np.arange(len(rows)) // design.group_size))
    ds["chunk_failed"] = ("instance", np.isin(ds.instance.values, lost))
    if "bound_ratio" in spec.sensitivity["outputs"] and bounds is not None:
        ds = attach_bounds(spec, names, rows, ds, log, bounds)
    learn_costs(spec, pending, runs)
    work = work_done(ds, runs)
    previous = previous_record(out, ident["digest"])
    if not pending and previous:  # nothing ran: what ran before still describes the results
        wall = float(previous.get("wall_time_s", 0.0))
    else:
        wall += float(previous.get("wall_time_s", 0.0))
    ds = with_analysis(spec, ds.rename({"instance": "sample"}), design, X)
    ds.attrs.update(
        spec=json.dumps(spec.to_dict()),
        study=spec.name,
        executor=executor.name,
        wall_time_s=wall,
        chunk_runs=json.dumps(runs, sort_keys=True),
        failed_instances=json.dumps(lost),
        **work,
    )
    log(
        f"{len(rows)} samples ({design.method}, {design.samples} "
        f"{'trajectories' if design.method == 'morris' else 'base points'} of "
        f"{design.group_size}); {work['instance_laps']} instance-laps"
    )
    return save_results(ds, out)
