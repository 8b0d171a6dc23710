"""Runs side by side, two or more: lap times, and speed and sideslip along the lap, on
shared axes (:func:`compare`)."""

from __future__ import annotations

import numpy as np

from jaxdrift.plotting.style import DRIFT_MARK, LINE_STYLES, figure


def final_lap(ds) -> int:
    """The run's final recoverable lap: its last accepted lap that was driven (else its
    last driven lap)."""
    driven = np.asarray(ds["valid"].values).astype(bool).any(axis=-1)
    accepted = np.asarray(ds["accepted"].values).astype(bool) & driven
    laps = np.asarray(ds["lap"].values)
    pick = accepted if accepted.any() else driven
    if not pick.any():
        raise ValueError("the run drove no lap")
    return int(laps[np.flatnonzero(pick)[-1]])


def _profile(ds, lap) -> dict:
    sel = ds.sel(lap=int(lap))
    ok = np.asarray(sel["valid"].values).astype(bool)
    if not ok.any():
        raise ValueError(f"lap {lap} was not driven")
    s = np.asarray(sel["s"].values, dtype=float)[ok]
    order = np.argsort(s, kind="stable")
    v, beta = (np.asarray(sel[k].values, dtype=float)[ok][order] for k in ("v", "beta"))
    out = {"s": s[order], "v": v, "beta_deg": np.degrees(beta)}
    drift = sel["sustained_drift"].values if "sustained_drift" in sel else np.zeros(ok.size)
    out["drift"] = np.asarray(drift).astype(bool)[ok][order]
    return out


def compare(*runs, labels=None, laps=None, title=None):
    """Overlay two runs or more: (a) lap time against lap, (b) speed ``v(s)`` and (c)
    sideslip ``beta(s)`` along one lap of each.

    Args:
        runs: run Datasets (dims ``lap``, ``step``), e.g. two ``run.nc``, or instances of a
            study (:func:`jaxdrift.select`).
        labels: their names in the legend (default A, B, C, ...).
        laps: the lap of each shown in (b, c): one number for all, one per run, or None for
            each run's final recoverable lap (:func:`final_lap`).
        title: the figure's title.

    Returns:
        ``(fig, axes, art)``: ``art["time"]``, ``art["v"]``, ``art["beta"]`` one line per
        run; ``art["laps"]`` the laps shown.
    """
    if len(runs) < 2:
        raise ValueError(f"compare draws two runs or more; got {len(runs)}")
    labels = [chr(ord("A") + i) for i in range(len(runs))] if labels is None else list(labels)
    if len(labels) != len(runs):
        raise ValueError(f"labels = {labels!r}; allowed: one per run ({len(runs)})")
    if laps is None:
        laps = tuple(final_lap(ds) for ds in runs)
    elif np.ndim(laps) == 0:
        laps = (int(laps),) * len(runs)
    elif len(laps) == 1:
        laps = (int(laps[0]),) * len(runs)
    if len(laps) != len(runs):
        raise ValueError(
            f"laps = {' '.join(map(str, laps))}; allowed: one lap for all runs "
            f"or one per run ({len(runs)})"
        )
    laps = tuple(int(k) for k in laps)
    fig, ax = figure(1, 3, figsize=(15.0, 4.2))
    a, b, c = ax[0]
    art = {"time": [], "v": [], "beta": [], "drift": [], "laps": laps}
    for i, (ds, name, lap) in enumerate(zip(runs, labels, laps, strict=True)):
        ls, mk, col = LINE_STYLES[i % len(LINE_STYLES)]
        lap_no = np.asarray(ds["lap"].values)
        t = np.asarray(ds["lap_time"].values, dtype=float)
        art["time"] += a.plot(
            lap_no, t, ls=ls, marker=mk, ms=4, mfc="white", color=col, label=str(name)
        )
        if "event" in ds:  # drift laps filled, as in the sweep figures
            on = (np.asarray(ds["event"].values).astype(str) == "D") & np.isfinite(t)
            if on.any():
                art["drift"].append(
                    a.scatter(lap_no[on], t[on], marker="s", s=26, zorder=4, c=DRIFT_MARK)
                )
        p = _profile(ds, lap)
        tag = f"{name}, lap {lap}"
        art["v"] += b.plot(p["s"], p["v"], ls=ls, color=col, lw=1.3, label=tag)
        art["beta"] += c.plot(p["s"], p["beta_deg"], ls=ls, color=col, lw=1.3, label=tag)
        if p["drift"].any():  # where that lap drifts, a band under its line
            band = np.where(p["drift"], p["beta_deg"], np.nan)
            c.plot(p["s"], band, "-", color=DRIFT_MARK, alpha=0.3, lw=6, zorder=1)
    # The path-following laps 1-2 (no envelope level) are seconds slower: they set the scale
    # of (a) and flatten every difference between the learning laps, so they sit above it.
    learning = [
        np.isfinite(np.asarray(ds["eta"].values, dtype=float))
        if "eta" in ds
        else np.ones(ds.sizes["lap"], bool)
        for ds in runs
    ]
    shown = np.concatenate(
        [
            np.asarray(ds["lap_time"].values, dtype=float)[m]
            for ds, m in zip(runs, learning, strict=True)
        ]
    )
    shown = shown[np.isfinite(shown)]
    if shown.size >= 2 and not all(m.all() for m in learning):
        lo, hi = float(shown.min()), float(shown.max())
        pad = max(0.08 * (hi - lo), 0.05)
        a.set_ylim(lo - pad, hi + pad)
        a.text(
            0.02,
            0.02,
            "laps 1-2 (path following) above the scale",
            fontsize=7,
            transform=a.transAxes,
            va="bottom",
            color="0.35",
        )
    a.set_xlabel("lap")
    a.set_ylabel("lap time (s)")
    a.set_title("(a) lap time", loc="left", fontsize=9)
    b.set_xlabel("arc length s (m)")
    b.set_ylabel("speed v (m/s)")
    b.set_title("(b) speed along the lap", loc="left", fontsize=9)
    c.set_xlabel("arc length s (m)")
    c.set_ylabel(r"sideslip $\beta$ (deg)")
    c.set_title(r"(c) sideslip along the lap (band: sustained drift)", loc="left", fontsize=9)
    c.axhline(0.0, color="0.6", lw=0.6)
    for x in ax[0]:
        x.grid(alpha=0.25)
        x.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig, ax[0], art


__all__ = ["compare", "final_lap"]
