"""Final-lap paths of several methods on the track (paper Fig. 8(d)), enlarged where
they separate most.

Functions take plain numpy data, optionally the axes to draw into, and return
``(fig, ax, artists)`` with ``artists`` a dict.
"""

from __future__ import annotations

import numpy as np

from jaxdrift.plotting.style import LINE_STYLES, axes_or_new
from jaxdrift.plotting.track import draw_track, emptiest_corner


def max_separation(paths, n=2000):
    """Arc length [m] and size [m] of the largest lateral separation between paths.

    Args:
        paths: list of dicts with 1-D ``s`` (lap-frame arc length, m) and ``e_y`` (m).
    """
    lo = max(float(np.nanmin(p["s"])) for p in paths)
    hi = min(float(np.nanmax(p["s"])) for p in paths)
    grid = np.linspace(lo, hi, n)
    ey = []
    for p in paths:
        order = np.argsort(p["s"], kind="stable")
        ey.append(np.interp(grid, p["s"][order], p["e_y"][order]))
    ey = np.asarray(ey)
    spread = ey.max(axis=0) - ey.min(axis=0)
    k = int(np.argmax(spread))
    return float(grid[k]), float(spread[k])


def empty_square(ax, lines, n=28, margin=1):
    """Largest square (in data units of an equal-aspect axes with fixed limits) free of
    the lines' points; returns ``[x0, y0, w, h]`` in axes fraction and its side in cells."""
    (x_lo, x_hi), (y_lo, y_hi) = ax.get_xlim(), ax.get_ylim()
    cell = max(x_hi - x_lo, y_hi - y_lo) / n
    nx, ny = int(np.ceil((x_hi - x_lo) / cell)), int(np.ceil((y_hi - y_lo) / cell))
    occ = np.zeros((ny, nx), dtype=bool)
    for ln in lines:
        xy = np.asarray(ln.get_xydata(), dtype=float)
        xy = xy[np.all(np.isfinite(xy), axis=1)]
        ix = np.clip(((xy[:, 0] - x_lo) / cell).astype(int), 0, nx - 1)
        iy = np.clip(((xy[:, 1] - y_lo) / cell).astype(int), 0, ny - 1)
        occ[iy, ix] = True
    for _ in range(margin):
        grown = occ.copy()
        grown[1:] |= occ[:-1]
        grown[:-1] |= occ[1:]
        grown[:, 1:] |= occ[:, :-1]
        grown[:, :-1] |= occ[:, 1:]
        occ = grown
    side = np.zeros((ny + 1, nx + 1), dtype=int)
    best = (0, 0, 0)
    for i in range(ny):
        for j in range(nx):
            if not occ[i, j]:
                side[i + 1, j + 1] = 1 + min(side[i, j + 1], side[i + 1, j], side[i, j])
                if side[i + 1, j + 1] > best[0]:
                    best = (side[i + 1, j + 1], i, j)
    size, i, j = best
    x0, y0 = x_lo + (j - size + 1) * cell, y_lo + (i - size + 1) * cell
    w = size * cell
    rect = [(x0 - x_lo) / (x_hi - x_lo), (y0 - y_lo) / (y_hi - y_lo), w / (x_hi - x_lo),
            w / (y_hi - y_lo)]  # fmt: skip
    return rect, size


def plot_final_trajectories(track, paths, labels, ax=None, title=None, zoom=None):
    """Final-lap paths of several methods on the track, with an enlargement at the arc
    length of largest path separation.

    Args:
        track: the track (centreline and borders are drawn).
        paths: list of dicts of 1-D arrays ``X``, ``Y`` (m), ``s`` (m), ``e_y`` (m).
        labels: one legend entry per path.
        zoom: half-size of the enlarged window, m; default from the separation.
    """
    fig, ax = axes_or_new(ax, (6.4, 4.4))
    art = {"track": draw_track(track, ax), "paths": []}
    for i, (p, lab) in enumerate(zip(paths, labels, strict=True)):
        ls, _, col = LINE_STYLES[i % len(LINE_STYLES)]
        art["paths"] += ax.plot(p["X"], p["Y"], ls=ls, color=col, lw=1.3, label=lab)
    s_sep, sep = max_separation(paths)
    cx, cy = (float(np.asarray(c)) for c in track.centerline(s_sep))
    half = zoom if zoom is not None else max(0.9, 2.5 * sep)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)
    xy = np.concatenate([ln.get_xydata() for ln in art["track"]])
    pad = 1.0
    ax.set_xlim(np.nanmin(xy[:, 0]) - pad, np.nanmax(xy[:, 0]) + pad)
    ax.set_ylim(np.nanmin(xy[:, 1]) - pad, np.nanmax(xy[:, 1]) + pad)
    ax.set_aspect("equal", adjustable="box")
    rect, size = empty_square(ax, art["track"] + art["paths"])
    if size < 6:  # no room inside the drawing: the emptiest corner, overlapping a little
        rect = emptiest_corner(ax, art["paths"], w=0.34, h=0.34)
    ins = ax.inset_axes(rect)
    draw_track(track, ins)
    for i, p in enumerate(paths):
        ls, _, col = LINE_STYLES[i % len(LINE_STYLES)]
        ins.plot(p["X"], p["Y"], ls=ls, color=col, lw=1.5)
    ins.set_xlim(cx - half, cx + half)
    ins.set_ylim(cy - half, cy + half)
    ins.set_aspect("equal", adjustable="box")
    ins.tick_params(labelsize=6)
    ins.text(
        0.03,
        0.97,
        f"s = {s_sep:.1f} m\nlargest spread {100 * sep:.0f} cm",
        transform=ins.transAxes,
        fontsize=7,
        va="top",
        bbox=dict(fc="white", ec="none", alpha=0.8, pad=1.0),
    )
    art["inset"] = ins
    art["indicator"] = ax.indicate_inset_zoom(ins, edgecolor="0.3")
    art["s_sep"], art["separation"] = s_sep, sep
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art
