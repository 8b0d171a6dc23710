"""Answers over the replicates of each cell: the probability of drift within the lap budget
with its 95 % Wilson score interval, the first drift lap's median and range, and the lap
time's mean and spread.

A replicated study (``replicates = K``, :class:`~jaxdrift.sweep.run.Perturbation`) runs K
copies of every cell, replicate 0 as the cell is and replicate k > 0 with one float
parameter multiplied by ``1 + size * z[k]``. Near a boundary the verdict of one run is
decided by numerical noise; over K replicates it is a probability, and the interval says
how well K replicates know it.

Per replicate (the same rule as a boundary study's ``drift_within`` target): 1 where an
accepted lap drifts within the lap budget (at the nominal thresholds, or each cell's own
along a detector axis, as every table reads them), 0 where the run completed without a
failure and did not, and no answer where it failed first or never ran. The lap time is
that of the final recoverable (last accepted) lap, as the summary tables report it.

Pure numpy functions (:func:`wilson_interval`, :func:`summarise`) and their Dataset forms
(:func:`replicate_summary`, :func:`with_summary`), which the reports, the CSVs, the maps,
:class:`~jaxdrift.analysis.study_view.StudyView` and :func:`jaxdrift.relabel` all use.
"""

from __future__ import annotations

import warnings

import numpy as np

REPLICATE = "replicate"
WILSON_Z = 1.959964  # the standard normal's 97.5 % quantile: a two-sided 95 % interval
DECISION = 0.5  # the probability a cell is "undecided" about when its interval holds it
SUMMARY_VARS = ("drift_probability", "drift_probability_lower", "drift_probability_upper",
                "drift_undecided", "drift_count", "replicates_answered",
                "first_drift_lap_median", "first_drift_lap_min", "first_drift_lap_max",
                "lap_time_mean", "lap_time_std")  # fmt: skip


def wilson_interval(k, n, z: float = WILSON_Z):
    """The Wilson score interval ``(lower, upper)`` of a binomial proportion: ``k``
    successes in ``n`` trials (arrays broadcast), NaN where ``n == 0``.

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``, ``p = k/n``. Unlike the
    normal (Wald) interval it is never empty at ``k = 0`` or ``k = n`` and stays in [0, 1].
    """
    k, n = np.asarray(k, np.float64), np.asarray(n, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        z2 = z * z
        centre = (p + z2 / (2 * n)) / (1 + z2 / n)
        half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
        lo, hi = np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)
    # At k = 0 (k = n) the bound is exactly 0 (1); rounding would leave 1e-17 there.
    lo, hi = np.where(k == 0, 0.0, lo), np.where(k == n, 1.0, hi)
    bad = ~(n > 0)
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


def outcomes(first, failure):
    """Per replicate: 1.0 drift within the budget (``first > 0``), 0.0 a run that completed
    without failure (``failure == 0``) and did not drift, NaN no answer."""
    first, failure = np.asarray(first), np.asarray(failure)
    return np.where(first > 0, 1.0, np.where(failure == 0, 0.0, np.nan))


def final_lap_time(lap_time, accepted):
    """The lap time of the final recoverable (last accepted) lap along the last axis
    (laps), NaN where no lap was accepted."""
    lap_time, accepted = np.asarray(lap_time, np.float64), np.asarray(accepted, bool)
    idx = np.max(np.where(accepted, np.arange(accepted.shape[-1]), -1), axis=-1)
    got = np.take_along_axis(lap_time, np.clip(idx, 0, None)[..., None], -1)[..., 0]
    return np.where(idx >= 0, got, np.nan)


def summarise(first, failure, lap_time, axis: int = -1, z: float = WILSON_Z) -> dict:
    """The replicate summary along ``axis`` of per-replicate arrays.

    Args:
        first: first drift lap (int, <= 0 none). failure: failure code (0 completed; any
            other value, or the padding -1, no answer unless it drifted first).
        lap_time: final recoverable lap time (s; NaN where none).
    Returns:
        ``{name: array}`` for every name of :data:`SUMMARY_VARS`, ``axis`` reduced.
    """
    first = np.asarray(first)
    failure = np.moveaxis(np.broadcast_to(np.asarray(failure), first.shape), axis, -1)
    lap_time = np.moveaxis(np.broadcast_to(np.asarray(lap_time, np.float64), first.shape), axis, -1)
    first = np.moveaxis(first, axis, -1)
    y = outcomes(first, failure)
    n = np.sum(np.isfinite(y), axis=-1)
    k = np.nansum(y, axis=-1)
    lo, hi = wilson_interval(k, n, z)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    laps = np.where(first > 0, first, np.nan).astype(np.float64)
    drifted = np.isfinite(laps).any(axis=-1)
    times = np.isfinite(lap_time).sum(axis=-1)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN cell is NaN by definition
        out = {
            "drift_probability": p,
            "drift_probability_lower": lo,
            "drift_probability_upper": hi,
            "drift_undecided": (lo <= DECISION) & (hi >= DECISION),
            "drift_count": k.astype(np.int64),
            "replicates_answered": n.astype(np.int64),
            "first_drift_lap_median": np.where(drifted, np.nanmedian(laps, axis=-1), np.nan),
            "first_drift_lap_min": np.where(drifted, np.nanmin(laps, axis=-1), np.nan),
            "first_drift_lap_max": np.where(drifted, np.nanmax(laps, axis=-1), np.nan),
            "lap_time_mean": np.where(times > 0, np.nanmean(lap_time, axis=-1), np.nan),
            "lap_time_std": np.where(times > 1, np.nanstd(lap_time, axis=-1, ddof=1), np.nan),
        }
    return out


def is_replicated(ds) -> bool:
    """True for a Dataset with a ``replicate`` dim (a replicated study)."""
    return REPLICATE in getattr(ds, "dims", ())


def view_summary(view) -> dict:
    """:func:`summarise` of a :class:`~jaxdrift.analysis.study_view.StudyView` whose dims
    hold ``replicate``: arrays over the view's other dims, in their order."""
    axis = view.dims.index(REPLICATE)
    failure = view.ds["failure"].transpose(*view.dims).values
    return summarise(view.first, failure, view.final_time, axis=axis)


def replicate_summary(view):
    """The replicate summary of a replicated study, given as its
    :class:`~jaxdrift.analysis.study_view.StudyView`, as a Dataset over its cells' dims (CF
    ``units``/``long_name`` on every variable; :data:`SUMMARY_VARS`)."""
    import xarray as xr

    from jaxdrift.sim.results import annotate

    if REPLICATE not in view.dims:
        raise ValueError("no replicate dim: a study with replicates = K >= 2 has one")
    cells = [d for d in view.dims if d != REPLICATE]
    got = view_summary(view)
    out = xr.Dataset(
        {k: (cells, got[k]) for k in SUMMARY_VARS}, coords={d: view.ds[d] for d in cells}
    )
    out.attrs.update(
        replicates=int(view.ds.sizes[REPLICATE]),
        interval="Wilson score, 95 %",
        wilson_z=WILSON_Z,
        decision=DECISION,
    )
    return annotate(out, cells)


def with_summary(ds, view):
    """``ds`` (a replicated study; ``view`` its StudyView) with the variables of
    :func:`replicate_summary` added over its cells' dims, as ``results.nc`` stores them."""
    summary = replicate_summary(view)
    ds = ds.assign({k: summary[k] for k in SUMMARY_VARS})
    ds.attrs.update(interval=summary.attrs["interval"], wilson_z=WILSON_Z)
    return ds


__all__ = ["DECISION", "SUMMARY_VARS", "WILSON_Z", "final_lap_time", "is_replicated", "outcomes",
           "replicate_summary", "summarise", "view_summary", "wilson_interval",
           "with_summary"]  # fmt: skip
