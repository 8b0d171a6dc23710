"""The main run's report: its lap table (``laps.md``, ``laps.csv``) and paper Figs. 5, 6 and
3(b)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from jaxdrift.plotting import laps as lap_plots
from jaxdrift.plotting.style import close
from jaxdrift.sim.metrics import lap_table, lap_table_rows
from jaxdrift.sim.timings import Timings
from jaxdrift.storage import store

# file stem -> figure of (ds, track)
FIGURES = {
    "fig5_overview": lambda ds, track: lap_plots.plot_lap_overview(ds, track),
    "fig6_state_control": lambda ds, track: lap_plots.plot_state_control(ds, track=track),
    "fig3b_phase_plane": lambda ds, track: lap_plots.plot_phase_plane(ds, track),
}


def run_summary(ds) -> str:
    """The lap table of a run, then its timing line and why it stopped, when the Dataset
    carries them (``wall_time_s``, ``timings`` and ``failed`` attrs)."""
    text = lap_table(ds)
    stored = json.loads(ds.attrs.get("timings", "{}") or "{}")
    t, wall = Timings.from_dict(stored), ds.attrs.get("wall_time_s")
    # per step: the steady state's (the phases' first calls, which compile them, apart)
    per = t.per_step_ms()
    warm = f"; compiling or loading the step {t.warmup:.1f} s" if t.warmup else ""
    if wall is not None and stored.get("fused", 0) > 0:
        # the fused step has no prepare or solve of its own to time: one jitted loop does both
        text += (
            f"\n\nwall {float(wall):.1f} s{warm}; fused step (prepare, solve and plant in one "
            f"jitted loop) {per['fused']:.2f} ms per step; {t.qp.get('fallbacks', 0)} of "
            f"{t.qp.get('solves', 0)} QPs went to DAQP"
        )
    elif wall is not None and {"prepare", "solve"} <= set(stored):
        plant = stored.get("plant", t.advance)  # results stored before warmup named it so
        text += (
            f"\n\nwall {float(wall):.1f} s{warm}; per MPC step: prepare (linearise + "
            f"assemble) {per['prepare']:.2f} ms, solve {per['solve']:.2f} ms; plant (all "
            f"steps) {plant:.1f} s"
        )
    if "lap_time_bound" in ds and ds["lap_time_bound"].ndim == 0:
        text += "\n\n" + bound_line(ds)
    failed = str(ds.attrs.get("failed", ""))
    return text + ("\n\nrun stopped: " + failed if failed else "")


def bound_line(ds) -> str:
    """The minimum-time lap of the run's plant and the best lap against it, or why it is
    missing (the bound's note: failed, not computed)."""
    bound = _bound(ds)
    note = str(ds["lap_time_bound"].attrs.get("note", ""))
    if bound is None or not math.isfinite(bound):
        return f"minimum-time lap: {note or 'not computed'}"
    done = ds["lap_time"].values[np.isfinite(ds["lap_time"].values)]
    best = (
        f"; best lap {done.min():.2f} s = {done.min() / bound:.3f} x the bound" if done.size else ""
    )
    return f"minimum-time lap: {bound:.2f} s ({note}){best}"


def _bound(ds) -> float | None:
    if "lap_time_bound" not in ds or ds["lap_time_bound"].ndim != 0:
        return None
    return float(ds["lap_time_bound"].values)


def laps_csv(ds) -> str:
    """The lap table as CSV (one row per lap, the columns of ``lap_table_rows``), for a
    spreadsheet or pandas beside ``laps.md``."""
    import csv
    import io

    rows = lap_table_rows(ds)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["lap"], lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_run_report(ds, track, out_dir) -> list[Path]:
    """Write ``laps.md`` (:func:`run_summary`), ``laps.csv`` (:func:`laps_csv`) and the three
    run figures (PNG + PDF) into ``out_dir``; returns the written paths.

    Args:
        ds: a run Dataset (``run_to_dataset``; dims ``lap``, ``step``).
        track: the run's track.
        out_dir: output folder.
    """
    out_dir = Path(out_dir)
    paths = [store.save_text(run_summary(ds) + "\n", out_dir / "laps.md"),
             store.save_text(laps_csv(ds), out_dir / "laps.csv")]  # fmt: skip
    for name, draw in FIGURES.items():
        out = draw(ds, track)
        fig = out[0] if isinstance(out, tuple) else out
        paths += store.save_figure(fig, out_dir / name)
        close(fig)
    return paths
