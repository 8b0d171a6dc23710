"""learner_gates: which controller settings gate the learner (a factorial over any axes).

Per cell: lap times against the bound, first drift lap, peak sideslip and the steering
measures of :mod:`jaxdrift.analysis.steering`. Per factor: its main effect (the mean over
the other factors at each level) and the largest change of any lap time between cells that
differ in that factor alone, so a factor that changes nothing is seen to change nothing
(0 s: the same laps to the bit).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import cell_steering, header, save_fig, title
from jaxdrift.report.tables import (
    Table,
    fmt_value,
    instance_bound_status,
    instance_bounds,
    instance_name,
    lap_or_none,
    with_bound_status,
)


def _mean(a) -> float:
    a = np.asarray(a, np.float64)
    return float(np.mean(a[np.isfinite(a)])) if np.isfinite(a).any() else float("nan")


def _best(lt) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.nanmin(np.where(np.isfinite(lt), lt, np.nan), axis=-1)


def write(spec, ds, out: Path) -> list[Path]:
    view = StudyView(ds, spec)
    dims = [d for d in view.dims if view.ds.sizes[d] > 1]
    if not dims:
        raise ValueError("learner_gates: sweep at least one axis with two values or more")
    laps = view.laps
    lt = view.lap_var("lap_time")
    bound = instance_bounds(view)
    steer = cell_steering(spec, view)
    best = _best(lt)
    last = int(laps[-1])
    rows = []
    status = instance_bound_status(view)
    for idx, vals in view.instances():
        rows.append(
            {
                **{d: fmt_value(v) for d, v in vals.items() if d in dims},
                "t_bound": float(bound[idx]),
                "t_last": float(lt[idx][-1]),
                "r_last": float(lt[idx][-1] / bound[idx]),
                "best": float(best[idx]),
                "r_best": float(best[idx] / bound[idx]),
                "first": lap_or_none(view.first[idx]),
                "n_drift": int(np.sum(view.events[idx] == "D")),
                "n_rejected": int(np.sum(view.events[idx] == "X")),
                "beta": float(np.nanmax(view.lap_var("max_abs_beta_deg")[idx])),
                "at_rate": float(steer["at_rate_fraction"][idx][-1]),
            }
        )
        with_bound_status(
            rows[-1], None if status is None else status[idx], instance_name(view, vals)
        )
    cols = [(d, d, "") for d in dims] + [
        ("t_bound", "bound (s)", ".3f"),
        ("t_last", f"lap {last} (s)", ".2f"),
        ("r_last", f"lap {last} / bound", ".3f"),
        ("best", "best lap (s)", ".2f"),
        ("r_best", "best / bound", ".3f"),
        ("first", "first drift lap", "d"),
        ("n_drift", "drift laps", "d"),
        ("n_rejected", "rejected laps", "d"),
        ("beta", "peak |beta| (deg)", ".1f"),
        ("at_rate", f"steps at the steering-rate limit, lap {last}", ".2f"),
    ]
    paths = Table("Learner gates: every cell", header(spec, view), cols, rows).write(
        out / "learner_gates_cells"
    )
    paths += Table(
        "Learner gates: each factor",
        header(spec, view),
        *_effects(view, dims, lt, best, bound, steer),
    ).write(out / "learner_gates_factors")
    paths += _figure(spec, view, dims, lt, bound, steer, out)
    return paths


def _effects(view, dims, lt, best, bound, steer):
    """Main effect of each factor and the largest lap-time change it alone causes."""
    grid = list(view.dims)
    drift = np.asarray(view.first) > 0
    rows = []
    for d in dims:
        ax = grid.index(d)
        vals = view.coords[d]
        diffs = []
        for a, b in itertools.combinations(range(len(vals)), 2):
            ta, tb = np.take(lt, a, axis=ax), np.take(lt, b, axis=ax)
            both = np.isfinite(ta) & np.isfinite(tb)
            diffs.append(float(np.max(np.abs(ta - tb)[both])) if both.any() else np.nan)
        for k, v in enumerate(vals):
            sel = lambda a, k=k, ax=ax: np.take(a, k, axis=ax)  # noqa: E731
            rows.append(
                {
                    "factor": d,
                    "level": fmt_value(v),
                    "r_best": _mean(sel(best / bound)),
                    "r_last": _mean(sel(lt[..., -1] / bound)),
                    "drifting": int(np.sum(sel(drift))),
                    "cells": int(sel(drift).size),
                    "at_rate": _mean(sel(steer["at_rate_fraction"][..., -1])),
                    "change": max(diffs) if k == 0 and diffs else None,
                }
            )
    cols = [("factor", "factor", ""), ("level", "level", ""),
            ("r_best", "mean best / bound", ".3f"), ("r_last", "mean last lap / bound", ".3f"),
            ("drifting", "cells with a drift lap", "d"), ("cells", "cells", "d"),
            ("at_rate", "mean steps at the rate limit, last lap", ".2f"),
            ("change", "largest lap-time change from this factor alone (s)", ".3g")]  # fmt: skip
    notes = [
        "Means over every other factor at this level. The last column compares cells "
        "that differ in this factor alone: 0 means the laps are the same to the bit."
    ]
    return cols, rows, notes


def _figure(spec, view, dims, lt, bound, steer, out) -> list[Path]:
    fig, ax = figure(1, 2, figsize=(12.0, 4.6))
    first, rest = dims[0], dims[1:]
    colors = {v: f"C{k}" for k, v in enumerate(view.coords[first])}
    for idx, vals in view.instances():
        c = colors[vals[first]]
        ax[0, 0].plot(view.laps, lt[idx] / bound[idx], color=c, lw=0.9, alpha=0.8)
        ax[0, 1].plot(view.laps, steer["at_rate_fraction"][idx], color=c, lw=0.9, alpha=0.8)
    for v, c in colors.items():
        ax[0, 0].plot([], [], color=c, label=f"{first} = {fmt_value(v)}")
    ax[0, 0].legend(fontsize=8)
    ax[0, 0].set(
        xlabel="lap",
        ylabel="lap time / minimum-time lap",
        title=f"(a) every cell, coloured by {first}",
    )
    ax[0, 1].set(
        xlabel="lap",
        ylabel="fraction of steps",
        ylim=(-0.02, 1.02),
        title="(b) steps at the steering-rate limit",
    )
    for x in ax.ravel():
        x.grid(alpha=0.3)
    other = ", ".join(rest) if rest else "-"
    fig.suptitle(
        title(spec, view, f"Learner gates ({len(dims)} factors; also varied: {other})"), fontsize=10
    )
    return save_fig(fig, out / "fig_learner_gates")
