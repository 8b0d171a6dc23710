"""Tables of minimum-time laps and writing them with their profiles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jaxdrift.storage import store

COLUMNS = ("mu", "lap_time_s", "solve_time_s", "peak_speed_mps", "max_abs_beta_deg",
           "max_rho_r", "n_intervals", "replay_lap_time_error", "success",
           "from_cache", "n_starts", "best_start", "spread_s", "n_local_optima",
           "ipopt_status", "model")  # fmt: skip


# What a failed solve's last iterate would show: it is no lap, so these stay empty.
SOLUTION_ONLY = ("lap_time_s", "peak_speed_mps", "max_abs_beta_deg", "max_rho_r",
                 "replay_lap_time_error", "spread_s")  # fmt: skip


def summary_rows(results) -> list[dict]:
    """One dict per solved case (``COLUMNS``), from Datasets of ``min_time_lap``; a failed
    solve's lap time, peaks and replay error are NaN (IPOPT's last iterate is no lap)."""
    rows = []
    for ds in results:
        a = ds.attrs
        rows.append(
            dict(
                mu=float(a["mu_base"]),
                lap_time_s=float(a["lap_time_s"]),
                solve_time_s=float(
                    np.sum(a["start_solve_time_s"])
                    if "start_solve_time_s" in a
                    else a["solve_time_s"]
                ),
                peak_speed_mps=float(a["peak_speed_mps"]),
                max_abs_beta_deg=math.degrees(float(a["max_abs_beta_rad"])),
                max_rho_r=float(a["max_rho_r"]),
                n_intervals=int(a["n_intervals"]),
                replay_lap_time_error=float(a.get("replay_lap_time_error", math.nan)),
                success=int(a["success"]),
                from_cache=int(a.get("from_cache", 0)),
                n_starts=len(str(a.get("starts", "centreline")).split(";")),
                best_start=str(a.get("best_start", a.get("start", "centreline"))),
                spread_s=float(a.get("spread_s", 0.0)),
                n_local_optima=int(a.get("n_local_optima", 1)),
                ipopt_status=str(a.get("ipopt_status", "")),
                model=str(a.get("model", "fiala/paper")),
            )
        )
        if not rows[-1]["success"]:
            rows[-1].update({k: math.nan for k in SOLUTION_ONLY})
    return rows


def _f(v: float, fmt: str) -> str:
    return format(v, fmt) if math.isfinite(v) else "-"


def plant_heading(rows: list[dict]) -> str:
    """``tyre fiala, paper kinematics`` when every case shares it, else ``""`` (a column
    names each)."""
    models = {r["model"] for r in rows}
    if len(models) != 1:
        return ""
    tyre, _, kin = next(iter(models)).partition("/")
    return f"tyre {tyre}, {kin or 'paper'} kinematics"


def markdown_table(rows: list[dict], track_name: str) -> str:
    head = (
        "| mu | lap time (s) | solve time (s) | peak speed (m/s) | max abs beta (deg) | "
        "max rho_r | intervals | replay lap-time error | IPOPT |"
    )
    multi = any(r["n_starts"] > 1 for r in rows)
    if multi:
        head += " starts | best start | spread of local optima (s) | distinct optima |"
    plant = plant_heading(rows)
    if not plant:
        head = "| plant " + head
    lines = [
        f"Minimum-time flying lap on `{track_name}` (jaxdrift bound)"
        + (f", {plant}" if plant else ""),
        "",
        head,
        "|" + "---:|" * ((13 if multi else 9) + (not plant)),
    ]
    for r in rows:
        extra = (
            (
                f" {r['n_starts']} | {r['best_start']} | {_f(r['spread_s'], '.4f')} | "
                f"{r['n_local_optima']} |"
            )
            if multi
            else ""
        )
        # A failed solve has no lap: its reason stands where the lap time would, and its
        # last iterate's speed, sideslip and replay are not shown as if they were a lap's.
        lap = f"{r['lap_time_s']:.3f}" if r["success"] else f"failed: {r['ipopt_status'] or '?'}"
        lines.append(
            ("" if plant else f"| {r['model']} ")
            + f"| {r['mu']:g} | {lap} | {r['solve_time_s']:.1f}"
            f"{' (cached)' if r['from_cache'] else ''} | "
            f"{_f(r['peak_speed_mps'], '.2f')} | {_f(r['max_abs_beta_deg'], '.1f')} | "
            f"{_f(r['max_rho_r'], '.3f')} | {r['n_intervals']} | "
            f"{_f(r['replay_lap_time_error'], '+.2e')} | "
            f"{'ok' if r['success'] else 'FAILED'} |{extra}"
        )
    if any(not r["success"] and r["from_cache"] for r in rows):
        lines += [
            "",
            "A failure read from the cache is not solved again on every run; "
            "`jaxdrift bound --retry-failed` (or JAXDRIFT_BOUND_RETRY=1) solves it again.",
        ]
    return "\n".join(lines) + "\n"


def csv_table(rows: list[dict]) -> str:
    lines = [",".join(COLUMNS)]
    lines += [",".join(_csv(r[c]) for c in COLUMNS) for r in rows]
    return "\n".join(lines) + "\n"


def _csv(v) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    if isinstance(v, str):
        return '"' + v.replace('"', '""') + '"' if ("," in v or '"' in v) else v
    return repr(v)


def write_results(results, out_dir, track_name: str) -> tuple[str, list[Path]]:
    """Write ``bound.md``, ``bound.csv`` and one ``bound_mu<mu>.nc`` per case into
    ``out_dir``; returns the Markdown table and the paths written."""
    out_dir = Path(out_dir)
    rows = summary_rows(results)
    table = markdown_table(rows, track_name)
    paths = [store.save_text(table, out_dir / "bound.md"),
             store.save_text(csv_table(rows), out_dir / "bound.csv")]  # fmt: skip
    for ds, r in zip(results, rows, strict=True):
        clean = ds.copy()
        clean.attrs.pop("from_cache", None)
        paths.append(store.save_dataset(clean, out_dir / f"bound_mu{r['mu']:g}.nc"))
    return table, paths
