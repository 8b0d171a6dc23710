"""The track drawn under trajectories, and where to put an inset beside it."""

from __future__ import annotations

import numpy as np


def track_outline(track, n=1200):
    """Centreline, left and right border as ``(x, y)`` pairs of ``n`` points (more on a
    long track: one every 0.1 m)."""
    n = max(n, int(float(track.length) / 0.1))
    s = np.linspace(0.0, float(track.length), n)
    cx, cy = (np.asarray(a) for a in track.centerline(s))
    nrm = np.asarray(track.normal(s))
    left, right = (
        np.broadcast_to(np.asarray(w(s)), s.shape) for w in (track.width_left, track.width_right)
    )
    return (
        (cx, cy),
        (cx + left * nrm[:, 0], cy + left * nrm[:, 1]),
        (cx - right * nrm[:, 0], cy - right * nrm[:, 1]),
    )


def draw_track(track, ax):
    """Centreline (dashed) and borders (solid); returns the lines."""
    centre, left, right = track_outline(track)
    label = "border" if track.has_width_profile else r"border ($\pm$half width)"
    out = ax.plot(*centre, "--", color="0.6", lw=0.7, label="centreline")
    out += ax.plot(*left, "-", color="0.25", lw=0.9, label=label)
    out += ax.plot(*right, "-", color="0.25", lw=0.9)
    ax.set_aspect("equal", adjustable="datalim")
    return out


def critical_corner(track, margin=1.0) -> tuple[float, float, float]:
    """``(s_lo, s_hi, s_mid)`` in m: the segment of largest |curvature| +- ``margin``, and
    its mid-point."""
    kappa = np.abs(np.asarray(track.seg_kappa))
    i = int(np.argmax(kappa))
    s0, ell = float(track.seg_s0[i]), float(track.seg_length[i])
    return s0 - margin, s0 + ell + margin, s0 + 0.5 * ell


def emptiest_corner(ax, lines, w=0.36, h=0.24, pad=0.02):
    """Inset rectangle (axes fraction) in the corner holding the fewest plotted points."""
    pts = [ln.get_xydata() for ln in lines if len(ln.get_xydata())]
    xy = (
        ax.transAxes.inverted().transform(ax.transData.transform(np.concatenate(pts)))
        if pts
        else np.zeros((0, 2))
    )
    best, rect = None, None
    for x0 in (pad, 1 - pad - w):
        for y0 in (1 - pad - h, pad):
            inside = np.sum(
                (xy[:, 0] >= x0) & (xy[:, 0] <= x0 + w) & (xy[:, 1] >= y0) & (xy[:, 1] <= y0 + h)
            )
            if best is None or inside < best:
                best, rect = inside, [x0, y0, w, h]
    return rect


def plot_track(track):
    """A track on its own: (a) the plan with its borders, the centreline coloured by
    curvature, the start line and the direction of travel; (b) curvature and the left and
    right half-widths along the lap. Returns ``(fig, axes)``."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    centre, left, right = track_outline(track)
    L = float(track.length)
    s = np.linspace(0.0, L, len(centre[0]))
    kappa = np.asarray(track.curvature(np.minimum(s, np.nextafter(L, 0.0))))
    fig, (ax, axk) = plt.subplots(1, 2, figsize=(12, 5.2), width_ratios=(1.15, 1))
    ax.plot(*left, "-", color="0.25", lw=0.9, label="border")
    ax.plot(*right, "-", color="0.25", lw=0.9)
    pts = np.stack(centre, axis=1)
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    # the 99th percentile, so that one tight hairpin does not wash out the other corners
    lim = max(float(np.percentile(np.abs(kappa), 99.0)), 1e-9)
    lc = LineCollection(segs, cmap="coolwarm", norm=plt.Normalize(-lim, lim), lw=2.0)
    lc.set_array(kappa[:-1])
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, shrink=0.8, extend="both", label=r"curvature $\kappa$ [1/m] (+ left)")
    (x0, y0), th0 = (float(v) for v in track.centerline(0.0)), float(track.heading(0.0))
    w0l, w0r = float(track.width_left(0.0)), float(track.width_right(0.0))
    nx, ny = -np.sin(th0), np.cos(th0)
    ax.plot(
        [x0 - w0r * nx, x0 + w0l * nx],
        [y0 - w0r * ny, y0 + w0l * ny],
        "k-",
        lw=2.5,
        label="start line",
    )
    span = 0.04 * max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
    ax.annotate(
        "",
        xy=(x0 + span * np.cos(th0), y0 + span * np.sin(th0)),
        xytext=(x0, y0),
        arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5},
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set(
        xlabel="X [m]",
        ylabel="Y [m]",
        title=f"(a) {track.name}: {L:.2f} m, {track.num_segments} pieces",
    )
    ax.legend(loc="best", fontsize=8)
    axk.plot(s, kappa, color="C3", lw=1.0, label=r"$\kappa(s)$")
    axk.set(
        xlabel="s [m]",
        ylabel=r"curvature [1/m]",
        xlim=(0.0, L),
        title="(b) curvature and half-widths along the lap",
    )
    axw = axk.twinx()
    wl = np.broadcast_to(np.asarray(track.width_left(s)), s.shape)
    wr = np.broadcast_to(np.asarray(track.width_right(s)), s.shape)
    axw.plot(s, wl, color="C0", lw=1.0, label="left half-width")
    axw.plot(s, wr, color="C2", lw=1.0, ls="--", label="right half-width")
    axw.set_ylabel("half-width [m]")
    axw.set_ylim(0.0, 1.6 * max(float(wl.max()), float(wr.max())))
    lines = axk.get_lines() + axw.get_lines()
    axk.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig, (ax, axk, axw)
