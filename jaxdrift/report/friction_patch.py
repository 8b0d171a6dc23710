"""friction_patch: friction along the track. One track file per case (a low-friction patch
over the hairpin, a fast corner, a straight, none), driven with a model that believes the
base friction (``model_friction = scalar``) or knows the map (``map``): the event raster
per lap, where the sustained-drift samples lie along s, lap times and rejections."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.plotting.style import DRIFT, figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.grid import cell_metrics
from jaxdrift.report.tables import Table
from jaxdrift.track import load_track
from jaxdrift.track.friction import describe_friction


def write(spec, ds, out: Path) -> list[Path]:
    dims = swept_dims(ds, spec.sweep)
    if "track" not in dims:
        raise ValueError("friction_patch: sweep 'track' over one track file per case")
    modes = list(ds["model_friction"].values) if "model_friction" in dims else [None]
    tracks = list(ds["track"].values)
    rows = []
    fig, ax = figure(
        len(tracks), len(modes), figsize=(6.2 * len(modes), 2.3 * len(tracks)), sharex=True
    )
    for i, tv in enumerate(tracks):
        trk = load_track(str(tv))
        patches = list(
            zip(
                np.asarray(trk.fr_s_start),
                np.asarray(trk.fr_s_end),
                np.asarray(trk.fr_mu),
                strict=True,
            )
        )
        for j, mode in enumerate(modes):
            sel = {"track": tv} if mode is None else {"track": tv, "model_friction": mode}
            sub = ds.sel(sel)
            view = StudyView(sub, spec)
            idx = (0,) * len(view.dims)
            m = cell_metrics(view)
            sus = np.asarray(sub["sustained_drift"].values, bool)
            s = np.asarray(sub["s"].values, float)
            sus, s = sus.reshape(-1, *sus.shape[-2:]), s.reshape(-1, *s.shape[-2:])
            inside = np.zeros_like(sus)
            for a, b, _ in patches:
                inside |= ((s >= a) & (s < b)) if a <= b else ((s >= a) | (s < b))
            n = int(sus.sum())
            rows.append(
                {
                    "case": trk.name,
                    "map": describe_friction(trk).split(": ", 1)[1],
                    "model": mode or "-",
                    "time": float(m["final_time"][idx]),
                    "t_bound": float(m["t_bound"][idx]),
                    "ratio": float(m["ratio"][idx]),
                    "first": int(m["first"][idx]) if m["first"][idx] > 0 else None,
                    "rejected": int(m["rejected"][idx]),
                    "n_drift": n,
                    "inside": (float((sus & inside).sum()) / n) if n else None,
                    "failure": str(m["failure"][idx]),
                }
            )
            a = ax[i, j]
            for lo, hi, mu in patches:
                spans = [(lo, hi)] if lo <= hi else [(lo, float(trk.length)), (0.0, hi)]
                for p, q in spans:
                    a.axvspan(p, q, color="0.85", zorder=0)
                a.text(
                    0.5 * (lo + hi) if lo <= hi else lo,
                    view.laps.max() + 0.6,
                    f"mu {mu:g}",
                    fontsize=7,
                    ha="center",
                    va="bottom",
                )
            for k, lap in enumerate(view.laps):
                ev = str(view.events[idx][k])
                pts = s[0, k][sus[0, k]]
                a.plot(pts, np.full(pts.shape, lap), "|", color=DRIFT, ms=6)
                a.text(-1.5, lap, ev or "-", fontsize=7, ha="right", va="center")
            a.set_ylim(0.3, view.laps.max() + 1.4)
            a.set_xlim(-3.5, float(trk.length))
            a.set_ylabel("lap")
            a.set_title(f"{trk.name}, model {mode or '-'}", loc="left", fontsize=9)
    for a in ax[-1]:
        a.set_xlabel("arc length s (m)")
    view = StudyView(ds.isel({d: 0 for d in dims}), spec)
    what = "Friction patches: sustained-drift samples along s (bars), events per lap (left)"
    fig.suptitle(title(spec, view, what), fontsize=10)
    paths = save_fig(fig, out / "fig_friction_patch")
    cols = [("case", "case", ""), ("map", "friction map", ""), ("model", "model friction", ""),
            ("time", "last-lap time (s)", ".2f"), ("t_bound", "bound (s)", ".2f"),
            ("ratio", "time / bound", ".2f"), ("first", "first drift lap", "d"),
            ("rejected", "rejected laps", "d"), ("n_drift", "sustained-drift samples", "d"),
            ("inside", "share inside a patch", ".2f"),
            ("failure", "stopped early", "")]  # fmt: skip
    paths += Table("Friction patches", header(spec, view), cols, rows).write(out / "friction_patch")
    return paths
