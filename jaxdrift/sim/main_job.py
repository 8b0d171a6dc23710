"""The main job: one run, its lap table, Dataset and figures."""

from __future__ import annotations

import time
from pathlib import Path

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim.laps import run_laps
from jaxdrift.track.geometry import Track


def run_and_report(vp: VehicleParams, cp: ControllerParams, track: Track, method="be_lmpc",
                   n_laps=12, out_dir=Path("results/main"), backend="clarabel",
                   progress=None) -> dict:  # fmt: skip
    """Run laps, write ``run.nc``, ``laps.md`` and the figures to ``out_dir``."""
    from jaxdrift.sim import metrics
    from jaxdrift.sweep import store

    t0 = time.perf_counter()
    result = run_laps(vp, cp, track, method=method, n_laps=n_laps, backend=backend,
                      progress=progress)  # fmt: skip
    wall = time.perf_counter() - t0
    ds = metrics.run_to_dataset(result, vp, cp, track)
    ds.attrs["wall_time_s"] = wall
    table = metrics.lap_table(ds)
    steps = max(result.timings.get("steps", 0), 1)
    timing = (
        f"wall {wall:.1f} s; per MPC step: prepare (linearise + assemble) "
        f"{1e3 * result.timings['prepare'] / steps:.2f} ms, solve "
        f"{1e3 * result.timings['solve'] / steps:.2f} ms; plant (all steps) "
        f"{result.timings['plant']:.1f} s"
    )
    table = table + "\n\n" + timing + ("\n\nrun stopped: " + result.failed if result.failed else "")
    out_dir = Path(out_dir)
    paths = [
        store.save_dataset(ds, out_dir / "run.nc"),
        store.save_text(table + "\n", out_dir / "laps.md"),
    ]
    paths += _figures(ds, track, out_dir)
    return dict(dataset=ds, table=table, paths=paths, failed=result.failed, result=result)


def _figures(ds, track, out_dir):
    import matplotlib.pyplot as plt

    from jaxdrift.plotting import laps as lp
    from jaxdrift.sweep import store

    paths = []
    for name, fn in (("fig5_overview", lambda: lp.plot_lap_overview(ds, track)),
                     ("fig6_state_control", lambda: lp.plot_state_control(ds)),
                     ("fig3b_phase_plane", lambda: lp.plot_phase_plane(ds, track))):  # fmt: skip
        out = fn()
        fig = out[0] if isinstance(out, tuple) else out
        paths += store.save_figure(fig, out_dir / name)
        plt.close(fig)
    return paths
