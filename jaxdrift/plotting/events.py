"""Lap outcomes of a study (paper Figs. 7(a), 8(b, c)): the event raster and the
final-lap criterion plane.

Functions take plain numpy data, optionally the axes to draw into, and return
``(fig, ax, artists)`` with ``artists`` a dict.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from jaxdrift.plotting.style import (
    EVENT_LABEL,
    EVENT_STYLE,
    FRACTION_MAP,
    LINE_STYLES,
    THRESH,
    axes_or_new,
    thin_ticks,
)


def plot_event_raster(events, laps, row_labels, ax=None, ylabel="", title=None):
    """Lap outcomes: lap (x) by row (y, e.g. friction or method).

    Args:
        events: str array ``(n_rows, n_laps)`` of ``"G"``, ``"D"``, ``"X"`` or ``""``
            (lap not driven, drawn as a small grey dot).
        laps: lap numbers ``(n_laps,)``.
        row_labels: one tick label per row.
    """
    events = np.asarray(events, dtype=str)
    laps = np.asarray(laps)
    n_rows = events.shape[0]
    fig, ax = axes_or_new(ax, (6.0, 0.8 + 0.32 * max(n_rows, 3)))
    rows = np.arange(n_rows)
    art = {}
    for code, (marker, fc, ec, size) in EVENT_STYLE.items():
        r, k = np.nonzero(events == code)
        kw = dict(marker=marker, s=size, zorder=3, label=EVENT_LABEL[code])
        if marker == "x":
            art[code] = ax.scatter(laps[k], rows[r], c=fc, linewidths=1.6, **kw)
        else:
            art[code] = ax.scatter(laps[k], rows[r], facecolors=fc, edgecolors=ec,
                                   linewidths=1.3, **kw)  # fmt: skip
    r, k = np.nonzero(events == "")
    if r.size:
        art["missing"] = ax.scatter(laps[k], rows[r], marker=".", c="0.6", s=8,
                                    label="not driven")  # fmt: skip
    ax.set_xticks(laps)
    ax.set_xlim(laps.min() - 0.6, laps.max() + 0.6)
    ax.set_ylim(n_rows - 0.5, -0.5)
    thin_ticks(ax, rows, [str(x) for x in row_labels])
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    ax.grid(axis="x", alpha=0.25)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), borderaxespad=0.0,
              ncol=4, frameon=False, handletextpad=0.3, columnspacing=1.0)  # fmt: skip
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_criterion_plane(beta_ratio, rho_ratio, labels, ax=None, events=None, values=None,
                         value_label=None, title=None, max_text=8):  # fmt: skip
    """Final-lap peaks normalised by their thresholds; the joint region (both >= 1) hatched.

    Args:
        beta_ratio: ``max|beta| / beta_th`` per point ``(n,)``.
        rho_ratio: ``max rho_r / rho_th`` per point ``(n,)``.
        labels: text beside each point (only when ``n <= max_text``).
        events: final-lap event per point (marker shape as in the raster); None = circles.
        values: a number per point (e.g. mu) for the colour; a colour bar is added when
            there are more than ``max_text`` points.
    """
    b = np.asarray(beta_ratio, dtype=float)
    rh = np.asarray(rho_ratio, dtype=float)
    n = b.size
    fig, ax = axes_or_new(ax, (4.6, 4.0))
    finite = np.isfinite(b) & np.isfinite(rh)
    xmax = max(1.35, 1.12 * float(np.max(b[finite], initial=0.0)))
    ymax = max(1.25, 1.08 * float(np.max(rh[finite], initial=0.0)))
    xmin = min(0.0, float(np.min(b[finite], initial=0.0)))
    art = {}
    art["region"] = ax.add_patch(Rectangle((1.0, 1.0), xmax - 1.0, ymax - 1.0, facecolor="none",
                                           edgecolor="0.55", hatch="///", lw=0.0, zorder=0,
                                           label="joint criterion (both $\\geq$ 1)"))  # fmt: skip
    art["thresholds"] = [ax.axvline(1.0, color=THRESH, ls=":", lw=1.0),
                         ax.axhline(1.0, color=THRESH, ls=":", lw=1.0)]  # fmt: skip
    events = np.asarray(["G"] * n if events is None else events, dtype=str)
    many = n > max_text
    cmap = norm = None
    if values is not None and many:
        cmap, norm = plt.get_cmap(FRACTION_MAP), plt.Normalize(np.nanmin(values), np.nanmax(values))
        colours = cmap(norm(np.asarray(values, dtype=float)))
    else:
        cols = [s[2] for s in LINE_STYLES]
        colours = [cols[i % len(cols)] for i in range(n)]
    art["points"] = []
    for i in np.flatnonzero(finite):
        marker = EVENT_STYLE.get(events[i], EVENT_STYLE["G"])[0]
        filled = events[i] == "D" or many
        art["points"].append(ax.scatter(
            b[i], rh[i], marker=marker, s=52, zorder=4, linewidths=1.4,
            facecolors=[colours[i]] if (filled or marker == "x") else "white",
            edgecolors=[colours[i]]))  # fmt: skip
    art["labels"] = []
    if not many:
        for i in np.flatnonzero(finite):
            right = b[i] > 0.7 * xmax  # label on the side with room
            art["labels"].append(ax.annotate(str(labels[i]), (b[i], rh[i]),
                                             xytext=(-7 if right else 7, 5),
                                             ha="right" if right else "left",
                                             textcoords="offset points", fontsize=8))  # fmt: skip
    elif norm is not None:
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        art["colorbar"] = fig.colorbar(sm, ax=ax, pad=0.02, label=value_label or "")
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(0.0, ymax)
    ax.set_xlabel(r"final-lap max $|\beta|$ / $\beta_{\rm th}$ (-)")
    ax.set_ylabel(r"final-lap max $\rho_r$ / $\rho_{\rm th}$ (-)")
    handles = [art["region"]] + [
        Line2D([], [], ls="", marker=EVENT_STYLE[c][0], mfc="white" if c == "G" else "0.3",
               mec="0.3", label=EVENT_LABEL[c].split(" (")[0]) for c in ("G", "D", "X")
        if c in set(events)
    ]  # fmt: skip
    ax.legend(handles=handles, fontsize=7, loc="lower right")
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art
