"""Two-axis grid studies (mismatch, envelope_grid, drivetrain): per-cell outcomes as one
table and a panel of heatmaps over the two swept axes, one set per value of any other
swept axis (e.g. friction)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.plotting.heatmaps import plot_first_drift_map, plot_value_map
from jaxdrift.plotting.style import MAP, figure
from jaxdrift.report.common import dim_label, header, save_fig, title
from jaxdrift.report.tables import (
    Table,
    fmt_value,
    instance_bound_status,
    instance_bounds,
    instance_name,
    safe,
    with_bound_status,
)

CELL_COLS = [("final_time", "last-lap time (s)", ".2f"), ("t_bound", "bound (s)", ".2f"),
             ("ratio", "time / bound", ".2f"), ("first", "first drift lap", "d"),
             ("accepted", "laps accepted", "d"), ("rejected", "laps rejected", "d"),
             ("why", "rejected for", ""), ("fallback", "fallback steps", "d"),
             ("qp_fail", "QP failures", "d"), ("margin", "min track margin (m)", ".3f"),
             ("beta", "max |beta| (deg)", ".1f"), ("rho", "max rho_r", ".3f"),
             ("failure", "stopped early", "")]  # fmt: skip


def cell_metrics(view: StudyView) -> dict:
    """Per-instance outcome arrays (grid shape) over every lap driven."""
    ds = view.ds
    lt = view.lap_var("lap_time")
    n_laps = view.laps.size
    last = np.where(view.driven[..., -1], lt[..., -1], np.nan)  # the budget's last lap
    rejected = view.driven & ~view.accepted
    reasons = ds["reject_reason"].values.astype(str)
    why = np.empty(view.shape, dtype=object)
    for idx in np.ndindex(*view.shape):
        rules = {w for r in reasons[idx][rejected[idx]] for w in r.split("; ") if w}
        # "track margin -0.031 m" -> "track margin": the rule, not the value
        why[idx] = ", ".join(
            sorted(
                {
                    " ".join(w.split(" ")[:2]) if w.startswith("track") else w.split(" ")[0]
                    for w in rules
                }
            )
        )
    failure = (
        ds["failure_reason"].values.astype(str)
        if "failure_reason" in ds
        else np.full(view.shape, "")
    )
    valid = ds["valid"].values
    bound = instance_bounds(view)
    return {
        "final_time": last,
        "t_bound": bound,
        "bound_status": instance_bound_status(view),
        "ratio": last / bound,
        "first": view.first,
        "accepted": view.accepted.sum(axis=-1),
        "rejected": rejected.sum(axis=-1),
        "why": why,
        "fallback": ((ds["mode"].values == 2) & valid).sum(axis=(-2, -1)),
        "qp_fail": ((ds["qp_status"].values > 0) & valid).sum(axis=(-2, -1)),
        "margin": np.nanmin(
            np.where(view.driven, view.lap_var("min_track_margin"), np.nan), axis=-1
        ),
        "beta": np.nanmax(view.lap_var("max_abs_beta_deg"), axis=-1),
        "rho": np.nanmax(view.lap_var("max_rho_r"), axis=-1),
        "failure": failure,
        "n_laps": n_laps,
    }


def _splits(ds, dims, x, y):
    others = [d for d in dims if d not in (x, y)]
    for combo in itertools.product(*(range(ds.sizes[d]) for d in others)):
        sub = ds.isel(dict(zip(others, combo, strict=True)))
        suffix = "".join(f"_{d.replace('.', '_')}{safe(sub[d].values.item())}" for d in others)
        fixed = ", ".join(f"{d} = {fmt_value(sub[d].values.item())}" for d in others)
        yield suffix, fixed, sub


def write_grid(
    spec, ds, out: Path, name: str, what: str, x: str, y: str, diagonal: bool = False
) -> list[Path]:
    """Table and heatmaps of a grid over axes ``x`` (rows of the table, x of the maps) and
    ``y``; ``diagonal`` marks the cells where the two axes are equal (matched model)."""
    dims = swept_dims(ds, spec.sweep)
    paths = []
    for suffix, fixed, sub in _splits(ds, dims, x, y):
        view = StudyView(sub.transpose(x, y, ...), spec)
        m = cell_metrics(view)
        xs, ys = view.coords[x], view.coords[y]
        rows = []
        for i, j in itertools.product(range(xs.size), range(ys.size)):
            row = {x: fmt_value(xs[i]), y: fmt_value(ys[j])}
            for key, _, fmt in CELL_COLS:
                v = m[key][i, j]
                row[key] = int(v) if fmt == "d" else float(v) if fmt else str(v)
                if key == "first" and row[key] < 0:
                    row[key] = None
            status = m["bound_status"]
            cell = instance_name(view, {x: xs[i], y: ys[j]})
            rows.append(with_bound_status(row, None if status is None else status[i, j], cell))
        cols = [(x, x, ""), (y, y, "")] + CELL_COLS
        notes = [f"Last-lap time is lap {m['n_laps']}'s (- where the run stopped before it); "
                 "counts are over every lap and control sample driven."]  # fmt: skip
        if diagonal:
            notes.append(f"Cells with {x} = {y} are the matched model (the diagonal).")
        paths += Table(what, header(spec, view, fixed), cols, rows, notes).write(
            out / f"{name}_cells{suffix}"
        )
        paths += _figure(spec, view, m, out / f"fig_{name}{suffix}", what, x, y, diagonal, fixed)
    return paths


def _figure(spec, view, m, stem, what, x, y, diagonal, fixed):
    xs, ys = view.coords[x], view.coords[y]
    fig, ax = figure(2, 2, figsize=(11.0, 8.6))
    # The lap scale spans the first drift laps that occur: a scale over laps 3-12 for one
    # cell drifting at lap 9 spends its colours on laps no cell has.
    drifted = m["first"][m["first"] > 0]
    lo, hi = (int(drifted.min()), int(drifted.max())) if drifted.size else (3, 3)
    kw = dict(xlabel=dim_label(x, view.ds), ylabel=dim_label(y, view.ds))
    plot_first_drift_map(
        xs, ys, m["first"], (lo, hi), ax=ax[0, 0], title="(a) first drift lap", **kw
    )
    plot_value_map(
        xs,
        ys,
        m["final_time"],
        ax=ax[0, 1],
        cmap=MAP,
        clabel="lap time (s)",
        title=f"(b) lap-{m['n_laps']} time",
        fmt="{:.2f}",
        **kw,
    )
    plot_value_map(
        xs,
        ys,
        m["rho"],
        ax=ax[1, 0],
        clabel=r"max $\rho_r$ (-)",
        title=r"(c) peak rear utilisation",
        fmt="{:.2f}",
        **kw,
    )
    bad = (m["rejected"] + (m["failure"] != "")).astype(float)
    # zero is white even when nothing broke (an all-zero map would centre on 0)
    plot_value_map(
        xs,
        ys,
        bad,
        ax=ax[1, 1],
        cmap="Reds",
        vmin=0,
        vmax=max(1.0, bad.max()),
        clabel="rejected laps (+1 if stopped)",
        title="(d) what broke",
        fmt="{:.0f}",
        **kw,
    )
    if diagonal:
        both = np.intersect1d(xs, ys)
        for a in ax.ravel():
            a.plot(both, both, ls="--", lw=1.2, color="black", label="matched model")
        ax[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title(spec, view, what, fixed), fontsize=10)
    return save_fig(fig, stem)
