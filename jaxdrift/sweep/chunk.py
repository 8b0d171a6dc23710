"""One chunk of a sweep: rows of swept values -> one batch on the driver -> one Dataset.

Instances that differ only in detector axes drive the same laps, so each distinct
simulated row is driven once and its laps are labelled once per detector row.
"""

from __future__ import annotations

import json

import jax
import numpy as np

from jaxdrift.sim.timings import Timings
from jaxdrift.sweep import axes


def _labelled(
    run, names, rows, instances, track, vehicle, controller, model, detector, model_friction
):
    """The Dataset of ``run`` (one entry per row of ``rows``), instances as coordinates."""
    from jaxdrift.sim.results import batch_dataset

    plant, mdl, cp, methods = axes.batch_params(names, rows, vehicle, controller, model)
    det_rows = axes.detector_rows(names, rows, detector or {})
    det = axes.detector_params(det_rows, detector or {})
    ds = batch_dataset(
        run, plant, cp, track, methods, model=mdl, detector=det, model_friction=model_friction
    )
    coords = {n: ("instance", [r[j] for r in rows]) for j, n in enumerate(names)}
    ds = ds.assign_coords(instance=np.asarray(instances), **coords)
    if "method" not in names:
        ds = ds.drop_vars("method")
    # The config holds the fixed values; swept ones are the per-instance coordinates.
    cfg = json.loads(ds.attrs["config"])
    for ax in map(axes.parse_axis, names):
        for section in {
            "vehicle": ("vehicle", "model"),
            "plant": ("vehicle",),
            "model": ("model",),
            "controller": ("controller",),
            "detector": (),
        }.get(ax.target, ()):
            if isinstance(cfg.get(section), dict):
                cfg[section].pop(ax.field, None)
    cfg["swept"] = names
    ds.attrs["config"] = json.dumps(cfg, sort_keys=True)
    ds.attrs["swept"] = ",".join(names)
    return ds


def simulate_chunk(
    names,
    rows,
    instances,
    track,
    laps: int,
    backend: str,
    vehicle: dict,
    controller: dict,
    model: dict | None = None,
    detector: dict | None = None,
    model_friction: str = "scalar",
    max_lap_steps: int | None = None,
    progress=None,
    stop=(),
    settle_tol: float = 1e-3,
    slots: int | None = None,
    on_instance=None,
    timings: Timings | None = None,
):
    """Dataset of the chunk's instances along dim ``instance`` (their global indices), with
    each swept value as an ``instance`` coordinate named by its axis.

    ``stop``/``settle_tol``: stop rules (:mod:`jaxdrift.sim.stop`), labelled at the nominal
    thresholds ``detector``; ``slots``: lanes of the batch (continuous batching).
    ``on_instance(ds_i)``, if given, receives the Dataset of each instance as it finishes
    (one instance along ``instance``), and the chunk's Dataset is then their combination,
    so that it is the same whether its parts were stored on the way or not. ``timings``: a
    dict the driver keeps its counters in while it runs (``loop_steps``, ...).

    Returns ``(dataset, n_samples)``, the latter the instance-steps driven; the Dataset's
    attrs ``slot_use`` (a dict, popped by the worker) holds the lane-steps.
    """
    from jaxdrift.sim.driver import BatchRun, run_batch
    from jaxdrift.sweep.run import combine_chunks

    names = list(names)
    # Static axes that are not parameters: one value per chunk (chunk_layout groups them).
    if "track" in names:
        from jaxdrift.track import load_track

        track = load_track(rows[0][names.index("track")])
    if "model_friction" in names:
        model_friction = rows[0][names.index("model_friction")]
    keys = [axes.sim_key(names, r, vehicle, model) for r in rows]
    unique = list(dict.fromkeys(keys))
    first_row = {k: rows[keys.index(k)] for k in unique}
    sim_rows = [first_row[k] for k in unique]
    plant, mdl, cp, methods = axes.batch_params(names, sim_rows, vehicle, controller, model)
    pick = np.array([unique.index(k) for k in keys])

    def label(run, js):
        return _labelled(
            run,
            names,
            [rows[j] for j in js],
            [instances[j] for j in js],
            track,
            vehicle,
            controller,
            model,
            detector,
            model_friction,
        )

    # tree_map: a record's fields it does not keep (None) stay None
    take = lambda tree, at: jax.tree_util.tree_map(lambda a: np.asarray(a)[at], tree)  # noqa: E731
    parts = []

    def finished(u, one):  # every instance that shares simulated row u
        js = np.flatnonzero(pick == u)
        ones = np.zeros(len(js), int)
        ds_u = label(
            BatchRun(
                take(one.book, ones),
                take(one.rec, ones),
                one.n_samples[ones],
                one.method[ones],
                one.timings,
            ),
            js,
        )
        for j in range(len(js)):
            part = ds_u.isel(instance=[j])
            on_instance(part)
            parts.append(part)

    rule = None
    if stop:
        from jaxdrift.sim.stop import make_rule

        nominal = axes.detector_params(None, detector or {})
        rule = make_rule(tuple(stop), settle_tol, nominal, float(cp.Ts))
    run = run_batch(
        plant,
        cp,
        track,
        methods=methods,
        n_laps=laps,
        backend=backend,
        model=mdl,
        model_friction=model_friction,
        max_lap_steps=max_lap_steps,
        progress=progress,
        stop=rule,
        slots=slots,
        timings=timings,
        on_finish=finished if on_instance is not None else None,
    )
    use = {"slot_steps": run.timings.slot_steps, "busy_slot_steps": run.timings.busy_slot_steps}
    steps = int(np.sum(run.n_samples))
    if on_instance is not None:
        ds = combine_chunks(parts)
        ds.attrs["timings"] = json.dumps(run.timings.as_dict())
    else:
        # Expand to one entry per instance (a no-op without detector axes).
        ds = label(
            BatchRun(
                take(run.book, pick),
                take(run.rec, pick),
                run.n_samples[pick],
                run.method[pick],
                run.timings,
            ),
            range(len(rows)),
        )
    ds.attrs["slot_use"] = use
    return ds, steps


def run_sweep(
    grid: dict,
    track="paper80",
    laps: int = 12,
    backend: str = "daqp",
    vehicle: dict | None = None,
    controller: dict | None = None,
    model: dict | None = None,
    chunk_size: int = 16,
    progress=None,
):
    """Run every instance of ``grid`` in this process and return the Dataset over the swept
    dims (for scripts and tests; studies and ``jaxdrift sweep`` use the executors)."""
    from jaxdrift.sweep.run import by_swept_dims, chunk_layout, combine_chunks, expand_grid
    from jaxdrift.track import load_track

    names, instances = expand_grid(grid)
    trk = load_track(track) if isinstance(track, str) else track
    parts = []
    for idx in chunk_layout(names, instances, chunk_size):
        ds, _ = simulate_chunk(
            names,
            [instances[i] for i in idx],
            idx,
            trk,
            laps,
            backend,
            vehicle or {},
            controller or {},
            model,
        )
        parts.append(ds)
        if progress:
            progress(sum(p.sizes["instance"] for p in parts), len(instances))
    return by_swept_dims(combine_chunks(parts, len(instances)), names)
