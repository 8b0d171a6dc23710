"""What every study kind's report shares: splitting a study into report units, the header
line and figure title naming track, method(s) and thresholds, and saving figures."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from jaxdrift.analysis.study_view import swept_dims
from jaxdrift.plotting.style import close
from jaxdrift.report.tables import (
    DEFINITIONS,
    SUMMARY_COLS,
    Table,
    dim_cols,
    fmt_value,
    safe,
    summary_rows,
)
from jaxdrift.sim.detector import persistence_samples
from jaxdrift.storage import store

DIM_LABEL = {"mu": r"friction coefficient $\mu$ (-)",
             "lambda_x": r"front drive share $\lambda_x$ (-)", "method": "method"}  # fmt: skip


def split(spec, ds, primary=None, keep=1):
    """Sub-datasets with only ``keep`` swept dims (``primary`` first) and a file suffix.

    Singleton dims are dropped (their value stays a scalar coordinate); the remaining
    extra dims are iterated. A missing ``primary`` is added with the spec's first value.
    A ``replicate`` dim is never split: each sub-dataset keeps every replicate of its cells.
    """
    dims = [d for d in swept_dims(ds, spec.sweep) if d != "replicate"]
    if primary is not None and primary not in dims:
        ds = ds.expand_dims({primary: [spec.sweep.get(primary, ["be_lmpc"])[0]]})
        dims = [primary] + dims
    others = [d for d in dims if d != primary and ds.sizes[d] > 1]
    kept = ([primary] + others[: keep - 1]) if primary else others[:keep]
    singles = [d for d in dims if d not in kept and ds.sizes[d] == 1]
    ds = ds.isel({d: 0 for d in singles})
    multi = [d for d in dims if d not in kept and d not in singles]
    for combo in itertools.product(*(range(ds.sizes[d]) for d in multi)):
        sub = ds.isel(dict(zip(multi, combo, strict=True)))
        # axis names may hold dots (plant.mu): a dot would read as the file's suffix
        suffix = "".join(f"_{d.replace('.', '_')}{safe(sub[d].values.item())}" for d in multi)
        yield suffix, sub


def fixed_values(sub, dims) -> str:
    """``"lambda_x = 0.5"`` for scalar swept coordinates of a split sub-dataset."""
    skip = set(dims) | {"lap", "step", "method"}  # the method is named on its own
    bits = [
        f"{k} = {fmt_value(np.asarray(v.values).item())}"
        for k, v in sub.coords.items()
        if k not in skip and np.ndim(v.values) == 0
    ]
    return ", ".join(bits)


def thresholds_text(nom, dt, tex=False) -> str:
    """The nominal thresholds as text (``tex``: for a figure title)."""
    n = int(persistence_samples(nom["t_d"], dt))
    if tex:
        return (
            rf"$\beta_{{\rm th}}$ = {nom['beta_th_deg']:g}$^\circ$, $r_{{\rm th}}$ = "
            rf"{nom['r_th']:g} rad/s, $\rho_{{\rm th}}$ = {nom['rho_th']:g}, "
            rf"$T_{{\rm d}}$ = {nom['t_d']:.2f} s"
        )
    return (
        f"beta_th = {nom['beta_th_deg']:g} deg, r_th = {nom['r_th']:g} rad/s, "
        f"rho_th = {nom['rho_th']:g}, T_d = {nom['t_d']:.2f} s ({n} samples)"
    )


def _track(spec, view) -> str:
    if "track" in getattr(spec, "sweep", {}):
        return "one per case"  # a track axis: the attrs name only the first chunk's
    return view.ds.attrs.get("track", spec.track)


def header(spec, view, extra="") -> str:
    track = _track(spec, view)
    text = (
        f"Track `{track}`; method(s) `{view.method()}`; detector thresholds "
        f"{thresholds_text(view.nominal, view.dt)}; {spec.laps} laps (1-2 path follower); "
        f"QP backend `{spec.backend}`."
    )
    return text + (f" {extra}" if extra else "")


def title(spec, view, what, extra="") -> str:
    track = _track(spec, view)
    bits = [f"{what}: {track}", view.method()] + ([extra] if extra else [])
    return " | ".join(bits) + "\n" + thresholds_text(view.nominal, view.dt, tex=True)


def save_fig(fig, stem) -> list[Path]:
    """Save ``fig`` as ``stem`` (PNG and PDF, through the store) and release it."""
    paths = store.save_figure(fig, stem)
    close(fig)
    return paths


def dim_label(d, ds=None) -> str:
    """A swept axis as a figure label: with its meaning and units (the coordinate's stored
    ``long_name``/``units``, else the schema's), not its bare name."""
    if d in DIM_LABEL:
        return DIM_LABEL[d]
    from jaxdrift.plotting.style import axis_label
    from jaxdrift.sim.results import axis_meta

    attrs = dict(ds[d].attrs) if ds is not None and d in ds.coords else {}
    if "long_name" not in attrs and axis_meta(d) is not None:
        units, long_name = axis_meta(d)
        attrs = {"long_name": long_name, "units": units}
    return axis_label(d, attrs.get("long_name"), attrs.get("units"))


def write_summary(spec, ds, out: Path, stem: str = "summary") -> list[Path]:
    """The per-instance summary (first drift lap, final lap time, bound and gap, ...) of
    every split of ``ds``: what kinds whose own tables are about something else (detector
    thresholds, reachability) write beside them."""
    from jaxdrift.analysis.study_view import StudyView

    dims = swept_dims(ds, spec.sweep)
    paths = []
    for suffix, sub in split(spec, ds, dims[0] if dims else None):
        view = StudyView(sub, spec)
        fixed = fixed_values(sub, view.dims)
        table = Table(
            "Summary",
            header(spec, view, fixed),
            dim_cols(view) + SUMMARY_COLS,
            summary_rows(view),
            [DEFINITIONS],
        )
        paths += table.write(out / f"{stem}{suffix}")
    return paths


def cell_steering(spec, view) -> dict:
    """Per-cell, per-lap steering measures (:func:`~jaxdrift.analysis.steering.
    steering_activity`) over the view's grid, ``(*grid, lap)``, at the spec's steering-rate
    limit (a swept ``controller.ddelta_max`` is not read per cell)."""
    from jaxdrift.analysis.steering import steering_activity
    from jaxdrift.params import ControllerParams

    rate = float(spec.controller.get("ddelta_max", ControllerParams().ddelta_max))
    ds = view.ds.transpose(*view.dims, "lap", "step")
    return steering_activity(ds["delta"].values, ds["valid"].values, rate, view.dt)
