"""One chunk of a sweep: rows of swept values -> one batch on the driver -> one Dataset.

Instances that differ only in detector axes drive the same laps, so each distinct
simulated row is driven once and its laps are labelled once per detector row.
"""

from __future__ import annotations

import json

import numpy as np

from jaxdrift.sweep import axes


def simulate_chunk(names, rows, instances, track, laps: int, backend: str, vehicle: dict,
                   controller: dict, model: dict | None = None, detector: dict | None = None,
                   model_friction: str = "scalar", max_lap_steps: int = 3000,
                   progress=None):  # fmt: skip
    """Dataset of the chunk's instances along dim ``instance`` (their global indices), with
    each swept value as an ``instance`` coordinate named by its axis.

    Returns ``(dataset, n_samples)``, the latter the instance-steps driven.
    """
    from jaxdrift.sim.driver import BatchRun, run_batch
    from jaxdrift.sim.results import batch_dataset

    names = list(names)
    # Static axes that are not parameters: one value per chunk (chunk_layout groups them).
    if "track" in names:
        from jaxdrift.track import load_track

        track = load_track(rows[0][names.index("track")])
    if "model_friction" in names:
        model_friction = rows[0][names.index("model_friction")]
    keys = [axes.sim_key(names, r) for r in rows]
    unique = list(dict.fromkeys(keys))
    first_row = {k: rows[keys.index(k)] for k in unique}
    sim_rows = [first_row[k] for k in unique]
    plant, mdl, cp, methods = axes.batch_params(names, sim_rows, vehicle, controller, model)
    run = run_batch(plant, cp, track, methods=methods, n_laps=laps, backend=backend, model=mdl,
                    model_friction=model_friction, max_lap_steps=max_lap_steps,
                    progress=progress)  # fmt: skip
    # Expand to one entry per instance (a no-op without detector axes).
    pick = np.array([unique.index(k) for k in keys])
    take = lambda tree: type(tree)(*(np.asarray(a)[pick] for a in tree))  # noqa: E731
    run = BatchRun(take(run.book), take(run.rec), run.n_samples[pick], run.method[pick],
                   run.timings)  # fmt: skip
    plant, mdl, cp, methods = axes.batch_params(names, rows, vehicle, controller, model)
    det_rows = axes.detector_rows(names, rows, detector or {})
    det = axes.detector_params(det_rows, detector or {})
    ds = batch_dataset(run, plant, cp, track, methods, model=mdl, detector=det,
                       model_friction=model_friction)  # fmt: skip
    coords = {n: ("instance", [r[j] for r in rows]) for j, n in enumerate(names)}
    ds = ds.assign_coords(instance=np.asarray(instances), **coords)
    if "method" not in names:
        ds = ds.drop_vars("method")
    # The config holds the fixed values; swept ones are the per-instance coordinates.
    cfg = json.loads(ds.attrs["config"])
    for ax in map(axes.parse_axis, names):
        for section in {"vehicle": ("vehicle", "model"), "plant": ("vehicle",),
                        "model": ("model",), "controller": ("controller",),
                        "detector": ()}.get(ax.target, ()):  # fmt: skip
            if isinstance(cfg.get(section), dict):
                cfg[section].pop(ax.field, None)
    cfg["swept"] = names
    ds.attrs["config"] = json.dumps(cfg, sort_keys=True)
    ds.attrs["swept"] = ",".join(names)
    return ds, int(np.sum(run.n_samples[np.unique(pick, return_index=True)[1]]))
