"""What a boundary study's stored points answer: the target each instance gives, and the
record of what each learner found.

:func:`targets` reads an instance's target from a stored chunk (``drift_within``,
``first_drift_lap``, ``bound_ratio`` or ``reachability``, NaN where the instance cannot
say): the one rule by which the study tells its learners each round's values
(:mod:`jaxdrift.sweep.boundary_study`) and by which its stored points are read while it
runs or after (``jaxdrift.notebook_data.stored_points``). :func:`sampler_record` and
:func:`band_record` turn a finished learner into the JSON the results carry in their
``samplers`` attribute and the report reads (:mod:`jaxdrift.report.boundary`): its
sentence, a 1-D crossing's bracket, a band's points and edges.

Reading results only: nothing here runs a round, and this module imports no study runner
(the runner imports it). The interpolated maps, level lines and line exports are
:mod:`jaxdrift.sweep.boundary_lines`; the tables and figures, :mod:`jaxdrift.report.boundary`.
"""

from __future__ import annotations

import numpy as np


def targets(spec, ds, track=None) -> np.ndarray:
    """The target of each instance of a chunk Dataset (dim ``instance``), NaN where the
    instance cannot say (it failed before the answer, or a value is missing)."""
    t, laps, lap = spec.boundary["target"], spec.laps, spec.boundary["lap"]
    first = ds["first_drift_lap"].values
    ok = ds["failure"].values == 0
    if t == "drift_within":
        return np.where(first > 0, 1.0, np.where(ok, 0.0, np.nan))
    if t == "first_drift_lap":
        return np.where(first > 0, first.astype(float), np.where(ok, laps + 1.0, np.nan))
    if t == "bound_ratio":
        if "bound_ratio" not in ds or lap not in ds["lap"].values:
            return np.full(ds.sizes["instance"], np.nan)
        return ds["bound_ratio"].sel(lap=lap).values.astype(float)
    from jaxdrift.analysis.reachability import run_reachability

    out = []
    for i in range(ds.sizes["instance"]):
        one = ds.isel(instance=i)
        if lap not in one["lap"].values or not bool(one["valid"].sel(lap=lap).any()):
            out.append(np.nan)
            continue
        r = run_reachability(one.sel(lap=[lap]), track, mu=float(one["plant_mu"]))
        out.append(float(r["R_max"].sel(corner=r.attrs["critical_corner"]).values[0]))
    return np.array(out, float)


def sampler_record(s) -> dict:
    """What the report reads of a boundary sampler (JSON): its method, its sentence, the
    final bracket of a 1-D crossing (``None`` where the ends bracket none) and its warnings."""
    return {
        "method": s.method,
        "describe": s.describe(),
        "bracket": s.bracket,
        "warnings": s.warnings,
    }


def band_record(s) -> dict:
    """What the report reads of a band sampler (JSON): its sentence, points, edges."""
    t = s.table()
    nan = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    return {
        "method": "band",
        "describe": s.describe(),
        "warnings": s.warnings,
        "band": list(s.band),
        "half_width": s.half_width,
        "bracket": None,
        "points": {
            k: [nan(v) if k in ("p", "lower", "upper") else v for v in t[k].tolist()] for k in t
        },
        "edges": [
            {**e, "low": nan(e["low"]), "high": nan(e["high"]), "bracket": list(e["bracket"])}
            for e in s.edges()
        ],
    }
