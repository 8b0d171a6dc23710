"""A run's labelled Dataset and its lap table (SPEC section 4).

The Dataset itself is built by :func:`jaxdrift.sim.results.batch_dataset` for a whole batch;
:func:`run_to_dataset` is the one-run view (dims ``lap`` x ``step``) that ``jaxdrift run``
writes, and ``lap_table`` renders its headline columns.
"""

from __future__ import annotations

import math

import xarray as xr

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sim.detector import DetectorParams
from jaxdrift.sim.driver import BatchRun
from jaxdrift.sim.results import FORCE_KEYS, batch_dataset, single_run_dataset
from jaxdrift.track.geometry import Track


def run_to_dataset(run: BatchRun, vp: VehicleParams, cp: ControllerParams, track: Track,
                   detector: DetectorParams | None = None, config: dict | None = None,
                   method: str = "be_lmpc", model: VehicleParams | None = None,
                   model_friction: str = "scalar") -> xr.Dataset:  # fmt: skip
    """The Dataset of a run of one instance (a :class:`BatchRun` with ``B = 1``): dims
    ``lap`` (1..n) x ``step``; per-run values as scalar variables and attrs."""
    ds = batch_dataset(run, vp, cp, track, method, model=model, detector=detector,
                       config=config, model_friction=model_friction)  # fmt: skip
    return single_run_dataset(ds)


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


__all__ = ["FORCE_KEYS", "lap_table", "lap_table_rows", "run_to_dataset"]
