"""Generic sweep report: per-lap results and a final-lap summary of any swept grid, and
lap events and per-lap maps over the first swept value; :func:`summary_text` is the
summary as the terminal shows it."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.plotting.events import plot_event_raster
from jaxdrift.plotting.heatmaps import plot_lap_map
from jaxdrift.plotting.style import FRACTION_MAP, figure
from jaxdrift.report.common import dim_label, fixed_values, header, save_fig, split, title
from jaxdrift.report.tables import (
    DEFINITIONS,
    SUMMARY_COLS,
    Table,
    dim_cols,
    fmt_value,
    summary_rows,
)
from jaxdrift.sim.metrics import plain_table

SUMMARY_ROWS_SHOWN = 100  # in the terminal; the files hold every instance


def summary_text(spec, ds) -> str:
    """The per-instance summary (the columns of ``sweep_summary.md`` that hold a value) as
    a plain aligned table for a terminal; past :data:`SUMMARY_ROWS_SHOWN` rows, a line says
    how many more the file holds."""
    view = StudyView(ds, spec)
    rows = summary_rows(view)
    # The same columns whatever the results: a column that comes and goes with them (first
    # drift lap when nothing drifts) reads as a different table. Only the bound's columns
    # go when no bound was computed for any instance (--no-bound).
    bound_cols = {"t_bound", "ratio"}
    no_bound = all(Table._missing(r.get("t_bound")) for r in rows)
    cols = [c for c in dim_cols(view) + SUMMARY_COLS if not (no_bound and c[0] in bound_cols)]

    def cell(v, fmt):
        if Table._missing(v):
            return "-"
        return format(v, fmt) if fmt else str(v)

    cells = [[cell(r.get(k), f) for k, _, f in cols] for r in rows[:SUMMARY_ROWS_SHOWN]]
    text = plain_table([h for _, h, _ in cols], cells, [">" if f else "<" for *_, f in cols])
    if len(rows) > SUMMARY_ROWS_SHOWN:
        text += f"... and {len(rows) - SUMMARY_ROWS_SHOWN} more instances (sweep_summary.md)\n"
    return text


def tidy_laps_csv(spec, ds) -> str:
    """Every instance's laps in one table (one row per instance and lap, each swept axis a
    column), which the per-split tables cut apart: what pandas or a spreadsheet reads."""
    import csv
    import io

    view = StudyView(ds, spec)
    values = {k: view.lap_var(k) for k in ("lap_time", "max_abs_beta_deg", "max_rho_r")}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*view.dims, "lap", "lap_time_s", "max_abs_beta_deg", "max_rho_r", "event",
                "accepted", "first_drift_lap"])  # fmt: skip
    for idx, vals in view.instances():
        first = int(view.first[idx])
        for j, lap in enumerate(view.laps):
            if not view.driven[idx][j]:
                continue
            w.writerow([*(fmt_value(vals[d]) for d in view.dims), int(lap),
                        *(f"{float(values[k][idx][j]):.6f}" for k in values),
                        str(view.events[idx][j]), int(bool(view.accepted[idx][j])),
                        first if first > 0 else ""])  # fmt: skip
    return buf.getvalue()


def write(spec, ds, out: Path) -> list[Path]:
    """Per-lap table, summary and lap maps per split of ``ds`` (the first 16 splits), and
    every lap of every instance in one tidy table (``sweep_laps_tidy.csv``)."""
    from jaxdrift.storage import store

    dims = swept_dims(ds, spec.sweep)
    primary = dims[0] if dims else None
    paths = [store.save_text(tidy_laps_csv(spec, ds), out / "sweep_laps_tidy.csv")]
    for suffix, sub in itertools.islice(split(spec, ds, primary), 16):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows = []
        lt, rho = view.lap_var("lap_time"), view.lap_var("max_rho_r")
        for idx, vals in view.instances():
            for j, lap in enumerate(view.laps):
                rows.append({**{d: fmt_value(v) for d, v in vals.items()}, "lap": int(lap),
                             "time": float(lt[idx][j]), "rho": float(rho[idx][j]),
                             "event": str(view.events[idx][j])})  # fmt: skip
        cols = [(d, d, "") for d in view.dims] + [("lap", "lap", "d"), ("time", "lap time (s)",
                ".2f"), ("rho", "max rho_r", ".3f"), ("event", "event", "")]  # fmt: skip
        paths += Table("Per-lap results", header(spec, view, fixed), cols, rows).write(
            out / f"sweep_laps{suffix}"
        )
        summary = Table("Summary", header(spec, view, fixed), dim_cols(view) + SUMMARY_COLS,
                        summary_rows(view), [DEFINITIONS])  # fmt: skip
        paths += summary.write(out / f"sweep_summary{suffix}")
        if view.dims:
            paths += save_fig(_figure(spec, view, fixed, lt, rho), out / f"fig_sweep_laps{suffix}")
    return paths


def _figure(spec, view, fixed, lt, rho):
    """(a) lap events at the nominal thresholds, (b) lap time and (c) peak rear utilisation
    of the learning laps, over the first swept value (smallest at the bottom in each)."""
    d0, yv = view.dims[0], view.coords[view.dims[0]]
    sel = np.isin(view.laps, view.learning_laps)
    fig, ax = figure(1, 3, figsize=(18.0, 4.8))
    plot_event_raster(view.events, view.laps, [fmt_value(v) for v in yv], ax=ax[0, 0],
                      ylabel=dim_label(d0), title="(a) lap events")  # fmt: skip
    ax[0, 0].invert_yaxis()  # the raster lists rows downwards; the maps' values go up
    plot_lap_map(view.laps[sel], yv, lt[:, sel], ax=ax[0, 1], ylabel=dim_label(d0),
                 clabel="lap time (s)", title="(b) lap time (learning laps)")  # fmt: skip
    plot_lap_map(view.laps[sel], yv, rho[:, sel], ax=ax[0, 2], ylabel=dim_label(d0),
                 cmap=FRACTION_MAP, clabel=r"max $\rho_r$ (-)",
                 title=r"(c) peak rear utilisation (learning laps)")  # fmt: skip
    fig.suptitle(title(spec, view, f"Sweep over {d0}", fixed), fontsize=10)
    return fig
