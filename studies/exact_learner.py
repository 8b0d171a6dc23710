"""The exact-learner study's report (studies/exact_learner.toml): per cell, how close to the
exact minimum-time lap the learner gets, whether and where it slides, and how its steering
moves.

    jaxdrift study studies/exact_learner.toml          # 96 instances, 60 laps
    python studies/exact_learner.py report [--results results/exact_learner/results.nc]

writes ``exact_learner_cells.csv`` (one row per instance: the controller cell, N, mu and
replicate) and ``exact_learner_summary.csv`` (one row per cell, replicates pooled) beside
the results, prints the summary, and draws ``studies/figures/exact_learner.png``. Columns:

- ``lapK_ratio``: lap K's time over the exact plant's minimum-time lap (the study's bound);
- ``first_drift_lap``, ``drift_laps``: the offline detector's verdicts (sustained drift);
- ``peak_beta_deg``, ``peak_beta_s_m``: the largest |sideslip| over the last ten laps and
  where along the lap (arc length) it happens;
- ``share10``, ``share20``: the share of each lap's time above 10 / 20 deg of sideslip,
  averaged over the last ten laps (continuous measures, beside the detector's label);
- ``hairpin_slide``: a lap among the last 30 with |beta| >= 25 deg within s = 55-65 m
  (the exact optimum's hairpin slide on paper80);
- ``at_rate``, ``reversals``: the share of steps with the steering moving at its rate
  limit, and of steps whose steering change reverses the previous one (last ten laps,
  jaxdrift.analysis.steering).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from jaxdrift.analysis.steering import steering_activity

ROOT = Path(__file__).resolve().parents[1]
CELL_AXES = ("controller.R_ddelta", "controller.delta_trust", "controller.speed_sensitivity")
SLIDE_DEG, SLIDE_S = 25.0, (55.0, 65.0)
LAST = 10  # laps that describe where the learner settled
SLIDE_LAPS = 30


def remedy_name(r_ddelta: float, trust: float, sens: float) -> str:
    parts = []
    if r_ddelta > 0:
        parts.append(f"rate cost {r_ddelta:g}")
    if trust < 1.0:
        parts.append(f"trust {trust:g} rad")  # 1 rad or more: beyond the steering range
    if sens != 1.0:
        parts.append(f"speed gain x{sens:g}")
    return " + ".join(parts) or "none (the paper's controller)"


def instances(ds):
    """Each instance of the sweep as its own Dataset, read one at a time (the stored file
    is too large to stack in memory)."""
    import itertools

    dims = list(ds["first_drift_lap"].dims)
    for idx in itertools.product(*(range(ds.sizes[d]) for d in dims)):
        yield ds.isel(dict(zip(dims, idx, strict=True)))


def instance_rows(ds) -> list[dict]:
    """One row per instance of the stored sweep."""
    L = float(ds.attrs["track_length"])
    Ts = float(ds.attrs["Ts"])
    ddelta_max = _ddelta_max(ds)
    rows = []
    for one in instances(ds):
        key = {d: one[d].item() for d in ds["first_drift_lap"].dims}
        n_laps = int(one["laps_done"].item())
        stop = str(one["stop_reason"].item()) if "stop_reason" in one else ""
        if n_laps == 0:  # failed in its first lap: nothing to measure but the failure
            rows.append({"remedy": remedy_name(*(float(key[a]) for a in CELL_AXES)),
                         **{a.split(".")[-1]: key[a] for a in CELL_AXES},
                         "N": int(key["controller.N"]), "mu": float(key["mu"]),
                         "replicate": int(key.get("replicate", 0)), "laps_done": 0,
                         "stop_reason": stop})  # fmt: skip
            continue
        lap_time = np.asarray(one["lap_time"].values, float)[:n_laps]
        bound = float(one["lap_time_bound"].item()) if "lap_time_bound" in one else np.nan
        valid = np.asarray(one["valid"].values, bool)[:n_laps]
        beta = np.degrees(np.abs(np.asarray(one["beta"].values, float)))[:n_laps]
        beta = np.where(valid, beta, np.nan)
        s = np.asarray(one["s"].values, float)[:n_laps] % L
        delta = np.asarray(one["delta"].values, float)[:n_laps]
        events = [str(e) for e in np.asarray(one["event"].values)[:n_laps]]
        act = steering_activity(delta, valid, ddelta_max, Ts)
        last = slice(max(0, n_laps - LAST), n_laps)
        lap_peak = np.nanmax(beta, axis=1)
        j_lap = last.start + int(np.nanargmax(lap_peak[last]))
        j_step = int(np.nanargmax(beta[j_lap]))
        n_valid = valid.sum(axis=1)
        share10 = np.where(valid, beta > 10.0, False).sum(axis=1) / np.maximum(n_valid, 1)
        share20 = np.where(valid, beta > 20.0, False).sum(axis=1) / np.maximum(n_valid, 1)
        in_hairpin = (s >= SLIDE_S[0]) & (s <= SLIDE_S[1]) & valid
        slide_laps = np.nanmax(np.where(in_hairpin, beta, 0.0), axis=1) >= SLIDE_DEG
        fd = int(one["first_drift_lap"].item())
        row = {
            "remedy": remedy_name(*(float(key[a]) for a in CELL_AXES)),
            **{a.split(".")[-1]: key[a] for a in CELL_AXES},
            "N": int(key["controller.N"]),
            "mu": float(key["mu"]),
            "replicate": int(key.get("replicate", 0)),
            "laps_done": n_laps,
            "stop_reason": stop,
            "accepted": int(np.asarray(one["accepted"].values)[:n_laps].sum()),
            "bound_s": bound,
            "best_lap_s": float(np.nanmin(lap_time)),
        }
        for K in (12, 30, 40, 60):
            row[f"lap{K}_ratio"] = lap_time[K - 1] / bound if n_laps >= K else np.nan
        row["best_ratio"] = row["best_lap_s"] / bound
        row.update(
            first_drift_lap=fd if fd > 0 else "",
            drift_laps=sum(e == "D" for e in events),
            peak_beta_deg=float(beta[j_lap, j_step]),
            peak_beta_s_m=float(s[j_lap, j_step]),
            peak_beta_lap=j_lap + 1,
            share10=float(np.mean(share10[last])),
            share20=float(np.mean(share20[last])),
            hairpin_slide=int(slide_laps[max(0, n_laps - SLIDE_LAPS) :].any()),
            # the first lap with the slide anywhere in the run (hairpin_slide: among the last)
            first_hairpin_slide_lap=(int(np.argmax(slide_laps)) + 1) if slide_laps.any() else "",
            at_rate=float(np.nanmean(act["at_rate_fraction"][last])),
            reversals=float(np.nanmean(act["reversal_fraction"][last])),
        )
        rows.append(row)
    return rows


def pooled(rows: list[dict]) -> list[dict]:
    """One row per cell (remedy, N, mu): replicates' mean, and their range where it
    matters (lap-40 ratio, peak sideslip, steps at the rate limit)."""
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        cells.setdefault((r["remedy"], r["N"], r["mu"]), []).append(r)
    out = []
    for (remedy, N, mu), rs in cells.items():

        def mean(k, rs=rs):  # over the replicates that have it (a short run has no lap 60)
            v = np.array([float(r.get(k, np.nan)) for r in rs])
            return float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else np.nan

        def span(k, rs=rs):
            v = np.array([float(r.get(k, np.nan)) for r in rs])
            v = v[np.isfinite(v)]
            return (float(v.min()), float(v.max())) if v.size else (np.nan, np.nan)

        firsts = [r.get("first_drift_lap", "") for r in rs]
        out.append(
            {
                "remedy": remedy,
                **{a.split(".")[-1]: rs[0][a.split(".")[-1]] for a in CELL_AXES},
                "N": N,
                "mu": mu,
                "replicates": len(rs),
                "lap12_ratio": mean("lap12_ratio"),
                "lap30_ratio": mean("lap30_ratio"),
                "lap40_ratio": mean("lap40_ratio"),
                "lap40_ratio_min": span("lap40_ratio")[0],
                "lap40_ratio_max": span("lap40_ratio")[1],
                "lap60_ratio": mean("lap60_ratio"),
                "best_ratio": mean("best_ratio"),
                "drifted": sum(f != "" for f in firsts),
                "first_drift_lap_min": min((f for f in firsts if f != ""), default=""),
                "drift_laps": mean("drift_laps"),
                "peak_beta_deg": mean("peak_beta_deg"),
                "peak_beta_deg_min": span("peak_beta_deg")[0],
                "peak_beta_deg_max": span("peak_beta_deg")[1],
                "peak_beta_s_m": mean("peak_beta_s_m"),
                "share10": mean("share10"),
                "share20": mean("share20"),
                "hairpin_slide": sum(int(r.get("hairpin_slide", 0)) for r in rs),
                "at_rate": mean("at_rate"),
                "at_rate_max": span("at_rate")[1],
                "reversals": mean("reversals"),
            }
        )
    return out


def write_csv(path: Path, rows: list[dict]) -> None:
    def cell(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.6g}"
        return v

    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows({k: cell(v) for k, v in r.items()} for r in rows)


def figure(ds, rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    combos = sorted({(r["N"], r["mu"]) for r in rows})
    remedies = list(dict.fromkeys(r["remedy"] for r in rows))
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(remedies), 2)))
    fig, axes = plt.subplots(
        3,
        len(combos),
        figsize=(4.3 * len(combos), 10),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    for r, one in zip(rows, instances(ds), strict=True):
        c = combos.index((r["N"], r["mu"]))
        n = r["laps_done"]
        laps = np.arange(1, n + 1)
        t = np.asarray(one["lap_time"].values, float)[:n] / r["bound_s"]
        beta = np.degrees(np.abs(np.where(one["valid"].values, one["beta"].values, np.nan)))
        peak = np.nanmax(beta[:n], axis=1)
        dd = np.asarray(one["delta"].values, float)[:n]
        valid = np.asarray(one["valid"].values, bool)[:n]
        act = steering_activity(dd, valid, _ddelta_max(ds), float(ds.attrs["Ts"]))
        col = colours[remedies.index(r["remedy"])]
        style = "-" if r["replicate"] == 0 else ":"
        label = r["remedy"] if r["replicate"] == 0 else None
        axes[0, c].plot(laps, t, style, color=col, lw=1, label=label)
        axes[1, c].plot(laps, peak, style, color=col, lw=1)
        axes[2, c].plot(laps, act["at_rate_fraction"], style, color=col, lw=1)
    for c, (N, mu) in enumerate(combos):
        axes[0, c].set_title(f"N = {N}, mu = {mu:g}", fontsize=10)
        axes[0, c].axhline(1.40, color="0.5", lw=0.6, ls="--")
        axes[0, c].set_ylim(0.95, 2.6)
        axes[1, c].axhline(SLIDE_DEG, color="0.5", lw=0.6, ls="--")
        axes[2, c].axhline(0.05, color="0.5", lw=0.6, ls="--")
        axes[2, c].set_xlabel("lap")
    axes[0, 0].set_ylabel("lap time / exact minimum-time lap")
    axes[1, 0].set_ylabel("peak |sideslip| in the lap [deg]")
    axes[2, 0].set_ylabel("share of steps at the steering-rate limit")
    axes[0, -1].legend(fontsize=6, loc="upper right", title="remedy (dotted: replicate 2)",
                       title_fontsize=6)  # fmt: skip
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    print(f"wrote {path}")


def _ddelta_max(ds) -> float:
    """The steering-rate limit the study ran with (its stored controller settings; one value:
    the study sweeps no rate limit)."""
    import json

    value = json.loads(ds.attrs["config"])["controller"]["ddelta_max"]
    values = np.unique(np.asarray(value, float))
    if values.size != 1:
        raise SystemExit("the study sweeps controller.ddelta_max; this report takes one limit")
    return float(values[0])


def report(results: Path, figure_path: Path) -> None:
    import xarray as xr

    if not results.is_file():
        sys.exit(f"{results}: not found; run it first: jaxdrift study studies/exact_learner.toml")
    ds = xr.open_dataset(results)
    if "method" in ds.dims:
        if ds.sizes["method"] != 1:
            sys.exit(f"{results}: more than one method; this report takes one")
        ds = ds.isel(method=0)
    missing = [a for a in (*CELL_AXES, "controller.N", "mu") if a not in ds.dims]
    if missing:
        sys.exit(f"{results}: not the exact-learner study (no axis {', '.join(missing)})")
    # every axis but the replicates is a cell: one the report does not name would be pooled
    named = (*CELL_AXES, "controller.N", "mu", "replicate")
    extra = [d for d in ds["first_drift_lap"].dims if d not in named and ds.sizes[d] > 1]
    if extra:
        sys.exit(
            f"{results}: axes {', '.join(extra)} would be pooled; the report has no column for them"
        )
    rows = instance_rows(ds)
    cells = pooled(rows)
    write_csv(results.parent / "exact_learner_cells.csv", rows)
    write_csv(results.parent / "exact_learner_summary.csv", cells)
    print(f"wrote {results.parent / 'exact_learner_cells.csv'} and exact_learner_summary.csv\n")
    print(
        "| remedy | N | mu | lap 12 / 30 / 40 / 60 over the bound | drifted | drift laps | "
        "peak abs(beta) [deg] at s [m] | above 10 / 20 deg | hairpin slide | at rate limit | "
        "reversals |"
    )
    print("|---|---:|---:|---|---:|---:|---|---|---:|---:|---:|")
    for c in sorted(cells, key=lambda c: (c["N"], c["mu"], c["remedy"])):
        print(
            f"| {c['remedy']} | {c['N']} | {c['mu']:g} | {c['lap12_ratio']:.3f} / "
            f"{c['lap30_ratio']:.3f} / {c['lap40_ratio']:.3f} / {c['lap60_ratio']:.3f} | "
            f"{c['drifted']}/{c['replicates']} | {c['drift_laps']:.1f} | "
            f"{c['peak_beta_deg']:.1f} at {c['peak_beta_s_m']:.1f} | {c['share10']:.3f} / "
            f"{c['share20']:.3f} | {c['hairpin_slide']}/{c['replicates']} | "
            f"{c['at_rate']:.3f} | {c['reversals']:.3f} |"
        )
    figure(ds, rows, figure_path)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    rep = sub.add_parser("report", help="the per-cell tables and the figure of the stored study")
    rep.add_argument("--results", type=Path, default=ROOT / "results/exact_learner/results.nc")
    rep.add_argument("--figure", type=Path, default=ROOT / "studies/figures/exact_learner.png")
    args = ap.parse_args(argv)
    if args.cmd == "report":
        report(args.results, args.figure)


if __name__ == "__main__":
    main()
