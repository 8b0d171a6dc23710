"""Reachability maps (paper Sec. 3.3, SPEC section 5): ``R = v_att / v_grip`` over arc
length x lap for a run, and over (mu, curvature) or (mu, attainable speed) grids.

Each function takes data (and optionally the axes to draw into) and returns
``(fig, ax, artists)`` with ``artists`` a dict of named artists. Maps use a sequential,
greyscale-safe colormap with a colour bar; the ``R = 1`` contour is drawn on the map and
marked on the colour bar.
"""

from __future__ import annotations

import numpy as np
from matplotlib.patches import Rectangle

from jaxdrift.analysis.reachability import critical_segment
from jaxdrift.plotting.style import MAP, axes_or_new, cell_edges

CMAP = MAP
UNIT = "white"  # the R = 1 line: lightest ink, on a map whose top end is light yellow
UNIT_EDGE = "black"
R_LABEL = r"$\mathcal{R} = v_{\rm att}/v_{\rm grip}$"


def _vmax(R) -> float:
    """Top of the colour scale: the data's own peak rounded up to 0.05, and at least 1 so
    the R = 1 mark is on the colour bar."""
    top = float(np.nanmax(R)) if np.any(np.isfinite(R)) else 1.0
    return max(1.0, np.ceil(top * 20.0) / 20.0)


def _unit_contour(ax, x, y, R):
    """Draw ``R = 1`` (a white line with a black casing so it reads on any background)."""
    Rm = np.ma.masked_invalid(np.asarray(R, dtype=float))
    if Rm.shape[0] < 2 or Rm.shape[1] < 2 or not (Rm.min() < 1.0 < Rm.max()):
        return None
    ax.contour(x, y, Rm, levels=[1.0], colors=UNIT_EDGE, linewidths=2.6)
    return ax.contour(x, y, Rm, levels=[1.0], colors=UNIT, linewidths=1.2)


def _colorbar(fig, ax, mesh):
    cb = fig.colorbar(mesh, ax=ax, pad=0.02)
    cb.set_label(R_LABEL)
    cb.ax.axhline(1.0, color=UNIT_EDGE, lw=2.6)
    cb.ax.axhline(1.0, color=UNIT, lw=1.2)
    return cb


def ratio_on_arc_grid(rds, track, n: int = 1600):
    """Per-lap speed resampled on a regular arc-length grid, and ``R`` there.

    The speed is interpolated linearly in ``s`` and ``R`` is recomputed from the track's
    exact curvature at the grid points, so corner edges stay sharp. Returns ``s (n,)`` [m]
    and ``R (n_laps, n)`` (NaN outside a lap's sampled span and on straights).
    """
    L = float(track.length)
    s_grid = (np.arange(n) + 0.5) * (L / n)
    kappa = np.abs(np.asarray(track.curvature(s_grid)))
    mu, g = float(rds.attrs["mu"]), float(rds.attrs["g"])
    R = np.full((rds.sizes["lap"], n), np.nan)
    for i in range(rds.sizes["lap"]):
        ok = np.asarray(rds["valid"].values[i], dtype=bool)
        s, v = np.asarray(rds["s"].values[i])[ok], np.asarray(rds["v"].values[i])[ok]
        if s.size < 2:
            continue
        order = np.argsort(s, kind="stable")
        v_grid = np.interp(s_grid, s[order], v[order], left=np.nan, right=np.nan)
        R[i] = v_grid * np.sqrt(kappa / (mu * g))
    # On a straight v_grip is infinite and R = 0 says nothing: masked, not painted as "far
    # from the limit".
    R[:, kappa == 0.0] = np.nan
    return s_grid, R


def plot_ratio_map_run(rds, track, ax=None, cmap=CMAP):
    """``R`` over arc length (x) x lap (y) of a run; the critical corner between dashed lines.

    Args:
        rds: a :func:`~jaxdrift.analysis.reachability.run_reachability` dataset.
        track: the run's track.
        ax: axes to draw into (a new figure if None).
    """
    fig, ax = axes_or_new(ax, (8.0, 4.2))
    s_grid, R = ratio_on_arc_grid(rds, track)
    laps = np.asarray(rds["lap"].values, dtype=float)
    straight = ax.add_patch(
        Rectangle(
            (0.0, 0.0),
            1.0,
            1.0,
            transform=ax.transAxes,
            facecolor="0.94",
            edgecolor="0.7",
            hatch="//",
            lw=0,
            zorder=0,
            label=r"straight: $v_{\rm grip}$ unbounded",
        )
    )
    mesh = ax.pcolormesh(
        cell_edges(s_grid),
        cell_edges(laps),
        np.ma.masked_invalid(R),
        cmap=cmap,
        vmin=0.0,
        vmax=_vmax(R),
        shading="flat",
        rasterized=True,
    )
    unit = _unit_contour(ax, s_grid, laps, R)
    k = critical_segment(track)
    s0, ell = float(track.seg_s0[k]), float(track.seg_length[k])
    radius = 1.0 / abs(float(track.seg_kappa[k]))
    corner = []
    for x in (s0, s0 + ell):  # white dashes on a black casing: visible on both map ends
        corner.append(ax.axvline(x, color=UNIT_EDGE, lw=2.4))
        corner.append(ax.axvline(x, color=UNIT, ls=(0, (4, 3)), lw=1.2))
    label = ax.text(
        s0 + 0.5 * ell,
        1.01,
        f"critical corner, radius {radius:.3g} m",
        transform=ax.get_xaxis_transform(),
        ha="center",
        va="bottom",
        fontsize=8,
    )
    ax.set_xlim(0.0, float(track.length))
    ax.set_xlabel("arc length s (m)")
    ax.set_ylabel("lap")
    if laps.size <= 20:
        ax.set_yticks(laps)
    mu = float(rds.attrs["mu"])
    ax.set_title(f"Reachability along the lap, {track.name}, $\\mu$ = {mu:g}", pad=16)
    cb = _colorbar(fig, ax, mesh)
    legend = ax.legend(
        handles=[straight],
        fontsize=8,
        loc="upper right",
        bbox_to_anchor=(1.0, -0.07),
        borderaxespad=0.0,
        frameon=False,
    )
    return (
        fig,
        ax,
        dict(
            mesh=mesh,
            unit_contour=unit,
            corner_lines=corner,
            corner_label=label,
            colorbar=cb,
            straight=straight,
            legend=legend,
        ),
    )


def plot_ratio_grid(mu, kappa, R, ax=None, v_att=None, cmap=CMAP):
    """``R`` over friction (x) x curvature (y) with the ``R = 1`` contour.

    Args: ``mu (M,)``, ``kappa (K,)`` [1/m], ``R (M, K)`` (as from ``ratio_grid``);
    ``v_att`` [m/s], if given, is named in the title.
    """
    fig, ax = axes_or_new(ax, (7.0, 4.2))
    mu, kappa, R = np.asarray(mu), np.abs(np.asarray(kappa)), np.asarray(R)
    mesh = ax.pcolormesh(mu, kappa, R.T, cmap=cmap, vmin=0.0, vmax=_vmax(R), shading="nearest")
    unit = _unit_contour(ax, mu, kappa, R.T)
    ax.set_xlabel(r"friction coefficient $\mu$ (-)")
    ax.set_ylabel(r"curvature $|\kappa|$ (1/m)")
    speed = "" if v_att is None else f", $v_{{\\rm att}}$ = {float(v_att):g} m/s"
    ax.set_title(r"$\mathcal{R}$ over friction and curvature" + speed)
    cb = _colorbar(fig, ax, mesh)
    return fig, ax, dict(mesh=mesh, unit_contour=unit, colorbar=cb)


def plot_unit_contour(mu, v_att, R, ax=None, kappa=2.0 / 3.0, v_marks=(), cmap=CMAP):
    """``R`` over friction (x) x attainable speed (y); the ``R = 1`` contour is ``v_grip(mu)``.

    Args: ``mu (M,)``, ``v_att (V,)`` [m/s], ``R (M, V)`` (as from ``ratio_grid_mu_v``);
    ``kappa`` [1/m] the curvature ``R`` was computed for (named in the title, 2/3 = the
    ``paper80`` hairpin); ``v_marks`` speeds [m/s] drawn as dotted reference lines.
    """
    fig, ax = axes_or_new(ax, (7.0, 4.2))
    mu, v_att, R = np.asarray(mu), np.asarray(v_att), np.asarray(R)
    mesh = ax.pcolormesh(mu, v_att, R.T, cmap=cmap, vmin=0.0, vmax=_vmax(R), shading="nearest")
    unit = _unit_contour(ax, mu, v_att, R.T)
    marks = []
    for v in v_marks:
        marks.append(ax.axhline(v, color="0.1", ls=":", lw=1.0))
        marks.append(
            ax.text(mu[0], v, f" {v:g} m/s", va="bottom", ha="left", fontsize=8, color="0.1")
        )
    ax.set_xlabel(r"friction coefficient $\mu$ (-)")
    ax.set_ylabel(r"attainable speed $v_{\rm att}$ (m/s)")
    radius = 1.0 / abs(float(kappa))
    ax.set_title(
        rf"$\mathcal{{R}}$ at the hairpin, $|\kappa|$ = {abs(float(kappa)):.3g} 1/m "
        rf"(radius {radius:.3g} m); white line: $\mathcal{{R}}$ = 1 = $v_{{\rm grip}}(\mu)$",
        fontsize=10,
    )
    cb = _colorbar(fig, ax, mesh)
    return fig, ax, dict(mesh=mesh, unit_contour=unit, marks=marks, colorbar=cb)
