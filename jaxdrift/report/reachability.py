"""Reachability report: the achieved and the attainable speed against the grip speed at
the track's critical corner (paper Sec. 3.3, SPEC section 5), and the ratio maps."""

from __future__ import annotations

import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxdrift.analysis.reachability import (
    critical_segment,
    ratio_grid,
    ratio_grid_mu_v,
    run_reachability,
)
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting import reachability as reach_plots
from jaxdrift.plotting.heatmaps import mark_level, overlay_points
from jaxdrift.report.common import fixed_values, header, save_fig, split
from jaxdrift.report.tables import Table, lap_or_none, num, paren
from jaxdrift.track import load_track


def _reach_values(spec, key, default):
    from jaxdrift.sweep.spec import axis_numbers, axis_values

    raw = spec.reachability.get(key)
    if raw is None:
        return np.asarray(default, dtype=float)
    return np.asarray(axis_numbers(f"reachability.{key}", axis_values(f"reachability.{key}", raw)))


def write(spec, ds, out: Path) -> list[Path]:
    """The reachability table and three ratio maps per split of ``ds``."""
    track = load_track(spec.track)
    k = critical_segment(track)
    kappa_c = abs(float(track.seg_kappa[k]))
    v_att = float(_reach_values(spec, "v_att", [2.9])[0])
    mu_grid = _reach_values(spec, "mu", np.linspace(0.4, 1.4, 41))
    kappa_max = float(_reach_values(spec, "kappa_max", [1.0])[0])
    kappa = _reach_values(spec, "kappa", np.linspace(kappa_max / 50, kappa_max, 50))
    v_grid = _reach_values(spec, "v_range", np.linspace(1.0, 4.0, 61))
    paths = []
    for suffix, sub in split(spec, ds, "mu"):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows, first_rds = [], None
        for idx, vals in view.instances():
            inst = view.ds.isel(dict(zip(view.dims, idx, strict=True)))
            rds = run_reachability(inst, track, mu=float(vals["mu"]))
            first_rds = rds if first_rds is None else first_rds
            ci = int(np.flatnonzero(rds["corner"].values == k)[0])
            vcm = rds["v_corner_max"].values[:, ci]
            acc = view.accepted[idx]
            fi = view.final_idx[idx]
            v_fin = float(vcm[fi]) if fi >= 0 else math.nan
            v_acc = float(np.nanmax(np.where(acc, vcm, np.nan))) if acc.any() else math.nan
            v_grip = float(rds["corner_v_grip"].values[ci])
            rows.append(
                {
                    "mu": float(vals["mu"]),
                    "v_grip": v_grip,
                    "v_fin": v_fin,
                    "R_fin": v_fin / v_grip,
                    "v_acc": v_acc,
                    "R_acc": v_acc / v_grip,
                    "v_bound": float(rds["v_bound_entry"].values[ci]),
                    "R_bound": float(rds["R_bound"].values[ci]),
                    "first": lap_or_none(view.first[idx]),
                }
            )
        radius = 1.0 / kappa_c
        note = (
            f"Critical corner: segment {k} (radius {radius:.3g} m, |kappa| = {kappa_c:.4g} "
            "1/m). v_grip = sqrt(mu g |kappa|^-1). Achieved v_att = peak closed-loop speed "
            "over the samples inside that corner (final recoverable lap, and the maximum "
            "over all accepted laps). Bound v_att = propulsion/brake-limited speed at the "
            "corner's entry, eqs. (5)-(6): full drive along the preceding straight from the "
            "previous corner's grip-capped exit, not capped by this corner's own v_grip "
            "(attainable_speed_bound). R = v_att / v_grip."
        )
        cols = [("mu", "mu", ".2f"), ("v_grip", "v_grip (m/s)", ".3f"),
                ("v_fin", "v_att achieved, final lap (m/s)", ".3f"),
                ("R_fin", "R achieved, final lap", ".3f"),
                ("v_acc", "v_att achieved, max over accepted laps (m/s)", ".3f"),
                ("R_acc", "R achieved, max", ".3f"),
                ("v_bound", "v_att bound, eqs. (5)-(6) (m/s)", ".3f"),
                ("R_bound", "R bound", ".3f"), ("first", "first drift lap", "d")]  # fmt: skip
        paths += Table(
            f"Reachability at the critical corner{paren(fixed)}",
            header(spec, view, note),
            cols,
            rows,
        ).write(out / f"table_reachability{suffix}")
        fig, ax, _ = reach_plots.plot_ratio_map_run(first_rds, track)
        mu0 = num(first_rds.attrs["mu"])
        ax.set_title(
            f"Reachability along the lap: {track.name} | {view.method()} | $\\mu$ = {mu0}"
            f"{(' | ' + fixed) if fixed else ''}; first drift lap at nominal "
            f"thresholds: {lap_or_none(view.first.reshape(-1)[0]) or 'none'}",
            fontsize=9,
            pad=16,
        )
        paths += save_fig(fig, out / f"fig_reach_arc_lap{suffix}")
        R = np.asarray(ratio_grid(jnp.asarray(mu_grid), jnp.asarray(kappa), v_att))
        fig, ax, _ = reach_plots.plot_ratio_grid(mu_grid, kappa, R, v_att=v_att)
        mark_level(ax, kappa_c, f"critical corner, |$\\kappa$| = {kappa_c:.3g} 1/m")
        title = (
            rf"$\mathcal{{R}}$ over friction and curvature, $v_{{\rm att}}$ = {v_att:g} m/s;"
            f" {track.name} critical corner marked"
        )
        ax.set_title(title, fontsize=10)
        paths += save_fig(fig, out / f"fig_reach_mu_kappa{suffix}")
        v_pts = [r[k] for r in rows for k in ("v_fin", "v_bound") if math.isfinite(r[k])]
        v_top = max([float(v_grid.max())] + [1.08 * v for v in v_pts])
        v_axis = (
            np.linspace(float(v_grid.min()), v_top, len(v_grid)) if v_top > v_grid.max() else v_grid
        )
        R = np.asarray(ratio_grid_mu_v(jnp.asarray(mu_grid), jnp.asarray(v_axis), kappa_c))
        fig, ax, _ = reach_plots.plot_unit_contour(
            mu_grid, v_axis, R, kappa=kappa_c, v_marks=(v_att,)
        )
        ax.set_title(
            rf"$\mathcal{{R}}$ at the {track.name} critical corner "
            f"(radius {radius:.3g} m); "
            r"white line: $\mathcal{R}$ = 1, i.e. $v_{\rm att} = v_{\rm grip}(\mu)$",
            fontsize=10,
        )
        mus = [r["mu"] for r in rows]
        overlay_points(ax, mus, [r["v_fin"] for r in rows], "achieved, final lap", "o")
        overlay_points(
            ax, mus, [r["v_bound"] for r in rows], "bound, eqs. (5)-(6)", "^", filled=False
        )
        paths += save_fig(fig, out / f"fig_reach_mu_vatt{suffix}")
    return paths
