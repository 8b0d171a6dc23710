"""Maps over 2-D grids (detector-sensitivity and friction-grid figures): first drift
lap with discrete lap colours, continuous values, per-lap values, and the markers and
reference lines drawn on top.

Functions take plain numpy data, optionally the axes to draw into, and return
``(fig, ax, artists)`` with ``artists`` a dict (the overlays return their artists).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from jaxdrift.plotting.style import (
    DRIFT,
    FRACTION_MAP,
    MAP,
    NONE_HATCH,
    axes_or_new,
    cell_edges,
    distinct_format,
    legend_below,
    luminance,
    thin_ticks,
    value_ticks,
)


def _lap_cmap(lo: int, hi: int):
    n = hi - lo + 1
    colours = plt.get_cmap(MAP)(np.linspace(0.0, 1.0, n) if n > 1 else [0.5])
    return ListedColormap(colours), BoundaryNorm(np.arange(lo, hi + 2) - 0.5, n)


def plot_first_drift_map(
    x,
    y,
    first,
    lap_range,
    ax=None,
    xlabel="",
    ylabel="",
    nominal=None,
    title=None,
    annotate=None,
    colorbar=True,
):
    """First drift lap over a 2-D threshold grid; discrete lap colours, "none" hatched.

    Args:
        x, y: grid centres ``(nx,)``, ``(ny,)`` (may be non-uniform).
        first: int ``(nx, ny)``, ``-1`` where no lap drifts.
        lap_range: ``(lo, hi)`` laps the colour bar spans.
        nominal: ``(x0, y0)`` marked with a ring, or None.
        annotate: write the lap in each cell; default when the grid has <= 300 cells.
        colorbar: True draws the lap scale when a cell drifts (else a note that none does);
            ``"always"`` draws it anyway (a redrawn panel whose layout must not move).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    first = np.asarray(first)
    fig, ax = axes_or_new(ax, (5.0, 4.0))
    lo, hi = int(lap_range[0]), int(lap_range[1])
    cmap, norm = _lap_cmap(lo, hi)
    Z = np.ma.masked_less(first.T.astype(float), 0)
    ax.add_patch(
        Rectangle(
            (0, 0),
            1,
            1,
            transform=ax.transAxes,
            facecolor="white",
            edgecolor="0.35",
            hatch=NONE_HATCH,
            lw=0,
            zorder=0,
        )
    )
    mesh = ax.pcolormesh(
        cell_edges(x),
        cell_edges(y),
        Z,
        cmap=cmap,
        norm=norm,
        shading="flat",
        edgecolors="face",
        zorder=1,
        rasterized=True,
    )
    art = {"mesh": mesh, "text": []}
    if annotate is None:
        annotate = first.size <= 200
    if annotate:
        fs = 9 if first.size <= 16 else 7 if first.size <= 120 else 6
        for i, xv in enumerate(x):
            for j, yv in enumerate(y):
                v = int(first[i, j])
                if v < 0:
                    continue
                col = "black" if luminance(cmap(norm(v))) > 0.5 else "white"
                art["text"].append(
                    ax.text(
                        xv, yv, str(v), ha="center", va="center", fontsize=fs, color=col, zorder=2
                    )
                )
    if nominal is not None:
        art["nominal"] = ax.plot(
            *nominal, "o", ms=13, mfc="none", mec=DRIFT, mew=2.0, zorder=3, label="nominal"
        )
    ax.set_xlim(cell_edges(x)[[0, -1]])
    ax.set_ylim(cell_edges(y)[[0, -1]])
    value_ticks(ax, x, "x")
    value_ticks(ax, y, "y")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    art["colorbar"] = None
    if colorbar == "always" or (colorbar and np.any(first >= 0)):
        step = max(1, int(np.ceil((hi - lo + 1) / 12)))  # 23 laps on 4 in: every other one
        cb = fig.colorbar(mesh, ax=ax, pad=0.02, ticks=np.arange(lo, hi + 1, step))
        cb.set_label("first drift lap")
        art["colorbar"] = cb
    elif colorbar:  # a lap scale with no lap on the map would read as laps that drifted
        box = dict(boxstyle="round,pad=0.3", fc="white", ec="0.35")
        art["note"] = ax.text(
            0.5,
            0.5,
            "no drift lap in any cell",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=9,
            zorder=4,
            bbox=box,
        )
    handles = [Patch(facecolor="white", edgecolor="0.35", hatch=NONE_HATCH, label="no drift lap")]
    if nominal is not None:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="o",
                ms=9,
                mfc="none",
                mec=DRIFT,
                mew=2.0,
                label="nominal thresholds",
            )
        )
    art["legend"] = legend_below(ax, handles=handles, ncol=2)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_value_map(
    x,
    y,
    Z,
    ax=None,
    xlabel="",
    ylabel="",
    clabel="",
    cmap=FRACTION_MAP,
    vmin=None,
    vmax=None,
    nominal=None,
    title=None,
    fmt=None,
):
    """A continuous quantity ``Z (nx, ny)`` over a 2-D grid, with a colour bar.

    ``fmt`` (e.g. ``"{:.0%}"``) writes each value in its cell when the grid is small, with
    more decimals where ``fmt``'s would print two different cells alike.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    Z = np.asarray(Z, dtype=float)
    fig, ax = axes_or_new(ax, (5.0, 4.0))
    mesh = ax.pcolormesh(
        cell_edges(x),
        cell_edges(y),
        np.ma.masked_invalid(Z.T),
        cmap=cmap,
        vmin=vmin,
        vmax=vmax,
        shading="flat",
        edgecolors="face",
        rasterized=True,
    )
    art = {"mesh": mesh, "text": []}
    if fmt is not None and Z.size <= 200:
        fmt = distinct_format(Z, fmt)
        fs = 9 if Z.size <= 16 else 6  # a 2 x 2 map has room for legible numbers
        cm = mesh.cmap
        for i, xv in enumerate(x):
            for j, yv in enumerate(y):
                if not np.isfinite(Z[i, j]):
                    continue
                col = "black" if luminance(cm(mesh.norm(Z[i, j]))) > 0.5 else "white"
                art["text"].append(
                    ax.text(
                        xv,
                        yv,
                        fmt.format(Z[i, j]),
                        ha="center",
                        va="center",
                        fontsize=fs,
                        color=col,
                    )
                )
    if nominal is not None:
        art["nominal"] = ax.plot(
            *nominal, "o", ms=13, mfc="none", mec=DRIFT, mew=2.0, label="nominal thresholds"
        )
        art["legend"] = legend_below(ax)
    art["colorbar"] = fig.colorbar(mesh, ax=ax, pad=0.02, label=clabel)
    value_ticks(ax, x, "x")
    value_ticks(ax, y, "y")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


UNDECIDED_HATCH = "xx"


def _positions(v):
    """Numeric centres of a grid's values and their tick labels (None where numeric): a
    categorical axis (method, tyre law) is drawn at 0, 1, ... with its words."""
    v = np.asarray(v)
    if np.issubdtype(v.dtype, np.number):
        return v.astype(float), None
    return np.arange(v.size, dtype=float), [str(x) for x in v]


def plot_probability_map(
    x, y, p, lower, upper, ax=None, xlabel="", ylabel="", title=None, decision=0.5, annotate=None
):
    """A probability ``p (nx, ny)`` over a 2-D grid on a fixed 0-1 scale, the cells whose
    interval ``[lower, upper]`` contains ``decision`` hatched and outlined: there the
    replicates do not tell the answer, and its colour alone must not read as one.

    ``x``/``y`` may be words (a method axis): drawn at 0, 1, ... with their names.
    ``annotate`` writes each cell's probability (default when the grid has <= 200 cells).
    """
    (xc, xt), (yc, yt) = _positions(x), _positions(y)
    p, lower, upper = (np.asarray(a, dtype=float) for a in (p, lower, upper))
    fig, ax = axes_or_new(ax, (5.0, 4.0))
    mesh = ax.pcolormesh(
        cell_edges(xc),
        cell_edges(yc),
        np.ma.masked_invalid(p.T),
        cmap=FRACTION_MAP,
        vmin=0.0,
        vmax=1.0,
        shading="flat",
        edgecolors="face",
        rasterized=True,
    )
    undecided = (lower <= decision) & (upper >= decision)
    ex, ey = cell_edges(xc), cell_edges(yc)
    art = {"mesh": mesh, "undecided": [], "text": []}
    for i, j in np.argwhere(undecided):
        art["undecided"].append(
            ax.add_patch(
                Rectangle(
                    (ex[i], ey[j]),
                    ex[i + 1] - ex[i],
                    ey[j + 1] - ey[j],
                    facecolor="none",
                    edgecolor="white",
                    hatch=UNDECIDED_HATCH,
                    lw=1.2,
                    zorder=2,
                )
            )
        )
    if annotate is None:
        annotate = p.size <= 200
    if annotate:
        fs = 9 if p.size <= 16 else 7 if p.size <= 120 else 6
        for i, xv in enumerate(xc):
            for j, yv in enumerate(yc):
                if not np.isfinite(p[i, j]):
                    continue
                col = "black" if luminance(mesh.cmap(mesh.norm(p[i, j]))) > 0.5 else "white"
                art["text"].append(
                    ax.text(
                        xv,
                        yv,
                        f"{p[i, j]:.2f}",
                        ha="center",
                        va="center",
                        fontsize=fs,
                        color=col,
                        zorder=3,
                    )
                )
    for axis, c, t in (("x", xc, xt), ("y", yc, yt)):
        if t is None:
            value_ticks(ax, c, axis)
        else:
            getattr(ax, f"set_{axis}ticks")(c, t)
    ax.set_xlim(ex[[0, -1]])
    ax.set_ylim(ey[[0, -1]])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    art["colorbar"] = fig.colorbar(mesh, ax=ax, pad=0.02, label="probability of drift (-)")
    handles = [Patch(facecolor="0.6", edgecolor="white", hatch=UNDECIDED_HATCH,
                     label=f"95 % interval contains {decision:g}")]  # fmt: skip
    art["legend"] = legend_below(ax, handles=handles, ncol=1)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_lap_map(laps, values, Z, ax=None, ylabel="", clabel="", cmap=MAP, title=None):
    """A per-lap quantity ``Z (n_values, n_laps)`` over lap (x) and a swept value (y)."""
    laps, values = np.asarray(laps, dtype=float), np.asarray(values)
    Z = np.asarray(Z, dtype=float)
    fig, ax = axes_or_new(ax, (6.0, 4.0))
    numeric = np.issubdtype(values.dtype, np.number)
    yc = values.astype(float) if numeric else np.arange(values.size, dtype=float)
    mesh = ax.pcolormesh(
        cell_edges(laps),
        cell_edges(yc),
        np.ma.masked_invalid(Z),
        cmap=cmap,
        shading="flat",
        rasterized=True,
    )
    if not numeric:
        thin_ticks(ax, yc, [str(v) for v in values])
    else:
        value_ticks(ax, yc, "y", max_ticks=16)
    ax.set_xticks(laps if laps.size <= 20 else laps[laps % 5 == 0])  # 40 laps: 5, 10, ...
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    cb = fig.colorbar(mesh, ax=ax, pad=0.02, label=clabel)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, {"mesh": mesh, "colorbar": cb}


def overlay_points(ax, x, y, label, marker="o", filled=True, loc="lower right"):
    """Scatter reference points (e.g. achieved hairpin speeds) on an existing map."""
    pts = ax.scatter(
        x,
        y,
        marker=marker,
        s=46,
        zorder=5,
        linewidths=1.4,
        edgecolors="black",
        facecolors=DRIFT if filled else "white",
        label=label,
    )
    ax.legend(fontsize=7, loc=loc, framealpha=0.85)
    return pts


def mark_level(ax, y, text):
    """A horizontal reference line (white on a black casing, legible on any map) with a label."""
    lines = [ax.axhline(y, color="black", lw=2.4), ax.axhline(y, color="white", ls="--", lw=1.1)]
    label = ax.text(
        0.01,
        y,
        " " + text,
        transform=ax.get_yaxis_transform(),
        va="bottom",
        ha="left",
        fontsize=8,
        color="white",
        bbox=dict(boxstyle="round,pad=0.15", fc="black", ec="none", alpha=0.6),
    )
    return lines + [label]
