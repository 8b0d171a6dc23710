"""Functions that take a run or study Dataset whole: open one (any schema version) and
relabel its laps at other drift thresholds. Its overview figures in one call:
:func:`jaxdrift.report.overview.overview`.

A run (``jaxdrift run``, ``run.nc``) has dims ``lap`` x ``step``; a study or sweep
(``results.nc``) the swept dims first, then ``lap``, ``step``. Both carry ``s`` and
``time`` as coordinates, so ``ds.beta.sel(lap=8).plot(x="s")`` draws a lap against arc
length. Thresholds are in the units of study specs: ``beta_th`` in degrees, ``r_th`` in
rad/s, ``rho_th`` (-), ``t_d`` in s.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from jaxdrift.analysis.relabel import THRESHOLDS, nominal_thresholds
from jaxdrift.analysis.relabel import relabel as relabel_arrays
from jaxdrift.analysis.study_view import lap_events, swept_dims

# relabel's keyword -> (key of THRESHOLDS, units, long_name)
_THRESHOLD_ARGS = {
    "beta_th": ("beta_th_deg", "deg", "drift threshold on |sideslip|"),
    "r_th": ("r_th", "rad/s", "drift threshold on |yaw rate|"),
    "rho_th": ("rho_th", "1", "drift threshold on rear axle utilisation"),
    "t_d": ("t_d", "s", "drift persistence time T_d"),
}


def open_dataset(path) -> xr.Dataset:
    """Read a run or study file into memory in the current schema (files written by an
    earlier one are upgraded as they are read; see :func:`jaxdrift.sim.results.upgrade`).

    A path that holds no such file is a ValueError that names it (missing, a folder, not
    NetCDF-4, truncated, no laps); what the machine refuses (permissions, I/O) stays an
    OSError, with the file's name."""
    from jaxdrift.sim.results import upgrade

    if not isinstance(path, str | os.PathLike) or not isinstance(os.fspath(path), str):
        raise ValueError(f"path = {path!r}; allowed: a file path (str or os.PathLike)")
    ds = _load(Path(path))
    # Every schema this reads (runs, studies, earlier ones) has laps with these; a foreign
    # file would otherwise be "upgraded" into a run with invented attributes.
    missing = [v for v in ("lap_time", "valid", "beta") if v not in ds.variables]
    if missing or "lap" not in ds.dims:
        what = f"no {', '.join(missing)} variable" if missing else "no lap dimension"
        raise ValueError(f"{path} is not a jaxdrift run or study file ({what})")
    return upgrade(ds)


def _load(path: Path) -> xr.Dataset:
    """:func:`jaxdrift.storage.store.load_dataset`, its HDF5 library's messages made one line
    that names the file."""
    from jaxdrift.storage.store import load_dataset

    if not path.exists():
        raise ValueError(f"{path}: no such file")
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a run or study file")
    try:
        with warnings.catch_warnings():
            # h5netcdf on an HDF5 file that is not NetCDF (no dimension scales) warns of its
            # phony_dims default before the check below names the file
            warnings.filterwarnings("ignore", message=".*phony_dims", category=UserWarning)
            return load_dataset(path)
    except OSError as err:
        if err.errno is not None:  # the system's (EACCES, EIO, ...): not the file's content
            raise OSError(err.errno, os.strerror(err.errno), str(path)) from err
        text = str(err)
        reason = re.sub(r"^Unable to (synchronously )?open file \((.*)\)$", r"\2", text, flags=re.S)
        if "signature not found" in text:
            raise ValueError(
                f"{path} is not a NetCDF-4 (HDF5) file, so no jaxdrift run or study file"
            ) from err
        raise ValueError(f"{path} cannot be read as NetCDF-4 ({reason.strip()})") from err


def nominal(ds) -> dict:
    """The nominal thresholds for ``ds``: the detector defaults, overridden by the
    ``[detector]`` table of the study spec it carries; keys of :data:`THRESHOLDS`."""
    spec = json.loads(ds.attrs.get("spec", "{}") or "{}")
    return nominal_thresholds(spec.get("detector"))


def relabel(ds, beta_th=None, r_th=None, rho_th=None, t_d=None) -> xr.Dataset:
    """Every stored lap of ``ds`` labelled at other drift thresholds.

    Args:
        ds: a run or study Dataset.
        beta_th, r_th, rho_th, t_d: thresholds (deg, rad/s, -, s), each a number or a
            list; None = the nominal value (see :func:`nominal`). A list adds a dim of that
            name, so one call spans a threshold grid.

    Returns:
        a Dataset over the threshold dims given as lists, then the swept dims, then
        ``lap``: ``first_drift_lap`` (-1 none), ``is_drift_lap``, ``drift_duration`` (s)
        and ``event`` (``G``, ``D``, ``X``, ``""`` not driven); every threshold is a
        coordinate (a scalar one where a number was given). A replicated study adds the
        answer over each cell's replicates at each setting, over the threshold and cell
        dims: ``drift_probability`` with its 95 % Wilson bounds, ``drift_undecided``, the
        first drift lap's median/min/max, ``lap_time_mean``/``_std`` (see
        :mod:`jaxdrift.analysis.replicates`).
    """
    from jaxdrift.sim.results import annotate, upgrade

    ds = upgrade(ds)
    dims = swept_dims(ds)
    ds = ds.transpose(*dims, "lap", "step")
    given = {"beta_th": beta_th, "r_th": r_th, "rho_th": rho_th, "t_d": t_d}
    nom = nominal(ds)
    values = {
        k: np.atleast_1d(np.asarray(nom[_THRESHOLD_ARGS[k][0]] if v is None else v, dtype=float))
        for k, v in given.items()
    }
    for k, v in values.items():
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"{k}: expected a number or a 1-D list of numbers")
    listed = [k for k, v in given.items() if v is not None and np.ndim(v) > 0]
    valid = ds["valid"].fillna(False).astype(bool).values
    driven = valid.any(axis=-1)
    accepted = ds["accepted"].fillna(False).astype(bool).values & driven
    laps = ds["lap"].values
    out = relabel_arrays(
        ds["beta"].values,
        ds["r"].values,
        ds["rho_r"].values,
        valid,
        accepted,
        laps,
        float(ds.attrs.get("Ts", 0.05)),
        *(values[k] for k in _THRESHOLD_ARGS),
    )
    thresh_dims = list(_THRESHOLD_ARGS)
    drift = out["is_drift_lap"].astype(bool)
    events = lap_events(driven, accepted, drift)
    data = {
        "first_drift_lap": (thresh_dims + dims, out["first_drift_lap"].astype(np.int64)),
        "is_drift_lap": (thresh_dims + dims + ["lap"], drift),
        "drift_duration": (thresh_dims + dims + ["lap"], out["drift_duration_s"].astype(float)),
        "event": (thresh_dims + dims + ["lap"], events.astype("U1")),
    }
    if "replicate" in dims:  # the answer over each cell's replicates, per threshold setting
        from jaxdrift.analysis.replicates import SUMMARY_VARS, final_lap_time, summarise

        cells = [d for d in dims if d != "replicate"]
        axis = len(thresh_dims) + dims.index("replicate")
        failure = np.broadcast_to(
            ds["failure"].transpose(*dims).values, out["first_drift_lap"].shape
        )
        time = np.broadcast_to(final_lap_time(ds["lap_time"].values, accepted), failure.shape)
        got = summarise(out["first_drift_lap"], failure, time, axis=axis)
        data.update({k: (thresh_dims + cells, got[k]) for k in SUMMARY_VARS})
    coords = {k: (k, values[k]) for k in thresh_dims}
    coords.update({d: ds[d] for d in dims}, lap=ds["lap"])
    res = xr.Dataset(data, coords=coords)
    res = res.isel({k: 0 for k in thresh_dims if k not in listed})
    for k, (_, units, long_name) in _THRESHOLD_ARGS.items():
        res[k].attrs.update(units=units, long_name=long_name)
    res["first_drift_lap"].attrs.update(units="1", long_name="first accepted drift lap (-1 none)")
    res["is_drift_lap"].attrs.update(units="1", long_name="lap holds a sustained drift run")
    res["drift_duration"].attrs.update(units="s", long_name="time in sustained drift")
    res["event"].attrs.update(units="1", long_name="G grip, D drift, X rejected, '' not driven")
    res.attrs["title"] = f"laps relabelled at other drift thresholds ({ds.attrs.get('title')})"
    return annotate(res, dims)


__all__ = ["THRESHOLDS", "nominal", "open_dataset", "relabel"]
