"""The main job: one run through the closed-loop driver, saved with its report."""

from __future__ import annotations

import time
from pathlib import Path

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.track.geometry import Track


def run_and_report(vp: VehicleParams, cp: ControllerParams, track: Track, method="be_lmpc",
                   n_laps=12, out_dir=Path("results/main"), backend="clarabel",
                   progress=None, model: VehicleParams | None = None,
                   model_friction: str = "scalar", stage=None) -> dict:  # fmt: skip
    """Run laps as a batch of one, write ``run.nc``, ``laps.md`` and the figures.

    Args:
      progress: ``progress(laps_done, n_laps)`` as laps finish.
      stage: ``stage(text)`` before each post-run step (saving, figures).
    Returns ``dict(dataset, table, paths, failed)``.
    """
    from jaxdrift.report.main_case import run_summary, write_run_report
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.sim.metrics import run_to_dataset
    from jaxdrift.sweep import store

    stage = stage or (lambda text: None)
    t0 = time.perf_counter()
    run = run_batch(vp, cp, track, methods=method, n_laps=n_laps, backend=backend, model=model,
                    model_friction=model_friction, progress=progress)  # fmt: skip
    wall = time.perf_counter() - t0
    run.timings["plant"] = run.timings["advance"]  # plant step + lap bookkeeping
    ds = run_to_dataset(run, vp, cp, track, method=method, model=model,
                        model_friction=model_friction)  # fmt: skip
    ds.attrs["wall_time_s"] = wall
    out_dir = Path(out_dir)
    stage(f"saving {out_dir / 'run.nc'}")
    paths = [store.save_dataset(ds, out_dir / "run.nc")]
    stage("writing the lap table and figures")
    paths += write_run_report(ds, track, out_dir)
    return dict(dataset=ds, table=run_summary(ds), paths=paths, failed=ds.attrs["failed"])
