"""tyre_model: which modelling choices make drift emerge. Tyre law (the Fiala, the magic
formula at several post-peak fall-offs) x speed equation x friction, with the controller's
model matched to the plant or structurally different from it (``plant.tire`` against
``model.tire``).

Per simulated cell: first drift lap, last-lap time against the bound of the same plant,
max |beta|, laps in drift, and where the sustained drift of the last laps lies (the
track segments, with their turn). Cells that differ only in a constant no tyre of theirs
reads (the Fiala at several ``mf_sliding``) were driven once and are listed once.
Figures: lap time and peak sideslip per lap, one panel per (kinematics, mu), and the
lateral force curves of the tyres compared.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims, track_of
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.grid import cell_metrics
from jaxdrift.report.tables import Table, fmt_value, instance_name, with_bound_status

LAST_LAPS = 5  # "where": the sustained drift of the budget's last laps


def _tyre(name: str, sliding) -> str:
    return "fiala" if name == "fiala" else f"MF {fmt_value(sliding)}"


def _cells(ds, dims):
    """``(index, values)`` of each distinct simulated cell (a cell whose tyres read no
    ``mf_sliding`` is listed at its first ``mf_sliding`` only)."""
    seen = set()
    for idx in np.ndindex(*(ds.sizes[d] for d in dims)):
        vals = {d: ds[d].values[i].item() for d, i in zip(dims, idx, strict=True)}
        plant = vals.get("plant.tire", vals.get("tire", "fiala"))
        model = vals.get("model.tire", vals.get("tire", "fiala"))
        sliding = vals.get("mf_sliding", 1.0)
        key = tuple(v for d, v in vals.items() if d != "mf_sliding")
        key += (sliding if "magic_formula" in (plant, model) else None,)
        if key in seen:
            continue
        seen.add(key)
        yield idx, vals, plant, model, sliding


def segment_labels(track) -> list[str]:
    """A short label per segment: its index and turn (``"10 (180 deg, R 1.5)"``)."""
    out = []
    for i, (ell, kap) in enumerate(
        zip(np.asarray(track.seg_length), np.asarray(track.seg_kappa), strict=True)
    ):
        if abs(kap) < 1e-12:
            out.append(f"{i} (straight)")
        else:
            out.append(f"{i} ({math.degrees(kap * ell):+.0f} deg, R {1.0 / abs(kap):.1f})")
    return out


def drift_segments(track, s, sustained) -> list[int]:
    """Segments holding at least 10 % of the sustained-drift samples ``s[sustained]``."""
    pts = np.asarray(s, float)[np.asarray(sustained, bool)]
    if pts.size == 0:
        return []
    seg = np.searchsorted(np.asarray(track.seg_s0), np.mod(pts, float(track.length)), "right") - 1
    counts = np.bincount(seg, minlength=int(track.num_segments))
    return [int(i) for i in np.flatnonzero(counts >= 0.1 * pts.size)]


def write(spec, ds, out: Path) -> list[Path]:
    dims = swept_dims(ds, spec.sweep)
    need = {"kinematics", "mu"}
    if not need <= set(dims) or not ({"tire", "plant.tire"} & set(dims)):
        raise ValueError(
            "tyre_model: sweep kinematics, mu and tire (or plant.tire and "
            "model.tire), optionally mf_sliding"
        )
    view = StudyView(ds.transpose(*dims, ...), spec)
    m = cell_metrics(view)
    track = track_of(ds)
    labels = segment_labels(track)
    sus = np.asarray(view.ds["sustained_drift"].values, bool)
    s_all = np.asarray(view.ds["s"].values, float)
    events = view.events
    rows, curves = [], []
    for idx, vals, plant, model, sliding in _cells(view.ds, view.dims):
        f = int(m["first"][idx])
        tail = slice(max(0, view.laps.size - LAST_LAPS), None)
        where = drift_segments(track, s_all[idx][tail], sus[idx][tail])
        row = {"plant": _tyre(plant, sliding), "model": _tyre(model, sliding),
               "matched": "yes" if plant == model else "no",
               "kinematics": vals["kinematics"], "mu": fmt_value(vals["mu"]),
               "first": f if f > 0 else None, "time": float(m["final_time"][idx]),
               "t_bound": float(m["t_bound"][idx]), "ratio": float(m["ratio"][idx]),
               "beta": float(m["beta"][idx]), "n_drift": int(np.sum(events[idx] == "D")),
               "where": ", ".join(labels[i] for i in where) or "-",
               "rejected": int(m["rejected"][idx]),
               "failure": str(m["failure"][idx])}  # fmt: skip
        status = m["bound_status"]
        rows.append(
            with_bound_status(
                row, None if status is None else status[idx], instance_name(view, vals)
            )
        )
        curves.append((row, view.lap_var("lap_time")[idx], view.lap_var("max_abs_beta_deg")[idx]))
    cols = [("plant", "plant tyre", ""), ("model", "model tyre", ""), ("matched", "matched", ""),
            ("kinematics", "kinematics", ""), ("mu", "mu", ""),
            ("first", "first drift lap", "d"), ("time", "last-lap time (s)", ".2f"),
            ("t_bound", "bound (s)", ".2f"), ("ratio", "time / bound", ".2f"),
            ("beta", "max |beta| (deg)", ".1f"), ("n_drift", "drift laps", "d"),
            ("where", f"drift segments, last {LAST_LAPS} laps", ""),
            ("rejected", "rejected laps", "d"), ("failure", "stopped early", "")]  # fmt: skip
    extra = (
        "MF x: the magic formula with force at full sliding x times its peak (1: no "
        "fall-off). Bound: the minimum-time lap of the same plant."
    )
    paths = Table("Tyre model and drift emergence", header(spec, view, extra), cols, rows).write(
        out / "tyre_model"
    )
    paths += _lap_figure(spec, view, curves, out)
    paths += _tyre_figure(spec, ds, out)
    return paths


def _lap_figure(spec, view, curves, out):
    kins = list(dict.fromkeys(r["kinematics"] for r, _, _ in curves))
    mus = list(dict.fromkeys(r["mu"] for r, _, _ in curves))
    fig, ax = figure(
        2, len(kins) * len(mus), figsize=(4.2 * len(kins) * len(mus), 7.0), sharex=True
    )
    styles = {}
    for row, lt, beta in curves:
        col = kins.index(row["kinematics"]) * len(mus) + mus.index(row["mu"])
        key = (row["plant"], row["model"])
        if key not in styles:
            styles[key] = (f"C{len(styles) % 10}", "-" if row["matched"] == "yes" else ":")
        c, ls = styles[key]
        label = (
            row["plant"] if row["matched"] == "yes" else f"{row['plant']} / model {row['model']}"
        )
        ax[0, col].plot(view.laps, lt, ls=ls, color=c, marker="o", ms=2, label=label)
        ax[1, col].plot(view.laps, beta, ls=ls, color=c)
        if row["first"]:
            ax[0, col].plot(row["first"], lt[row["first"] - 1], "*", color=c, ms=9)
        ax[0, col].set_title(f"{row['kinematics']} kinematics, mu {row['mu']}", fontsize=9)
    # the learning laps, not the path follower's two slow ones, set the scale
    learning = np.concatenate([lt[2:] for _, lt, _ in curves]) if view.laps.size > 2 else None
    for a in ax[0]:
        a.set_ylabel("lap time (s)")
        a.grid(alpha=0.3)
        if learning is not None and np.isfinite(learning).any():
            lo, hi = np.nanmin(learning), np.nanmax(learning)
            a.set_ylim(lo - 0.03 * (hi - lo), hi + 0.03 * (hi - lo))
    for a in ax[1]:
        a.set(xlabel="lap", ylabel="max |beta| (deg)")
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    what = "Tyre model: lap time and peak sideslip (star: first drift lap; dotted: mismatch)"
    fig.suptitle(title(spec, view, what), fontsize=10)
    return save_fig(fig, out / "fig_tyre_model")


def _tyre_figure(spec, ds, out):
    import jax
    import jax.numpy as jnp

    from jaxdrift.params import VehicleParams
    from jaxdrift.vehicle.model import VehicleModel
    from jaxdrift.vehicle.ops import JAX

    slidings = (
        [float(v) for v in np.atleast_1d(ds["mf_sliding"].values)]
        if ("mf_sliding" in ds.dims)
        else [1.0]
    )
    alpha = jnp.radians(jnp.linspace(-100.0, 100.0, 801))
    fig, ax = figure(1, 1, figsize=(6.4, 4.0))
    a = ax[0, 0]
    for k, (tire, sliding) in enumerate(
        [("fiala", 1.0)] + [("magic_formula", s) for s in slidings]
    ):
        p = VehicleParams(mf_sliding=sliding, model=VehicleModel(tire))
        Fz = float(p.m * p.g * p.lf / (p.lf + p.lr))
        lateral = partial(
            p.model.tire_law.lateral, JAX, Fz=Fz, Fx=0.0, mu=1.0, c_alpha=p.c_alpha_r, p=p
        )
        Fy = jax.vmap(lambda al, f=lateral: f(al))(alpha)
        a.plot(np.degrees(alpha), -np.asarray(Fy) / Fz, color=f"C{k}", label=_tyre(tire, sliding))
    a.axvspan(90, 100, color="0.9")
    a.axvspan(-100, -90, color="0.9")
    a.set(
        xlabel="rear slip angle (deg)",
        ylabel="-F_y / (mu F_z)",
        title="Lateral force of the tyre laws (mu = 1, Fx = 0; grey: past 90 deg)",
    )
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    return save_fig(fig, out / "fig_tyre_curves")
