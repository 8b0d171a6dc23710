"""Run a study spec on the batched engine with incremental, resumable storage.

Instances are grouped in chunks (``chunk_size``); each finished chunk is written at once to
``<output>/chunks/chunk_NNNNN.nc`` (atomically: temporary file, then rename), so an
interrupted study (Ctrl-C, kill -9, crash) loses at most the chunks in flight. Started
again with the same spec it skips the chunks on disk, runs the rest, and exports one
``<output>/results.nc`` whose dims are the swept names. The resolved spec is stored in
``<output>/spec.json`` and in the result's attrs; a different spec in the same output
folder is refused rather than mixed in.
"""

from __future__ import annotations

import json
from pathlib import Path

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sweep import store
from jaxdrift.sweep.run import (
    by_swept_dims,
    chunk_dataset,
    default_workers,
    expand_grid,
    run_chunks,
    split,
)
from jaxdrift.sweep.spec import SpecError, StudySpec
from jaxdrift.track import load_track


def chunk_path(out: Path, ci: int) -> Path:
    return out / "chunks" / f"chunk_{ci:05d}.nc"


def run_study(spec: StudySpec, progress=None, log=print):
    """Run (or resume) ``spec``; returns the combined Dataset (also saved as results.nc)."""
    out = Path(spec.output)
    resolved = json.dumps(spec.to_dict(), sort_keys=True)
    spec_file = out / "spec.json"
    if spec_file.exists() and spec_file.read_text() != resolved:
        raise SpecError(
            f"output {str(out)!r} holds results of a different study spec; choose another "
            "'output' or delete that folder"
        )
    store.save_text(resolved, spec_file)
    names, instances = expand_grid(spec.sweep)
    workers = spec.workers or default_workers()
    size = spec.chunk_size or max(1, min(16, -(-len(instances) // workers)))
    chunks = split(len(instances), size)
    pending = [ci for ci in range(len(chunks)) if not chunk_path(out, ci).exists()]
    if len(pending) < len(chunks):
        log(f"resuming: {len(chunks) - len(pending)} of {len(chunks)} chunks already stored")
    track = load_track(spec.track)
    base = VehicleParams(**spec.vehicle)
    cp = ControllerParams(**spec.controller)
    done = [sum(len(chunks[ci]) for ci in range(len(chunks)) if ci not in pending)]
    if progress:
        progress(done[0], len(instances))

    def save(pi, idx, results):
        ds = chunk_dataset(names, instances, idx, results, cp, track, base)
        store.save_dataset(ds, chunk_path(out, pending[pi]))
        done[0] += len(idx)
        if progress:
            progress(done[0], len(instances))

    if pending:
        run_chunks(names, instances, [chunks[ci] for ci in pending], save, track=spec.track,
                   base=base, cp=cp, n_laps=spec.laps, backend=spec.backend,
                   workers=spec.workers)  # fmt: skip
    parts = [store.load_dataset(chunk_path(out, ci)) for ci in range(len(chunks))]
    import xarray as xr

    ds = xr.concat(parts, dim="instance", join="outer", combine_attrs="override")
    if sorted(ds.instance.values.tolist()) != list(range(len(instances))):
        raise RuntimeError(f"stored chunks in {out} do not cover the study exactly once")
    ds = by_swept_dims(ds, names)
    ds.attrs["spec"] = resolved
    ds.attrs["study"] = spec.name
    store.save_dataset(ds, out / "results.nc")
    return ds
