"""Line plots over laps or a swept value (paper Figs. 7(c), 8(a), friction-grid lines):
final lap time and speed, lap-time convergence, first drift lap and final-lap metrics.

Functions take plain numpy data, optionally the axes to draw into, and return
``(fig, ax, artists)`` with ``artists`` a dict.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.lines import Line2D

from jaxdrift.plotting.style import (
    DRIFT_MARK,
    EVENT_LABEL,
    EVENT_STYLE,
    GRIP,
    LINE_STYLES,
    MAP,
    THRESH,
    axes_or_new,
    legend_below,
    value_labels,
)


def plot_time_and_speed(
    x, lap_time, v_peak, ax=None, xlabel=r"friction coefficient $\mu$ (-)", title=None
):
    """Final recoverable lap time (solid circles, left axis) and its peak speed (dashed
    triangles, right axis) against a swept value."""
    x = np.asarray(x, dtype=float)
    fig, ax = axes_or_new(ax, (4.6, 4.0))
    art = {}
    art["time"] = ax.plot(x, lap_time, "-o", color="0.05", ms=6, label="final lap time")
    twin = ax.twinx()
    art["speed"] = twin.plot(x, v_peak, "--^", color=GRIP, mfc="white", ms=6, label="peak speed")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("final recoverable lap time (s)")
    twin.set_ylabel("peak speed on that lap (m/s)", color=GRIP)
    twin.tick_params(axis="y", colors=GRIP)
    for a, y in ((ax, lap_time), (twin, v_peak)):
        y = np.asarray(y, dtype=float)
        if np.any(np.isfinite(y)):
            lo, hi = np.nanmin(y), np.nanmax(y)
            pad = max(0.15 * (hi - lo), 0.02 * max(abs(hi), 1e-9), 1e-3)
            a.set_ylim(lo - pad, hi + pad)
    if x.size <= 12:
        ax.set_xticks(x)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = twin.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="best")
    ax.grid(alpha=0.25)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    art["twin"] = twin
    return fig, ax, art


def plot_lap_convergence(
    laps, times, labels, ax=None, first_drift=None, events=None, title=None, zoom_laps=4
):
    """Lap time per lap for several methods; a dash-dotted line at ``first_drift``.

    Args:
        laps: ``(n_laps,)``; times ``(n_methods, n_laps)`` s; labels ``(n_methods,)``.
        first_drift: lap number of the first drift lap of the reference method, or None.
        events: optional ``(n_methods, n_laps)`` event codes; rejected laps get a cross.
        zoom_laps: enlarge the last this many laps in an inset (0 = none), where the
            methods separate.
    """
    laps = np.asarray(laps)
    times = np.asarray(times, dtype=float)
    fig, ax = axes_or_new(ax, (5.0, 4.0))
    art = {"lines": [], "end_labels": []}
    tail = np.arange(laps.size) >= laps.size - zoom_laps
    zoomed = bool(zoom_laps) and laps.size > zoom_laps + 1 and np.any(np.isfinite(times[:, tail]))
    ins = ax.inset_axes([0.38, 0.37, 0.59, 0.35]) if zoomed else None
    for i, lab in enumerate(labels):
        ls, mk, col = LINE_STYLES[i % len(LINE_STYLES)]
        for a, sel in ((ax, slice(None)),) + (((ins, tail),) if zoomed else ()):
            lines = a.plot(
                laps[sel],
                times[i, sel],
                ls=ls,
                marker=mk,
                color=col,
                ms=4,
                lw=1.4,
                mfc="white",
                label=lab,
            )
            if a is ax:
                art["lines"] += lines
            if events is not None:
                bad = (np.asarray(events[i]) == "X") & np.isin(laps, laps[sel])
                if bad.any():
                    a.scatter(laps[bad], times[i][bad], marker="x", c="0.1", s=40, zorder=5)
        ok = np.flatnonzero(np.isfinite(times[i]))
        if ok.size:  # end labels where the lines end: in the enlargement when there is one
            k = ok[-1]
            art["end_labels"].append(
                (ins if zoomed else ax).annotate(
                    f"{times[i, k]:.2f} s",
                    (laps[k], times[i, k]),
                    xytext=(6, 0),
                    textcoords="offset points",
                    fontsize=7,
                    color=col,
                    va="center",
                )
            )
    _spread_labels(ins if zoomed else ax, art["end_labels"])
    if first_drift is not None and first_drift > 0:
        label = f"first BE-LMPC drift lap ({first_drift})"
        art["drift_line"] = ax.axvline(first_drift, color=DRIFT_MARK, ls="-.", lw=1.2, label=label)
    ax.set_xticks(laps)
    ax.set_xlim(laps.min() - 0.4, laps.max() + (1.0 if zoomed else 1.6))
    ax.set_xlabel("lap")
    ax.set_ylabel("lap time (s)")
    ax.grid(alpha=0.25)
    ax.legend(fontsize=7, loc="upper right")
    if zoomed:
        lo, hi = np.nanmin(times[:, tail]), np.nanmax(times[:, tail])
        pad = max(0.08 * (hi - lo), 0.05)
        ins.set_xlim(laps[tail][0] - 0.3, laps[tail][-1] + 0.9)
        ins.set_ylim(lo - pad, hi + pad)
        ins.set_xticks(laps[tail])
        ins.tick_params(labelsize=7)
        ins.grid(alpha=0.25)
        if first_drift is not None and laps[tail][0] <= first_drift <= laps[tail][-1]:
            ins.axvline(first_drift, color=DRIFT_MARK, ls="-.", lw=1.2)
        ins.set_title(f"last {zoom_laps} laps (s)", fontsize=7, pad=2)
        art["inset"] = ins
        art["indicator"] = ax.indicate_inset_zoom(ins, edgecolor="0.4")
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def _spread_labels(ax, texts, min_gap_pt=9.0):
    """Push end-of-line labels apart vertically so they never overlap."""
    if len(texts) < 2:
        return
    fig = ax.figure
    fig.canvas.draw_idle()
    to_pt = 72.0 / fig.dpi
    ys = np.array([ax.transData.transform(t.xy)[1] * to_pt for t in texts])
    order = np.argsort(ys)
    placed = ys.copy()
    for a, b in zip(order[:-1], order[1:], strict=True):
        if placed[b] - placed[a] < min_gap_pt:
            placed[b] = placed[a] + min_gap_pt
    for i, t in enumerate(texts):
        t.set_position((6, placed[i] - ys[i]))


def plot_first_drift_line(x, first, n_laps, ax=None, xlabel="", title=None, label=None):
    """First drift lap against one swept value; runs without drift sit on a "none" row."""
    x = np.asarray(x, dtype=float)
    first = np.asarray(first)
    fig, ax = axes_or_new(ax, (5.0, 3.0))
    none_y = n_laps + 1
    yes = first > 0
    art = {}
    art["drift"] = ax.plot(
        x[yes], first[yes], "s", color=DRIFT_MARK, ms=5, label=label or "first drift lap"
    )
    art["none"] = ax.plot(
        x[~yes],
        np.full((~yes).sum(), none_y),
        "o",
        mfc="white",
        mec=GRIP,
        ms=5,
        label="no drift lap",
    )
    ticks = list(range(1, n_laps + 1)) + [none_y]
    ax.set_yticks(ticks, [str(t) for t in ticks[:-1]] + ["none"])
    ax.set_ylim(0.5, none_y + 0.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("first drift lap")
    ax.grid(alpha=0.25)
    ax.legend(fontsize=7, loc="lower left")
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_metric_line(
    x,
    y,
    ax=None,
    xlabel="",
    ylabel="",
    threshold=None,
    title=None,
    events=None,
    threshold_label="threshold",
):
    """One final-lap metric against a swept value; optional dotted threshold line; marker
    shape per final-lap event when ``events`` is given."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    fig, ax = axes_or_new(ax, (5.0, 3.0))
    art = {"line": ax.plot(x, y, "-", color="0.3", lw=1.0)}
    events = np.asarray(["G"] * x.size if events is None else events, dtype=str)
    for code, (marker, fc, ec, size) in EVENT_STYLE.items():
        sel = events == code
        if sel.any():
            art[code] = ax.scatter(
                x[sel],
                y[sel],
                marker=marker,
                s=size * 0.6,
                zorder=3,
                facecolors=fc,
                edgecolors=ec if marker != "x" else None,
                label=EVENT_LABEL[code],
            )
    if threshold is not None:
        art["threshold"] = ax.axhline(
            threshold, color=THRESH, ls=":", lw=1.2, label=threshold_label
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.25)
    ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_laps_per_case(
    laps,
    Y,
    labels,
    ax=None,
    ylabel="lap time (s)",
    events=None,
    values=None,
    value_label="",
    title=None,
    max_legend=8,
    legend=True,
):
    """One line per case of a per-lap quantity (lap time, time / bound) against lap: what a
    sweep is first looked at for (does it learn, where does it settle, which case is faster).

    Args:
        laps: ``(n_laps,)``; ``Y``: ``(n_cases, n_laps)``, NaN where a lap was not driven.
        labels: one name per case (the legend, up to ``max_legend`` cases).
        events: optional ``(n_cases, n_laps)`` letters: drift laps get a filled square,
            rejected ones a cross, on their line.
        values: optional numeric ``(n_cases,)`` (the swept value): past ``max_legend``
            cases the lines are coloured by it, with a colour bar instead of a legend.
        legend: False leaves the legend to the caller (``artists["handles"]``: one legend
            for panels that share their lines).
    """
    laps = np.asarray(laps)
    Y = np.asarray(Y, dtype=float)
    fig, ax = axes_or_new(ax, (5.0, 3.6))
    n = Y.shape[0]
    named = n <= max_legend
    art = {"lines": [], "drift": [], "rejected": []}
    if not named:
        c = np.arange(n, dtype=float) if values is None else np.asarray(values, dtype=float)
        norm = Normalize(np.nanmin(c), np.nanmax(c) if np.nanmax(c) > np.nanmin(c) else 1.0)
        cmap = plt.get_cmap(MAP)
    for i in range(n):
        if named:
            ls, mk, col = LINE_STYLES[i % len(LINE_STYLES)]
            kw = dict(ls=ls, marker=mk, ms=4, mfc="white", lw=1.3)
        else:
            col = cmap(norm(c[i]))
            kw = dict(ls="-", marker="", lw=1.0)
        art["lines"] += ax.plot(laps, Y[i], color=col, label=str(labels[i]), **kw)
        if events is not None:
            # A drift lap fills the line's own marker: red squares on every lap of a study
            # that drifts throughout hid which line was which.
            ev = np.asarray(events[i]).astype(str)
            drift, bad = (ev == "D") & np.isfinite(Y[i]), (ev == "X") & np.isfinite(Y[i])
            if drift.any():
                art["drift"].append(
                    ax.scatter(
                        laps[drift],
                        Y[i][drift],
                        s=18 if named else 8,
                        marker=kw.get("marker") or "s",
                        zorder=4,
                        color=col,
                        edgecolors=DRIFT_MARK,
                        linewidths=0.6,
                    )
                )
            if bad.any():
                art["rejected"].append(
                    ax.scatter(laps[bad], Y[i][bad], marker="x", s=30, c="0.1", zorder=5)
                )
    if laps.size <= 16:
        ax.set_xticks(laps)
    ax.set_xlim(laps.min() - 0.3, laps.max() + 0.3)  # the laps driven, no more
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.25)
    marks = []
    if art["drift"]:
        marks.append(
            Line2D(
                [], [], ls="", marker="s", color="0.45", mec=DRIFT_MARK, label="filled: drift lap"
            )
        )
    if art["rejected"]:
        marks.append(Line2D([], [], ls="", marker="x", color="0.1", label="rejected lap"))
    art["handles"] = (art["lines"] if named else []) + marks
    if not named:
        art["colorbar"] = fig.colorbar(
            ScalarMappable(norm, cmap), ax=ax, pad=0.02, label=value_label or "case"
        )
    if legend and art["handles"]:
        art["legend"] = legend_below(ax, handles=art["handles"], ncol=min(len(art["handles"]), 4))
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def case_labels(values) -> list[str]:
    """Legend entries of a swept axis' values, with the digits that tell them apart."""
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.number):
        return value_labels(v)
    return [str(x) for x in v]


def plot_probability_curve(
    x, p, lower, upper, ax=None, xlabel="", title=None, decision=0.5, label=None
):
    """A probability against one swept value with its interval as error bars; the points
    whose interval contains ``decision`` drawn open (there the replicates do not tell the
    answer). ``x`` may be words (drawn at 0, 1, ... with their names). Call again on the
    same ``ax`` with another ``label`` for one line per value of another axis."""
    x = np.asarray(x)
    numeric = np.issubdtype(x.dtype, np.number)
    xc = x.astype(float) if numeric else np.arange(x.size, dtype=float)
    p, lower, upper = (np.asarray(a, dtype=float) for a in (p, lower, upper))
    fig, ax = axes_or_new(ax, (5.0, 3.6))
    undecided = (lower <= decision) & (upper >= decision)
    err = np.stack([p - lower, upper - p])
    bars = ax.errorbar(
        xc, p, yerr=np.where(np.isfinite(err), err, 0.0), fmt="-", lw=1.2, capsize=3, label=label
    )
    colour = bars[0].get_color()
    art = {"bars": bars,
           "decided": ax.plot(xc[~undecided], p[~undecided], "o", color=colour, ms=6),
           "undecided": ax.plot(xc[undecided], p[undecided], "o", mfc="white", mec=colour,
                                ms=6)}  # fmt: skip
    ax.axhline(decision, color=THRESH, ls=":", lw=1.0)
    handles = [Line2D([], [], ls="", marker="o", color="0.3", label="95 % interval decides"),
               Line2D([], [], ls="", marker="o", mfc="white", mec="0.3",
                      label=f"95 % interval contains {decision:g}")]  # fmt: skip
    art["legend"] = legend_below(ax, handles=handles, ncol=2)
    ax.set_ylim(-0.04, 1.04)
    ax.set_ylabel("probability of drift (-)")
    ax.set_xlabel(xlabel)
    if not numeric:
        ax.set_xticks(xc, [str(v) for v in x])
    elif xc.size <= 12:
        ax.set_xticks(xc, value_labels(xc))
    ax.grid(alpha=0.25)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art
