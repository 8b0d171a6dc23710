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


def run_to_dataset(
    run: BatchRun,
    vp: VehicleParams,
    cp: ControllerParams,
    track: Track,
    detector: DetectorParams | None = None,
    config: dict | None = None,
    method: str = "be_lmpc",
    model: VehicleParams | None = None,
    model_friction: str = "scalar",
) -> xr.Dataset:
    """The Dataset of a run of one instance (a :class:`BatchRun` with ``B = 1``): dims
    ``lap`` (1..n) x ``step``; per-run values as scalar variables and attrs."""
    ds = batch_dataset(
        run,
        vp,
        cp,
        track,
        method,
        model=model,
        detector=detector,
        config=config,
        model_friction=model_friction,
    )
    return single_run_dataset(ds)


def lap_table_rows(ds: xr.Dataset) -> list[dict]:
    """One dict per lap: lap, lap_time (s), eta, event, max_abs_beta_deg, max_rho_r,
    accepted, reject_reason; and time_ratio (lap time over ``lap_time_bound``) when the
    Dataset holds that scalar."""
    bound = _bound(ds)
    rows = []
    for i, lap in enumerate(ds["lap"].values):
        row = {
            "lap": int(lap),
            "lap_time": float(ds["lap_time"].values[i]),
            "eta": float(ds["eta"].values[i]),
            "event": str(ds["event"].values[i]),
            "max_abs_beta_deg": float(ds["max_abs_beta_deg"].values[i]),
            "max_rho_r": float(ds["max_rho_r"].values[i]),
            "accepted": bool(ds["accepted"].values[i]),
            "reject_reason": str(ds["reject_reason"].values[i]),
        }
        if bound is not None:
            row["time_ratio"] = row["lap_time"] / bound if bound > 0 else math.nan
        rows.append(row)
    return rows


def _bound(ds) -> float | None:
    """The minimum-time bound of the run's lap (s), when ``ds`` holds it as a scalar."""
    if "lap_time_bound" not in ds or ds["lap_time_bound"].ndim != 0:
        return None
    return float(ds["lap_time_bound"].values)


def _fmt(x: float, spec: str) -> str:
    return "-" if not math.isfinite(x) else format(x, spec)


# (row key, heading, format, alignment). Four decimals: the two path-following laps differ
# in the third or fourth, and fewer made them look copied.
_COLUMNS = (
    ("lap", "lap", "d", ">"),
    ("lap_time", "time (s)", ".4f", ">"),
    ("time_ratio", "time / bound", ".2f", ">"),
    ("eta", "eta", ".2f", ">"),
    ("event", "event", "", "^"),
    ("max_abs_beta_deg", "max |beta| (deg)", ".4f", ">"),
    ("max_rho_r", "max rho_r", ".4f", ">"),
    ("accepted", "accepted", "", "<"),
)


def lap_table(ds: xr.Dataset, style: str = "markdown") -> str:
    """The headline per-lap columns as a table: ``"markdown"`` (``laps.md``) or
    ``"plain"`` (the terminal: columns aligned with spaces, nothing escaped).

    A ``time / bound`` column (lap time over the minimum-time bound) is added when ``ds``
    holds the scalar ``lap_time_bound`` (s).
    """
    if style not in ("markdown", "plain"):
        raise ValueError(f"style = {style!r}; allowed: markdown, plain")
    rows = lap_table_rows(ds)
    bound = _bound(ds) is not None
    cols = [c for c in _COLUMNS if c[0] != "time_ratio" or bound]

    def cell(row, key, spec):
        if key == "accepted":
            reason = row["reject_reason"] or "unspecified"
            return "yes" if row["accepted"] else f"no ({reason})"
        value = row[key]
        return value if not spec else (format(value, spec) if spec == "d" else _fmt(value, spec))

    table = [[cell(row, k, spec) for k, _, spec, _ in cols] for row in rows]
    heads = [h for _, h, _, _ in cols]
    if style == "markdown":
        esc = lambda text: str(text).replace("|", "\\|")  # noqa: E731
        rule = {">": "---:", "^": ":---:", "<": ":---"}
        lines = ["| " + " | ".join(esc(h) for h in heads) + " |",
                 "|" + "|".join(rule[a] for *_, a in cols) + "|"]  # fmt: skip
        lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in table]
        return "\n".join(lines) + "\n"
    return plain_table(heads, table, [a for *_, a in cols])


def plain_table(heads, rows, aligns) -> str:
    """Rows of cell strings as a table for a terminal: columns two spaces apart, aligned
    by ``aligns`` (``">"``, ``"<"``, ``"^"`` per column), a rule of dashes under the
    headings, no trailing blanks."""
    widths = [max([len(h)] + [len(r[j]) for r in rows]) for j, h in enumerate(heads)]

    def line(cells):
        return "  ".join(
            format(c, f"{a}{w}") for c, a, w in zip(cells, aligns, widths, strict=True)
        ).rstrip()

    lines = [line(heads), "  ".join("-" * w for w in widths)] + [line(r) for r in rows]
    return "\n".join(lines) + "\n"


__all__ = ["FORCE_KEYS", "lap_table", "lap_table_rows", "plain_table", "run_to_dataset"]
