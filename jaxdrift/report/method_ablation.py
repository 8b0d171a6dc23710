"""Method ablation report: paper Table 5 (BE-LMPC against the grip-constrained and
fixed-envelope baselines), the same beside the paper's numbers, and Fig. 8."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView
from jaxdrift.params import ControllerParams
from jaxdrift.plotting.events import final_lap_criterion, plot_criterion_plane, plot_event_raster
from jaxdrift.plotting.style import figure
from jaxdrift.plotting.sweeps import plot_lap_convergence
from jaxdrift.plotting.trajectories import plot_final_trajectories
from jaxdrift.report.common import fixed_values, header, save_fig, split, title
from jaxdrift.report.paper import METHOD_LABEL, PAPER_TABLE5
from jaxdrift.report.tables import DEFINITIONS, SUMMARY_COLS, Table, paren, summary_rows
from jaxdrift.track import load_track


def _controller_cfg(spec, ds) -> dict:
    """The envelope parameters the study ran with: the spec's, else the stored config's,
    else the defaults."""
    try:
        cfg = json.loads(ds.attrs.get("config", "{}")).get("controller", {})
    except (TypeError, ValueError):
        cfg = {}
    default = ControllerParams()
    out = {}
    for k in ("beta0", "beta_max", "r0", "r_max"):
        out[k] = float(spec.controller.get(k, cfg.get(k, float(getattr(default, k)))))
    return out


def write(spec, ds, out: Path) -> list[Path]:
    """Table 5 (Markdown + CSV), its paper comparison and Fig. 8 per split of ``ds``."""
    track = load_track(spec.track)
    cfg = _controller_cfg(spec, ds)
    b0, bmax = math.degrees(cfg["beta0"]), math.degrees(cfg["beta_max"])
    envelope = {"be_lmpc": ("Adaptive", f"up to {bmax:.0f} deg"),
                "grip": ("Adaptive (yaw rate only)", f"approx. {b0:.0f} deg (fixed)"),
                "fixed": ("None", f"initial envelope ({b0:.0f} deg)")}  # fmt: skip
    paths = []
    for suffix, sub in split(spec, ds, "method"):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        rows = summary_rows(view)
        t_ref = next((r["time"] for r in rows if r["method"] == "be_lmpc"), math.nan)
        for r in rows:
            m = r["method"]
            r["label"] = METHOD_LABEL.get(m, m)
            r["expansion"], r["bound"] = envelope.get(m, ("?", "?"))
            r["drift"] = "Yes" if r["first"] is not None else "No"
            r["gain"] = 100.0 * (r["time"] - t_ref) / r["time"] if m != "be_lmpc" else math.nan
        cols = [
            ("label", "method", ""),
            ("expansion", "envelope expansion", ""),
            ("bound", "sideslip bound", ""),
        ] + [c for c in SUMMARY_COLS if c[0] != "state"]
        cols += [("drift", "drift", ""), ("gain", "BE-LMPC faster by (%)", ".1f")]
        t5 = Table(
            f"Table 5: method ablation{paren(fixed)}",
            header(spec, view, fixed),
            cols,
            rows,
            [DEFINITIONS, "drift = any accepted drift lap."],
        )
        paths += t5.write(out / f"table5_methods{suffix}")
        prow = []
        for r in rows:
            p = PAPER_TABLE5.get(r["method"])
            if p is None:
                continue
            p_gain = (
                100.0 * (p[0] - PAPER_TABLE5["be_lmpc"][0]) / p[0]
                if r["method"] != "be_lmpc"
                else math.nan
            )
            prow.append(
                {
                    "label": r["label"],
                    "p_time": p[0],
                    "time": r["time"],
                    "p_beta": p[1],
                    "beta": r["beta"],
                    "p_rho": p[2],
                    "rho": r["rho"],
                    "p_drift": p[3],
                    "drift": r["drift"],
                    "p_gain": p_gain,
                    "gain": r["gain"],
                }
            )
        if prow:
            pcols = [("label", "method", "")]
            for key, head, fmt in (
                ("time", "lap time (s)", ".2f"),
                ("beta", "max |beta| (deg)", ".2f"),
                ("rho", "max rho_r", ".3f"),
                ("drift", "drift", ""),
                ("gain", "BE-LMPC faster by (%)", ".1f"),
            ):
                pcols += [(f"p_{key}", f"{head}, paper", fmt), (key, f"{head}, jaxdrift", fmt)]
            paths += Table(
                "Table 5: paper vs jaxdrift",
                header(spec, view, fixed),
                pcols,
                prow,
                ["Paper values: Table 5 (mu = 0.6)."],
            ).write(out / f"table5_paper_vs_jaxdrift{suffix}")
        paths += save_fig(_fig8(spec, view, track, fixed), out / f"fig8_methods{suffix}")
    return paths


def _fig8(spec, view, track, fixed):
    methods = [str(m) for m in view.coords["method"]]
    labels = [METHOD_LABEL.get(m, m) for m in methods]
    lap_sel = np.isin(view.laps, view.learning_laps)
    fig, axes = figure(2, 2, figsize=(13.0, 9.6))
    first_be = int(view.first[methods.index("be_lmpc")]) if "be_lmpc" in methods else None
    plot_lap_convergence(
        view.laps[lap_sel],
        view.lap_var("lap_time")[:, lap_sel],
        labels,
        ax=axes[0, 0],
        first_drift=first_be,
        events=view.events[:, lap_sel],
        title="(a) lap-time convergence",
    )
    crit = final_lap_criterion(view)
    plot_criterion_plane(
        crit["state"],
        crit["rho"],
        labels,
        ax=axes[0, 1],
        events=view.final_event.reshape(-1),
        t_d=view.nominal["t_d"],
        joint=crit["joint"],
        title=r"(b) final lap: joint criterion over $T_{\rm d}$",
    )
    plot_event_raster(
        view.events[:, lap_sel],
        view.laps[lap_sel],
        labels,
        ax=axes[1, 0],
        ylabel="method",
        title="(c) lap outcomes",
    )
    paths, plabels = [], []
    for i, lab in enumerate(labels):
        if view.final_idx[i] >= 0:
            paths.append(view.lap_samples((i,), view.final_idx[i]))
            plabels.append(f"{lab}, lap {view.final_lap[i]}")
    if paths:
        plot_final_trajectories(
            track, paths, plabels, ax=axes[1, 1], title="(d) final recoverable laps"
        )
    fig.suptitle(title(spec, view, "Method ablation", fixed), fontsize=10)
    return fig
