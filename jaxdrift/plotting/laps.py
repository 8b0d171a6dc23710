"""Lap-wise figures of one run (paper Fig. 3(b), 5 and 6) from a ``run_to_dataset`` dataset.

Over 300 lines as one figure family: the three figures share the lap helpers, and
ruff's formatting of their many labelled artists takes the room.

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
from matplotlib.transforms import blended_transform_factory

from jaxdrift.plotting.style import DRIFT, DRIFT_MARK, GRIP, REJECT, SHADE, THRESH
from jaxdrift.plotting.track import critical_corner, draw_track, emptiest_corner, track_outline

PHASE_LAPS = (3, 5, 7, 9, 10, 11, 12)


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
    first = int(ds["first_drift_lap"].values)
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


def plot_lap_overview(ds, track, laps=None, axes=None):
    """Paper Fig. 5: (a) lap times by event with eta labels, (b) track map of two laps with
    joint-criterion samples in red, (c) threshold-normalised peaks with eta.

    Args:
        ds: dataset of ``run_to_dataset``.
        track: the run's track.
        laps: laps for panels (a) and (c); default those with a finite eta (the learning
            laps), or all laps when none has one.
        axes: three Axes, or None for a new figure.
    """
    if axes is None:
        fig, axes = plt.subplots(
            1,
            3,
            figsize=(13.5, 4.0),
            constrained_layout=True,
            gridspec_kw={"width_ratios": [1.0, 1.5, 1.0]},
        )
    fig = axes[0].figure
    ax_t, ax_m, ax_c = axes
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
            fontsize=7,
        )
        for b, h in zip(bars, eta, strict=True)
    ]
    handles = [
        Patch(fc=GRIP, ec="0.2", label="grip (G)"),
        Patch(fc=DRIFT, ec="0.2", label="drift (D)"),
        Patch(fc=REJECT, ec="0.2", hatch="///", label="rejected (X)"),
    ]
    ax_t.legend(handles=handles, fontsize=7, title=r"bar labels: $\eta$", title_fontsize=7)
    ax_t.set_xlabel("lap")
    ax_t.set_ylabel("lap time (s)")
    ax_t.set_xticks(laps)
    ax_t.set_ylim(0, 1.12 * float(np.nanmax(sub["lap_time"].values)))
    ax_t.set_title("(a) lap time", loc="left", fontsize=9)

    a, b = default_lap_pair(ds, accepted_only=True)
    art["track"] = draw_track(track, ax_m)
    art["laps"] = []
    for lap, col, ls in ((a, GRIP, "-"), (b, "0.15", "--")):
        d = _lap(ds, lap)
        art["laps"] += ax_m.plot(
            d["X"], d["Y"], ls, color=col, lw=1.1, label=f"lap {lap} ({_event(ds, lap)})"
        )
    art["drift"] = []
    for lap in dict.fromkeys((a, b)):
        d = _lap(ds, lap)
        for i, j in _runs(d["sustained_drift"]):
            label = "joint drift criterion" if not art["drift"] else None
            art["drift"] += ax_m.plot(
                d["X"][i:j],
                d["Y"][i:j],
                "-",
                color=DRIFT_MARK,
                lw=3.2,
                solid_capstyle="round",
                label=label,
            )
    art["start"] = ax_m.plot([0.0], [0.0], "k|", ms=12, mew=2, label="start/finish")
    ax_m.set_xlabel("X (m)")
    ax_m.set_ylabel("Y (m)")
    ax_m.legend(fontsize=7, loc="best")
    ax_m.set_title(f"(b) trajectories, laps {a} and {b}", loc="left", fontsize=9)

    beta_n = sub["max_abs_beta_deg"].values / np.degrees(ds.attrs["beta_th_rad"])
    rho_n = sub["max_rho_r"].values / ds.attrs["rho_th"]
    art["ratios"] = ax_c.plot(
        laps, beta_n, "o-", color="0.1", ms=4, label=r"max$|\beta|/\beta_{\rm th}$"
    )
    art["ratios"] += ax_c.plot(
        laps, rho_n, "s--", color=DRIFT, mfc="white", ms=4, label=r"max$\,\rho_r/\rho_{\rm th}$"
    )
    art["threshold"] = [ax_c.axhline(1.0, color=THRESH, ls=":", lw=1.0, label="threshold")]
    ax_c.set_xlabel("lap")
    ax_c.set_ylabel("threshold-normalised peak (-)")
    ax_c.set_xticks(laps)
    ax_c.set_ylim(0, max(1.25, 1.2 * float(np.nanmax(np.r_[beta_n, rho_n, 1.0]))))
    twin = ax_c.twinx()
    art["eta"] = twin.plot(laps, eta, "^:", color=GRIP, ms=4, label=r"envelope level $\eta$")
    twin.set_ylim(0, 1.6)
    twin.set_ylabel(r"envelope level $\eta$ (-)")
    trans = blended_transform_factory(ax_c.transData, ax_c.transAxes)
    art["rx"] = [
        ax_c.text(
            k,
            0.96,
            "R" if bool(acc) else "X",
            transform=trans,
            ha="center",
            va="top",
            fontsize=8,
            fontweight="bold",
            color="0.1" if bool(acc) else DRIFT_MARK,
        )
        for k, acc in zip(laps, sub["accepted"].values, strict=True)
    ]
    h1, l1 = ax_c.get_legend_handles_labels()
    h2, l2 = twin.get_legend_handles_labels()
    ax_c.legend(
        h1 + h2,
        l1 + l2,
        fontsize=7,
        loc="lower right",
        title="R accepted, X rejected",
        title_fontsize=7,
    )
    ax_c.set_title("(c) approach to the drift criterion", loc="left", fontsize=9)
    return fig, (ax_t, ax_m, ax_c, twin), art


def plot_state_control(ds, laps=None, axes=None):
    """Paper Fig. 6: speed, sideslip, yaw rate, steering and acceleration vs elapsed time
    for two laps; light-red spans mark sustained drift of the second lap.

    Args:
        ds: dataset of ``run_to_dataset``.
        laps: ``(a, b)``; default the last grip lap and the first drift lap, else the last
            two laps.
        axes: five stacked Axes, or None for a new figure.
    """
    pair = default_lap_pair(ds, accepted_only=False) if laps is None else laps
    a, b = int(pair[0]), int(pair[1])
    if axes is None:
        fig, axes = plt.subplots(5, 1, figsize=(6.4, 9.0), sharex=True, constrained_layout=True)
    fig = axes[0].figure
    Ts = float(ds.attrs["Ts"])
    dmax = np.degrees(float(ds.attrs["delta_max"]))
    art: dict[str, list] = {"lines": [], "shade": [], "limits": []}
    db = _lap(ds, b)
    for i, j in _runs(db["sustained_drift"]):
        for k, ax in enumerate(axes):
            label = f"sustained drift, lap {b}" if (k == 0 and not art["shade"]) else None
            art["shade"].append(
                ax.axvspan(
                    db["time"][i],
                    db["time"][j - 1] + Ts,
                    color=SHADE,
                    alpha=0.8,
                    lw=0,
                    label=label,
                    zorder=0,
                )
            )
    for lap, col, lw in ((a, GRIP, 1.0), (b, DRIFT, 1.4)):
        d = _lap(ds, lap)
        t, lab = d["time"], f"lap {lap} ({_event(ds, lap)})"
        art["lines"] += axes[0].plot(t, d["v"], color=col, lw=lw, label=lab)
        art["lines"] += axes[1].plot(t, np.degrees(d["beta"]), color=col, lw=lw)
        art["lines"] += axes[2].plot(t, d["r"], color=col, lw=lw)
        art["lines"] += axes[3].plot(t, np.degrees(d["delta"]), color=col, lw=lw)
        art["lines"] += axes[4].plot(t, d["a_cmd"], ":", color=col, lw=lw)
        art["lines"] += axes[4].plot(t, d["a_x"], "-", color=col, lw=lw)
    for y in (dmax, -dmax):
        art["limits"].append(axes[3].axhline(y, color=THRESH, ls=":", lw=1.0))
    labels = (
        "speed $v$ (m/s)",
        r"sideslip $\beta$ (deg)",
        "yaw rate $r$ (rad/s)",
        r"steering $\delta$ (deg)",
        r"long. accel. (m/s$^2$)",
    )
    for k, (ax, lab) in enumerate(zip(axes, labels, strict=True)):
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(alpha=0.3)
        ax.text(0.005, 0.95, f"({'abcde'[k]})", transform=ax.transAxes, va="top", fontsize=8)
    axes[3].set_ylim(-1.25 * dmax, 1.25 * dmax)
    axes[0].legend(
        fontsize=7,
        ncol=3,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.01),
        borderaxespad=0.0,
        frameon=False,
    )
    styles = [
        Line2D([], [], ls=":", color="0.2", label=r"commanded $a_{\rm cmd}$"),
        Line2D([], [], ls="-", color="0.2", label=r"realised $a_x$"),
    ]
    axes[4].legend(handles=styles, fontsize=7, ncol=2, loc="best", framealpha=0.8)
    axes[4].set_xlabel("elapsed time in lap (s)")
    return fig, axes, art


def plot_phase_plane(ds, track, laps=None, s_window=None, ax=None, cmap="viridis", inset=True):
    """Paper Fig. 3(b): (beta, r) trajectories through the critical corner, one colour per
    lap, open circles at mid-corner joined across laps, grey dotted threshold lines.

    Args:
        ds: dataset of ``run_to_dataset``.
        track: the run's track.
        laps: laps to draw; default 3, 5, 7, 9, 10, 11, 12 where present (else all laps).
        s_window: ``(s_lo, s_hi)`` lap-frame arc length, m; default the largest-|curvature|
            segment +- 1 m. The circles sit at its mid-point.
        ax: Axes, or None for a new figure.
        cmap: sequential colormap for lap order (monotone lightness).
        inset: draw a small track map with the window and the circle location.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.2, 4.4), constrained_layout=True)
    fig = ax.figure
    present = _laps(ds)
    if laps is None:
        laps = [k for k in PHASE_LAPS if k in present] or list(present)
    laps = [int(k) for k in laps]
    if s_window is None:
        s_lo, s_hi, s_mid = critical_corner(track)
    else:
        s_lo, s_hi = (float(x) for x in s_window)
        s_mid = 0.5 * (s_lo + s_hi)
    # Stop short of the map's lightest end, which vanishes on white.
    n = len(laps)
    colours = plt.get_cmap(cmap)(np.linspace(0.0, 0.85, n) if n > 1 else [0.45])
    lap_cmap = ListedColormap(colours)
    bounds = np.arange(n + 1) - 0.5
    norm = BoundaryNorm(bounds, n)
    art: dict[str, list] = {"curves": [], "marks": [], "thresholds": []}
    marks = []
    for lap, col in zip(laps, colours, strict=True):
        d = _lap(ds, lap)
        win = (d["s"] >= s_lo) & (d["s"] <= s_hi)
        beta, r, s = np.degrees(d["beta"][win]), d["r"][win], d["s"][win]
        art["curves"] += ax.plot(beta, r, "-", color=col, lw=1.3)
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
            "o--",
            color="k",
            lw=0.9,
            mfc="white",
            ms=6,
            zorder=4,
            label=f"s = {s_mid:.1f} m",
        )
    b_th, r_th = np.degrees(float(ds.attrs["beta_th_rad"])), float(ds.attrs["r_th"])
    for x in (b_th, -b_th):
        art["thresholds"].append(ax.axvline(x, color=THRESH, ls=":", lw=1.0))
    for y in (r_th, -r_th):
        art["thresholds"].append(ax.axhline(y, color=THRESH, ls=":", lw=1.0))
    sm = plt.cm.ScalarMappable(norm=norm, cmap=lap_cmap)
    cbar = fig.colorbar(sm, ax=ax, ticks=np.arange(n))
    cbar.ax.set_yticklabels([str(k) for k in laps])
    cbar.set_label("lap")
    art["colorbar"] = [cbar]
    ax.set_xlabel(r"sideslip $\beta$ (deg)")
    ax.set_ylabel("yaw rate $r$ (rad/s)")
    ax.set_title(
        f"critical corner, s in [{s_lo:.1f}, {s_hi:.1f}] m; open circles at "
        f"s = {s_mid:.1f} m (star)",
        fontsize=8,
    )
    if inset:
        ins = ax.inset_axes(emptiest_corner(ax, art["curves"] + art["marks"]))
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
    return fig, ax, art
