"""envelope_grid: two controller thresholds at a time (they change the driving), beside the
offline detector thresholds (they change only the label) of the nominal-controller cell.

The spec sweeps friction and two ``controller.<field>`` axes; the first two controller axes
are the grid, any other axis (friction) gives one set of tables and figures per value.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import StudyView, swept_dims
from jaxdrift.params import ControllerParams
from jaxdrift.plotting.heatmaps import plot_first_drift_map
from jaxdrift.plotting.style import figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.grid import write_grid
from jaxdrift.report.tables import Table, fmt_value, safe


def _axes(spec, ds):
    ctrl = [d for d in swept_dims(ds, spec.sweep) if d.startswith("controller.")]
    if len(ctrl) < 2:
        raise ValueError(
            f"envelope_grid: sweep two controller.<field> axes (found {ctrl or 'none'})"
        )
    return ctrl[0], ctrl[1]


def write(spec, ds, out: Path) -> list[Path]:
    x, y = _axes(spec, ds)
    paths = write_grid(spec, ds, out, "envelope", "Controller envelope thresholds", x, y)
    return paths + _detector_maps(spec, ds, out, x, y)


def _nominal_index(values, field):
    default = float(getattr(ControllerParams(), field))
    return int(np.argmin(np.abs(np.asarray(values, float) - default)))


def _detector_maps(spec, ds, out, x, y):
    """First drift lap of the cell nearest the default controller, relabelled over the
    spec's [thresholds] grid (beta_th x rho_th at the nominal r_th and T_d)."""
    dims = swept_dims(ds, spec.sweep)
    others = [d for d in dims if d not in (x, y)]
    sel = {x: _nominal_index(ds[x].values, x.split(".", 1)[1]),
           y: _nominal_index(ds[y].values, y.split(".", 1)[1])}  # fmt: skip
    cell = ds.isel(sel)
    beta = spec.thresholds.get("beta_th_deg", list(np.linspace(4.0, 16.0, 7)))
    rho = spec.thresholds.get("rho_th", list(np.linspace(0.6, 1.0, 9)))
    paths, rows = [], []
    combos = list(itertools.product(*(range(cell.sizes[d]) for d in others)))
    fig, ax = figure(1, max(len(combos), 1), figsize=(5.4 * max(len(combos), 1), 4.4))
    for k, combo in enumerate(combos):
        sub = cell.isel(dict(zip(others, combo, strict=True)))
        view = StudyView(sub, spec)
        nom = view.nominal
        grid = view.relabel_grid(beta, [nom["r_th"]], rho, [nom["t_d"]])["first_drift_lap"]
        first = grid[:, 0, :, 0]  # (beta, rho)
        label = ", ".join(f"{d} = {fmt_value(sub[d].values.item())}" for d in others)
        plot_first_drift_map(
            beta,
            rho,
            first,
            (3, int(view.laps.max())),
            ax=ax[0, k],
            xlabel=r"$\beta_{\rm th}$ (deg)",
            ylabel=r"$\rho_{\rm th}$ (-)",
            nominal=(nom["beta_th_deg"], nom["rho_th"]),
            title=f"detector thresholds, {label}",
        )
        for i, b in enumerate(beta):
            for j, r in enumerate(rho):
                f = int(first[i, j])
                rows.append({"case": label, "beta": b, "rho": r, "first": f if f > 0 else None})
    cx, cy = (fmt_value(ds[d].values[sel[d]]) for d in (x, y))
    what = f"Detector relabelling of the default-controller cell ({x} = {cx}, {y} = {cy})"
    view = StudyView(cell.isel({d: 0 for d in others}), spec)
    fig.suptitle(title(spec, view, what), fontsize=10)
    paths += save_fig(fig, out / "fig_envelope_detector")
    cols = [("case", "case", ""), ("beta", "beta_th (deg)", ".1f"), ("rho", "rho_th", ".2f"),
            ("first", "first drift lap", "d")]  # fmt: skip
    paths += Table(
        what,
        header(spec, view),
        cols,
        rows,
        [
            "Detector thresholds only relabel the stored laps; the controller "
            "thresholds on the other maps change what is driven."
        ],
    ).write(out / f"envelope_detector{safe('')}")
    return paths
