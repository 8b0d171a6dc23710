"""Friction sweep report: paper Table 4 (per mu: first drift lap, final recoverable lap and
its values, final state), the same beside the paper's numbers, and Fig. 7."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.events import final_lap_criterion, plot_criterion_plane, plot_event_raster
from jaxdrift.plotting.style import figure
from jaxdrift.plotting.sweeps import plot_time_and_speed
from jaxdrift.report.common import fixed_values, header, save_fig, split, title
from jaxdrift.report.paper import PAPER_TABLE4
from jaxdrift.report.tables import DEFINITIONS, SUMMARY_COLS, Table, num, paren, summary_rows


def write(spec, ds, out: Path) -> list[Path]:
    """Table 4 (Markdown + CSV), its paper comparison and Fig. 7 per split of ``ds``."""
    paths = []
    for suffix, sub in split(spec, ds, "mu"):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows = summary_rows(view)
        t4 = Table(
            f"Table 4: friction sweep{paren(fixed)}",
            header(spec, view, fixed),
            [("mu", "mu", ".2f")] + SUMMARY_COLS,
            rows,
            [DEFINITIONS],
        )
        paths += t4.write(out / f"table4_friction{suffix}")
        paper = _paper_table4(spec, view, rows)
        if paper is not None:
            paths += paper.write(out / f"table4_paper_vs_jaxdrift{suffix}")
        paths += save_fig(_fig7(spec, view), out / f"fig7_friction{suffix}")
    return paths


def _paper_table4(spec, view, rows):
    matched = []
    for row in rows:
        key = next((m for m in PAPER_TABLE4 if math.isclose(row["mu"], m, abs_tol=1e-9)), None)
        if key is None:
            continue
        p = PAPER_TABLE4[key]
        matched.append(
            {
                "mu": row["mu"],
                "p_first": p[0],
                "first": row["first"],
                "p_final": p[1],
                "final": row["final"],
                "p_time": p[2],
                "time": row["time"],
                "p_beta": p[3],
                "beta": row["beta"],
                "p_rho": p[4],
                "rho": row["rho"],
                "p_state": p[5],
                "state": row["state"],
            }
        )
    if not matched:
        return None
    cols = [("mu", "mu", ".2f")]
    for key, head, fmt in (
        ("first", "first drift lap", "d"),
        ("final", "final lap", "d"),
        ("time", "lap time (s)", ".2f"),
        ("beta", "max |beta| (deg)", ".2f"),
        ("rho", "max rho_r", ".3f"),
        ("state", "final state", ""),
    ):
        cols += [(f"p_{key}", f"{head}, paper", fmt), (key, f"{head}, jaxdrift", fmt)]
    return Table(
        "Table 4: paper vs jaxdrift",
        header(spec, view),
        cols,
        matched,
        [
            "Paper values: Table 4 of the paper (SPEC section 6: its absolute numbers cannot "
            "all hold at once; compare the pattern). jaxdrift values: this study.",
            DEFINITIONS,
        ],
    )


def _fig7(spec, view):
    mu = np.asarray(view.coords["mu"], dtype=float)
    lap_sel = np.isin(view.laps, view.learning_laps)
    fig, axes = figure(1, 3, figsize=(16.0, 4.8), width_ratios=[1.25, 1.0, 1.0])
    plot_event_raster(
        view.events[:, lap_sel],
        view.laps[lap_sel],
        [num(m) for m in mu],
        ax=axes[0, 0],
        ylabel=r"friction coefficient $\mu$ (-)",
        title="(a) lap outcomes",
    )
    crit = final_lap_criterion(view)
    plot_criterion_plane(
        crit["state"],
        crit["rho"],
        [rf"$\mu$ = {num(m)}" for m in mu],
        ax=axes[0, 1],
        events=view.final_event.reshape(-1),
        values=mu,
        value_label=r"$\mu$ (-)",
        t_d=view.nominal["t_d"],
        joint=crit["joint"],
        title=r"(b) final lap: joint criterion over $T_{\rm d}$",
    )
    plot_time_and_speed(
        mu, view.final_time, view.final_vmax, ax=axes[0, 2], title="(c) final recoverable lap"
    )
    fig.suptitle(title(spec, view, "Friction sweep"), fontsize=10)
    return fig
