"""The minimum-time lap read as the closed loop is read: is the optimum a drift, and where.

A bound Dataset (``jaxdrift bound``, ``min_time_lap``) is a function of arc length on a
non-uniform mesh. :func:`in_time` resamples it at the control period, as the closed loop
records a lap, and :func:`optimum_drift` applies the offline drift detector to it with the
same thresholds and persistence, so "the optimum drifts" means what "a lap drifts" means.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxdrift.sim.detector import DetectorParams, detect_lap

_NODE = ("s", "v", "beta", "r", "rho_f", "rho_r", "e_y")


def in_time(ds: xr.Dataset, dt: float = 0.05) -> dict:
    """The optimal lap sampled every ``dt`` seconds from ``t = 0``: ``t`` and ``s, v, beta,
    r, rho_f, rho_r, e_y`` (linear in time between nodes) and ``kappa`` (the centreline
    curvature of the interval the sample lies in)."""
    t_nodes = np.asarray(ds["t"].values, np.float64)
    t = np.arange(0.0, t_nodes[-1], dt)
    out = {"t": t}
    for name in _NODE:
        src = ds["s"].values if name == "s" else ds[name].values
        out[name] = np.interp(t, t_nodes, np.asarray(src, np.float64))
    edges = np.asarray(ds["s"].values, np.float64)
    idx = np.clip(np.searchsorted(edges, out["s"], side="right") - 1, 0, ds.sizes["s_interval"] - 1)
    out["kappa"] = np.asarray(ds["kappa"].values)[idx]
    return out


def segment_of(track, s) -> np.ndarray:
    """Index of the track segment holding each arc length ``s`` (m)."""
    ends = np.cumsum(np.asarray(track.seg_length, np.float64))
    return np.clip(np.searchsorted(ends, np.asarray(s), side="right"), 0, ends.size - 1)


def optimum_drift(
    ds: xr.Dataset, track=None, params: DetectorParams | None = None, dt: float = 0.05
) -> dict:
    """What the drift detector says of a minimum-time lap, with the quantities around it.

    Returns a dict of floats: ``lap_time_s``; ``max_abs_beta_deg`` and where (``s_max_beta``
    m, ``v_at_max_beta`` m/s, ``segment_max_beta`` and its radius ``radius_max_beta`` m,
    inf on a straight, when ``track`` is given); ``drift_lap`` (1 if the detector's sustained
    criterion fires anywhere), ``drift_time_s`` / ``drift_length_m`` (sustained samples, their
    time and arc length), ``member_time_s`` (samples in the drift set, sustained or not),
    ``longest_run_s``; ``time_beta_over_th_s`` (|beta| above the threshold alone);
    ``rho_r_max``, ``rho_f_max``, ``rho_r_mean_corners`` / ``rho_f_mean_corners`` (time
    means over samples on curved segments), ``time_rear_saturated_s`` (rho_r >= 0.99); and
    ``v_min``, ``v_mean``, ``v_max`` (m/s).
    """
    p = DetectorParams() if params is None else params
    x = in_time(ds, dt)
    valid = np.ones_like(x["t"], bool)
    det = detect_lap(
        jnp.asarray(x["beta"]),
        jnp.asarray(x["r"]),
        jnp.asarray(x["rho_r"]),
        jnp.asarray(valid),
        p,
        dt,
    )
    sustained, member = np.asarray(det["sustained"]), np.asarray(det["member"])
    b = np.abs(ds["beta"].values)
    i = int(np.argmax(b))
    corner = x["kappa"] != 0
    out = {
        "lap_time_s": float(ds.attrs.get("lap_time_s", ds["t"].values[-1])),
        "max_abs_beta_deg": math.degrees(float(b[i])), "s_max_beta": float(ds["s"].values[i]),
        "v_at_max_beta": float(ds["v"].values[i]),
        "drift_lap": int(bool(det["is_drift_lap"])),
        "drift_time_s": float(np.sum(sustained) * dt),
        "drift_length_m": float(np.sum(x["v"][sustained]) * dt),
        "member_time_s": float(np.sum(member) * dt),
        "longest_run_s": float(det["longest_run_s"]),
        "time_beta_over_th_s": float(np.sum(np.abs(x["beta"]) > float(p.beta_th_rad)) * dt),
        "rho_r_max": float(np.max(ds["rho_r"].values)),
        "rho_f_max": float(np.max(ds["rho_f"].values)),
        "rho_r_mean_corners": float(np.mean(x["rho_r"][corner])) if corner.any() else math.nan,
        "rho_f_mean_corners": float(np.mean(x["rho_f"][corner])) if corner.any() else math.nan,
        "time_rear_saturated_s": float(np.sum(x["rho_r"] >= 0.99) * dt),
        "v_min": float(np.min(ds["v"].values)), "v_mean": float(np.mean(x["v"])),
        "v_max": float(np.max(ds["v"].values)),
    }  # fmt: skip
    if track is not None:
        seg = int(segment_of(track, out["s_max_beta"]))
        k = float(np.asarray(track.seg_kappa)[seg])
        out["segment_max_beta"] = seg
        out["radius_max_beta"] = abs(1.0 / k) if k else math.inf
    return out


def drift_samples(ds: xr.Dataset, params: DetectorParams | None = None, dt: float = 0.05):
    """``(s, sustained)`` of the time-sampled optimum: where the detector's sustained
    criterion holds, for drawing."""
    p = DetectorParams() if params is None else params
    x = in_time(ds, dt)
    det = detect_lap(
        jnp.asarray(x["beta"]),
        jnp.asarray(x["r"]),
        jnp.asarray(x["rho_r"]),
        jnp.ones(x["t"].shape, bool),
        p,
        dt,
    )
    return x["s"], np.asarray(det["sustained"])


__all__ = ["drift_samples", "in_time", "optimum_drift", "segment_of"]
