"""Friction grid report: final-lap results over mu (and a second swept value), and the
share of instances drifting over a relabelled threshold grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.relabel import nearest_index
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.heatmaps import plot_first_drift_map, plot_value_map
from jaxdrift.plotting.style import FRACTION_MAP, MAP, THRESH_TEX, figure
from jaxdrift.plotting.sweeps import plot_first_drift_line, plot_metric_line
from jaxdrift.report.common import dim_label, fixed_values, header, save_fig, split, title
from jaxdrift.report.tables import (
    DEFINITIONS,
    SUMMARY_COLS,
    Table,
    csv_text,
    dim_cols,
    paren,
    summary_rows,
)
from jaxdrift.storage import store


def write(spec, ds, out: Path) -> list[Path]:
    """The results table, the metrics figure and the threshold grid per split of ``ds``
    (up to two swept dims kept, ``mu`` first)."""
    paths = []
    for suffix, sub in split(spec, ds, "mu", keep=2):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows = summary_rows(view)
        t = Table(
            f"Friction grid results{paren(fixed)}",
            header(spec, view, fixed),
            dim_cols(view) + SUMMARY_COLS,
            rows,
            [DEFINITIONS],
        )
        paths += t.write(out / f"mu_grid_results{suffix}")
        paths += save_fig(_mu_grid_metrics(spec, view, fixed), out / f"fig_mu_grid{suffix}")
        paths += _mu_grid_thresholds(spec, view, fixed, out, suffix)
    return paths


def _mu_grid_metrics(spec, view, fixed):
    mu = np.asarray(view.coords["mu"], dtype=float)
    nom = view.nominal
    fig, ax = figure(2, 2, figsize=(12.0, 8.0))
    n_laps = int(view.laps[-1])
    xl = r"friction coefficient $\mu$ (-)"
    if len(view.dims) == 1:
        plot_first_drift_line(
            mu, view.first, n_laps, ax=ax[0, 0], xlabel=xl, title="(a) first drift lap"
        )
        plot_metric_line(
            mu,
            view.final_time,
            ax=ax[0, 1],
            xlabel=xl,
            events=view.final_event,
            ylabel="final recoverable lap time (s)",
            title="(b) final lap time",
        )
        plot_metric_line(
            mu,
            view.final_rho,
            ax=ax[1, 0],
            xlabel=xl,
            events=view.final_event,
            ylabel=r"final-lap max $\rho_r$ (-)",
            threshold=nom["rho_th"],
            threshold_label=rf"$\rho_{{\rm th}}$ = {nom['rho_th']:g}",
            title=r"(c) final-lap peak rear utilisation",
        )
        plot_metric_line(
            mu,
            view.final_beta,
            ax=ax[1, 1],
            xlabel=xl,
            events=view.final_event,
            ylabel=r"final-lap max $|\beta|$ (deg)",
            threshold=nom["beta_th_deg"],
            threshold_label=rf"$\beta_{{\rm th}}$ = {nom['beta_th_deg']:g}$^\circ$",
            title=r"(d) final-lap peak sideslip",
        )
    else:
        d2 = view.dims[1]
        y = np.asarray(view.coords[d2], dtype=float)
        lo = int(view.first[view.first > 0].min()) if np.any(view.first > 0) else n_laps
        plot_first_drift_map(
            mu,
            y,
            view.first,
            (lo, n_laps),
            ax=ax[0, 0],
            xlabel=xl,
            ylabel=dim_label(d2),
            title="(a) first drift lap",
        )
        for a, Z, lab, t in (
            (ax[0, 1], view.final_time, "final lap time (s)", "(b)"),
            (ax[1, 0], view.final_rho, r"final-lap max $\rho_r$ (-)", "(c)"),
            (ax[1, 1], view.final_beta, r"final-lap max $|\beta|$ (deg)", "(d)"),
        ):
            plot_value_map(
                mu,
                y,
                Z,
                ax=a,
                xlabel=xl,
                ylabel=dim_label(d2),
                clabel=lab,
                cmap=MAP if t == "(b)" else FRACTION_MAP,
                title=f"{t} {lab}",
            )
    fig.suptitle(title(spec, view, "Friction grid", fixed), fontsize=10)
    return fig


def _mu_grid_thresholds(spec, view, fixed, out, suffix) -> list[Path]:
    nom = view.nominal
    th = spec.thresholds
    b = np.asarray(th.get("beta_th_deg", np.linspace(4.0, 16.0, 9)), dtype=float)
    rho = np.asarray(th.get("rho_th", np.linspace(0.70, 0.94, 9)), dtype=float)
    td = np.asarray(th.get("t_d", [0.10, 0.20, 0.30, 0.40, 0.50]), dtype=float)
    r = np.asarray(th.get("r_th", [nom["r_th"]]), dtype=float)
    res = view.relabel_grid(b, r, rho, td)  # one call over all instances
    first = res["first_drift_lap"]  # (n_b, n_r, n_rho, n_td, *shape)
    ir, itd = nearest_index(r, nom["r_th"]), nearest_index(td, nom["t_d"])
    n_inst = int(np.prod(view.shape))
    drifts = (first > 0).reshape(*first.shape[:4], n_inst)
    frac = drifts.mean(axis=-1)  # (n_b, n_r, n_rho, n_td)
    mu = np.broadcast_to(
        np.asarray(view.coords["mu"], float).reshape((-1,) + (1,) * (len(view.shape) - 1)),
        view.shape,
    ).reshape(-1)
    mu_top = np.where(drifts, mu, -np.inf).max(axis=-1)
    mu_top = np.where(np.isfinite(mu_top), mu_top, np.nan)
    rows = [["beta_th_deg", "r_th", "rho_th", "t_d", "fraction_drifting", "largest_mu_drifting"]]
    for ib, irr, ih, it in np.ndindex(*frac.shape):
        top = mu_top[ib, irr, ih, it]
        rows.append(
            [
                f"{b[ib]:g}",
                f"{r[irr]:g}",
                f"{rho[ih]:g}",
                f"{td[it]:g}",
                round(float(frac[ib, irr, ih, it]), 6),
                "" if np.isnan(top) else f"{top:g}",
            ]
        )
    paths = [store.save_text(csv_text(rows), out / f"mu_grid_thresholds{suffix}.csv")]
    fig, ax = figure(1, 2, figsize=(12.5, 5.0))
    nominal = (nom["beta_th_deg"], nom["rho_th"])
    bt, rt = THRESH_TEX["beta_th_deg"], THRESH_TEX["rho_th"]
    held = rf"$r_{{\rm th}}$ = {r[ir]:g} rad/s, $T_{{\rm d}}$ = {td[itd]:g} s"
    plot_value_map(
        b,
        rho,
        frac[:, ir, :, itd],
        ax=ax[0, 0],
        xlabel=bt,
        ylabel=rt,
        clabel=f"fraction of the {n_inst} instances with a drift lap",
        vmin=0,
        vmax=1,
        nominal=nominal,
        fmt="{:.0%}",
        title=f"(a) drifting instances; {held}",
    )
    plot_value_map(
        b,
        rho,
        mu_top[:, ir, :, itd],
        ax=ax[0, 1],
        xlabel=bt,
        ylabel=rt,
        clabel=r"largest $\mu$ with a drift lap (-)",
        cmap=MAP,
        nominal=nominal,
        fmt="{:.2f}",
        title=f"(b) drift boundary in $\\mu$; {held}",
    )
    fig.suptitle(
        title(
            spec,
            view,
            f"Friction grid relabelled over {len(b)} x {len(r)} x "
            f"{len(rho)} x {len(td)} thresholds",
            fixed,
        ),
        fontsize=10,
    )
    paths += save_fig(fig, out / f"fig_mu_grid_thresholds{suffix}")
    return paths
