"""One tidy table per study, whatever its kind: a row per instance with every axis, the
first drift lap, why the run stopped, the final lap time, the bound with its status and the
ratio (``instances.csv``; :func:`jaxdrift.instances` returns it as a pandas DataFrame).

The kinds' own tables are cut for reading (a split per value, columns that hold a value);
this one is for pandas or a spreadsheet: one header, one row per instance, the axes as the
study names them (``plant.mu``), numbers in full.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.bound_status import NOT_COMPUTED, SOLVED
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.report.tables import csv_text, instance_bound_status, instance_bounds

# The columns after the axes: name, what it holds (the README's table of them).
COLUMNS = (
    ("first_drift_lap", "first lap detected as a drift (empty: none)"),
    ("stop_reason", "why the run stopped: budget, first_drift, settled or failed"),
    ("laps_done", "laps the run completed"),
    ("final_lap_time_s", "lap time of the final recoverable (last accepted) lap"),
    ("final_state", "state of the last lap driven: Grip, Limit grip, Drift, Rejected"),
    ("lap_time_bound_s", "minimum-time lap of the same plant (empty: see bound_status)"),
    ("bound_status", "solved, failed: <reason> or not computed: <reason>"),
    ("bound_ratio", "final_lap_time_s / lap_time_bound_s"),
)


def axis_columns(view) -> list[tuple[str, str | None]]:
    """``(column, dim)`` of the axes: each swept dim, then the coordinates along it (a
    boundary study's ``point`` carries its axes, learner and round as coordinates)."""
    out = []
    for d in view.dims:
        out.append((d, None))
        for name, c in view.ds.coords.items():
            if name != d and c.dims == (d,):
                out.append((name, d))
    return out


def _value(v):
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return str(v)


def instance_rows(spec, ds) -> tuple[list[str], list[list]]:
    """``(header, rows)`` of the tidy table: one row per instance, C order over the dims."""
    view = StudyView(ds, spec)
    axes = axis_columns(view)
    along = {name: np.asarray(view.ds[name].values) for name, d in axes if d is not None}
    if spec is not None and spec.kind == "boundary" and "learner" in along:
        from jaxdrift.report.boundary import learner_labels

        # by name (``method = grip``), as boundary.csv and boundary_points name it
        along["learner"] = np.asarray(learner_labels(spec))[along["learner"]]
    bound = instance_bounds(view)
    status = instance_bound_status(view)
    per = {
        k: (view.ds[k].transpose(*view.dims).values if k in view.ds else None)
        for k in ("stop_reason", "laps_done")
    }
    rows = []
    for idx, vals in view.instances():
        where = dict(zip(view.dims, idx, strict=True))
        cells = [
            _value(vals[name]) if d is None else _value(along[name][where[d]]) for name, d in axes
        ]
        why = NOT_COMPUTED if status is None else str(status[idx])
        b = float(bound[idx]) if why == SOLVED else float("nan")
        t = float(view.final_time[idx])
        first = int(view.first[idx])
        stop, done = per["stop_reason"], per["laps_done"]
        cells += [
            first if first > 0 else None,
            str(stop[idx]) if stop is not None else "",
            int(done[idx]) if done is not None and done[idx] >= 0 else None,
            t,
            str(view.final_state[idx]),
            b,
            why,
            t / b if np.isfinite(b) else float("nan"),
        ]
        rows.append(cells)
    return [name for name, _ in axes] + [c for c, _ in COLUMNS], rows


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    # 15 digits: every digit a float64 keeps, without the last bit's noise (0.9, not
    # 0.8999999999999999 from a linspace)
    return f"{v:.15g}" if isinstance(v, float) else str(v)


def instances_csv(spec, ds) -> str:
    header, rows = instance_rows(spec, ds)
    return csv_text([header] + [[_cell(v) for v in r] for r in rows])


def write(spec, ds, out: Path) -> list[Path]:
    from jaxdrift.storage import store

    return [store.save_text(instances_csv(spec, ds), Path(out) / "instances.csv")]
