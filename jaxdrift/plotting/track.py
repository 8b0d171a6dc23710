"""The track drawn under trajectories, and where to put an inset beside it."""

from __future__ import annotations

import numpy as np


def track_outline(track, n=1200):
    s = np.linspace(0.0, float(track.length), n)
    cx, cy = (np.asarray(a) for a in track.centerline(s))
    nrm = np.asarray(track.normal(s))
    hw = float(track.half_width)
    return (
        (cx, cy),
        (cx + hw * nrm[:, 0], cy + hw * nrm[:, 1]),
        (cx - hw * nrm[:, 0], cy - hw * nrm[:, 1]),
    )


def draw_track(track, ax):
    """Centreline (dashed) and borders at +-half_width (solid); returns the lines."""
    centre, left, right = track_outline(track)
    out = ax.plot(*centre, "--", color="0.6", lw=0.7, label="centreline")
    out += ax.plot(*left, "-", color="0.25", lw=0.9, label=r"border ($\pm$half width)")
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
