"""The minimum-time lap over the track: sideslip, rear utilisation, speed and steering
along arc length, corners shaded, the detector's thresholds and its drift samples marked."""

from __future__ import annotations

import math

import numpy as np

from jaxdrift.analysis.optimum import drift_samples
from jaxdrift.plotting.style import DRIFT_MARK, LINE_STYLES, THRESH, axes_or_new


def shade_corners(ax, track, color="0.92") -> None:
    """Grey bands over the curved segments of ``track`` (lighter for gentle ones)."""
    ends = np.cumsum(np.asarray(track.seg_length, np.float64))
    starts = ends - np.asarray(track.seg_length, np.float64)
    for a, b, k in zip(starts, ends, np.asarray(track.seg_kappa, np.float64), strict=True):
        if k != 0:
            ax.axvspan(a, b, color=color, lw=0, zorder=0)


def optimum_profiles(laps: dict, track, detector=None, axes=None, dt: float = 0.05):
    """Draw ``laps`` (label -> bound Dataset) along arc length: |beta| (deg), rho_r,
    v (m/s) and the steering rate over its limit. Returns the figure.

    Samples where the detector's sustained criterion holds on the time-sampled optimum are
    marked on the |beta| panel, so "the optimum drifts" can be read where it happens.
    """
    from jaxdrift.sim.detector import DetectorParams

    p = DetectorParams() if detector is None else detector
    if axes is None:
        fig, axes = axes_or_new(None, (9.0, 7.2))
        fig.clf()
        axes = fig.subplots(4, 1, sharex=True)
    fig = axes[0].figure
    for ax in axes:
        shade_corners(ax, track)
    for k, (label, ds) in enumerate(laps.items()):
        ls, _mk, col = LINE_STYLES[k % len(LINE_STYLES)]
        s = ds["s"].values
        t = ds.attrs.get("lap_time_s", float(ds["t"].values[-1]))
        name = f"{label} ({t:.2f} s)"
        axes[0].plot(s, np.degrees(np.abs(ds["beta"].values)), ls=ls, color=col, lw=1.2, label=name)
        ss, sustained = drift_samples(ds, p, dt)
        b_at = np.degrees(np.abs(np.interp(ss, s, ds["beta"].values)))
        axes[0].plot(
            ss[sustained],
            b_at[sustained],
            ".",
            color=DRIFT_MARK,
            ms=3,
            label="detector: sustained drift" if k == 0 else None,
        )
        axes[1].plot(s, ds["rho_r"].values, ls=ls, color=col, lw=1.2)
        axes[2].plot(s, ds["v"].values, ls=ls, color=col, lw=1.2)
        delta, dts = ds["delta"].values, ds["dt"].values
        rate = (np.roll(delta, -1) - delta) / (0.5 * (dts + np.roll(dts, -1)))
        axes[3].step(ds["s_interval"].values, rate, where="mid", ls=ls, color=col, lw=1.0)
    axes[0].axhline(math.degrees(float(p.beta_th_rad)), color=THRESH, lw=0.8, ls="--")
    axes[1].axhline(float(p.rho_th), color=THRESH, lw=0.8, ls="--")
    axes[0].set_ylabel(r"$|\beta|$ (deg)")
    axes[1].set_ylabel(r"$\rho_r$ (-)")
    axes[2].set_ylabel("v (m/s)")
    axes[3].set_ylabel(r"$\dot\delta$ (rad/s)")
    axes[3].set_xlabel("arc length s (m); grey: corners")
    axes[0].legend(fontsize=7, ncols=2, loc="upper left")
    axes[-1].set_xlim(0.0, float(track.length))
    return fig


__all__ = ["optimum_profiles", "shade_corners"]
