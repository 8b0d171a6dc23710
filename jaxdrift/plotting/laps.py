"""Lap-wise figures of one run (paper Fig. 3(b), 5 and 6) from a ``run_to_dataset`` dataset.

Over 400 lines as one figure family: the three figures share the lap helpers and the
laps they pick from the run (the first drift lap and its neighbours), and ruff's
formatting of their many labelled artists takes the room.

Each function takes the dataset (and the track where geometry is drawn), optionally the
axes to draw into, and returns ``(fig, axes, artists)`` with ``artists`` a dict of named
lists. Colours carry no information a greyscale print loses: grip and drift differ in
lightness as well as hue, and lap order uses a sequential map with a colour bar.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from jaxdrift.plotting.events import lap_criterion
from jaxdrift.plotting.explorer import plot_sideslip_path
from jaxdrift.plotting.style import DRIFT, DRIFT_MARK, GRIP, REJECT, SHADE, THRESH
from jaxdrift.plotting.track import critical_corner, emptiest_corner, track_outline
from jaxdrift.plotting.trajectories import empty_square

# The second lap of a pair: dark orange, apart from GRIP in hue and, dashed, in pattern.
SECOND = "#b35806"
PHASE_MAP = "plasma"


def _laps(ds) -> np.ndarray:
    return np.asarray(ds["lap"].values, dtype=int)


def _lap(ds, lap: int):
    """Valid samples of one lap as a dict of 1-D numpy arrays."""
    sel = ds.sel(lap=lap)
    valid = np.asarray(sel["valid"].values, dtype=bool)
    names = ("X", "Y", "v", "beta", "r", "delta", "a_cmd", "a_x", "s", "time", "sustained_drift")
    return {k: np.asarray(sel[k].values)[valid] for k in names}


def _event(ds, lap: int) -> str:
    return str(ds["event"].sel(lap=lap).values)


def default_lap_pair(ds, accepted_only=True) -> tuple[int, int]:
    """``(last grip lap before the first drift lap, first drift lap)``; without a drift lap,
    the last two accepted laps (``accepted_only``) or simply the last two laps."""
    laps = _laps(ds)
    first = int(ds["first_drift_lap"].values) if "first_drift_lap" in ds else -1
    events = [_event(ds, int(k)) for k in laps]
    if first > 0:
        grip = [int(k) for k, e in zip(laps, events, strict=True) if e == "G" and k < first]
        before = grip[-1] if grip else int(laps[max(int(np.searchsorted(laps, first)) - 1, 0)])
        return before, first
    pool = [int(k) for k, e in zip(laps, events, strict=True) if e != "X" or not accepted_only]
    pool = pool if len(pool) >= 2 else [int(k) for k in laps]
    return (pool[-2], pool[-1]) if len(pool) >= 2 else (pool[-1], pool[-1])


def _runs(mask):
    """``(start, stop)`` index pairs of the True runs of a 1-D bool array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _phase_laps(ds, n=7) -> list[int]:
    """Up to ``n`` consecutive laps around the first drift lap (it and the laps before
    it, where learning brought the car there, then the laps after); without a drift lap,
    the last ``n`` learning laps."""
    laps = _laps(ds)
    eta = np.asarray(ds["eta"].values, dtype=float) if "eta" in ds else np.zeros(laps.size)
    pool = laps[np.isfinite(eta)] if np.isfinite(eta).any() else laps
    first = int(ds["first_drift_lap"].values) if "first_drift_lap" in ds else -1
    if first not in pool:
        return [int(k) for k in pool[-n:]]
    i = int(np.flatnonzero(pool == first)[0])
    lo = max(0, min(i - (n - 1) // 2, pool.size - n))
    return [int(k) for k in pool[lo : lo + n]]


def _corner_box(track, laps, pad=0.6):
    """``(x_lo, x_hi, y_lo, y_hi)``, m: a square around the critical corner's samples."""
    s_lo, s_hi, _ = critical_corner(track)
    pts = [np.column_stack([d["X"], d["Y"]])[(d["s"] >= s_lo) & (d["s"] <= s_hi)] for d in laps]
    xy = np.concatenate(pts + [np.zeros((0, 2))])
    if not len(xy):
        xy = np.column_stack([np.asarray(c) for c in track.centerline(np.linspace(s_lo, s_hi, 9))])
    (x_lo, y_lo), (x_hi, y_hi) = xy.min(axis=0), xy.max(axis=0)
    half = 0.5 * max(x_hi - x_lo, y_hi - y_lo) + pad
    cx, cy = 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
    return cx - half, cx + half, cy - half, cy + half


def _run_bound(ds) -> float | None:
    """The run's minimum-time lap (s), when it holds one as a scalar (NaN: failed)."""
    if "lap_time_bound" not in ds or ds["lap_time_bound"].ndim != 0:
        return None
    return float(ds["lap_time_bound"].values)


def plot_lap_overview(ds, track, laps=None, axes=None):
    """Paper Fig. 5: (a) lap times by event with eta labels, (b) the last grip lap and the
    first drift lap on the track, coloured by sideslip on one scale, sustained drift in
    red, (c) per-lap peaks and the joint criterion the detector tests, against thresholds.

    Args:
        ds: dataset of ``run_to_dataset``.
        track: the run's track.
        laps: laps for panels (a) and (c); default those with a finite eta (the learning
            laps), or all laps when none has one.
        axes: four Axes (a, the two maps of b, c), or None for a new figure.

    Returns:
        ``(fig, (ax_a, ax_b1, ax_b2, ax_c), art)``; ``art["joint"]`` the joint-criterion
        line, ``art["rejected"]`` one span per rejected lap, ``art["bound"]`` the
        minimum-time lap's line in (a) (empty when the run holds no finite bound).
    """
    if axes is None:
        fig = plt.figure(figsize=(15.0, 5.0), layout="constrained")
        grid = fig.add_gridspec(2, 3, width_ratios=[0.85, 1.2, 1.0])
        axes = [fig.add_subplot(grid[:, 0]), fig.add_subplot(grid[0, 1]),
                fig.add_subplot(grid[1, 1]), fig.add_subplot(grid[:, 2])]  # fmt: skip
    fig = axes[0].figure
    ax_t, ax_ma, ax_mb, ax_c = axes
    all_laps = _laps(ds)
    if laps is None:
        learning = all_laps[np.isfinite(ds["eta"].values)]
        laps = learning if len(learning) else all_laps
    laps = np.asarray(laps, dtype=int)
    sub = ds.sel(lap=laps)
    events = [str(e) for e in sub["event"].values]
    eta = np.asarray(sub["eta"].values, dtype=float)
    art: dict[str, list] = {}

    colours = [{"G": GRIP, "D": DRIFT, "X": REJECT}[e] for e in events]
    bars = ax_t.bar(laps, sub["lap_time"].values, color=colours, edgecolor="0.2", lw=0.6)
    for bar, e in zip(bars, events, strict=True):
        if e == "X":
            bar.set_hatch("///")
    art["bars"] = list(bars)
    art["eta_labels"] = [
        ax_t.annotate(
            "-" if not np.isfinite(h) else f"{h:.1f}",
            (b.get_x() + b.get_width() / 2, b.get_height()),
            xytext=(0, 2),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=8,
        )
        for b, h in zip(bars, eta, strict=True)
    ]
    handles = [
        Patch(fc=GRIP, ec="0.2", label="grip (G)"),
        Patch(fc=DRIFT, ec="0.2", label="drift (D)"),
        Patch(fc=REJECT, ec="0.2", hatch="///", label="rejected (X)"),
    ]
    # The minimum-time lap of the plant (jaxdrift.bound), when the run carries one: how far
    # the learning laps are from what the car could do at all.
    bound = _run_bound(ds)
    art["bound"] = []
    if bound is not None and np.isfinite(bound):
        art["bound"] = [ax_t.axhline(bound, color="0.15", ls="--", lw=1.2, zorder=3,
                                     label=f"minimum-time lap {bound:.2f} s")]  # fmt: skip
        handles.append(art["bound"][0])
    elif bound is not None:  # a bound that failed is named, not silently left out
        from jaxdrift.analysis.bound_status import bound_status, cell_text

        why = cell_text(str(bound_status(ds).values))
        art["bound_missing"] = Line2D([], [], ls="none", label=f"no minimum-time lap: {why}")
        handles.append(art["bound_missing"])
    ax_t.legend(
        handles=handles, fontsize=8, title=r"bar labels: envelope level $\eta$", title_fontsize=8
    )
    ax_t.set_xlabel("lap")
    ax_t.set_ylabel("lap time (s)")
    ax_t.set_xticks(laps)
    ax_t.set_ylim(0, 1.15 * float(np.nanmax(sub["lap_time"].values)))
    ax_t.set_title("(a) lap time", loc="left", fontsize=10)

    a, b = default_lap_pair(ds, accepted_only=True)
    # The two laps nearly share one path (cm apart); their sideslip is what differs, so
    # each gets its own map on one colour scale, its critical corner enlarged.
    pair = {k: _lap(ds, k) for k in (a, b)}
    peak = max(float(np.nanmax(np.abs(np.degrees(d["beta"])), initial=1.0)) for d in pair.values())
    # The scale reaches the drift threshold at least: scaled to its own peak, a grip-only
    # run's 2 deg wore the colours of a drift. The threshold is marked on the colour bar.
    beta_th = float(np.degrees(ds.attrs["beta_th_rad"]))
    peak = max(peak, beta_th)
    box = _corner_box(track, pair.values())
    art["track"], art["laps"], art["drift"], art["inset"] = [], [], [], []
    for ax, (k, d), tag in zip((ax_ma, ax_mb), pair.items(), "12", strict=True):
        beta_deg = np.degrees(d["beta"])
        _, _, pa = plot_sideslip_path(
            track,
            d["X"],
            d["Y"],
            beta_deg,
            ax=ax,
            drift=d["sustained_drift"],
            vmax=peak,
            colorbar=False,
            legend=False,
        )
        art["track"] += pa["track"]
        art["laps"].append(pa["path"])
        art["drift"] += [ln for ln in pa["drift"] if np.isfinite(ln.get_xydata()).any()]
        xy = np.concatenate([ln.get_xydata() for ln in pa["track"]])
        ax.set_xlim(np.nanmin(xy[:, 0]) - 0.5, np.nanmax(xy[:, 0]) + 0.5)
        ax.set_ylim(np.nanmin(xy[:, 1]) - 0.5, np.nanmax(xy[:, 1]) + 0.5)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("X (m)" if tag == "2" else "")
        ax.set_ylabel("Y (m)")
        ax.set_title(
            f"(b{tag}) lap {k} ({_event(ds, k)}), peak $|\\beta|$ = "
            f"{np.nanmax(np.abs(beta_deg)):.1f}$^\\circ$",
            loc="left",
            fontsize=10,
        )
        rect, size = empty_square(ax, pa["track"])
        ins = ax.inset_axes(rect if size >= 6 else emptiest_corner(ax, pa["track"]))
        plot_sideslip_path(
            track,
            d["X"],
            d["Y"],
            beta_deg,
            ax=ins,
            drift=d["sustained_drift"],
            vmax=peak,
            colorbar=False,
            legend=False,
        )
        ins.set_xlim(box[0], box[1])
        ins.set_ylim(box[2], box[3])
        ins.set_aspect("equal", adjustable="box")
        ins.set_xticks([])
        ins.set_yticks([])
        ins.set_xlabel("")
        ins.set_ylabel("")
        ax.indicate_inset_zoom(ins, edgecolor="0.3")
        art["inset"].append(ins)
    ax_mb.legend(
        handles=[pa["drift"][0], pa["start"][0]],
        fontsize=8,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.22),
        ncol=2,
        frameon=False,
    )
    label = rf"sideslip $|\beta|$ (deg); line: $\beta_{{\rm th}}$ = {beta_th:g}$^\circ$"
    art["colorbar"] = [fig.colorbar(pa["path"], ax=[ax_ma, ax_mb], pad=0.01, shrink=0.9,
                                    label=label)]  # fmt: skip
    art["beta_th"] = art["colorbar"][0].ax.axhline(beta_th, color="black", lw=1.4)

    crit = lap_criterion(sub)
    beta_n = sub["max_abs_beta_deg"].values / np.degrees(ds.attrs["beta_th_rad"])
    rho_n = sub["max_rho_r"].values / ds.attrs["rho_th"]
    art["rejected"] = [
        ax_c.axvspan(
            k - 0.5,
            k + 0.5,
            facecolor="none",
            edgecolor=REJECT,
            hatch="///",
            lw=0,
            zorder=0,
            label="rejected lap" if i == 0 else None,
        )
        for i, k in enumerate(laps[~np.asarray(sub["accepted"].values, dtype=bool)])
    ]
    art["ratios"] = ax_c.plot(
        laps, beta_n, "o-", color="0.35", ms=4, lw=1.0, label=r"peak $|\beta|/\beta_{\rm th}$"
    )
    art["ratios"] += ax_c.plot(
        laps,
        rho_n,
        "s--",
        color=GRIP,
        mfc="white",
        ms=4,
        lw=1.0,
        label=r"peak $\rho_r/\rho_{\rm th}$",
    )
    t_d = float(ds.attrs.get("t_d", 0.3))
    art["joint"] = ax_c.plot(
        laps,
        crit["joint"],
        "-",
        color=DRIFT_MARK,
        lw=2.2,
        label=rf"joint criterion held over $T_{{\rm d}}$ = {t_d:g} s",
    )
    drift = crit["joint"] >= 1.0
    art["joint"] += ax_c.plot(
        laps[drift],
        crit["joint"][drift],
        "s",
        color=DRIFT_MARK,
        ms=6,
        label=r"drift lap (joint $\geq$ 1)",
    )
    art["threshold"] = [ax_c.axhline(1.0, color=THRESH, ls=":", lw=1.2, label="threshold")]
    ax_c.set_xlabel("lap")
    ax_c.set_ylabel("value / threshold (-)")
    ax_c.set_xticks(laps)
    ax_c.set_xlim(laps.min() - 0.5, laps.max() + 0.5)
    top = float(np.nanmax(np.r_[beta_n, rho_n, crit["joint"], 1.0]))
    ax_c.set_ylim(0, max(1.3, 1.15 * top))
    ax_c.grid(alpha=0.25)
    ax_c.legend(fontsize=8, loc="upper left")
    ax_c.set_title("(c) approach to the drift criterion", loc="left", fontsize=10)
    return fig, (ax_t, ax_ma, ax_mb, ax_c), art


def _corner_spans(track, s_max):
    """``(s0, s1)`` of the track's curved segments up to ``s_max``, m."""
    kappa = np.asarray(track.seg_kappa)
    s0, ell = np.asarray(track.seg_s0), np.asarray(track.seg_length)
    return [
        (float(a), float(min(a + e, s_max)))
        for a, e, k in zip(s0, ell, kappa, strict=True)
        if k != 0 and a < s_max
    ]


def plot_state_control(ds, laps=None, axes=None, x="s", track=None):
    """Paper Fig. 6: speed, sideslip, yaw rate, steering and acceleration of two laps
    against arc length (so corners line up) or elapsed time; light-red spans mark the
    second lap's sustained drift, grey ones the track's corners.

    Args:
        ds: dataset of ``run_to_dataset``.
        laps: ``(a, b)``; default the last grip lap and the first drift lap, else the last
            two laps.
        axes: five stacked Axes, or None for a new figure.
        x: ``"s"`` lap-frame arc length (m) or ``"time"`` elapsed time in the lap (s).
        track: the run's track, for the corner spans (``x="s"`` only); None = no spans.
    """
    if x not in ("s", "time"):
        raise ValueError(f"x = {x!r}; allowed: 's', 'time'")
    pair = default_lap_pair(ds, accepted_only=False) if laps is None else laps
    a, b = int(pair[0]), int(pair[1])
    if axes is None:
        fig, axes = plt.subplots(5, 1, figsize=(8.0, 9.6), sharex=True, layout="constrained")
    fig = axes[0].figure
    dmax = np.degrees(float(ds.attrs["delta_max"]))
    art: dict[str, list] = {"lines": [], "shade": [], "limits": [], "corners": []}
    db = _lap(ds, b)
    xb = db[x]
    step = float(ds.attrs["Ts"]) if x == "time" else float(np.nanmedian(np.diff(xb)))
    for i, j in _runs(db["sustained_drift"]):
        for k, ax in enumerate(axes):
            label = f"sustained drift, lap {b}" if (k == 0 and not art["shade"]) else None
            art["shade"].append(
                ax.axvspan(
                    xb[i], xb[j - 1] + step, color=SHADE, alpha=0.9, lw=0, label=label, zorder=0.2
                )
            )
    if x == "s" and track is not None:
        s_max = float(max(np.nanmax(_lap(ds, lap)["s"]) for lap in (a, b)))
        for n, (s0, s1) in enumerate(_corner_spans(track, s_max)):
            for k, ax in enumerate(axes):
                label = "corner" if (k == 0 and n == 0) else None
                art["corners"].append(
                    ax.axvspan(s0, s1, color="0.93", lw=0, zorder=0.1, label=label)
                )
    for lap, col, lw, ls in ((a, GRIP, 1.1, "-"), (b, SECOND, 1.4, "--")):
        d = _lap(ds, lap)
        t, lab = d[x], f"lap {lap} ({_event(ds, lap)})"
        art["lines"] += axes[0].plot(t, d["v"], ls, color=col, lw=lw, label=lab)
        art["lines"] += axes[1].plot(t, np.degrees(d["beta"]), ls, color=col, lw=lw)
        art["lines"] += axes[2].plot(t, d["r"], ls, color=col, lw=lw)
        art["lines"] += axes[3].plot(t, np.degrees(d["delta"]), ls, color=col, lw=lw)
        art["lines"] += axes[4].plot(t, d["a_cmd"], ":", color=col, lw=lw)
        art["lines"] += axes[4].plot(t, d["a_x"], "-", color=col, lw=lw)
    for y in (dmax, -dmax):
        art["limits"].append(axes[3].axhline(y, color=THRESH, ls=":", lw=1.0))
    art["limits"].append(
        axes[3].text(
            0.995,
            dmax,
            rf"steering limit $\pm\delta_{{\max}}$ = "
            rf"$\pm${dmax:.1f}$^\circ$",
            ha="right",
            va="bottom",
            transform=axes[3].get_yaxis_transform(),
            fontsize=8,
            color="0.3",
        )
    )
    labels = (
        "speed $v$ (m/s)",
        r"sideslip $\beta$ (deg)",
        "yaw rate $r$ (rad/s)",
        r"steering $\delta$ (deg)",
        r"long. accel. (m/s$^2$)",
    )
    for k, (ax, lab) in enumerate(zip(axes, labels, strict=True)):
        ax.set_ylabel(lab, fontsize=9)
        ax.grid(alpha=0.3)
        ax.text(0.005, 0.95, f"({'abcde'[k]})", transform=ax.transAxes, va="top", fontsize=9)
    # headroom above the limit line for the panel's letter and the limit's label (at 1.3
    # the "(d)" sat on the +delta_max line)
    axes[3].set_ylim(-1.6 * dmax, 1.6 * dmax)
    axes[0].legend(
        fontsize=8,
        ncol=4,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.01),
        borderaxespad=0.0,
        frameon=False,
    )
    styles = [
        Line2D([], [], ls=":", color="0.2", label=r"commanded $a_{\rm cmd}$"),
        Line2D([], [], ls="-", color="0.2",
               label=r"realised $a_x$: $a_{\rm cmd}$ less rolling resistance and drag (eq. 6)"),
    ]  # fmt: skip
    axes[4].legend(handles=styles, fontsize=8, ncol=2, loc="lower left", framealpha=0.85)
    lo = float(np.nanmin([np.nanmin(_lap(ds, k)["a_x"]) for k in (a, b)]))
    axes[4].set_ylim(lo - 0.45 * (float(np.nanmax(db["a_cmd"])) - lo), None)
    xmax = float(max(np.nanmax(_lap(ds, lap)[x]) for lap in (a, b)))
    axes[4].set_xlim(0.0, xmax)
    axes[4].set_xlabel("arc length in the lap, s (m)" if x == "s" else "elapsed time in lap (s)")
    return fig, axes, art


def _corners_by_emptiness(ax, lines, w=0.36, h=0.24, pad=0.02):
    """``(legend loc, inset rect)`` of the four corners, fewest plotted points first."""
    pts = [ln.get_xydata() for ln in lines if len(ln.get_xydata())]
    to_axes = ax.transAxes.inverted().transform
    xy = to_axes(ax.transData.transform(np.concatenate(pts))) if pts else np.zeros((0, 2))
    out = []
    for (x0, y0), loc in (
        ((pad, 1 - pad - h), "upper left"),
        ((1 - pad - w, 1 - pad - h), "upper right"),
        ((pad, pad), "lower left"),
        ((1 - pad - w, pad), "lower right"),
    ):
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x0 + w) & (xy[:, 1] >= y0) & (xy[:, 1] <= y0 + h)
        out.append((int(inside.sum()), loc, [x0, y0, w, h]))
    return [(loc, rect) for _, loc, rect in sorted(out, key=lambda t: t[0])]


def plot_phase_plane(ds, track, laps=None, s_window=None, ax=None, cmap=PHASE_MAP, inset=True):
    """Paper Fig. 3(b): (beta, r) trajectories through the critical corner, one colour per
    lap (solid: drift lap, dashed: grip), open circles at mid-corner joined across laps,
    the thresholds as labelled dotted lines.

    Args:
        ds: dataset of ``run_to_dataset``.
        track: the run's track.
        laps: laps to draw; default up to seven consecutive laps centred on the first
            drift lap (without one, the last seven learning laps).
        s_window: ``(s_lo, s_hi)`` lap-frame arc length, m; default the largest-|curvature|
            segment +- 1 m. The circles sit at its mid-point.
        ax: Axes, or None for a new figure.
        cmap: sequential colormap for lap order (monotone lightness).
        inset: draw a small track map with the window and the circle location.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.0, 4.8), layout="constrained")
    fig = ax.figure
    present = _laps(ds)
    laps = _phase_laps(ds) if laps is None else [int(k) for k in laps if k in present]
    if s_window is None:
        s_lo, s_hi, s_mid = critical_corner(track)
    else:
        s_lo, s_hi = (float(x) for x in s_window)
        s_mid = 0.5 * (s_lo + s_hi)
    # Stop short of the map's lightest end, which vanishes on white.
    n = len(laps)
    colours = plt.get_cmap(cmap)(np.linspace(0.0, 0.85, n) if n > 1 else [0.45])
    lap_cmap = ListedColormap(colours)
    norm = BoundaryNorm(np.arange(n + 1) - 0.5, n)
    art: dict[str, list] = {"curves": [], "marks": [], "thresholds": []}
    marks = []
    for lap, col in zip(laps, colours, strict=True):
        d = _lap(ds, lap)
        win = (d["s"] >= s_lo) & (d["s"] <= s_hi)
        beta, r, s = np.degrees(d["beta"][win]), d["r"][win], d["s"][win]
        drift = _event(ds, lap) == "D"
        art["curves"] += ax.plot(
            beta, r, "-" if drift else "--", color=col, lw=1.8 if drift else 1.3
        )
        if len(s) >= 2 and s.min() <= s_mid <= s.max():
            order = np.argsort(s)
            marks.append(
                (np.interp(s_mid, s[order], beta[order]), np.interp(s_mid, s[order], r[order]))
            )
    if marks:
        mb, mr = np.array(marks).T
        art["marks"] += ax.plot(
            mb,
            mr,
            "o-",
            color="k",
            lw=0.8,
            mfc="white",
            ms=6,
            zorder=4,
            label=f"mid-corner, s = {s_mid:.1f} m",
        )
    b_th, r_th = np.degrees(float(ds.attrs["beta_th_rad"])), float(ds.attrs["r_th"])
    for x in (b_th, -b_th):
        art["thresholds"].append(ax.axvline(x, color=THRESH, ls=":", lw=1.0))
    for y in (r_th, -r_th):
        art["thresholds"].append(ax.axhline(y, color=THRESH, ls=":", lw=1.0))
    ax.autoscale_view()
    xtr = ax.get_xaxis_transform()
    art["threshold_labels"] = [
        ax.text(-b_th, 0.01, rf" $-\beta_{{\rm th}}$ = $-${b_th:g}$^\circ$", transform=xtr,
                ha="left", va="bottom", fontsize=8, color="0.3"),
        ax.text(0.005, r_th, rf"$r_{{\rm th}}$ = {r_th:g} rad/s", va="bottom", ha="left",
                transform=ax.get_yaxis_transform(), fontsize=8, color="0.3"),
    ]  # fmt: skip
    sm = plt.cm.ScalarMappable(norm=norm, cmap=lap_cmap)
    cbar = fig.colorbar(sm, ax=ax, ticks=np.arange(n))
    cbar.ax.set_yticklabels([f"{k} ({_event(ds, k)})" for k in laps])
    cbar.set_label("lap (event)")
    art["colorbar"] = [cbar]
    styles = [Line2D([], [], ls="-", color="0.3", lw=1.8, label="drift lap (D)"),
              Line2D([], [], ls="--", color="0.3", lw=1.3, label="grip lap")]  # fmt: skip
    # The inset takes the emptiest corner, the legend the next emptiest.
    corners = _corners_by_emptiness(ax, art["curves"] + art["marks"])
    ax.set_xlabel(r"sideslip $\beta$ (deg)")
    ax.set_ylabel("yaw rate $r$ (rad/s)")
    ax.set_title(f"Critical corner, s in [{s_lo:.1f}, {s_hi:.1f}] m (star on the map)", fontsize=9)
    if inset:
        ins = ax.inset_axes(corners.pop(0)[1])
        ins.patch.set_alpha(0.85)
        centre, _, _ = track_outline(track, 600)
        ins.plot(*centre, "-", color="0.5", lw=0.8)
        sw = np.linspace(s_lo, s_hi, 60)
        ins.plot(*(np.asarray(c) for c in track.centerline(sw)), "-", color="k", lw=2.0)
        ins.plot(*(np.asarray(c) for c in track.centerline(s_mid)), "*", color="k", ms=8)
        ins.set_aspect("equal")
        ins.set_xticks([])
        ins.set_yticks([])
        art["inset"] = [ins]
    ax.legend(handles=styles + art["marks"], fontsize=8, loc=corners[0][0])
    return fig, ax, art
