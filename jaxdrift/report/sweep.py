"""Generic sweep report: per-lap results and a final-lap summary of any swept grid, and
per-lap maps over the first swept value."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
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


def write(spec, ds, out: Path) -> list[Path]:
    """Per-lap table, summary and lap maps per split of ``ds`` (the first 16 splits)."""
    dims = swept_dims(ds, spec.sweep)
    primary = dims[0] if dims else None
    paths = []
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
            d0, yv = view.dims[0], view.coords[view.dims[0]]
            sel = np.isin(view.laps, view.learning_laps)
            fig, ax = figure(1, 2, figsize=(13.0, 4.6))
            plot_lap_map(
                view.laps[sel],
                yv,
                lt[:, sel],
                ax=ax[0, 0],
                ylabel=dim_label(d0),
                clabel="lap time (s)",
                title="(a) lap time (learning laps)",
            )
            plot_lap_map(view.laps[sel], yv, rho[:, sel], ax=ax[0, 1], ylabel=dim_label(d0),
                           cmap=FRACTION_MAP, clabel=r"max $\rho_r$ (-)",
                           title=r"(b) peak rear utilisation (learning laps)")  # fmt: skip
            fig.suptitle(title(spec, view, f"Sweep over {view.dims[0]}", fixed), fontsize=10)
            paths += save_fig(fig, out / f"fig_sweep_laps{suffix}")
    return paths
