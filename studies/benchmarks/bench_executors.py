"""Wall time of one study on 1 vs 2 local workers: the processes executor and a Dask
LocalCluster, with the serial executor as the in-process reference.

Run::

    python studies/benchmarks/bench_executors.py            # paper80, 8 instances, 5 laps
    python studies/benchmarks/bench_executors.py --quick    # stadium track, 3 laps

Each configuration is a fresh ``jaxdrift study`` process on the same spec (``chunk_size``
2, so 4 chunks for the 2 workers to share), writing to its own folder. Two warm-up runs
(worker processes; serial) first fill a private XLA compilation cache, so the timed runs
load the compiled engine instead of compiling it (a cold cache adds the compile to every
worker's first chunk). Wall =
``executor.map`` (worker start-up, every chunk, chunk files written), read from the
result's ``wall_time_s``; process = the whole command (imports, combining chunks, the
report). CPU % = user+system time of the command and all its workers / process wall. The
results of every run are checked to be the same bits as the serial run's.
"""

# ruff: noqa: E402
from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import xarray as xr


def _spec(root: Path, quick: bool) -> Path:
    track = "stadium" if quick else "paper80"
    laps = 3 if quick else 5
    path = root / "bench.toml"
    path.write_text(
        textwrap.dedent(f"""
        name = "bench_executors"
        kind = "sweep"
        track = "{track}"
        laps = {laps}
        chunk_size = 2
        [sweep]
        mu = {{linspace = [0.5, 1.2, 8]}}
    """)
    )
    return path


def _run(spec: Path, out: Path, scheduler: str, workers: int, env: dict) -> dict:
    cmd = [sys.executable, "-m", "jaxdrift.cli", "study", str(spec), "--out", str(out),
           "--scheduler", scheduler, "--workers", str(workers)]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{scheduler} x{workers} failed:\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    ds = xr.load_dataset(out / "results.nc", engine="h5netcdf")
    steps = int(np.nansum(ds.n_steps.values))
    runs = json.loads(ds.attrs["chunk_runs"]).values()
    per_worker = sorted(collections.Counter(r["pid"] for r in runs).values(), reverse=True)
    return {
        "map": float(ds.attrs["wall_time_s"]),
        "process": wall,
        "cpu": 100 * cpu / wall,
        "steps": steps,
        "ds": ds,
        "split": "/".join(map(str, per_worker)),
        "chunk_s": float(np.mean([r["seconds"] for r in runs])),
    }


def _same_bits(a, b) -> bool:
    return all(a[v].equals(b[v]) for v in a.data_vars)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="stadium track, 3 laps")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_executors_"))
    spec = _spec(root, args.quick)
    env = {**os.environ, "JAXDRIFT_XLA_CACHE": str(root / "xla_cache"), "PYTHONUNBUFFERED": "1"}
    print(f"spec: {spec.read_text().strip()}\nfolder: {root}; cores: {os.cpu_count()}")
    # Fill the compilation cache for worker processes and for this-process (serial) runs:
    # their XLA flags differ, so each has its own entries.
    _run(spec, root / "warmup_workers", "processes", 2, env)
    _run(spec, root / "warmup_serial", "serial", 1, env)
    rows = [("serial", 1), ("processes", 1), ("processes", 2), ("local", 1), ("local", 2)]
    res = {}
    for scheduler, workers in rows:
        name = scheduler if scheduler != "local" else f"local:{workers}"
        res[(scheduler, workers)] = _run(spec, root / f"{scheduler}{workers}", name, workers, env)
    ref = res[("serial", 1)]
    print(f"\n{ref['steps']} instance-steps per run\n")
    print(
        "| executor | workers | map wall s | process wall s | vs 1 worker | CPU % | "
        "chunks per worker | mean chunk s | same bits as serial |"
    )
    print("|---|---:|---:|---:|---:|---:|---|---:|---|")
    for scheduler, workers in rows:
        r = res[(scheduler, workers)]
        one = res.get((scheduler, 1), r)
        speedup = one["map"] / r["map"]
        print(
            f"| {scheduler} | {workers} | {r['map']:.1f} | {r['process']:.1f} | "
            f"{speedup:.2f}x | {r['cpu']:.0f} | {r['split']} | {r['chunk_s']:.1f} | "
            f"{_same_bits(r['ds'], ref['ds'])} |"
        )


if __name__ == "__main__":
    main()
