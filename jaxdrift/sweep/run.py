"""Sweeps: an outer-product grid of vehicle values and methods, run on the batched engine.

Both cores are used by splitting the instances into ``workers`` contiguous shards, each run
as one vmapped batch in its own process (spawned, so every worker has its own XLA runtime
and host solver thread). Per step the engine's JAX work is a single vmapped call per
shard, and the QP solves of a shard run on that shard's core; nothing crosses processes
until a shard has finished. ``workers=1`` runs in this process.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields

import numpy as np

from jaxdrift.params import ControllerParams, VehicleParams

VEHICLE_FIELDS = tuple(f.name for f in fields(VehicleParams))


def default_workers() -> int:
    """One worker per available core (``JAXDRIFT_WORKERS`` overrides)."""
    env = os.environ.get("JAXDRIFT_WORKERS")
    if env:
        return max(1, int(env))
    return max(
        1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    )


def expand_grid(grid: dict) -> tuple[list[str], list[tuple]]:
    """Outer product of ``{name: values}`` in the given order -> (names, instance tuples)."""
    names = list(grid)
    for name in names:
        if name != "method" and name not in VEHICLE_FIELDS:
            raise ValueError(
                f"sweep axis {name!r} is not a VehicleParams field or 'method'; allowed: "
                f"method, {', '.join(VEHICLE_FIELDS)}"
            )
        if len(grid[name]) == 0:
            raise ValueError(f"sweep axis {name!r} has no values")
    return names, list(itertools.product(*(list(grid[n]) for n in names)))


def batch_params(names, values, base: VehicleParams):
    """``(vp, methods)`` of one batch: ``values`` holds each instance's swept values in
    ``names`` order; the swept vehicle leaves of ``base`` get a leading instance axis."""
    import jax.numpy as jnp

    swept = {n: jnp.asarray(np.array([v[j] for v in values], dtype=np.float64))
             for j, n in enumerate(names) if n != "method"}  # fmt: skip
    methods = [v[names.index("method")] for v in values] if "method" in names else "be_lmpc"
    vp = VehicleParams(**{**{f: getattr(base, f) for f in VEHICLE_FIELDS}, **swept})
    return vp, methods


def _shard_job(args):
    """Run one shard in a worker process; returns its RunResults (numpy only)."""
    names, values, base_vp, cp, track_spec, n_laps, backend, max_lap_steps = args
    import jaxdrift  # noqa: F401  (enables float64 in the worker)
    from jaxdrift.sim.batch import run_batch
    from jaxdrift.track import load_track

    track = load_track(track_spec) if isinstance(track_spec, str) else track_spec
    vp, methods = batch_params(names, values, VehicleParams(**base_vp))
    return run_batch(vp, cp, track, methods=methods, n_laps=n_laps, backend=backend,
                     max_lap_steps=max_lap_steps)  # fmt: skip


def _job(names, instances, idx, base_vp, cp, track, n_laps, backend, max_lap_steps):
    values = [instances[i] for i in idx]
    return (names, values, base_vp, cp, track, n_laps, backend, max_lap_steps)


def run_chunks(names, instances, chunks, on_chunk, track="paper80",
               base: VehicleParams | None = None, cp: ControllerParams | None = None,
               n_laps: int = 12, backend: str = "daqp", workers: int | None = None,
               max_lap_steps: int = 3000) -> None:  # fmt: skip
    """Run each chunk (a list of instance indices) as one vmapped batch on a pool of
    ``workers`` processes; ``on_chunk(chunk_index, idx, results)`` is called in this
    process as each chunk finishes (in completion order), so results can be stored at once.
    """
    base = base if base is not None else VehicleParams()
    cp = cp if cp is not None else ControllerParams()
    base_vp = {f: np.asarray(getattr(base, f)) for f in VEHICLE_FIELDS}
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, max(len(chunks), 1))
    args = [_job(names, instances, idx, base_vp, cp, track, n_laps, backend, max_lap_steps)
            for idx in chunks]  # fmt: skip
    if workers == 1:
        for ci, (idx, a) in enumerate(zip(chunks, args, strict=True)):
            on_chunk(ci, idx, _shard_job(a))
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_shard_job, a): ci for ci, a in enumerate(args)}
        for fut in as_completed(futures):
            ci = futures[fut]
            on_chunk(ci, chunks[ci], fut.result())


def split(n: int, size: int) -> list[list[int]]:
    """Contiguous chunks of at most ``size`` instance indices."""
    return [list(range(i, min(i + size, n))) for i in range(0, n, size)]


def run_sweep(grid: dict, track="paper80", base: VehicleParams | None = None,
              cp: ControllerParams | None = None, n_laps: int = 12, backend: str = "daqp",
              workers: int | None = None, max_lap_steps: int = 3000, progress=None):  # fmt: skip
    """Run every instance of ``grid`` in memory and return ``(names, instances, results)``.

    Args:
      grid: ``{"mu": [...], "method": [...], "lambda_x": [...]}``; any VehicleParams field
        or ``method``; the outer product is taken in the given order.
      track: a track name/path (sent to the workers) or a :class:`Track`.
      base: vehicle values that are not swept. progress: ``progress(done, total)``.
    """
    names, instances = expand_grid(grid)
    workers = default_workers() if workers is None else max(1, int(workers))
    chunks = split(len(instances), -(-len(instances) // workers))
    results: list = [None] * len(instances)
    done = [0]

    def keep(ci, idx, res):
        for i, r in zip(idx, res, strict=True):
            results[i] = r
        done[0] += len(idx)
        if progress:
            progress(done[0], len(instances))

    run_chunks(names, instances, chunks, keep, track=track, base=base, cp=cp, n_laps=n_laps,
               backend=backend, workers=workers, max_lap_steps=max_lap_steps)  # fmt: skip
    return names, instances, results


def chunk_dataset(names, instances, idx, results, cp, track, base: VehicleParams | None = None):
    """Dataset of some instances along dim ``instance`` (their global indices), with each
    swept value as an ``instance`` coordinate."""
    import xarray as xr

    from jaxdrift.sim.metrics import run_to_dataset

    base = base if base is not None else VehicleParams()
    parts = []
    for i, res in zip(idx, results, strict=True):
        over = {n: v for n, v in zip(names, instances[i], strict=True) if n != "method"}
        vp = VehicleParams(**{**{f: getattr(base, f) for f in VEHICLE_FIELDS}, **over})
        ds = run_to_dataset(res, vp, cp, track)
        if not parts:
            attrs = dict(ds.attrs)
        parts.append(ds.drop_attrs() if hasattr(ds, "drop_attrs") else ds)
    out = xr.concat(parts, dim="instance", join="outer", combine_attrs="drop")
    coords = {n: ("instance", [instances[i][j] for i in idx]) for j, n in enumerate(names)}
    out = out.assign_coords(instance=np.asarray(idx), **coords)
    out.attrs.update({k: v for k, v in attrs.items() if k not in ("mu", "method")})
    # The config attr came from one instance: drop its swept values so nobody reads that
    # instance's value for all of them (they are the per-instance coordinates).
    cfg = json.loads(out.attrs.get("config", "{}"))
    for n in names:
        cfg.get("vehicle", {}).pop(n, None)
    cfg["swept"] = list(names)
    out.attrs["config"] = json.dumps(cfg, sort_keys=True)
    out.attrs["swept"] = ",".join(names)
    return out


def by_swept_dims(ds, names):
    """Turn the ``instance`` dim of a (complete) sweep into the swept names as dims."""
    ds = ds.sortby("instance")
    if len(names) == 1:
        return ds.swap_dims(instance=names[0]).drop_vars("instance")
    return ds.drop_vars("instance").set_index(instance=names).unstack("instance")


def sweep_dataset(names, instances, results, cp, track, base: VehicleParams | None = None):
    """One Dataset with the swept names as leading dims (plus ``lap``, ``step``)."""
    ds = chunk_dataset(names, instances, list(range(len(instances))), results, cp, track, base)
    return by_swept_dims(ds, names)
