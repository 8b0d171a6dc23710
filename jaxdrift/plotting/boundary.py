"""Boundary-study figures: the interpolated map with the sampled points and the level lines
(2 axes), or the values along the axis with the crossing marked (1 axis).

Functions take plain numpy data (see ``jaxdrift.sweep.boundary_lines``), optionally the axes
to draw into, and return ``(fig, ax, artists)`` with ``artists`` a dict.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize

from jaxdrift.plotting.style import (
    DRIFT_MARK,
    MAP,
    SHADE,
    THRESH,
    axes_or_new,
    cell_edges,
)

# Round colours: cyan (round 1) to magenta (the last), light to dark. The map is cividis
# (blue-grey-yellow), and every colour of this ramp lies >= 0.5 (RGB distance) from every
# cividis colour, where viridis, the earlier choice, ends in cividis's yellow: late points
# on the drift side vanished.
ROUND_MAP = "cool"
ROUND_RANGE = (0.15, 1.0)


def _round_style(round_of):
    """Discrete round colours (:data:`ROUND_MAP`, lightness falling with the round) and
    their norm."""
    r = np.asarray(round_of, dtype=int)
    lo, hi = int(r.min()), int(r.max())
    n = hi - lo + 1
    at = np.linspace(*ROUND_RANGE, n) if n > 1 else [0.5]
    cmap = ListedColormap(plt.get_cmap(ROUND_MAP)(at))
    return r, cmap, BoundaryNorm(np.arange(lo, hi + 2) - 0.5, n)


def _late_rings(ax, x, y, label):
    """Rings around the points the budget's last lap decided (a warning in the report)."""
    return ax.scatter(
        x,
        y,
        s=95,
        facecolors="none",
        edgecolors="black",
        linewidths=1.3,
        linestyle="--",
        zorder=4.5,
        label=label,
    )


def plot_boundary(
    axes_names,
    points,
    values,
    level,
    lines,
    grid=None,
    ax=None,
    labels=None,
    round_of=None,
    value_label="value",
    bracket=None,
    title=None,
    line_label=None,
    crossing_label=None,
    late=None,
    late_label="decided on the last lap",
):
    """The sampled map of a boundary study and its level lines.

    Args:
        axes_names: the axis names (1 or 2); 1 draws ``plot_boundary_1d``.
        points: ``(n, d)`` sampled points, values ``(n,)`` (NaN = failed, drawn as crosses).
        level: the level of the lines.
        lines: ``boundary_lines`` output (2-D: ``(m, 2)`` arrays; 1-D: ``(1, 1)`` crossings).
        grid: ``(xs, ys, Z)`` from ``grid_map`` (``Z (nx, ny)``), drawn as the map, or None.
        labels: axis labels (default the names).
        round_of: ``(n,)`` round of each point (points coloured by round), or None (by value).
        bracket: 1-D only, the final ``(lo, hi)`` bracket, shaded.
        line_label: what the line is, for the legend (default ``level <level>``), e.g.
            ``drift boundary (p = 0.5)``. crossing_label: 1-D, the crossing's legend text
            (default its value to 4 decimals).
        late: ``(n,)`` bool, points decided on the lap budget's last lap: ringed, with
            ``late_label`` in the legend.
    """
    names = list(axes_names)
    labels = names if labels is None else list(labels)
    line_label = f"level {level:g}" if line_label is None else line_label
    if len(names) == 1:
        crossing = float(np.asarray(lines[0]).ravel()[0]) if len(lines) else None
        return plot_boundary_1d(
            points,
            values,
            level,
            crossing=crossing,
            bracket=bracket,
            ax=ax,
            label=labels[0],
            value_label=value_label,
            round_of=round_of,
            title=title,
            level_label=line_label,
            crossing_label=crossing_label,
            late=late,
            late_label=late_label,
        )
    if len(names) != 2:
        raise ValueError(f"plot_boundary draws 1 or 2 axes, got {len(names)}")
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    V = np.asarray(values, dtype=float).ravel()
    ok = np.isfinite(V)
    fig, ax = axes_or_new(ax, (5.5, 4.2))
    art = {"lines": []}
    finite = V[ok]
    norm = Normalize(finite.min(), finite.max()) if finite.size else Normalize(0.0, 1.0)
    if grid is not None:
        xs, ys, Z = (np.asarray(g, dtype=float) for g in grid)
        art["mesh"] = ax.pcolormesh(
            cell_edges(xs),
            cell_edges(ys),
            np.ma.masked_invalid(Z.T),
            cmap=MAP,
            norm=norm,
            shading="flat",
            rasterized=True,
            zorder=0,
        )
        art["colorbar"] = fig.colorbar(art["mesh"], ax=ax, pad=0.02, label=value_label)
    if round_of is not None:
        r, cmap, rnorm = _round_style(round_of)
        # a white halo under each point keeps it apart from any map colour
        art["halo"] = ax.scatter(P[ok, 0], P[ok, 1], s=48, c="white", linewidths=0, zorder=2.9)
        art["points"] = ax.scatter(
            P[ok, 0],
            P[ok, 1],
            c=r[ok],
            cmap=cmap,
            norm=rnorm,
            s=22,
            edgecolors="black",
            linewidths=0.6,
            zorder=3,
        )
        art["round_colorbar"] = fig.colorbar(
            art["points"], ax=ax, pad=0.01, label="round", ticks=np.unique(r)
        )
    else:
        art["points"] = ax.scatter(
            P[ok, 0],
            P[ok, 1],
            c=V[ok],
            cmap=MAP,
            norm=norm,
            s=22,
            edgecolors="black",
            linewidths=0.6,
            zorder=3,
        )
    art["failed"] = ax.scatter(
        P[~ok, 0],
        P[~ok, 1],
        marker="x",
        s=30,
        c="black",
        linewidths=1.2,
        zorder=4,
        label="no answer" if (~ok).any() else None,
    )
    for k, line in enumerate(lines):
        line = np.asarray(line, dtype=float)
        # A black casing under the red line keeps it legible on any map colour.
        ax.plot(line[:, 0], line[:, 1], color="black", lw=3.2, zorder=5)
        art["lines"] += ax.plot(
            line[:, 0],
            line[:, 1],
            color=DRIFT_MARK,
            lw=1.6,
            zorder=6,
            label=line_label if k == 0 else None,
        )
    late = np.zeros(len(V), bool) if late is None else np.asarray(late, bool).ravel()
    if late.any():
        art["late"] = _late_rings(ax, P[late, 0], P[late, 1], late_label)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    if grid is not None:
        ax.set_xlim(cell_edges(grid[0])[[0, -1]])
        ax.set_ylim(cell_edges(grid[1])[[0, -1]])
    handles = (
        art["lines"][:1]
        + ([art["failed"]] if (~ok).any() else [])
        + ([art["late"]] if "late" in art else [])
    )
    if handles:
        # "best": a fixed corner hid the points where the line reaches the edge
        art["legend"] = ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.85)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_boundary_1d(
    points,
    values,
    level,
    crossing=None,
    bracket=None,
    ax=None,
    label="",
    value_label="value",
    round_of=None,
    title=None,
    level_label=None,
    crossing_label=None,
    late=None,
    late_label="decided on the last lap",
):
    """Values along one axis, the level, the final bracket (shaded) and the crossing estimate.

    Failed points (NaN) are drawn as crosses on the level line; ``late`` points (decided on
    the budget's last lap) are ringed. ``level_label``/``crossing_label``: legend texts
    (default ``level <level>`` and the crossing to 4 decimals).
    """
    x = np.asarray(points, dtype=float).ravel()
    V = np.asarray(values, dtype=float).ravel()
    ok = np.isfinite(V)
    fig, ax = axes_or_new(ax, (5.5, 3.2))
    art = {}
    order = np.argsort(x[ok], kind="stable")
    art["trace"] = ax.plot(x[ok][order], V[ok][order], color="0.6", lw=0.8, zorder=1)
    if round_of is not None:
        r, cmap, rnorm = _round_style(round_of)
        art["points"] = ax.scatter(
            x[ok],
            V[ok],
            c=r[ok],
            cmap=cmap,
            norm=rnorm,
            s=18,
            edgecolors="black",
            linewidths=0.5,
            zorder=3,
        )
        art["round_colorbar"] = fig.colorbar(
            art["points"], ax=ax, pad=0.01, label="round", ticks=np.unique(r)
        )
    else:
        art["points"] = ax.scatter(x[ok], V[ok], s=18, c="black", zorder=3)
    failed_label = "failed" if (~ok).any() else None
    art["failed"] = ax.scatter(
        x[~ok],
        np.full((~ok).sum(), float(level)),
        marker="x",
        s=30,
        c="black",
        zorder=4,
        label=failed_label,
    )
    level_label = f"level {level:g}" if level_label is None else level_label
    art["level"] = ax.axhline(level, color=THRESH, ls="--", lw=1.0, label=level_label)
    if bracket is not None:
        art["bracket"] = ax.axvspan(*bracket, color=SHADE, zorder=0, label="bracket")
    if crossing is not None:
        text = f"crossing {crossing:.4f}" if crossing_label is None else crossing_label
        art["crossing"] = ax.axvline(crossing, color=DRIFT_MARK, lw=1.6, label=text)
    late = np.zeros(len(x), bool) if late is None else np.asarray(late, bool).ravel()
    if late.any():
        art["late"] = _late_rings(ax, x[late], V[late], late_label)
    ax.set_xlabel(label)
    ax.set_ylabel(value_label)
    later = np.asarray(round_of) > 1 if round_of is not None else np.zeros(len(x), bool)
    if later.any() and np.ptp(x[later]) < 0.1 * np.ptp(x):
        # The later rounds crowd into the bracket: an inset shows them (and any non-monotone
        # stretch they found) at their own scale.
        lo, hi = x[later].min(), x[later].max()
        pad = 0.15 * (hi - lo) if hi > lo else 0.01 * np.ptp(x)
        inset = ax.inset_axes([0.5, 0.38, 0.46, 0.36])
        near = ok & (x >= lo - pad) & (x <= hi + pad)
        inset.plot(x[near][np.argsort(x[near])], V[near][np.argsort(x[near])], color="0.6", lw=0.8)
        inset.scatter(x[near], V[near], s=14, c="black", zorder=3)
        inset.axhline(level, color=THRESH, ls="--", lw=0.8)
        if crossing is not None:
            inset.axvline(crossing, color=DRIFT_MARK, lw=1.2)
        inset.set_xlim(lo - pad, hi + pad)
        inset.tick_params(labelsize=6)
        art["inset"] = inset
    art["legend"] = ax.legend(
        fontsize=7, loc="center left" if "inset" in art else "best", framealpha=0.85
    )
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art
