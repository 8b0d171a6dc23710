"""Per-lap trajectories and metrics of one run as a labelled dataset (SPEC section 4).

``run_to_dataset`` turns a :class:`~jaxdrift.sim.laps.RunResult` (global samples plus lap
index ranges) into an ``xarray.Dataset`` with dims ``lap`` x ``step``: every lap padded to
the longest one (float NaN, bool False, int -1), axle forces from one jitted vmapped
``axle_forces`` call, the offline detector from one ``detect_laps`` call, and the per-lap
metrics the paper reports. ``lap_table`` renders the headline columns as Markdown.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from importlib import metadata

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim.detector import DetectorParams, detect_laps, first_drift_lap
from jaxdrift.track.geometry import Track
from jaxdrift.vehicle.plant import axle_forces

FORCE_KEYS = (
    "a_x",
    "Fxf",
    "Fxr",
    "Fyf",
    "Fyr",
    "Fzf",
    "Fzr",
    "rho_f",
    "rho_r",
    "alpha_f",
    "alpha_r",
)
_VERSION_PACKAGES = ("jaxdrift", "jax", "numpy", "xarray", "clarabel", "qpsolvers")
_BUCKET = 4096  # samples; pads K so runs of similar length share one compiled kernel

# name -> (units, long_name)
_TRAJ_META = {
    "X": ("m", "global x position"),
    "Y": ("m", "global y position"),
    "psi": ("rad", "yaw angle"),
    "v": ("m/s", "speed"),
    "r": ("rad/s", "yaw rate"),
    "beta": ("rad", "sideslip angle"),
    "a_cmd": ("m/s^2", "commanded longitudinal acceleration"),
    "delta": ("rad", "front steering angle"),
    "a_x": ("m/s^2", "realised longitudinal acceleration"),
    "Fxf": ("N", "front axle longitudinal force"),
    "Fxr": ("N", "rear axle longitudinal force"),
    "Fyf": ("N", "front axle lateral force"),
    "Fyr": ("N", "rear axle lateral force"),
    "Fzf": ("N", "front axle normal load"),
    "Fzr": ("N", "rear axle normal load"),
    "rho_f": ("1", "front axle combined utilisation"),
    "rho_r": ("1", "rear axle combined utilisation"),
    "alpha_f": ("rad", "front slip angle"),
    "alpha_r": ("rad", "rear slip angle"),
    "s": ("m", "arc length in the lap's frame"),
    "e_y": ("m", "lateral offset from the centreline (left positive)"),
    "time": ("s", "time since the lap's first sample"),
    "in_drift_set": ("1", "sample in the drift set D (eq. 14)"),
    "sustained_drift": ("1", "sample of a drift-set run lasting at least T_d"),
    "qp_status": ("1", "QPStatus code, -1 where no QP was solved"),
    "mode": ("1", "0 follower, 1 MPC, 2 fallback follower, -1 padding"),
    "valid": ("1", "real sample (False = padding)"),
}
_LAP_META = {
    "lap_time": ("s", "lap time, finish-line crossings interpolated"),
    "accepted": ("1", "whole-lap acceptance"),
    "event": ("1", "G grip, D drift, X rejected"),
    "eta": ("1", "envelope level used on the lap (NaN for path-following laps)"),
    "max_abs_beta_deg": ("deg", "maximum |sideslip|"),
    "rms_beta_deg": ("deg", "root-mean-square sideslip"),
    "max_abs_r": ("rad/s", "maximum |yaw rate|"),
    "max_rho_r": ("1", "maximum rear axle utilisation"),
    "max_rho_f": ("1", "maximum front axle utilisation"),
    "v_max": ("m/s", "peak speed"),
    "v_min": ("m/s", "minimum speed"),
    "v_std": ("m/s", "speed standard deviation"),
    "min_track_margin": ("m", "minimum of half_width - |e_y|"),
    "fail_fraction": ("1", "fraction of lap samples whose MPC QP failed"),
    "drift_duration": ("s", "total time in sustained drift-set membership"),
    "drift_fraction": ("1", "fraction of lap samples in sustained drift"),
    "reject_reason": ("1", "acceptance rules that failed, empty if accepted"),
    "n_steps": ("1", "control samples in the lap"),
    "sample_start": ("1", "index of the lap's first sample in the run"),
}


def _forces_impl(X, U, vp):
    return jax.vmap(axle_forces, in_axes=(0, 0, None))(X, U, vp)


_forces = jax.jit(_forces_impl)


def sample_forces(X, U, vp: VehicleParams) -> dict:
    """``axle_forces`` at every sample (numpy), ``X (K, 6)``, ``U (K, 2)`` -> dict of (K,).

    K is padded up to a multiple of 4096 so runs of similar length reuse one compile.
    """
    K = X.shape[0]
    n = max(_BUCKET, -(-K // _BUCKET) * _BUCKET)
    Xp = np.zeros((n, 6))
    Up = np.zeros((n, 2))
    Xp[:K], Up[:K] = X, U
    F = _forces(jnp.asarray(Xp), jnp.asarray(Up), vp)
    return {k: np.asarray(F[k])[:K] for k in FORCE_KEYS}


def _params_dict(p) -> dict:
    out = {}
    for f in fields(p):
        val = np.asarray(getattr(p, f.name))
        out[f.name] = val.item() if val.ndim == 0 else val.tolist()
    return out


def _versions() -> dict:
    out = {}
    for name in _VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _pad(values, starts, ends, T, fill):
    """Gather global samples ``values (K, ...)`` into ``(n_laps, T)`` with ``fill`` padding."""
    out = np.full((len(starts), T), fill, dtype=np.asarray(values).dtype)
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        out[i, : b - a] = values[a:b]
    return out


def _masked(op, a, valid, empty):
    # Reduction over valid samples only; NaN inside a lap propagates (non-finite lap).
    return np.where(valid.any(axis=1), op(np.where(valid, a, empty), axis=1), np.nan)


def run_to_dataset(
    result,
    vp: VehicleParams,
    cp: ControllerParams,
    track: Track,
    detector: DetectorParams | None = None,
    config: dict | None = None,
) -> xr.Dataset:
    """Per-lap padded trajectories and metrics of one run.

    Args:
        result: a ``RunResult`` of ``run_laps``.
        vp, cp: the parameters the run used (scalar leaves).
        track: the track it ran on.
        detector: drift thresholds for ``in_drift_set``, ``sustained_drift`` and events;
            None = the nominal ``DetectorParams()``.
        config: extra JSON-serialisable settings stored under ``config["run"]``.

    Returns:
        Dataset with dims ``lap`` (coordinate 1..n) and ``step``; trajectory variables
        ``(lap, step)``, per-lap metrics ``(lap,)``, scalar ``first_drift_lap`` (-1 when no
        accepted lap is a drift lap). Units and long names are in each variable's attrs.
    """
    detector = DetectorParams() if detector is None else detector
    starts = np.asarray(result.lap_start, dtype=np.int64)
    ends = np.asarray(result.lap_end, dtype=np.int64)
    n_laps = len(result.lap_time)
    n_steps = ends - starts
    T = max(int(n_steps.max()) if n_laps else 0, 1)
    L, Ts, half_width = float(track.length), float(cp.Ts), float(track.half_width)
    laps = np.arange(1, n_laps + 1)

    X = np.asarray(result.X, dtype=np.float64)
    U = np.asarray(result.U, dtype=np.float64)
    glob = {name: X[:, i] for i, name in enumerate(("X", "Y", "psi", "v", "r", "beta"))}
    glob["a_cmd"], glob["delta"] = U[:, 0], U[:, 1]
    glob.update(sample_forces(X, U, vp))
    glob["e_y"] = np.asarray(result.e_y, dtype=np.float64)
    traj = {k: _pad(v, starts, ends, T, np.nan) for k, v in glob.items()}
    traj["s"] = _pad(np.asarray(result.s_unwrapped, np.float64), starts, ends, T, np.nan)
    traj["s"] -= (laps[:, None] - 1) * L
    step = np.arange(T)
    valid = step[None, :] < n_steps[:, None]
    traj["time"] = np.where(valid, step[None, :] * Ts, np.nan)
    qp_status = _pad(np.asarray(result.qp_status, np.int64), starts, ends, T, -1)
    mode = _pad(np.asarray(result.mode, np.int64), starts, ends, T, -1)

    det = detect_laps(
        jnp.asarray(traj["beta"]),
        jnp.asarray(traj["r"]),
        jnp.asarray(traj["rho_r"]),
        jnp.asarray(valid),
        detector,
        Ts,
    )
    det = {k: np.asarray(v) for k, v in det.items()}
    accepted = np.asarray(result.accepted, dtype=bool)
    is_drift = det["is_drift_lap"].astype(bool)
    event = np.where(~accepted, "X", np.where(is_drift, "D", "G"))
    first = int(first_drift_lap(jnp.asarray(is_drift), jnp.asarray(laps), jnp.asarray(accepted)))

    beta_deg = np.degrees(traj["beta"])
    n_valid = np.maximum(n_steps, 1)
    per_lap = {
        "lap_time": np.asarray(result.lap_time, dtype=np.float64),
        "accepted": accepted,
        "event": event.astype("U1"),
        "eta": np.asarray(result.eta, dtype=np.float64),
        "max_abs_beta_deg": _masked(np.max, np.abs(beta_deg), valid, -np.inf),
        "rms_beta_deg": np.sqrt(np.sum(np.where(valid, beta_deg**2, 0.0), axis=1) / n_valid),
        "max_abs_r": _masked(np.max, np.abs(traj["r"]), valid, -np.inf),
        "max_rho_r": _masked(np.max, traj["rho_r"], valid, -np.inf),
        "max_rho_f": _masked(np.max, traj["rho_f"], valid, -np.inf),
        "v_max": _masked(np.max, traj["v"], valid, -np.inf),
        "v_min": _masked(np.min, traj["v"], valid, np.inf),
        "v_std": np.array(
            [np.std(v[:n]) if n else np.nan for v, n in zip(traj["v"], n_steps, strict=True)]
        ),
        "min_track_margin": _masked(np.min, half_width - np.abs(traj["e_y"]), valid, np.inf),
        "fail_fraction": np.sum(qp_status > 0, axis=1) / n_valid,
        "drift_duration": det["drift_duration_s"].astype(np.float64),
        "drift_fraction": det["drift_fraction"].astype(np.float64),
        "reject_reason": np.asarray([str(x) for x in result.reject_reason], dtype=str),
        "n_steps": n_steps,
        "sample_start": starts,
    }
    if per_lap["reject_reason"].size == 0:
        per_lap["reject_reason"] = np.zeros(0, dtype="U1")

    data = {k: (("lap", "step"), v) for k, v in traj.items()}
    data.update(
        in_drift_set=(("lap", "step"), det["member"].astype(bool)),
        sustained_drift=(("lap", "step"), det["sustained"].astype(bool)),
        qp_status=(("lap", "step"), qp_status),
        mode=(("lap", "step"), mode),
        valid=(("lap", "step"), valid),
    )
    data.update({k: (("lap",), v) for k, v in per_lap.items()})
    data["first_drift_lap"] = ((), np.int64(first))
    ds = xr.Dataset(data, coords={"lap": laps, "step": step})
    for name, (units, long_name) in {**_TRAJ_META, **_LAP_META}.items():
        ds[name].attrs.update(units=units, long_name=long_name)
    ds["first_drift_lap"].attrs.update(units="1", long_name="first accepted drift lap (-1 none)")
    ds["lap"].attrs.update(units="1", long_name="lap number")
    ds["step"].attrs.update(units="1", long_name="control sample within the lap")

    det_cfg = _params_dict(detector)
    cfg = {
        "vehicle": _params_dict(vp),
        "controller": _params_dict(cp),
        "detector": det_cfg,
        "track": {"name": track.name, "length": L, "half_width": half_width},
        "run": config or {},
    }
    ds.attrs.update(
        track=track.name,
        method=str(result.method),
        mu=float(vp.mu),
        Ts=Ts,
        track_length=L,
        half_width=half_width,
        delta_max=float(cp.delta_max),
        beta_th_rad=float(det_cfg["beta_th_rad"]),
        r_th=float(det_cfg["r_th"]),
        rho_th=float(det_cfg["rho_th"]),
        t_d=float(det_cfg["t_d"]),
        failed=str(result.failed),
        config=json.dumps(cfg, sort_keys=True),
        versions=json.dumps(_versions(), sort_keys=True),
        timings=json.dumps({k: float(v) for k, v in dict(result.timings).items()}),
    )
    return ds


def lap_table_rows(ds: xr.Dataset) -> list[dict]:
    """One dict per lap: lap, lap_time (s), eta, event, max_abs_beta_deg, max_rho_r,
    accepted, reject_reason."""
    rows = []
    for i, lap in enumerate(ds["lap"].values):
        rows.append(
            {
                "lap": int(lap),
                "lap_time": float(ds["lap_time"].values[i]),
                "eta": float(ds["eta"].values[i]),
                "event": str(ds["event"].values[i]),
                "max_abs_beta_deg": float(ds["max_abs_beta_deg"].values[i]),
                "max_rho_r": float(ds["max_rho_r"].values[i]),
                "accepted": bool(ds["accepted"].values[i]),
                "reject_reason": str(ds["reject_reason"].values[i]),
            }
        )
    return rows


def _fmt(x: float, spec: str) -> str:
    return "-" if not math.isfinite(x) else format(x, spec)


def lap_table(ds: xr.Dataset) -> str:
    """Markdown table of the headline per-lap columns."""
    head = "| lap | time (s) | eta | event | max \\|beta\\| (deg) | max rho_r | accepted |"
    lines = [head, "|---:|---:|---:|:---:|---:|---:|:---|"]
    for row in lap_table_rows(ds):
        reason = (row["reject_reason"] or "unspecified").replace("|", "\\|")
        acc = "yes" if row["accepted"] else f"no ({reason})"
        lines.append(
            f"| {row['lap']} | {_fmt(row['lap_time'], '.2f')} | {_fmt(row['eta'], '.2f')} "
            f"| {row['event']} | {_fmt(row['max_abs_beta_deg'], '.2f')} "
            f"| {_fmt(row['max_rho_r'], '.3f')} | {acc} |"
        )
    return "\n".join(lines) + "\n"
