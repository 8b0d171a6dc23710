"""Report of a sensitivity study: the indices with their intervals (``sensitivity.md`` and
``sensitivity.csv``, one row per output and factor, ranked), the samples themselves
(``sensitivity_samples.csv``: each point's group, factors and outputs), both again as one
small NetCDF file without the trajectories (``sensitivity.nc``), and a bar figure per
output with the intervals (``sensitivity.png``/``.pdf``).

Morris factors are ranked by ``mu_star``, Sobol' factors by ``ST``; the table names how
many trajectories or blocks each output kept (a failed run takes its group out).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxdrift.plotting.sensitivity import plot_indices
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import save_fig
from jaxdrift.report.tables import Table, csv_text
from jaxdrift.storage import store

RANK_BY = {"morris": "mu_star", "sobol": "ST"}
# variables of the sidecar file: the design, the outputs and the indices
_SIDECAR = ("sample_x", "factor_value", "output_value", "output_units", "output_meaning",
            "mu_star", "mu_star_conf", "mu_signed", "sigma", "S1", "S1_conf", "ST", "ST_conf",
            "S2", "S2_conf", "groups_used", "index_note", "failure", "first_drift_lap",
            "laps_done", "chunk_failed")  # fmt: skip


def _columns(method: str, second: bool) -> list:
    if method == "morris":
        return [
            ("mu_star", "mu*", ".4g"),
            ("mu_star_conf", "mu* +-", ".2g"),
            ("mu_signed", "mu", ".4g"),
            ("sigma", "sigma", ".4g"),
        ]
    return [
        ("S1", "S1", ".3f"),
        ("S1_conf", "S1 +-", ".2g"),
        ("ST", "ST", ".3f"),
        ("ST_conf", "ST +-", ".2g"),
    ]


def index_rows(spec, ds) -> list[dict]:
    """One row per (output, factor): the indices, the factor's range and its rank."""
    sens = spec.sensitivity
    method = sens["method"]
    key = RANK_BY[method]
    rows = []
    for o in ds["output"].values.tolist():
        ranked = ds[key].sel(output=o).values
        order = np.argsort(-np.nan_to_num(ranked, nan=-np.inf), kind="stable")
        rank = {int(j): r + 1 for r, j in enumerate(order)}
        for j, f in enumerate(ds["factor"].values.tolist()):
            r = sens["ranges"][f]
            row = {"output": o, "units": str(ds["output_units"].sel(output=o).values),
                   "factor": f, "low": r["range"][0], "high": r["range"][1],
                   "scale": r.get("scale", "linear"), "rank": rank[j],
                   "groups_used": int(ds["groups_used"].sel(output=o).values)}  # fmt: skip
            for k, _, _ in _columns(method, False):
                row[k] = float(ds[k].sel(output=o, factor=f).values)
            rows.append(row)
    rows.sort(key=lambda r: (list(ds["output"].values).index(r["output"]), r["rank"]))
    return rows


def header(spec, ds) -> str:
    sens = spec.sensitivity
    what = "trajectories" if sens["method"] == "morris" else "base points"
    conf = f"{sens['confidence']:.0%} bootstrap intervals ({sens['resamples']} resamples)"
    return (
        f"Track `{spec.track}`; {spec.laps} laps; {sens['method']} over "
        f"{ds.sizes['factor']} factors, {sens['samples']} {what}, {ds.sizes['sample']} "
        f"instances, {int(ds.attrs.get('instance_laps', 0))} instance-laps, "
        f"{float(ds.attrs.get('wall_time_s', np.nan)):.0f} s on "
        f"{ds.attrs.get('executor', '?')}; lap times read at lap {sens['lap']}, "
        f"share_above at |beta| > {sens['beta_level_deg']:g} deg; +- columns: {conf}."
    )


def table(spec, ds) -> Table:
    method = spec.sensitivity["method"]
    cols = [("output", "output", ""), ("factor", "factor", ""), ("rank", "rank", "d")]
    cols += _columns(method, False)
    cols += [
        ("low", "low", ".4g"),
        ("high", "high", ".4g"),
        ("scale", "scale", ""),
        ("groups_used", "groups", "d"),
    ]
    notes = [
        f"{o}: {n}"
        for o, n in zip(ds["output"].values.tolist(), ds["index_note"].values.tolist(), strict=True)
        if n
    ]
    if method == "morris":
        notes.append(
            "mu* and mu: change of the output per whole range of the factor (a log "
            "factor: per whole range of its log10); sigma: the effects' spread"
        )
    return Table(
        f"Global sensitivity: {spec.name}", header(spec, ds), cols, index_rows(spec, ds), notes
    )


def samples_csv(ds) -> str:
    factors, outs = ds["factor"].values.tolist(), ds["output"].values.tolist()
    rows = [["sample", "group", *factors, *outs]]
    fv, ov = ds["factor_value"].values, ds["output_value"].values
    for i in range(ds.sizes["sample"]):
        rows.append(
            [i, int(ds["group"].values[i])]
            + [f"{v:.15g}" for v in fv[i]]
            + ["" if not np.isfinite(v) else f"{v:.15g}" for v in ov[i]]
        )
    return csv_text(rows)


def sidecar(ds):
    """The design, outputs and indices without the trajectories (the study's attrs kept)."""
    keep = [v for v in _SIDECAR if v in ds]
    small = ds[keep]
    return small.drop_vars(
        [c for c in small.coords if "step" in small[c].dims or "lap" in small[c].dims]
    )


def runs(ds):
    """The runs alone (dim ``sample``): ``ds`` without the design's and the indices' dims,
    as the per-instance tables read a study."""
    extra = ("output", "factor", "factor_j")
    drop = [v for v in ds.variables if any(d in extra for d in ds[v].dims)]
    return ds.drop_vars(drop)


def draw(spec, ds):
    """One panel per output: the factors ranked, each index with its interval."""
    method = spec.sensitivity["method"]
    outs = ds["output"].values.tolist()
    ncols = min(len(outs), 2)
    nrows = -(-len(outs) // ncols)
    n_f = ds.sizes["factor"]
    fig, axes = figure(nrows, ncols, figsize=(max(5.0, 0.7 * n_f + 2.5) * ncols, 3.6 * nrows))
    for k, o in enumerate(outs):
        ax = axes[k // ncols, k % ncols]
        sub = ds.sel(output=o)
        order = np.argsort(-np.nan_to_num(sub[RANK_BY[method]].values, nan=-np.inf), kind="stable")
        names = [ds["factor"].values[j] for j in order]
        if method == "morris":
            series = [("mu*", sub["mu_star"].values[order], sub["mu_star_conf"].values[order])]
            unit = str(sub["output_units"].values)
            ylabel = f"mu* ({unit} per range)" if unit != "1" else "mu* (per range)"
        else:
            series = [
                ("S1", sub["S1"].values[order], sub["S1_conf"].values[order]),
                ("ST", sub["ST"].values[order], sub["ST_conf"].values[order]),
            ]
            ylabel = "Sobol' index"
        note = str(sub["index_note"].values)
        title = f"{o} ({int(sub['groups_used'].values)} groups)" + (f": {note}" if note else "")
        plot_indices(ax, names, series, title=title, ylabel=ylabel)
    for k in range(len(outs), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    conf = spec.sensitivity["confidence"]
    fig.suptitle(
        f"{spec.name}: {method} indices on {spec.track}, {spec.laps} laps "
        f"({ds.sizes['sample']} instances; bars: {conf:.0%} intervals)",
        fontsize=11,
    )
    return fig


def summary_text(spec, ds) -> str:
    """Each output's ranking in one line: ``max_abs_beta_deg: mu 2.1 +- 0.3, ...``."""
    key = RANK_BY[spec.sensitivity["method"]]
    lines = []
    rows = index_rows(spec, ds)
    for o in ds["output"].values.tolist():
        mine = [r for r in rows if r["output"] == o]
        bits = ", ".join(f"{r['factor']} {r[key]:.3g} +- {r[key + '_conf']:.2g}" for r in mine)
        lines.append(f"{o} ({key}): {bits}")
    return "\n".join(lines)


def write(spec, ds, out: Path) -> list[Path]:
    if "output_value" not in ds or not spec.sensitivity:
        raise ValueError(
            "kind = 'sensitivity' reads a sensitivity study's results (dims "
            "sample, output, factor): run the study first"
        )
    out = Path(out)
    paths = table(spec, ds).write(out / "sensitivity")
    paths.append(store.save_text(samples_csv(ds), out / "sensitivity_samples.csv"))
    small = sidecar(ds)
    small.attrs["sensitivity"] = json.dumps(spec.sensitivity)
    paths.append(store.save_dataset(small, out / "sensitivity.nc"))
    paths += save_fig(draw(spec, ds), out / "sensitivity")
    return paths
