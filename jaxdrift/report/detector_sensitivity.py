"""Detector sensitivity report: paper Table 3 (first drift lap with one threshold varied,
the others nominal), the relabelled threshold maps as CSV, and their figures.

The stored trajectories are relabelled offline (the controller is not rerun), in one call
over the grid of :func:`~jaxdrift.analysis.relabel.detector_grid`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxdrift.analysis.relabel import THRESHOLDS, detector_grid, nearest_index
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.plotting.heatmaps import plot_first_drift_map, plot_value_map
from jaxdrift.plotting.style import THRESH_SYMBOL, THRESH_TEX, figure
from jaxdrift.report.common import header, save_fig, title
from jaxdrift.report.paper import PAPER_TABLE3
from jaxdrift.report.tables import THRESH_LABEL, Table, csv_text, fmt_value, safe
from jaxdrift.storage import store


def write(spec, ds, out: Path) -> list[Path]:
    """Table 3, the maps CSV and one map figure per instance (up to six), plus the share
    of instances drifting when the study has several."""
    view = StudyView(ds, spec)
    nom = view.nominal
    names = THRESHOLDS
    lists = {
        k: spec.thresholds.get(k, PAPER_TABLE3[k][0] if k in PAPER_TABLE3 else [nom[k]])
        for k in names
    }
    axes, res = detector_grid(view, lists)
    first = res["first_drift_lap"]  # (n_b, n_r, n_rho, n_td, *shape)
    i_nom = {k: nearest_index(axes[k], nom[k]) for k in names}
    inst = list(view.instances())
    inst_label = [", ".join(f"{d} = {fmt_value(v)}" for d, v in vals.items()) for _, vals in inst]

    def sl(**vary):
        """first drift lap with the named thresholds varied, others nominal."""
        ix = tuple(vary.get(k, i_nom[k]) for k in names)
        return first[ix]

    rows, cols = [], [("param", "varied parameter", ""), ("values", "values", "")]
    for j, lab in enumerate(inst_label):
        cols.append((f"i{j}", "first drift lap" + (f" ({lab})" if lab else ""), ""))
    paper_ok = False
    for k in ("beta_th_deg", "rho_th", "t_d", "r_th"):
        if k == "r_th" and k not in spec.thresholds:
            continue
        vals = [float(v) for v in lists[k]]
        row = {"param": THRESH_LABEL[k], "values": ", ".join(f"{v:g}" for v in vals)}
        for j, (idx, _) in enumerate(inst):
            laps = [sl(**{k: nearest_index(axes[k], v)})[idx] for v in vals]
            row[f"i{j}"] = ", ".join(str(int(x)) if x > 0 else "-" for x in laps)
        if (
            k in PAPER_TABLE3
            and np.allclose(vals, PAPER_TABLE3[k][0])
            and len(vals) == len(PAPER_TABLE3[k][0])
        ):
            row["paper"] = ", ".join("-" if x is None else str(x) for x in PAPER_TABLE3[k][1])
            paper_ok = True
        rows.append(row)
    if paper_ok:
        cols.append(("paper", "paper (mu = 0.6, BE-LMPC)", ""))
    held = ", ".join(f"{THRESH_LABEL[k]} = {nom[k]:g}" for k in names)
    t3 = Table(
        "Table 3: first drift lap under detector-threshold changes",
        header(
            spec,
            view,
            "Relabelled offline from stored trajectories (controller not "
            f"rerun); one threshold varied at a time, the others nominal ({held}).",
        ),
        cols,
        rows,
        [
            "'-': no accepted drift lap.",
            f"Grid of the one relabelling call: {len(axes['beta_th_deg'])} x "
            f"{len(axes['r_th'])} x {len(axes['rho_th'])} x {len(axes['t_d'])} "
            "(beta_th x r_th x rho_th x T_d).",
        ],
    )
    paths = t3.write(out / "table3_detector")
    paths += _detector_maps_csv(spec, view, axes, first, i_nom, inst, out)
    lo = int(first[first > 0].min()) if np.any(first > 0) else int(view.laps[-1])
    lap_range = (min(lo, int(view.laps[-1])), int(view.laps[-1]))
    panels = _detector_panels(axes, i_nom, nom)
    for j, (idx, _) in enumerate(inst[:6]):
        fig, ax = figure(1, 3, figsize=(16.5, 5.2))
        for a, (xk, yk, letter) in zip(ax[0], panels, strict=True):
            Z = _slice2(first, names, i_nom, xk, yk)[(..., *idx)]
            plot_first_drift_map(
                axes[xk],
                axes[yk],
                Z,
                lap_range,
                ax=a,
                xlabel=THRESH_TEX[xk],
                ylabel=THRESH_TEX[yk],
                nominal=(nom[xk], nom[yk]),
                title=f"({letter}) {_held_text(names, xk, yk, nom)}",
            )
        lab = inst_label[j]
        fig.suptitle(
            title(spec, view, "Detector sensitivity (first drift lap, relabelled offline)", lab),
            fontsize=10,
        )
        suffix = "" if len(inst) == 1 else "".join(f"_{d}{safe(v)}" for d, v in inst[j][1].items())
        paths += save_fig(fig, out / f"fig_detector_maps{suffix}")
    if len(inst) > 1:
        fig, ax = figure(1, 3, figsize=(16.5, 5.2))
        for a, (xk, yk, letter) in zip(ax[0], panels, strict=True):
            Z = _slice2(first, names, i_nom, xk, yk).reshape(len(axes[xk]), len(axes[yk]), -1)
            plot_value_map(
                axes[xk],
                axes[yk],
                np.mean(Z > 0, axis=-1),
                ax=a,
                xlabel=THRESH_TEX[xk],
                ylabel=THRESH_TEX[yk],
                clabel="fraction of instances with a drift lap",
                vmin=0,
                vmax=1,
                nominal=(nom[xk], nom[yk]),
                fmt="{:.0%}",
                title=f"({letter}) {_held_text(names, xk, yk, nom)}",
            )
        fig.suptitle(
            title(spec, view, f"Detector sensitivity over {len(inst)} instances"), fontsize=10
        )
        paths += save_fig(fig, out / "fig_detector_fraction")
    return paths


def _detector_panels(axes, i_nom, nom):
    return (("beta_th_deg", "rho_th", "a"), ("rho_th", "t_d", "b"), ("r_th", "beta_th_deg", "c"))


def _held_text(names, xk, yk, nom) -> str:
    held = [k for k in names if k not in (xk, yk)]
    return "held: " + ", ".join(f"{THRESH_SYMBOL[k]} = {nom[k]:g}" for k in held)


def _slice2(first, names, i_nom, xk, yk):
    """``first`` with every threshold but ``xk``, ``yk`` at its nominal index, axes
    ``(x, y, *instance)``."""
    ix = tuple(slice(None) if k in (xk, yk) else i_nom[k] for k in names)
    Z = first[ix]
    kept = [k for k in names if k in (xk, yk)]
    return Z if kept == [xk, yk] else np.swapaxes(Z, 0, 1)


def _detector_maps_csv(spec, view, axes, first, i_nom, inst, out) -> list[Path]:
    names = THRESHOLDS
    rows = [list(view.dims) + list(names) + ["first_drift_lap"]]
    seen = set()
    for xk, yk, _ in _detector_panels(axes, i_nom, view.nominal):
        for i in range(len(axes[xk])):
            for j in range(len(axes[yk])):
                ix = {k: i_nom[k] for k in names} | {xk: i, yk: j}
                key = tuple(ix[k] for k in names)
                if key in seen:
                    continue
                seen.add(key)
                for idx, vals in inst:
                    rows.append(
                        [fmt_value(v) for v in vals.values()]
                        + [f"{axes[k][ix[k]]:g}" for k in names]
                        + [int(first[key][idx])]
                    )
    return [store.save_text(csv_text(rows), out / "detector_maps.csv")]
