"""Generic sweep report: per-lap results and a final-lap summary of any swept grid, and
lap events and per-lap maps over the first swept value; :func:`summary_text` is the
summary as the terminal shows it."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.bound_status import FAILED, NOT_COMPUTED, SOLVED, missing_note
from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.plotting.events import plot_event_raster
from jaxdrift.plotting.heatmaps import plot_lap_map
from jaxdrift.plotting.style import FRACTION_MAP, THRESH, figure
from jaxdrift.plotting.sweeps import case_labels, plot_laps_per_case
from jaxdrift.report.common import dim_label, fixed_values, header, save_fig, split, title
from jaxdrift.report.tables import (
    DEFINITIONS,
    SUMMARY_COLS,
    Table,
    cell_text,
    dim_cols,
    fmt_value,
    instance_bound_status,
    instance_bounds,
    summary_rows,
)
from jaxdrift.sim.metrics import plain_table

SUMMARY_ROWS_SHOWN = 100  # in the terminal; the files hold every instance
# Past this many cases one line each no longer reads: the lap maps are written beside them.
LINES_MAX = 8


def summary_text(spec, ds) -> str:
    """The per-instance summary (the columns of ``sweep_summary.md`` that hold a value) as
    a plain aligned table for a terminal; past :data:`SUMMARY_ROWS_SHOWN` rows, a line says
    how many more the file holds. A replicated sweep shows its answer per cell: the drift
    probability with its interval, the first drift lap's range, the lap time's spread."""
    if "replicate" in ds.dims:
        from jaxdrift.report import replicates

        return replicates.text(spec, ds)
    view = StudyView(ds, spec)
    rows = summary_rows(view)
    # The same columns whatever the results: a column that comes and goes with them (first
    # drift lap when nothing drifts) reads as a different table. Only the bound's columns
    # go when no bound was asked for any instance (--no-bound): a failed one stays, saying so.
    bound_cols = {"t_bound", "ratio"}
    no_bound = all(
        Table._missing(r.get("t_bound")) and not str(r.get("bound_status", "")).startswith(FAILED)
        for r in rows
    )
    cols = [c for c in dim_cols(view) + SUMMARY_COLS if not (no_bound and c[0] in bound_cols)]
    cells = [[cell_text(r, k, f) for k, _, f in cols] for r in rows[:SUMMARY_ROWS_SHOWN]]
    text = plain_table([h for _, h, _ in cols], cells, [">" if f else "<" for *_, f in cols])
    if len(rows) > SUMMARY_ROWS_SHOWN:
        text += f"... and {len(rows) - SUMMARY_ROWS_SHOWN} more instances (sweep_summary.md)\n"
    missing = [r for r in rows if r.get("bound_status", SOLVED) != SOLVED]
    if missing and not no_bound:
        text += "".join(
            f"{n}\n"
            for n in missing_note(
                [r["bound_status"] for r in missing], [r["instance_name"] for r in missing]
            )
        )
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
    bound = instance_bounds(view)
    status = instance_bound_status(view)
    w.writerow(
        [
            *view.dims,
            "lap",
            "lap_time_s",
            "max_abs_beta_deg",
            "max_rho_r",
            "event",
            "accepted",
            "first_drift_lap",
            "lap_time_bound_s",
            "bound_status",
            "bound_ratio",
        ]
    )
    for idx, vals in view.instances():
        first = int(view.first[idx])
        # the status says why a bound is empty; without one the result asked for none
        why = NOT_COMPUTED if status is None else str(status[idx])
        b = float(bound[idx]) if why == SOLVED else float("nan")
        for j, lap in enumerate(view.laps):
            if not view.driven[idx][j]:
                continue
            t = float(values["lap_time"][idx][j])
            w.writerow(
                [
                    *(fmt_value(vals[d]) for d in view.dims),
                    int(lap),
                    *(f"{float(values[k][idx][j]):.6f}" for k in values),
                    str(view.events[idx][j]),
                    int(bool(view.accepted[idx][j])),
                    first if first > 0 else "",
                    _number(b),
                    why,
                    _number(t / b if np.isfinite(b) else float("nan")),
                ]
            )
    return buf.getvalue()


def _number(v: float) -> str:
    return f"{v:.6f}" if np.isfinite(v) else ""


def write(spec, ds, out: Path) -> list[Path]:
    """Per-lap table, summary and lap maps per split of ``ds`` (the first 16 splits), and
    every lap of every instance in one tidy table (``sweep_laps_tidy.csv``).

    A replicated sweep: the tidy table holds every replicate (a ``replicate`` column), the
    summary is the answer over each cell's replicates (``sweep_summary``: drift probability
    with its Wilson interval, ...; :mod:`jaxdrift.report.replicates`) beside its map or
    curve (``fig_drift_probability``), and the per-lap tables and lap figures show
    replicate 0, each cell unperturbed."""
    from jaxdrift.storage import store

    paths = [store.save_text(tidy_laps_csv(spec, ds), out / "sweep_laps_tidy.csv")]
    if "replicate" in ds.dims:
        from jaxdrift.report import replicates

        paths += replicates.write(spec, ds, out, stem="sweep_summary")
        return paths + _write_splits(spec, ds.isel(replicate=0), out, summary=False)
    return paths + _write_splits(spec, ds, out)


def _write_splits(spec, ds, out: Path, summary: bool = True) -> list[Path]:
    dims = swept_dims(ds, spec.sweep)
    primary = dims[0] if dims else None
    paths = []
    # A small sweep's cases share one figure (a 2 x 2 sweep is four lines, not two figures
    # of two); a larger one gets one figure per value of the other axes.
    together = len(dims) > 1 and int(np.prod([ds.sizes[d] for d in dims])) <= LINES_MAX
    if together:
        paths += save_fig(_figure(spec, StudyView(ds, spec), ""), out / "fig_sweep_laps")
    for suffix, sub in itertools.islice(split(spec, ds, primary), 16):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows = []
        lt, rho = view.lap_var("lap_time"), view.lap_var("max_rho_r")
        for idx, vals in view.instances():
            for j, lap in enumerate(view.laps):
                rows.append(
                    {
                        **{d: fmt_value(v) for d, v in vals.items()},
                        "lap": int(lap),
                        "time": float(lt[idx][j]),
                        "rho": float(rho[idx][j]),
                        "event": str(view.events[idx][j]),
                    }
                )
        cols = [(d, d, "") for d in view.dims] + [
            ("lap", "lap", "d"),
            ("time", "lap time (s)", ".2f"),
            ("rho", "max rho_r", ".3f"),
            ("event", "event", ""),
        ]
        paths += Table("Per-lap results", header(spec, view, fixed), cols, rows).write(
            out / f"sweep_laps{suffix}"
        )
        if summary:
            table = Table(
                "Summary",
                header(spec, view, fixed),
                dim_cols(view) + SUMMARY_COLS,
                summary_rows(view),
                [DEFINITIONS],
            )
            paths += table.write(out / f"sweep_summary{suffix}")
        if view.dims and not together:
            paths += save_fig(_figure(spec, view, fixed), out / f"fig_sweep_laps{suffix}")
            if view.n_instances > LINES_MAX:
                paths += save_fig(
                    _maps_figure(spec, view, fixed, lt, rho), out / f"fig_sweep_maps{suffix}"
                )
    return paths


def bound_panel_wanted(view) -> bool:
    """Whether a time / bound panel has anything to show: a bound, or a failed one to name.
    Where none was asked for (``--no-bound``, ``bound = false``) the panel would be empty
    but for its note; the figures leave it out and say so in the lap-time panel."""
    if np.any(np.isfinite(instance_bounds(view))):
        return True
    status = instance_bound_status(view)
    return status is not None and any(str(s).startswith(FAILED) for s in np.ravel(status))


def lap_panels(view, axes, labels, values=None, value_label="", letters="ab", legend_title=""):
    """Lap time and lap time over the minimum-time bound against lap, one line per instance
    of ``view`` (flat, C order), into ``axes[0]`` and ``axes[1]``; one legend for both,
    under the figure. Given one Axes (:func:`bound_panel_wanted` false), the lap time
    alone, its title saying no bound was computed.

    Only the learning laps when there are two or more: the path-following laps 1-2 are
    seconds slower and would flatten every difference between the learning laps."""
    sel = np.isin(view.laps, view.learning_laps)
    if sel.sum() < 2:
        sel[:] = True
    laps, ev = view.laps[sel], view.flat(view.events)[:, sel]
    lt = view.flat(view.lap_var("lap_time"))[:, sel]
    which = "learning laps" if not sel.all() else "every lap"
    kw = dict(events=ev, values=values, value_label=value_label, max_legend=LINES_MAX, legend=False)
    # no bound panel: said in the title (a note inside the panel sat on the lines)
    none = "; no minimum-time bound computed" if len(axes) == 1 else ""
    art = {"time": plot_laps_per_case(laps, lt, labels, ax=axes[0], title=f"({letters[0]}) "
                                      f"lap time ({which}){none}", **kw)[2]}  # fmt: skip
    if len(axes) == 1:
        return _legend(art, axes, legend_title)
    bound = view.flat(instance_bounds(view))
    status = instance_bound_status(view)
    status = view.flat(status) if status is not None else np.full(view.n_instances, "")
    missing = [
        (labels[i], status[i] or NOT_COMPUTED)
        for i in range(view.n_instances)
        if not np.isfinite(bound[i])
    ]
    if np.any(np.isfinite(bound)):
        ratio, t = lt / bound[:, None], f"({letters[1]}) time / bound"
        art["ratio"] = plot_laps_per_case(
            laps,
            ratio,
            labels,
            ax=axes[1],
            title=t,
            ylabel="lap time / minimum-time bound (-)",
            **kw,
        )[2]
        axes[1].axhline(1.0, color=THRESH, ls=":", lw=1.2)
        if missing:  # a case without its line is named, with why, not left out unseen
            art["missing"] = axes[1].text(
                0.02,
                0.02,
                missing_text(missing),
                transform=axes[1].transAxes,
                ha="left",
                va="bottom",
                fontsize=7,
                color="0.25",
                zorder=10,
                bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9},
            )
    else:  # an empty panel says why, rather than leaving the reader to guess
        axes[1].set_axis_off()
        failed = any(w.startswith(FAILED) for _, w in missing)
        why = (
            missing_text(missing)
            if failed
            else "(computed unless --no-bound or JAXDRIFT_BOUND=off;\nsee 'jaxdrift bound')"
        )
        art["ratio"] = {"note": axes[1].text(
            0.5, 0.5, f"({letters[1]}) time / bound: no minimum-time bound in this result\n"
            + why, transform=axes[1].transAxes, ha="center", va="center",
            fontsize=9)}  # fmt: skip
        art["missing"] = art["ratio"]["note"]
    return _legend(art, axes, legend_title)


def _legend(art, axes, legend_title):
    handles = art["time"]["handles"]
    if handles:
        art["legend"] = axes[0].figure.legend(
            handles=handles,
            loc="outside lower center",
            ncol=min(len(handles), 5),
            fontsize=7,
            title=legend_title or None,
            title_fontsize=7,
            frameon=False,
        )
    return art


# Cases a figure's note names one by one; past it, grouped by reason and counted.
MISSING_NAMED = 6


def missing_text(missing) -> str:
    """The note of a figure whose bound lines are missing for some cases: ``(label,
    status)`` pairs, each status up to its first ';'."""
    from jaxdrift.analysis.bound_status import cell_text as short

    if len(missing) <= MISSING_NAMED:
        return "no bound, so no line, for:\n" + "\n".join(
            f"{label}: {short(why)}" for label, why in missing
        )
    reasons = {}
    for _, why in missing:
        reasons[short(why)] = reasons.get(short(why), 0) + 1
    return f"no bound, so no line, for {len(missing)} cases:\n" + "\n".join(
        f"{n} {why}" for why, n in reasons.items()
    )


def instance_labels(view) -> tuple[list[str], str]:
    """One name per instance of ``view`` (flat, C order) and the heading that reads them:
    the swept values that vary, with the digits that tell them apart (``0.6 / 1`` under
    ``mu / lambda_x``): the names repeated in every row crowd out the rows."""
    varying = [d for d in view.dims if view.ds.sizes[d] > 1] or view.dims
    text = {d: case_labels(view.coords[d]) for d in varying}
    labels = [
        " / ".join(text[d][idx[view.dims.index(d)]] for d in varying) for idx, _ in view.instances()
    ]
    return labels, " / ".join(varying)


def _figure(spec, view, fixed):
    """The figure a sweep is looked at first: (a) lap time and (b) lap time over the bound
    against lap, one line per case; (c) the lap events of each case."""
    d0 = view.dims[0]
    label = dim_label(d0, view.ds)
    k = 2 if bound_panel_wanted(view) else 1  # lap-time panels
    fig, ax = figure(1, k + 1, figsize=(16.0 if k == 2 else 11.0, 4.8))
    labels, heading = instance_labels(view)
    # past LINES_MAX cases the lines are coloured by the first swept value
    first = np.asarray(view.coords[d0])
    values = None
    if np.issubdtype(first.dtype, np.number):
        values = view.flat(
            np.broadcast_to(first.reshape((-1,) + (1,) * (len(view.dims) - 1)), view.shape)
        )
    one = len(view.dims) == 1
    lap_panels(
        view,
        ax[0, :k],
        labels,
        values=values,
        value_label=label,
        legend_title=label if one else heading,
    )
    plot_event_raster(
        view.flat(view.events),
        view.laps,
        labels,
        ax=ax[0, k],
        ylabel=label if one else heading,
        title=f"({'abc'[k]}) lap events",
    )
    what = f"Sweep over {', '.join(d for d in view.dims if view.ds.sizes[d] > 1) or d0}"
    fig.suptitle(title(spec, view, what, fixed), fontsize=10)
    return fig


def _maps_figure(spec, view, fixed, lt, rho):
    """(a) lap events at the nominal thresholds, (b) lap time and (c) peak rear utilisation
    of the learning laps, over the first swept value (smallest at the bottom in each)."""
    d0, yv = view.dims[0], view.coords[view.dims[0]]
    sel = np.isin(view.laps, view.learning_laps)
    fig, ax = figure(1, 3, figsize=(18.0, 4.8))
    label = dim_label(d0, view.ds)
    plot_event_raster(
        view.events, view.laps, case_labels(yv), ax=ax[0, 0], ylabel=label, title="(a) lap events"
    )
    ax[0, 0].invert_yaxis()  # the raster lists rows downwards; the maps' values go up
    plot_lap_map(
        view.laps[sel],
        yv,
        lt[:, sel],
        ax=ax[0, 1],
        ylabel=label,
        clabel="lap time (s)",
        title="(b) lap time (learning laps)",
    )
    plot_lap_map(
        view.laps[sel],
        yv,
        rho[:, sel],
        ax=ax[0, 2],
        ylabel=label,
        cmap=FRACTION_MAP,
        clabel=r"max $\rho_r$ (-)",
        title=r"(c) peak rear utilisation (learning laps)",
    )
    fig.suptitle(title(spec, view, f"Sweep over {d0}", fixed), fontsize=10)
    return fig
