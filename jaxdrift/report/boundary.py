"""Report of a boundary study: the sampled map with the boundary drawn, the boundary as
lines (``boundary.nc``, ``boundary.csv``, each vertex with its learner's name), the
interpolated maps (``map.nc``), every evaluated point (``boundary_points.md``/``.csv``:
axes, round, target, first drift lap, stop reason) and a table of what each learner spent
and found (``boundary_summary.md``/``.csv``: a 1-D crossing with the digits its bracket
supports). A point decided on the budget's last lap (its first drift lap is the last one) is
warned about: one lap less reads it as no drift, so a crossing next to it hangs on the
budget.

One learner per combination of the discrete axes; each is drawn in its own panel.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from jaxdrift.plotting.boundary import plot_boundary
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import dim_label, save_fig
from jaxdrift.report.tables import Table
from jaxdrift.storage import store
from jaxdrift.sweep.boundary_lines import (
    boundary_csv,
    boundary_dataset,
    boundary_lines,
    crossings_1d,
    grid_map,
)
from jaxdrift.sweep.boundary_study import boundary_axes
from jaxdrift.sweep.run import expand_grid

VALUE_LABEL = {"drift_within": "drifts within the lap budget (1) or not (0)",
               "first_drift_lap": "first drift lap (laps + 1: none)",
               "bound_ratio": "lap time / minimum-time bound",
               "reachability": "R = v_att / v_grip"}  # fmt: skip
# What the level line is, by target (the level is the map's value along it).
LINE_LABEL = {"drift_within": "drift boundary (p = {level:g})",
              "first_drift_lap": "first drift lap = {level:g}",
              "bound_ratio": "lap time / bound = {level:g}",
              "reachability": "R = {level:g}"}  # fmt: skip
# Targets read from the first drift lap: a point that first drifted on the budget's last
# lap is decided by the budget.
LAP_TARGETS = ("drift_within", "first_drift_lap")


def line_label(target: str, level: float) -> str:
    return LINE_LABEL.get(target, "level {level:g}").format(level=level)


def learner_labels(spec) -> list[str]:
    """One name per learner (a combination of the discrete axes): ``method = be_lmpc``."""
    names_d, rows_d = expand_grid(spec.sweep)
    return [", ".join(f"{n} = {v}" for n, v in zip(names_d, row, strict=True)) for row in rows_d]


def learner_results(spec, ds):
    """Per learner: ``(label, points (n, d), values (n,), rounds (n,), laps driven)``."""
    axes = boundary_axes(spec)
    learner = ds["learner"].values
    out = []
    for li, label in enumerate(learner_labels(spec)):
        at = np.flatnonzero(learner == li)
        P = np.stack([ds[a.name].values[at] for a in axes], axis=1).astype(float)
        laps = int(np.sum(np.maximum(ds["laps_done"].values[at], 0)))
        out.append((label, P, ds["target"].values[at], ds["round"].values[at], laps))
    return axes, out


def last_lap_points(spec, ds) -> np.ndarray:
    """``(point,)`` bool: decided on the budget's last lap (first drift on lap ``laps``)."""
    if spec.boundary["target"] not in LAP_TARGETS or "first_drift_lap" not in ds:
        return np.zeros(ds.sizes["point"], bool)
    return np.asarray(ds["first_drift_lap"].values) == int(spec.laps)


def decimals_for(width: float) -> int:
    """Decimals a value known to within ``width`` is written with: its first significant
    digit (a 0.04-wide bracket: 2, so 0.52; 0.004: 3)."""
    if not np.isfinite(width) or width <= 0:
        return 4
    return max(0, int(-np.floor(np.log10(width))))


def crossing_text(crossing: float, bracket) -> str:
    """``0.52 (bracket [0.5, 0.54])``: the crossing with the digits its bracket supports,
    the bracket's ends as sampled (rounded to the crossing's digits, the ends of a 0.1-wide
    bracket [0.75, 0.85] would both read 0.8)."""
    lo, hi = bracket
    return f"{crossing:.{decimals_for(hi - lo)}f} (bracket [{lo:.6g}, {hi:.6g}])"


def crossings(axes, P, V, level) -> list[dict]:
    """1-D: each crossing of ``level`` with its bracket (the neighbouring points on either
    side, whose midpoint it is) and its text; [] for 2-D."""
    if len(axes) != 1:
        return []
    found = crossings_1d(P[:, 0], V, level)
    return [
        {"crossing": 0.5 * (a + b), "lo": a, "hi": b, "text": crossing_text(0.5 * (a + b), (a, b))}
        for a, b in found
    ]


def _fmt(v) -> str:
    return f"{float(v):.6g}"


def last_lap_warnings(spec, ds, per=None) -> list[str]:
    """One warning per learner with points decided on the budget's last lap, naming them
    and saying which sit next to a 1-D crossing."""
    axes, per = per if per is not None else learner_results(spec, ds)
    late = last_lap_points(spec, ds)
    learner = ds["learner"].values
    b = spec.boundary
    out = []
    for li, (label, P, V, _, _) in enumerate(per):
        mine = late[learner == li]
        if not mine.any():
            continue
        ends = {x for c in crossings(axes, P, V, b["level"]) for x in (c["lo"], c["hi"])}
        where = []
        for p in P[mine]:
            at = ", ".join(f"{a.name} = {_fmt(x)}" for a, x in zip(axes, p, strict=True))
            where.append(
                at + (" (next to the crossing)" if len(axes) == 1 and p[0] in ends else "")
            )
        n = int(mine.sum())
        out.append(
            f"{label}: {n} point{'s' * (n != 1)} decided on the budget's last lap "
            f"(first drift on lap {spec.laps} of {spec.laps}): {'; '.join(where)}; one "
            "lap less reads each as no drift, and points without drift may drift with "
            "more laps, so the boundary near them depends on the lap budget"
        )
    return out


def point_rows(spec, ds) -> tuple[list, list[dict]]:
    """``(columns, rows)`` of every evaluated point: learner, axes, round, target, first
    drift lap, laps driven, stop reason, and whether the budget's last lap decided it."""
    axes = boundary_axes(spec)
    labels = learner_labels(spec)
    late = last_lap_points(spec, ds)
    first = ds["first_drift_lap"].values if "first_drift_lap" in ds else None
    stop = ds["stop_reason"].values.astype(str) if "stop_reason" in ds else None
    done = ds["laps_done"].values if "laps_done" in ds else None
    why = ds["failure_reason"].values.astype(str) if "failure_reason" in ds else None
    rows = []
    for i in range(ds.sizes["point"]):
        row = {"learner": labels[int(ds["learner"].values[i])], "round": int(ds["round"].values[i]),
               "target": float(ds["target"].values[i]),
               "first": (int(first[i]) if first is not None and first[i] > 0 else None),
               "laps": int(done[i]) if done is not None and done[i] >= 0 else None,
               "stop": str(stop[i]) if stop is not None else "",
               "failure": str(why[i]) if why is not None else "",
               "last_lap": "yes" if late[i] else "no"}  # fmt: skip
        row.update({a.name: float(ds[a.name].values[i]) for a in axes})
        rows.append(row)
    cols = (
        [("learner", "learner", "")]
        + [(a.name, a.name, ".6g") for a in axes]
        + [
            ("round", "round", "d"),
            ("target", "target", ".6g"),
            ("first", "first drift lap", "d"),
            ("laps", "laps driven", "d"),
            ("stop", "stop reason", ""),
            ("failure", "failure", ""),
            ("last_lap", "decided on the last lap", ""),
        ]
    )
    return cols, rows


def summary_text(spec, ds) -> str:
    """What the terminal shows after a boundary study: per learner its points, rounds and
    (1-D) crossing with the digits its bracket supports, then the warnings."""
    samplers = json.loads(ds.attrs.get("samplers", "[]"))
    if samplers and samplers[0].get("method") == "band":
        return ""
    axes, per = learner_results(spec, ds)
    b = spec.boundary
    lines = []
    for label, P, V, R, _ in per:
        found = crossings(axes, P, V, b["level"])
        what = (
            (
                f"{line_label(b['target'], b['level'])} at {axes[0].name} = "
                + ", ".join(c["text"] for c in found)
            )
            if found
            else ("no crossing" if len(axes) == 1 else "see boundary.png")
        )
        lines.append(f"{label}: {len(V)} points in {int(R.max(initial=0))} rounds; {what}")
    warn = [w for s in samplers for w in s.get("warnings", [])]
    warn += last_lap_warnings(spec, ds, (axes, per))
    return "\n".join(lines + [f"warning: {w}" for w in warn]) + "\n"


def draw(spec, ds, axs, per=None, samplers=None) -> list:
    """Each learner's sampled map (2-D) or values (1-D) with its boundary into ``axs`` (one
    Axes per learner); returns each learner's ``(lines, artists)``."""
    axes, per = per if per is not None else learner_results(spec, ds)
    samplers = json.loads(ds.attrs.get("samplers", "[]")) if samplers is None else samplers
    b = spec.boundary
    names = [a.name for a in axes]
    late = last_lap_points(spec, ds)
    learner = ds["learner"].values
    out = []
    for li, (label, P, V, R, _) in enumerate(per):
        lines = boundary_lines(axes, P, V, b["level"])
        grid = grid_map(axes, P, V) if len(axes) == 2 else None
        info = samplers[li] if li < len(samplers) else {}
        found = crossings(axes, P, V, b["level"])
        _, _, art = plot_boundary(
            names,
            P,
            V,
            b["level"],
            lines,
            grid=grid,
            ax=axs[li],
            labels=[dim_label(a) for a in names],
            round_of=R,
            value_label=VALUE_LABEL[b["target"]],
            bracket=info.get("bracket"),
            title=f"{label}: {len(V)} points, {R.max(initial=0)} rounds",
            # 1-D: the level is a value, the crossing is the boundary
            line_label=line_label(b["target"], b["level"]) if len(axes) == 2 else None,
            crossing_label=(
                f"{line_label(b['target'], b['level'])}: {axes[0].name} = {found[0]['text']}"
            )
            if found
            else None,
            late=late[learner == li],
            late_label=f"decided on the last lap ({spec.laps})",
        )
        out.append((lines, grid, found, art))
    return out


def write(spec, ds, out: Path) -> list[Path]:
    samplers = json.loads(ds.attrs.get("samplers", "[]"))
    if samplers and samplers[0].get("method") == "band":
        return write_band(spec, ds, out, samplers)
    axes, per = learner_results(spec, ds)
    b = spec.boundary
    level, names = b["level"], [a.name for a in axes]
    paths, lines_ds, maps, csv_parts = [], [], [], []
    n = len(per)
    fig, axs = figure(1, n, figsize=(5.6 * n, 4.4 if len(axes) == 2 else 3.4))
    drawn = draw(spec, ds, axs[0], (axes, per), samplers)
    rows = []
    for li, ((label, _, V, R, laps), (lines, grid, found, _)) in enumerate(
        zip(per, drawn, strict=True)
    ):
        info = samplers[li] if li < len(samplers) else {}
        one = boundary_dataset(axes, lines, level, b["target"])
        lines_ds.append(one.assign_coords(learner=("vertex", np.full(one.sizes["vertex"], li))))
        csv_parts.append((label, boundary_csv(axes, lines)))
        if grid is not None:
            xs, ys, Z = grid
            maps.append(xr.DataArray(Z, dims=names, coords={names[0]: xs, names[1]: ys}))
        first = found[0] if found else {}
        rows.append(
            {
                "learner": label,
                "points": len(V),
                "rounds": int(R.max(initial=0)),
                "laps": laps,
                "failed": int(np.sum(~np.isfinite(V))),
                "lines": len(lines),
                "crossing": first.get("crossing"),
                "crossing:text": first.get("text"),
                "bracket_lo": first.get("lo"),
                "bracket_hi": first.get("hi"),
                "method": info.get("describe", ""),
            }
        )
    paths += save_fig(fig, out / "boundary")
    bds = xr.concat(lines_ds, dim="vertex") if lines_ds else xr.Dataset()
    bds.attrs.update(
        level=level, target=b["target"], learners=json.dumps([r["learner"] for r in rows])
    )
    paths.append(store.save_dataset(bds, out / "boundary.nc"))
    paths.append(store.save_text(_lines_csv(axes, csv_parts), out / "boundary.csv"))
    pcols, prow = point_rows(spec, ds)
    paths += Table(
        "Boundary: evaluated points",
        _head(spec, ds, axes),
        pcols,
        prow,
        [
            "target: the value each learner was told (NaN: no answer); decided on "
            "the last lap: its first drift lap is the budget's last."
        ],
    ).write(out / "boundary_points")
    if maps:
        mds = xr.concat(maps, dim="learner").to_dataset(name="target")
        mds.attrs.update(
            level=level,
            target=b["target"],
            note="linear interpolation of the sampled points (nearest outside "
            "their hull); the points themselves are in results.nc",
        )
        paths.append(store.save_dataset(mds, out / "map.nc"))
    cols = [("learner", "learner", ""), ("points", "points", "d"), ("rounds", "rounds", "d"),
            ("laps", "instance-laps", "d"), ("failed", "no answer", "d"),
            ("lines", "boundary lines", "d"), ("crossing", "crossing", ".6g"),
            ("bracket_lo", "bracket low", ".6g"), ("bracket_hi", "bracket high", ".6g"),
            ("method", "method", "")]  # fmt: skip
    if len(axes) == 2:
        cols = [c for c in cols if c[0] not in ("crossing", "bracket_lo", "bracket_hi")]
    notes = [w for s in samplers for w in s.get("warnings", [])]
    notes += [f"warning: {w}" for w in last_lap_warnings(spec, ds, (axes, per))]
    if len(axes) == 1:
        notes.append(
            "The crossing is the midpoint of its bracket (the neighbouring points on "
            "either side of the level), written with the digits the bracket's width "
            "supports; the CSV holds it in full."
        )
    # Not "boundary": boundary.csv holds the lines.
    paths += Table("Boundary", _head(spec, ds, axes), cols, rows, notes).write(
        out / "boundary_summary"
    )
    return paths


def _head(spec, ds, axes) -> str:
    b = spec.boundary
    occ = ds.attrs.get("slot_occupancy", float("nan"))
    over = " x ".join(
        f"{a.name} in [{a.lo:g}, {a.hi:g}] (resolution {a.resolution:g})" for a in axes
    )
    return (
        f"target {b['target']} at level {b['level']:g} over {over}; budget {b['budget']} "
        f"per learner in rounds of {b['batch']}; {spec.laps} laps, stop "
        f"{', '.join(spec.stop) or 'budget'}; slot occupancy {occ:.1%}"
    )


def _lines_csv(axes, parts) -> str:
    """``boundary.csv``: ``learner,line,<axes>``, the learner by its name (quoted where it
    holds a comma), one row per vertex."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["learner", "line", *(a.name for a in axes)])
    for label, text in parts:
        for line in text.splitlines()[1:]:
            w.writerow([label, *line.split(",")])
    return buf.getvalue()


def _num(v):
    return float("nan") if v is None else float(v)


def write_band(spec, ds, out: Path, samplers) -> list[Path]:
    """A replicated boundary study: per learner the points with their drift probability
    and 95 % Wilson interval (``band_points.md/.csv``), the band's edges with their ranges
    (``band_edges.md/.csv``), a summary (``boundary_summary``) and the probability against
    the axis with the band shaded and each edge's range hatched (``boundary.png``)."""
    from jaxdrift.plotting.sweeps import plot_probability_curve

    (axis,) = boundary_axes(spec)
    b = spec.boundary
    labels = learner_labels(spec)
    n = len(samplers)
    fig, axs = figure(1, n, figsize=(5.8 * n, 3.8))
    points, edges, summary = [], [], []
    laps = np.maximum(ds["laps_done"].values, 0)
    for li, (label, rec) in enumerate(zip(labels, samplers, strict=True)):
        t = {k: np.asarray([_num(v) for v in vals]) for k, vals in rec["points"].items()}
        for i in range(t["x"].size):
            points.append(
                {
                    "learner": label,
                    "x": t["x"][i],
                    "replicates": int(t["replicates"][i]),
                    "n": int(t["n"][i]),
                    "k": int(t["k"][i]),
                    "p": t["p"][i],
                    "lower": t["lower"][i],
                    "upper": t["upper"][i],
                }
            )
        a = axs[0][li]
        what = f"{label}: {t['x'].size} points, {int(t['replicates'].sum())} instances"
        plot_probability_curve(
            t["x"], t["p"], t["lower"], t["upper"], ax=a, xlabel=dim_label(axis.name), title=what
        )
        for q in rec["band"]:
            a.axhline(q, color="0.35", ls="--", lw=0.9)
        found = rec["edges"]
        for e in found:
            lo = axis.lo if e["low"] is None else e["low"]
            hi = axis.hi if e["high"] is None else e["high"]
            a.axvspan(lo, hi, facecolor="none", edgecolor="0.5", hatch="//", lw=0, zorder=0)
            a.axvline(e["estimate"], color="#c0001a", lw=1.2)
            (b0, b1) = e["bracket"]
            edges.append(
                {
                    "learner": label,
                    "level": e["level"],
                    "estimate": e["estimate"],
                    "low": _num(e["low"]),
                    "high": _num(e["high"]),
                    "bracket_lo": b0,
                    "bracket_hi": b1,
                }
            )
        if found:
            a.axvspan(
                found[0]["estimate"], found[-1]["estimate"], color="#f8c8c0", alpha=0.5, zorder=0
            )
        mine = ds["learner"].values == li
        summary.append(
            {
                "learner": label,
                "points": int(t["x"].size),
                "instances": int(t["replicates"].sum()),
                "rounds": int(ds["round"].values[mine].max(initial=0)),
                "laps": int(laps[mine].sum()),
                "failed": int(t["replicates"].sum() - t["n"].sum()),
                "band_lo": found[0]["estimate"] if found else None,
                "band_hi": found[-1]["estimate"] if found else None,
                "crossings": len(found),
                "method": rec.get("describe", ""),
            }
        )
    paths = save_fig(fig, out / "boundary")
    x = axis.name
    head = (
        f"probability of drift within {spec.laps} laps between {b['band'][0]:g} and "
        f"{b['band'][1]:g} over {x} in [{axis.lo:g}, {axis.hi:g}] (resolution "
        f"{axis.resolution:g}); {b['start']} replicates a new point, more while its 95 % "
        f"Wilson interval straddles a level and is wider than +-{b['half_width']:g}, at "
        f"most {spec.replicates}; budget {b['budget']} instances per learner; "
        f"{spec.perturbation['field']} x (1 + {spec.perturbation['size']:g} z_k), seed "
        f"{spec.perturbation['seed']}"
    )
    open_note = (
        "An empty end of an edge's range: no point on that side has a 95 % interval "
        "that excludes the level (showing p < 0.05 takes about 73 of 73 replicates "
        "without a drift), so the edge may lie anywhere out to the axis end."
    )
    cols_p = [("learner", "learner", ""), ("x", x, ".5g"), ("replicates", "replicates", "d"),
              ("n", "replicates_answered", "d"), ("k", "drift_count", "d"),
              ("p", "drift_probability", ".3f"), ("lower", "drift_probability_lower", ".3f"),
              ("upper", "drift_probability_upper", ".3f")]  # fmt: skip
    paths += Table("Band: points", head, cols_p, points).write(out / "band_points")
    cols_e = [("learner", "learner", ""), ("level", "level", ".3g"),
              ("estimate", f"{x} (estimate)", ".5g"), ("low", "range low", ".5g"),
              ("high", "range high", ".5g"), ("bracket_lo", "bracket low", ".5g"),
              ("bracket_hi", "bracket high", ".5g")]  # fmt: skip
    notes = ["The estimate interpolates the estimated probability linearly across the bracket "
             "(the neighbouring points on either side of the level); the range spans the points "
             "around it whose 95 % Wilson interval contains the level, out to the nearest one "
             "whose interval excludes it.", open_note]  # fmt: skip
    paths += Table("Band: edges", head, cols_e, edges, notes).write(out / "band_edges")
    cols_s = [("learner", "learner", ""), ("points", "points", "d"),
              ("instances", "instances", "d"), ("rounds", "rounds", "d"),
              ("laps", "instance-laps", "d"), ("failed", "no answer", "d"),
              ("band_lo", "band from", ".5g"), ("band_hi", "band to", ".5g"),
              ("crossings", "level crossings", "d"), ("method", "method", "")]  # fmt: skip
    warn = [w for s in samplers for w in s.get("warnings", [])]
    multi = [r["learner"] for r in summary if r["crossings"] > 2]
    if multi:
        warn.append(
            f"{', '.join(multi)}: the estimated probability crosses the levels more "
            "than twice; the band spans the outermost crossings (band_edges lists "
            "each)"
        )
    paths += Table("Boundary band", head, cols_s, summary, warn).write(out / "boundary_summary")
    return paths
