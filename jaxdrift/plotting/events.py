"""Lap outcomes of a study (paper Figs. 7(a), 8(b, c)): the event raster and the
final-lap criterion plane.

The plane shows what the detector tests, not per-lap peaks: for each lap, the criteria's
values held over its best ``T_d`` window (:func:`jaxdrift.sim.detector.sustained_criterion`).
A lap's peaks can each pass their threshold at different moments and the lap still be
grip; on this plane a marker inside the hatched quadrant is a drift lap and one outside
is not.

Functions take plain numpy data, optionally the axes to draw into, and return
``(fig, ax, artists)`` with ``artists`` a dict.
"""

from __future__ import annotations

import math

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
    legend_below,
    thin_ticks,
)
from jaxdrift.sim.detector import DetectorParams, sustained_criterion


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
            art[code] = ax.scatter(
                laps[k], rows[r], facecolors=fc, edgecolors=ec, linewidths=1.3, **kw
            )
    r, k = np.nonzero(events == "")
    if r.size:
        art["missing"] = ax.scatter(laps[k], rows[r], marker=".", c="0.6", s=8, label="not driven")
    ax.set_xticks(laps if laps.size <= 20 else laps[(laps % 5) == 0])  # 40 laps: 5, 10, ...
    ax.set_xlim(laps.min() - 0.6, laps.max() + 0.6)
    ax.set_ylim(n_rows - 0.5, -0.5)
    thin_ticks(ax, rows, [str(x) for x in row_labels])
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    ax.grid(axis="x", alpha=0.25)
    # what "recoverable" means, where the symbols are read (the paper's Fig. 7 caption)
    art["legend"] = legend_below(
        ax, ncol=4, handletextpad=0.3, columnspacing=1.0, title=RECOVERABLE, title_fontsize=7
    )
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


RECOVERABLE = "recoverable: the complete lap is accepted into the safe set; rejected: it is not"


def criterion_values(beta, r, rho_r, valid, lap_index, thresholds, dt=0.05) -> dict:
    """Criterion-plane coordinates of one lap per instance.

    Args:
        beta, r, rho_r, valid: stored trajectories, shape ``(n, n_laps, T)`` (rad, rad/s,
            -, bool).
        lap_index: ``(n,)`` index into the lap axis of each instance's lap; < 0 = none.
        thresholds: ``beta_th_deg``, ``r_th``, ``rho_th``, ``t_d`` (deg, rad/s, -, s).
        dt: control sample period, s.

    Returns:
        ``state``, ``rho``, ``joint`` ``(n,)`` as in ``sustained_criterion`` (NaN where
        ``lap_index < 0``).
    """
    k = np.asarray(lap_index, dtype=int)
    rows, kk = np.arange(k.size), np.clip(k, 0, None)
    params = DetectorParams(
        beta_th_rad=math.radians(float(thresholds["beta_th_deg"])),
        r_th=float(thresholds["r_th"]),
        rho_th=float(thresholds["rho_th"]),
        t_d=float(thresholds["t_d"]),
    )
    pick = [np.asarray(a)[rows, kk] for a in (beta, r, rho_r)]
    ok = np.asarray(valid, dtype=bool)[rows, kk]
    out = sustained_criterion(*(np.nan_to_num(a.astype(float)) for a in pick), ok, params, dt)
    return {
        key: np.where(k >= 0, np.asarray(out[key], dtype=float), np.nan)
        for key in ("state", "rho", "joint")
    }


def final_lap_criterion(view, thresholds=None) -> dict:
    """:func:`criterion_values` of each instance's final recoverable lap of a
    :class:`~jaxdrift.analysis.study_view.StudyView`, flat over the swept grid, at
    ``thresholds`` (default the view's nominal ones)."""
    th = view.nominal if thresholds is None else thresholds
    return criterion_values(
        *(view.flat(a) for a in view.traj), view.flat(view.final_idx), th, view.dt
    )


def _groups(x, y, tol):
    """Indices of points closer than ``tol`` (axes units) to an earlier one, grouped."""
    groups: list[list[int]] = []
    for i in range(len(x)):
        for g in groups:
            if abs(x[g[0]] - x[i]) <= tol[0] and abs(y[g[0]] - y[i]) <= tol[1]:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def _place_labels(ax, texts, points):
    """Move each point label to the first of four spots around its point where it covers
    no earlier label and no other point and stays inside the axes."""
    if not texts:
        return
    # No renderer argument: the figure's own, whatever its canvas (inline, Agg).
    box = ax.get_window_extent()
    pts = ax.transData.transform(points)
    placed = []
    for t in texts:
        own = ax.transData.transform(t.xy)
        others = [p for p in pts if np.hypot(*(p - own)) > 1.0]
        dx = t.xyann[0]
        spots = ((dx, 7, "bottom"), (dx, -7, "top"), (-dx, 7, "bottom"), (-dx, -7, "top"))
        for x, y, va in spots + spots[:1]:  # none clear: back to the first
            t.set_position((x, y))
            t.set_va(va)
            t.set_ha("left" if x > 0 else "right")
            bb = t.get_window_extent()
            if (
                not any(bb.overlaps(q) for q in placed)
                and not any(bb.contains(*p) for p in others)
                and box.contains(bb.x0, bb.y0)
                and box.contains(bb.x1, bb.y1)
            ):
                break
        placed.append(t.get_window_extent())


def plot_criterion_plane(
    state_ratio,
    rho_ratio,
    labels,
    ax=None,
    events=None,
    values=None,
    value_label=None,
    title=None,
    max_text=8,
    t_d=None,
    joint=None,
):
    """The joint drift criterion as the detector tests it, one marker per lap.

    x is ``min(|beta|/beta_th, |r|/r_th)`` and y is ``rho_r/rho_th``, each the minimum
    over the lap's best window of ``T_d`` (see :func:`criterion_values`), so a marker in
    the hatched quadrant (both >= 1) is a drift lap and one outside it is not.

    Args:
        state_ratio: x per point ``(n,)``; rho_ratio: y per point ``(n,)``.
        labels: one name per point. With at most ``max_text`` points each gets a legend
            entry in its own colour and marker, and points that coincide are named
            together beside the marker.
        events: final-lap event per point (marker shape as in the raster); None = circles.
        values: a number per point (e.g. mu) for the colour; a colour bar is added when
            there are more than ``max_text`` points.
        t_d: persistence time, s, named on the axes when given.
        joint: ``(n,)`` joint margins, quoted in the legend entries (a point just below a
            threshold line reads as such).
    """
    b = np.asarray(state_ratio, dtype=float)
    rh = np.asarray(rho_ratio, dtype=float)
    n = b.size
    fig, ax = axes_or_new(ax, (4.6, 4.0))
    finite = np.isfinite(b) & np.isfinite(rh)
    xmax = max(1.35, 1.12 * float(np.max(b[finite], initial=0.0)))
    ymax = max(1.25, 1.08 * float(np.max(rh[finite], initial=0.0)))
    art = {}
    art["region"] = ax.add_patch(
        Rectangle(
            (1.0, 1.0),
            xmax - 1.0,
            ymax - 1.0,
            facecolor="none",
            edgecolor="0.55",
            hatch="///",
            lw=0.0,
            zorder=0,
            label="drift: all three criteria held",
        )
    )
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
    art["points"], art["labels"], handles = [], [], [art["region"]]
    word = {"G": "grip", "D": "drift", "X": "rejected"}
    idx = np.flatnonzero(finite)
    groups = [idx[g] for g in _groups(b[idx], rh[idx], (0.02 * xmax, 0.02 * ymax))]
    # Coinciding points become concentric markers, the first innermost and on top, so
    # none hides another.
    rank = {int(j): k for g in groups for k, j in enumerate(g)}
    for i in idx:
        marker = EVENT_STYLE.get(events[i], EVENT_STYLE["G"])[0]
        filled = (events[i] == "D" or many) and rank[i] == 0
        face = [colours[i]] if (filled or marker == "x") else "none"
        art["points"].append(
            ax.scatter(
                b[i],
                rh[i],
                marker=marker,
                s=52 * (1 + 1.4 * rank[i]),
                zorder=4 - 0.01 * rank[i],
                linewidths=1.4,
                facecolors=face,
                edgecolors=[colours[i]],
            )
        )
        if not many:
            handles.append(
                Line2D(
                    [],
                    [],
                    ls="",
                    marker=marker,
                    ms=7,
                    mew=1.4,
                    mfc=face[0] if isinstance(face, list) else "white",
                    mec=colours[i],
                    label=f"{labels[i]}: {word.get(events[i], 'grip')}"
                    + ("" if joint is None else f" ({joint[i]:.3f})"),
                )
            )
    if not many:
        for pts in groups:
            i = pts[0]
            right = b[i] > 0.7 * xmax  # label on the side with room
            text = " = ".join(str(labels[j]) for j in pts)
            art["labels"].append(
                ax.annotate(
                    text,
                    (b[i], rh[i]),
                    xytext=(-9 if right else 9, 7),
                    ha="right" if right else "left",
                    textcoords="offset points",
                    fontsize=8,
                    zorder=5,
                )
            )
    else:
        handles += [
            Line2D(
                [],
                [],
                ls="",
                marker=EVENT_STYLE[c][0],
                mfc="white" if c == "G" else "0.3",
                mec="0.3",
                label=EVENT_LABEL[c].split(" (")[0],
            )
            for c in ("G", "D", "X")
            if c in set(events)
        ]
        if norm is not None:
            sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
            art["colorbar"] = fig.colorbar(sm, ax=ax, pad=0.02, label=value_label or "")
    ax.set_xlim(0.0, xmax)
    ax.set_ylim(0.0, ymax)
    held = "held over the best $T_{\\rm d}$" + (f" = {t_d:g} s" if t_d is not None else "")
    ax.set_xlabel(r"$\min(|\beta|/\beta_{\rm th},\ |r|/r_{\rm th})$, " + held + " (-)")
    ax.set_ylabel(r"$\rho_r/\rho_{\rm th}$, min over that window (-)")
    _place_labels(ax, art["labels"], np.column_stack([b[finite], rh[finite]]))
    note = "" if joint is None else "\n(joint margin; drift when $\\geq$ 1)"
    art["legend"] = ax.legend(
        handles=handles,
        fontsize=7,
        loc="best",
        title_fontsize=7,
        title=None if many else "shape: final-lap event" + note,
        framealpha=0.9,
    )
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def lap_criterion(ds, thresholds=None) -> dict:
    """Criterion-plane coordinates of every lap of a run Dataset (``lap``, ``step``).

    Args:
        ds: a run Dataset with ``beta``, ``r``, ``rho_r``, ``valid`` and ``Ts``.
        thresholds: ``beta_th_deg``, ``r_th``, ``rho_th``, ``t_d``; default the run's own
            (its ``beta_th_rad``, ``r_th``, ``rho_th``, ``t_d`` attrs).

    Returns:
        ``lap``, ``state``, ``rho``, ``joint`` ``(n_laps,)``.
    """
    if thresholds is None:
        a = ds.attrs
        thresholds = {"beta_th_deg": math.degrees(float(a["beta_th_rad"])),
                      "r_th": float(a["r_th"]), "rho_th": float(a["rho_th"]),
                      "t_d": float(a["t_d"])}  # fmt: skip
    ds = ds.transpose("lap", "step", ...)
    # Each lap as its own instance with one lap: criterion_values picks lap 0 of each.
    traj = [np.asarray(ds[k].values, dtype=float)[:, None] for k in ("beta", "r", "rho_r")]
    valid = np.asarray(ds["valid"].fillna(False).values, dtype=bool)[:, None]
    n_laps = ds.sizes["lap"]
    c = criterion_values(
        *traj, valid, np.zeros(n_laps, int), thresholds, float(ds.attrs.get("Ts", 0.05))
    )
    return {"lap": np.asarray(ds["lap"].values, dtype=int)} | c


def plot_lap_criterion(ds, ax=None, thresholds=None, title=None):
    """The criterion plane of every lap of a run, coloured by lap (sequential map).

    A marker in the hatched quadrant is a lap the detector labels drift at these
    thresholds (default the run's own); see :func:`plot_criterion_plane`.
    """
    c = lap_criterion(ds, thresholds)
    event = [str(e) for e in ds["event"].values] if "event" in ds else None
    t_d = float((thresholds or {}).get("t_d", ds.attrs.get("t_d", 0.3)))
    return plot_criterion_plane(
        c["state"],
        c["rho"],
        [f"lap {k}" for k in c["lap"]],
        ax=ax,
        events=event,
        values=c["lap"].astype(float),
        value_label="lap",
        title=title,
        max_text=0,
        t_d=t_d,
    )
