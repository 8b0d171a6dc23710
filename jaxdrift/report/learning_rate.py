"""learning_rate: which controller settings speed learning towards the minimum-time lap.

Every swept axis other than ``mu`` is a factor (e.g. ``controller.N``, ``n_ss``,
``n_ss_laps``, ``q_N``). Per instance: laps needed to reach ``TARGET`` x the bound, the last
lap's time and gap, first drift lap, rejections. Per factor and friction: the main effect
(each level's mean over every other factor) and the learning curves with the other factors
at their defaults.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import matplotlib.ticker as mticker
import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.params import ControllerParams
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.tables import (
    Table,
    fmt_value,
    instance_bound_status,
    instance_bounds,
    instance_name,
    lap_or_none,
    with_bound_status,
)
from jaxdrift.sweep.axes import parse_axis

TARGET = 1.5  # lap time / bound that counts as "learned"


def laps_to(ratio: np.ndarray, laps: np.ndarray, target: float = TARGET) -> int | None:
    """First lap with lap time / bound <= ``target`` (None if never)."""
    hit = np.flatnonzero(np.isfinite(ratio) & (ratio <= target))
    return int(laps[hit[0]]) if hit.size else None


def _default(axis: str, values):
    """The factor's default setting if the grid holds it, else its first value."""
    ax = parse_axis(axis)
    if ax.target == "controller":
        d = getattr(ControllerParams(), ax.field)
        d = float(np.asarray(d)) if not isinstance(d, int) else d
        for v in values:
            if math.isclose(float(v), float(d)):
                return v
    return values[0]


def write(spec, ds, out: Path) -> list[Path]:
    dims = swept_dims(ds, spec.sweep)
    if "mu" not in dims:
        ds = ds.expand_dims(mu=[float(spec.vehicle.get("mu", 0.6))])
        dims = ["mu"] + dims
    factors = [d for d in dims if d != "mu"]
    if not factors:
        raise ValueError("learning_rate: sweep at least one controller setting beside mu")
    # mu first, then the factors, whatever the spec's order
    ordered = {"mu": list(ds["mu"].values), **{f: spec.sweep[f] for f in factors}}
    view = StudyView(ds.transpose("mu", *factors, ...), dataclasses.replace(spec, sweep=ordered))
    laps = view.laps
    last = int(laps[-1])
    lt = view.lap_var("lap_time")
    bound = instance_bounds(view)
    ratio = lt / bound[..., None]
    rows = []
    to_target = np.full(view.shape, np.nan)
    final_ratio = ratio[..., -1]
    status = instance_bound_status(view)
    for idx, vals in view.instances():
        n = laps_to(ratio[idx], laps)
        to_target[idx] = np.nan if n is None else n
        failure = str(view.ds["failure_reason"].values[idx]) if "failure_reason" in view.ds else ""
        rows.append(
            {
                **{d: fmt_value(v) for d, v in vals.items()},
                "to_target": n,
                "t_last": float(lt[idx][-1]),
                "r_last": float(final_ratio[idx]),
                "t_bound": float(bound[idx]),
                "first": lap_or_none(view.first[idx]),
                "n_rejected": int(np.sum(view.events[idx] == "X")),
                "failure": failure,
            }
        )
        with_bound_status(
            rows[-1], None if status is None else status[idx], instance_name(view, vals)
        )
    static = [d for d in factors if parse_axis(d).static]
    n_groups = math.prod(view.ds.sizes[d] for d in static) if static else 1
    compile_note = (
        f"Shape-fixing settings ({', '.join(static)}) give {n_groups} shape groups: "
        "each compiled once, its other settings batched within it."
        if static
        else "No shape-fixing setting is swept: one compile."
    )
    cols = [(d, d, "") for d in view.dims] + [
        ("to_target", f"laps to {TARGET:g} x bound", "d"),
        ("t_last", f"lap {last} (s)", ".2f"),
        ("t_bound", "bound (s)", ".2f"),
        ("r_last", f"lap {last} / bound", ".3f"),
        ("first", "first drift lap", "d"),
        ("n_rejected", "rejected laps", "d"),
        ("failure", "stopped early", ""),
    ]
    paths = Table(
        "Learning rate: every setting",
        header(spec, view, compile_note),
        cols,
        rows,
        ["'-' in laps-to-target: not reached within the budget."],
    ).write(out / "learning_rate_cells")
    effects = _main_effects(view, factors, final_ratio, to_target)
    ecols = [("mu", "mu", ""), ("factor", "setting", ""), ("level", "value", ""),
             ("r_last", f"mean lap {last} / bound", ".3f"),
             ("reached", f"share reaching {TARGET:g} x bound", ".2f"),
             ("to_target", f"mean laps to {TARGET:g} x (where reached)", ".1f"),
             ("spread", f"range of the mean lap-{last} ratio over the values", ".3f")]  # fmt: skip
    paths += Table(
        "Learning rate: main effects",
        header(spec, view, compile_note),
        ecols,
        effects,
        [
            "Each value's mean over every combination of the other settings; "
            "the setting with the largest range matters most."
        ],
    ).write(out / "learning_rate_effects")
    paths += _curves(spec, view, factors, ratio, out / "fig_learning_rate")
    return paths


def _main_effects(view, factors, final_ratio, to_target) -> list[dict]:
    rows = []
    for i, mu in enumerate(view.coords["mu"]):
        for f in factors:
            ax = view.dims.index(f)
            means = []
            block = []
            for j, level in enumerate(view.coords[f]):
                sl = [i] + [slice(None)] * (len(view.dims) - 1)
                sl[ax] = j
                r, n = final_ratio[tuple(sl)], to_target[tuple(sl)]
                means.append(float(np.nanmean(r)) if np.isfinite(r).any() else np.nan)
                block.append(
                    {
                        "mu": fmt_value(mu),
                        "factor": f,
                        "level": fmt_value(level),
                        "r_last": means[-1],
                        "reached": float(np.mean(np.isfinite(n))),
                        "to_target": float(np.nanmean(n)) if np.isfinite(n).any() else np.nan,
                    }
                )
            ok = np.isfinite(means).any()
            spread = float(np.nanmax(means) - np.nanmin(means)) if ok else np.nan
            for b in block:
                b["spread"] = spread
            rows += block
    return rows


def _curves(spec, view, factors, ratio, stem) -> list[Path]:
    """Lap time / bound over laps, one panel per (friction, factor): the factor's values with
    every other factor at its default."""
    mus = view.coords["mu"]
    size = (3.6 * len(factors) + 1.0, 3.0 * len(mus) + 0.8)
    fig, ax = figure(len(mus), len(factors), figsize=size, sharey="row")
    base = {f: list(view.coords[f]).index(_default(f, list(view.coords[f]))) for f in factors}
    for (i, mu), (c, f) in itertools.product(enumerate(mus), enumerate(factors)):
        a = ax[i, c]
        for j, level in enumerate(view.coords[f]):
            idx = tuple([i] + [j if g == f else base[g] for g in factors])
            label = fmt_value(level) + (" (default)" if j == base[f] else "")
            a.plot(view.laps, ratio[idx], marker="o", ms=2, color=f"C{j}", label=label)
        a.axhline(TARGET, color="0.5", ls=":", lw=1.0)
        a.set_title(f"mu {fmt_value(mu)}: {f}", loc="left", fontsize=9)
        a.set_yscale("log")
        # plain ratios at fixed ticks: the log locator labels only 2x10^0-style minor ticks
        a.yaxis.set_major_locator(mticker.FixedLocator([1.0, 1.25, 1.5, 2.0, 3.0, 4.0, 6.0]))
        a.yaxis.set_major_formatter(mticker.FormatStrFormatter("%g"))
        a.yaxis.set_minor_formatter(mticker.NullFormatter())
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
        if i == len(mus) - 1:
            a.set_xlabel("lap")
        if c == 0:
            a.set_ylabel("lap time / bound")
    fig.suptitle(
        title(spec, view, f"Learning rate (others at their defaults; dotted: {TARGET:g} x bound)"),
        fontsize=10,
    )
    return save_fig(fig, stem)
