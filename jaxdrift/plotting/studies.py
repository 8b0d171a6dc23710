"""Study figures (paper Figs. 7 and 8, detector-sensitivity and friction-grid maps).

Every function takes plain numpy data (the report module reduces the datasets), optionally
the axes to draw into, and returns ``(fig, ax, artists)`` with ``artists`` a dict. Nothing
relies on hue alone: lap events differ in marker shape and fill, methods in line style and
marker, and maps use sequential greyscale-safe colormaps (cividis, viridis) with a colour
bar; "no drift lap" cells are hatched white, which no colormap value resembles.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from jaxdrift.plotting.laps import DRIFT, DRIFT_MARK, GRIP, THRESH, _emptiest_corner, draw_track

MAP = "cividis"
FRACTION_MAP = "viridis"
NONE_HATCH = "////"
# (marker, facecolor, edgecolor, size): grip open circle, drift filled square, rejected cross.
EVENT_STYLE = {
    "G": ("o", "white", GRIP, 42),
    "D": ("s", DRIFT_MARK, DRIFT_MARK, 42),
    "X": ("x", "0.1", "0.1", 46),
}
EVENT_LABEL = {"G": "recoverable grip (G)", "D": "recoverable drift (D)", "X": "rejected (X)"}
# Method lines: style, marker, colour (dark / mid / light grey-equivalents).
LINE_STYLES = [("-", "o", "0.05"), ("--", "s", GRIP), (":", "^", "#d9822b"),
               ("-.", "D", "#7a9c3a"), ((0, (5, 1, 1, 1)), "v", "0.5")]  # fmt: skip


def close(fig) -> None:
    """Release a figure (the report module never imports matplotlib itself)."""
    plt.close(fig)


def _axes(ax, figsize):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax.figure, ax


def _edges(c) -> np.ndarray:
    """Cell edges around (possibly non-uniform) centres."""
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]])


def _thin_ticks(ax, positions, labels, axis="y", max_ticks=16):
    step = max(1, int(np.ceil(len(positions) / max_ticks)))
    setter = ax.set_yticks if axis == "y" else ax.set_xticks
    setter(positions[::step], labels[::step])


# -------------------------------------------------------------------- lap events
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
    fig, ax = _axes(ax, (6.0, 0.8 + 0.32 * max(n_rows, 3)))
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
    _thin_ticks(ax, rows, [str(x) for x in row_labels])
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    ax.grid(axis="x", alpha=0.25)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), borderaxespad=0.0,
              ncol=4, frameon=False, handletextpad=0.3, columnspacing=1.0)  # fmt: skip
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


# -------------------------------------------------------------- criterion plane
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
    fig, ax = _axes(ax, (4.6, 4.0))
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


# ------------------------------------------------------------ lap-time figures
def plot_time_and_speed(x, lap_time, v_peak, ax=None, xlabel=r"friction coefficient $\mu$ (-)",
                        title=None):  # fmt: skip
    """Final recoverable lap time (solid circles, left axis) and its peak speed (dashed
    triangles, right axis) against a swept value."""
    x = np.asarray(x, dtype=float)
    fig, ax = _axes(ax, (4.6, 4.0))
    art = {}
    art["time"] = ax.plot(x, lap_time, "-o", color="0.05", ms=6, label="final lap time")
    twin = ax.twinx()
    art["speed"] = twin.plot(x, v_peak, "--^", color=GRIP, mfc="white", ms=6,
                             label="peak speed")  # fmt: skip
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


def plot_lap_convergence(laps, times, labels, ax=None, first_drift=None, events=None,
                         title=None, zoom_laps=4):  # fmt: skip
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
    fig, ax = _axes(ax, (5.0, 4.0))
    art = {"lines": [], "end_labels": []}
    tail = np.arange(laps.size) >= laps.size - zoom_laps
    zoomed = bool(zoom_laps) and laps.size > zoom_laps + 1 and np.any(np.isfinite(times[:, tail]))
    ins = ax.inset_axes([0.38, 0.37, 0.59, 0.35]) if zoomed else None
    for i, lab in enumerate(labels):
        ls, mk, col = LINE_STYLES[i % len(LINE_STYLES)]
        for a, sel in ((ax, slice(None)),) + (((ins, tail),) if zoomed else ()):
            lines = a.plot(laps[sel], times[i, sel], ls=ls, marker=mk, color=col, ms=4, lw=1.4,
                           mfc="white", label=lab)  # fmt: skip
            if a is ax:
                art["lines"] += lines
            if events is not None:
                bad = (np.asarray(events[i]) == "X") & np.isin(laps, laps[sel])
                if bad.any():
                    a.scatter(laps[bad], times[i][bad], marker="x", c="0.1", s=40, zorder=5)
        ok = np.flatnonzero(np.isfinite(times[i]))
        if ok.size:  # end labels where the lines end: in the enlargement when there is one
            k = ok[-1]
            art["end_labels"].append((ins if zoomed else ax).annotate(
                f"{times[i, k]:.2f} s", (laps[k], times[i, k]), xytext=(6, 0),
                textcoords="offset points", fontsize=7, color=col, va="center"))  # fmt: skip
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


# ---------------------------------------------------------- final trajectories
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


def _empty_square(ax, lines, n=28, margin=1):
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
    fig, ax = _axes(ax, (6.4, 4.4))
    art = {"track": draw_track(track, ax), "paths": []}
    for i, (p, lab) in enumerate(zip(paths, labels, strict=True)):
        ls, _, col = LINE_STYLES[i % len(LINE_STYLES)]
        art["paths"] += ax.plot(p["X"], p["Y"], ls=ls, color=col, lw=1.3, label=lab)
    s_sep, sep = max_separation(paths)
    cx, cy = (float(np.asarray(c)) for c in track.centerline(s_sep))
    half = zoom if zoom is not None else max(0.9, 2.5 * sep)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3,
              frameon=False)  # fmt: skip
    xy = np.concatenate([ln.get_xydata() for ln in art["track"]])
    pad = 1.0
    ax.set_xlim(np.nanmin(xy[:, 0]) - pad, np.nanmax(xy[:, 0]) + pad)
    ax.set_ylim(np.nanmin(xy[:, 1]) - pad, np.nanmax(xy[:, 1]) + pad)
    ax.set_aspect("equal", adjustable="box")
    rect, size = _empty_square(ax, art["track"] + art["paths"])
    if size < 6:  # no room inside the drawing: the emptiest corner, overlapping a little
        rect = _emptiest_corner(ax, art["paths"], w=0.34, h=0.34)
    ins = ax.inset_axes(rect)
    draw_track(track, ins)
    for i, p in enumerate(paths):
        ls, _, col = LINE_STYLES[i % len(LINE_STYLES)]
        ins.plot(p["X"], p["Y"], ls=ls, color=col, lw=1.5)
    ins.set_xlim(cx - half, cx + half)
    ins.set_ylim(cy - half, cy + half)
    ins.set_aspect("equal", adjustable="box")
    ins.tick_params(labelsize=6)
    ins.text(0.03, 0.97, f"s = {s_sep:.1f} m\nlargest spread {100 * sep:.0f} cm",
             transform=ins.transAxes, fontsize=7, va="top",
             bbox=dict(fc="white", ec="none", alpha=0.8, pad=1.0))  # fmt: skip
    art["inset"] = ins
    art["indicator"] = ax.indicate_inset_zoom(ins, edgecolor="0.3")
    art["s_sep"], art["separation"] = s_sep, sep
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


# ------------------------------------------------------------------ threshold maps
def _lap_cmap(lo: int, hi: int):
    n = hi - lo + 1
    colours = plt.get_cmap(MAP)(np.linspace(0.0, 1.0, n) if n > 1 else [0.5])
    return ListedColormap(colours), BoundaryNorm(np.arange(lo, hi + 2) - 0.5, n)


def _luminance(rgba) -> float:
    r, g, b = rgba[:3]
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def plot_first_drift_map(x, y, first, lap_range, ax=None, xlabel="", ylabel="", nominal=None,
                         title=None, annotate=None, colorbar=True):  # fmt: skip
    """First drift lap over a 2-D threshold grid; discrete lap colours, "none" hatched.

    Args:
        x, y: grid centres ``(nx,)``, ``(ny,)`` (may be non-uniform).
        first: int ``(nx, ny)``, ``-1`` where no lap drifts.
        lap_range: ``(lo, hi)`` laps the colour bar spans.
        nominal: ``(x0, y0)`` marked with a ring, or None.
        annotate: write the lap in each cell; default when the grid has <= 300 cells.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    first = np.asarray(first)
    fig, ax = _axes(ax, (5.0, 4.0))
    lo, hi = int(lap_range[0]), int(lap_range[1])
    cmap, norm = _lap_cmap(lo, hi)
    Z = np.ma.masked_less(first.T.astype(float), 0)
    ax.add_patch(Rectangle((0, 0), 1, 1, transform=ax.transAxes, facecolor="white",
                           edgecolor="0.35", hatch=NONE_HATCH, lw=0, zorder=0))  # fmt: skip
    mesh = ax.pcolormesh(_edges(x), _edges(y), Z, cmap=cmap, norm=norm, shading="flat",
                         edgecolors="face", zorder=1, rasterized=True)  # fmt: skip
    art = {"mesh": mesh, "text": []}
    if annotate is None:
        annotate = first.size <= 200
    if annotate:
        fs = 7 if first.size <= 120 else 6
        for i, xv in enumerate(x):
            for j, yv in enumerate(y):
                v = int(first[i, j])
                if v < 0:
                    continue
                col = "black" if _luminance(cmap(norm(v))) > 0.5 else "white"
                art["text"].append(ax.text(xv, yv, str(v), ha="center", va="center",
                                           fontsize=fs, color=col, zorder=2))  # fmt: skip
    if nominal is not None:
        art["nominal"] = ax.plot(*nominal, "o", ms=13, mfc="none", mec=DRIFT, mew=2.0, zorder=3,
                                 label="nominal")  # fmt: skip
    ax.set_xlim(_edges(x)[[0, -1]])
    ax.set_ylim(_edges(y)[[0, -1]])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if colorbar:
        cb = fig.colorbar(mesh, ax=ax, pad=0.02, ticks=np.arange(lo, hi + 1))
        cb.set_label("first drift lap")
        art["colorbar"] = cb
    handles = [Patch(facecolor="white", edgecolor="0.35", hatch=NONE_HATCH, label="no drift lap")]
    if nominal is not None:
        handles.append(Line2D([], [], ls="", marker="o", ms=9, mfc="none", mec=DRIFT, mew=2.0,
                              label="nominal thresholds"))  # fmt: skip
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16),
              ncol=2, frameon=False, borderaxespad=0.0)  # fmt: skip
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_value_map(x, y, Z, ax=None, xlabel="", ylabel="", clabel="", cmap=FRACTION_MAP,
                   vmin=None, vmax=None, nominal=None, title=None, fmt=None):  # fmt: skip
    """A continuous quantity ``Z (nx, ny)`` over a 2-D grid, with a colour bar.

    ``fmt`` (e.g. ``"{:.0%}"``) writes each value in its cell when the grid is small.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    Z = np.asarray(Z, dtype=float)
    fig, ax = _axes(ax, (5.0, 4.0))
    mesh = ax.pcolormesh(_edges(x), _edges(y), np.ma.masked_invalid(Z.T), cmap=cmap, vmin=vmin,
                         vmax=vmax, shading="flat", edgecolors="face", rasterized=True)  # fmt: skip
    art = {"mesh": mesh, "text": []}
    if fmt is not None and Z.size <= 200:
        cm = mesh.cmap
        for i, xv in enumerate(x):
            for j, yv in enumerate(y):
                if not np.isfinite(Z[i, j]):
                    continue
                col = "black" if _luminance(cm(mesh.norm(Z[i, j]))) > 0.5 else "white"
                art["text"].append(ax.text(xv, yv, fmt.format(Z[i, j]), ha="center",
                                           va="center", fontsize=6, color=col))  # fmt: skip
    if nominal is not None:
        art["nominal"] = ax.plot(*nominal, "o", ms=13, mfc="none", mec=DRIFT, mew=2.0,
                                 label="nominal thresholds")  # fmt: skip
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), frameon=False,
                  borderaxespad=0.0)  # fmt: skip
    art["colorbar"] = fig.colorbar(mesh, ax=ax, pad=0.02, label=clabel)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_first_drift_line(x, first, n_laps, ax=None, xlabel="", title=None, label=None):
    """First drift lap against one swept value; runs without drift sit on a "none" row."""
    x = np.asarray(x, dtype=float)
    first = np.asarray(first)
    fig, ax = _axes(ax, (5.0, 3.0))
    none_y = n_laps + 1
    yes = first > 0
    art = {}
    art["drift"] = ax.plot(x[yes], first[yes], "s", color=DRIFT_MARK, ms=5,
                           label=label or "first drift lap")  # fmt: skip
    art["none"] = ax.plot(x[~yes], np.full((~yes).sum(), none_y), "o", mfc="white", mec=GRIP,
                          ms=5, label="no drift lap")  # fmt: skip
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


def plot_metric_line(x, y, ax=None, xlabel="", ylabel="", threshold=None, title=None,
                     events=None, threshold_label="threshold"):  # fmt: skip
    """One final-lap metric against a swept value; optional dotted threshold line; marker
    shape per final-lap event when ``events`` is given."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    fig, ax = _axes(ax, (5.0, 3.0))
    art = {"line": ax.plot(x, y, "-", color="0.3", lw=1.0)}
    events = np.asarray(["G"] * x.size if events is None else events, dtype=str)
    for code, (marker, fc, ec, size) in EVENT_STYLE.items():
        sel = events == code
        if sel.any():
            art[code] = ax.scatter(x[sel], y[sel], marker=marker, s=size * 0.6, zorder=3,
                                   facecolors=fc, edgecolors=ec if marker != "x" else None,
                                   label=EVENT_LABEL[code])  # fmt: skip
    if threshold is not None:
        art["threshold"] = ax.axhline(threshold, color=THRESH, ls=":", lw=1.2,
                                      label=threshold_label)  # fmt: skip
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.25)
    ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, art


def plot_lap_map(laps, values, Z, ax=None, ylabel="", clabel="", cmap=MAP, title=None):
    """A per-lap quantity ``Z (n_values, n_laps)`` over lap (x) and a swept value (y)."""
    laps, values = np.asarray(laps, dtype=float), np.asarray(values)
    Z = np.asarray(Z, dtype=float)
    fig, ax = _axes(ax, (6.0, 4.0))
    numeric = np.issubdtype(values.dtype, np.number)
    yc = values.astype(float) if numeric else np.arange(values.size, dtype=float)
    mesh = ax.pcolormesh(_edges(laps), _edges(yc), np.ma.masked_invalid(Z), cmap=cmap,
                         shading="flat", rasterized=True)  # fmt: skip
    if not numeric:
        _thin_ticks(ax, yc, [str(v) for v in values])
    ax.set_xticks(laps)
    ax.set_xlabel("lap")
    ax.set_ylabel(ylabel)
    cb = fig.colorbar(mesh, ax=ax, pad=0.02, label=clabel)
    if title:
        ax.set_title(title, loc="left", fontsize=9)
    return fig, ax, {"mesh": mesh, "colorbar": cb}


def overlay_points(ax, x, y, label, marker="o", filled=True, loc="lower right"):
    """Scatter reference points (e.g. achieved hairpin speeds) on an existing map."""
    pts = ax.scatter(x, y, marker=marker, s=46, zorder=5, linewidths=1.4, edgecolors="black",
                     facecolors=DRIFT if filled else "white", label=label)  # fmt: skip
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


def figure(nrows=1, ncols=1, figsize=(12.0, 4.0), **kw):
    """A constrained-layout figure and its axes array (for multi-panel study figures)."""
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, layout="constrained", squeeze=False,
                             **kw)  # fmt: skip
    return fig, axes
