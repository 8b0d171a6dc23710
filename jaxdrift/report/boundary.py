"""Report of a boundary study: the sampled map with the boundary drawn, the boundary as
lines (``boundary.nc``, ``boundary.csv``), the interpolated maps (``map.nc``) and a table
of what each learner spent and found (``boundary_summary.md``/``.csv``).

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
    grid_map,
)
from jaxdrift.sweep.boundary_study import boundary_axes
from jaxdrift.sweep.run import expand_grid

VALUE_LABEL = {"drift_within": "drifts within the lap budget (1) or not (0)",
               "first_drift_lap": "first drift lap (laps + 1: none)",
               "bound_ratio": "lap time / minimum-time bound",
               "reachability": "R = v_att / v_grip"}  # fmt: skip


def learner_results(spec, ds):
    """Per learner: ``(label, points (n, d), values (n,), rounds (n,), laps driven)``."""
    axes = boundary_axes(spec)
    names_d, rows_d = expand_grid(spec.sweep)
    learner = ds["learner"].values
    out = []
    for li, row in enumerate(rows_d):
        at = np.flatnonzero(learner == li)
        P = np.stack([ds[a.name].values[at] for a in axes], axis=1).astype(float)
        label = ", ".join(f"{n} = {v}" for n, v in zip(names_d, row, strict=True))
        laps = int(np.sum(np.maximum(ds["laps_done"].values[at], 0)))
        out.append((label, P, ds["target"].values[at], ds["round"].values[at], laps))
    return axes, out


def write(spec, ds, out: Path) -> list[Path]:
    axes, per = learner_results(spec, ds)
    b = spec.boundary
    level, names = b["level"], [a.name for a in axes]
    samplers = json.loads(ds.attrs.get("samplers", "[]"))
    paths, lines_ds, maps, csv_parts = [], [], [], []
    n = len(per)
    fig, axs = figure(1, n, figsize=(5.6 * n, 4.4 if len(axes) == 2 else 3.4))
    rows = []
    for li, (label, P, V, R, laps) in enumerate(per):
        lines = boundary_lines(axes, P, V, level)
        grid = grid_map(axes, P, V) if len(axes) == 2 else None
        info = samplers[li] if li < len(samplers) else {}
        plot_boundary(names, P, V, level, lines, grid=grid, ax=axs[0][li],
                      labels=[dim_label(a) for a in names], round_of=R,
                      value_label=VALUE_LABEL[b["target"]], bracket=info.get("bracket"),
                      title=f"{label}: {len(V)} points, {R.max(initial=0)} rounds")  # fmt: skip
        one = boundary_dataset(axes, lines, level, b["target"])
        lines_ds.append(one.assign_coords(learner=("vertex", np.full(one.sizes["vertex"], li))))
        csv_parts.append((li, boundary_csv(axes, lines)))
        if grid is not None:
            xs, ys, Z = grid
            maps.append(xr.DataArray(Z, dims=names, coords={names[0]: xs, names[1]: ys}))
        crossing = [float(np.asarray(ln).ravel()[0]) for ln in lines] if len(axes) == 1 else []
        rows.append({"learner": label, "points": len(V), "rounds": int(R.max(initial=0)),
                     "laps": laps, "failed": int(np.sum(~np.isfinite(V))),
                     "lines": len(lines),
                     "crossing": crossing[0] if crossing else None,
                     "method": info.get("describe", "")})  # fmt: skip
    paths += save_fig(fig, out / "boundary")
    bds = xr.concat(lines_ds, dim="vertex") if lines_ds else xr.Dataset()
    bds.attrs.update(level=level, target=b["target"], learners=json.dumps([r["learner"]
                     for r in rows]))  # fmt: skip
    paths.append(store.save_dataset(bds, out / "boundary.nc"))
    header = ["learner," + c.splitlines()[0] for _, c in csv_parts[:1]]
    body = [f"{li}," + line for li, c in csv_parts for line in c.splitlines()[1:]]
    paths.append(store.save_text("\n".join(header + body) + "\n", out / "boundary.csv"))
    if maps:
        mds = xr.concat(maps, dim="learner").to_dataset(name="target")
        mds.attrs.update(level=level, target=b["target"],
                         note="linear interpolation of the sampled points (nearest outside "
                         "their hull); the points themselves are in results.nc")  # fmt: skip
        paths.append(store.save_dataset(mds, out / "map.nc"))
    cols = [("learner", "learner", ""), ("points", "points", "d"), ("rounds", "rounds", "d"),
            ("laps", "instance-laps", "d"), ("failed", "no answer", "d"),
            ("lines", "boundary lines", "d"), ("crossing", "crossing", ".4f"),
            ("method", "method", "")]  # fmt: skip
    if len(axes) == 2:
        cols.remove(("crossing", "crossing", ".4f"))
    occ = ds.attrs.get("slot_occupancy", float("nan"))
    head = (f"target {b['target']} at level {level:g} over "
            f"{' x '.join(f'{a.name} in [{a.lo:g}, {a.hi:g}] (resolution {a.resolution:g})' for a in axes)}"  # noqa: E501
            f"; budget {b['budget']} per learner in rounds of {b['batch']}; {spec.laps} laps"
            f", stop {', '.join(spec.stop) or 'budget'}; slot occupancy {occ:.1%}")  # fmt: skip
    notes = [w for s in samplers for w in s.get("warnings", [])]
    # Not "boundary": boundary.csv holds the lines.
    paths += Table("Boundary", head, cols, rows, notes).write(out / "boundary_summary")
    return paths
