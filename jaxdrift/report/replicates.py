"""What a replicated study (``replicates = K``) reports whatever its kind: per cell, the
probability of drift within the lap budget with its 95 % Wilson interval, the first drift
lap's median and range and the lap time's mean and spread (``replicates_summary.md/.csv``),
and the probability as a map over two swept axes (or a curve over one) with the cells whose
interval contains 0.5 marked (``fig_drift_probability``).

The numbers are those of :mod:`jaxdrift.analysis.replicates` (the same as ``results.nc``
stores and :func:`jaxdrift.relabel` returns); the kind's own tables and figures describe
replicate 0, each cell run unperturbed (:func:`jaxdrift.report.write_report`).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from jaxdrift.analysis.replicates import DECISION, REPLICATE
from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.plotting.heatmaps import plot_probability_map
from jaxdrift.plotting.style import figure
from jaxdrift.plotting.sweeps import plot_probability_curve
from jaxdrift.report.common import dim_label, fixed_values, header, save_fig, split, title
from jaxdrift.report.tables import Table, dim_cols

# (key, heading, format): the headings are the Dataset's variable names, so a CSV column
# reads as the variable of results.nc it is
COLS = [("replicates_answered", "replicates_answered", "d"), ("drift_count", "drift_count", "d"),
        ("drift_probability", "drift_probability", ".3f"),
        ("drift_probability_lower", "drift_probability_lower", ".3f"),
        ("drift_probability_upper", "drift_probability_upper", ".3f"),
        ("undecided", "interval holds 0.5", ""),
        ("first_drift_lap_median", "first_drift_lap_median", ".1f"),
        ("first_drift_lap_min", "first_drift_lap_min", "d"),
        ("first_drift_lap_max", "first_drift_lap_max", "d"),
        ("lap_time_mean", "lap_time_mean (s)", ".4f"),
        ("lap_time_std", "lap_time_std (s)", ".3g")]  # fmt: skip
MAPS_MAX = 16  # figures per study (one per value of the axes beyond the map's two)


def definitions(view) -> str:
    """The note under every replicate table: what a replicate is and what each column says."""
    ds, laps = view.ds, int(view.laps.max(initial=0))
    k = int(ds.sizes[REPLICATE])
    field = ds.attrs.get("perturbation_field", "?")
    size, seed = ds.attrs.get("perturbation_size", float("nan")), ds.attrs.get("perturbation_seed")
    return (
        f"{k} replicates per cell: replicate 0 runs the cell as it is, replicate k > 0 with "
        f"{field} x (1 + {float(size):g} z_k), z_k standard normals of seed {seed}, the same "
        f"z_k at every cell (perturbation_z in results.nc). A replicate answers 1 where an "
        f"accepted lap drifts within {laps} laps, 0 where it completed without failure and "
        "did not, and not at all where it failed first; drift_probability is the fraction "
        "of the answering replicates that drift, with its 95 % Wilson score interval "
        f"(lower, upper); 'interval holds {DECISION:g}' marks cells the replicates do not "
        "decide. The first drift lap is over the replicates that drift; the lap time is "
        "that of the final recoverable lap (mean and sample standard deviation)."
    )


def rows(view) -> list[dict]:
    """One row per cell of ``view`` (a replicated StudyView): its values and :data:`COLS`."""
    got = view.replicates
    out = []
    for idx, vals in view.cells():
        # a number (a boolean axis too, as 0 / 1: the other tables write it so, and its
        # column is numeric) or a word
        row = {
            d: (
                float(v)
                if isinstance(v, float | np.floating | int | np.integer | bool | np.bool_)
                else str(v)
            )
            for d, v in vals.items()
        }
        for key, _, fmt in COLS:
            if key == "undecided":
                row[key] = "yes" if bool(got["drift_undecided"][idx]) else ""
            elif fmt == "d":  # counts, and laps (NaN where no replicate drifts)
                v = float(got[key][idx])
                row[key] = int(v) if math.isfinite(v) else None
            else:
                row[key] = float(got[key][idx])
        out.append(row)
    return out


def columns(view) -> list:
    return [c for c in dim_cols(view) if c[0] != REPLICATE] + COLS


def table(spec, view, fixed="", title_text="Drift probability over replicates") -> Table:
    return Table(
        title_text, header(spec, view, fixed), columns(view), rows(view), [definitions(view)]
    )


def text(spec, ds) -> str:
    """The replicate summary as a plain aligned table for a terminal (every cell)."""
    from jaxdrift.sim.metrics import plain_table

    view = StudyView(ds, spec)
    cols = columns(view)

    def cell(v, fmt):
        if Table._missing(v):
            return "-"
        return format(v, fmt) if fmt else str(v)

    cells = [[cell(r.get(k), f) for k, _, f in cols] for r in rows(view)]
    return plain_table([h for _, h, _ in cols], cells, [">" if f else "<" for *_, f in cols])


def probability_figure(spec, view, fixed=""):
    """The probability over the view's cells: a map over its first two cell dims with more
    than one value (hatched where undecided), else a curve over the first (one line per
    value of a second dim, when there is one)."""
    varying = [d for d in view.cell_dims if view.ds.sizes[d] > 1] or view.cell_dims[:1]
    got = view.replicates
    fig, ax = figure(1, 1, figsize=(6.4, 4.8))
    a = ax[0, 0]
    what = f"Drift probability over {view.ds.sizes[REPLICATE]} replicates"
    if len(varying) >= 2:
        x, y = varying[:2]
        order = [view.cell_dims.index(d) for d in (x, y)]
        rest = [i for i in range(len(view.cell_dims)) if i not in order]
        pick = lambda k: np.transpose(got[k], order + rest)[(...,) + (0,) * len(rest)]  # noqa: E731
        plot_probability_map(
            view.coords[x],
            view.coords[y],
            pick("drift_probability"),
            pick("drift_probability_lower"),
            pick("drift_probability_upper"),
            ax=a,
            xlabel=dim_label(x, view.ds),
            ylabel=dim_label(y, view.ds),
            decision=DECISION,
        )
    elif varying:
        x = varying[0]
        j = view.cell_dims.index(x)
        pick = lambda k: np.moveaxis(got[k], j, 0).reshape(got[k].shape[j], -1)[:, 0]  # noqa: E731
        plot_probability_curve(
            view.coords[x],
            pick("drift_probability"),
            pick("drift_probability_lower"),
            pick("drift_probability_upper"),
            ax=a,
            xlabel=dim_label(x, view.ds),
            decision=DECISION,
        )
    else:  # one cell: its probability as one point
        plot_probability_curve(
            np.array(["this cell"]),
            np.ravel(got["drift_probability"])[:1],
            np.ravel(got["drift_probability_lower"])[:1],
            np.ravel(got["drift_probability_upper"])[:1],
            ax=a,
            decision=DECISION,
        )
    fig.suptitle(title(spec, view, what, fixed), fontsize=10)
    return fig


def write(spec, ds, out: Path, stem: str = "replicates_summary") -> list[Path]:
    """``<stem>.md/.csv`` (every cell) and ``fig_drift_probability<suffix>`` (a map over two
    cell axes per value of the others, at most :data:`MAPS_MAX`)."""
    view = StudyView(ds, spec)
    paths = table(spec, view).write(out / stem)
    dims = [d for d in swept_dims(ds, spec.sweep) if d != REPLICATE]
    for suffix, sub in itertools.islice(
        split(spec, ds, dims[0] if dims else None, keep=2), MAPS_MAX
    ):
        sub_view = StudyView(sub, spec)
        fixed = fixed_values(sub, sub_view.dims)
        paths += save_fig(
            probability_figure(spec, sub_view, fixed), out / f"fig_drift_probability{suffix}"
        )
    return paths
