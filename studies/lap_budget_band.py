"""The noise band of the paper80 drift edge against the lap budget: how wide is the friction
range where drift within L laps is neither certain nor excluded, at L = 12, 20, 30?

Run (one process, the serial executor; each cell's study is stored and resumed)::

    python studies/lap_budget_band.py --laps 20 --mu 1.0,1.025,1.05 --replicates 8
    python studies/lap_budget_band.py                  # the table and figure of what is stored

Each budget L and friction value is one replicated study of kind ``sweep`` in
``<out>/laps_<L>/mu_<mu>``: paper80, DAQP, ``lambda_x`` 0.5 (the default split), L laps,
the stop rule ``first_drift`` (a replicate's answer is settled by its first drift lap, so
the laps after it are not driven), K replicates with the default perturbation
(``controller.v_follow`` x (1 + 1e-5 z_k), seed 0: replicate k is the same draw in every
cell and every budget). ``--with DIR`` adds stored 12-lap cells of the same spec but every
lap driven (``studies/backend_distribution.py``'s DAQP cells, the same replicates): the
answer "drift within 12 laps" is read the same way from either.

Per budget: the counts per cell with their Wilson intervals; a logistic curve in mu
fitted to every replicate (:mod:`jaxdrift.analysis.noise_band`), the band where it lies
in [0.05, 0.95] with its width and the 95 % profile-likelihood interval of that width;
and the first drift lap's range over the replicates of each cell. Whether the budgets share
one width: the likelihood-ratio test of one common width (each budget its own centre)
against one width each (:func:`jaxdrift.analysis.noise_band.common_width_p`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
COLOR = {12: "tab:blue", 20: "tab:orange", 30: "tab:green"}


def cell_dir(out, laps: int, mu: float) -> Path:
    return Path(out) / f"laps_{laps}" / f"mu_{mu:.4f}"


def spec_of(args, mu: float) -> dict:
    return dict(name=f"lap_budget_band_{args.laps}", kind="sweep", track=args.track,
                laps=args.laps, backend=args.backend, output=str(cell_dir(args.out, args.laps, mu)),
                sweep={"mu": [float(mu)]}, replicates=args.replicates,
                perturbation={"field": "controller.v_follow", "size": args.size, "seed": 0},
                stop="first_drift", bound=False, scheduler="serial",
                chunk_size=args.chunk_size)  # fmt: skip


def run_cell(args, mu: float) -> float:
    """Runs (or resumes) one cell's study; its wall time, also kept in ``walls.json``."""
    import jaxdrift

    out = cell_dir(args.out, args.laps, mu)
    if (out / "results.nc").is_file():
        return 0.0
    t0 = time.perf_counter()
    jaxdrift.study(spec_of(args, mu), yes=True, progress=True, report=False)
    wall = time.perf_counter() - t0
    log = out / "walls.json"
    walls = json.loads(log.read_text()) if log.is_file() else []
    walls.append({"wall_s": wall, "replicates": args.replicates,
                  "finished": time.strftime("%Y-%m-%d %H:%M:%S")})  # fmt: skip
    log.write_text(json.dumps(walls, indent=1))
    return wall


def read_cell(path: Path) -> dict:
    """One stored cell: its mu, lap budget, answers per replicate and first drift laps."""
    from jaxdrift.analysis.dataset import open_dataset
    from jaxdrift.analysis.replicates import outcomes
    from jaxdrift.analysis.study_view import StudyView

    view = StudyView(open_dataset(path))
    if view.dims != ["mu", "replicate"]:
        raise ValueError(f"{path}: dims {view.dims}; expected one mu cell with replicates")
    failure = view.ds["failure"].transpose(*view.dims).values
    y = outcomes(view.first, failure)[0]
    walls = path.parent / "walls.json"
    # the budget is the spec's: with the first_drift rule a cell whose every replicate
    # drifted before the last lap stores fewer laps than it was allowed
    spec = path.parent / "spec.json"
    laps = json.loads(spec.read_text())["laps"] if spec.is_file() else view.ds.sizes["lap"]
    return dict(mu=round(float(view.coords["mu"][0]), 6), laps=int(laps),
                y=y, k=int(np.nansum(y)), n=int(np.isfinite(y).sum()),
                first=np.asarray(view.first[0]),
                wall=sum(w["wall_s"] for w in json.loads(walls.read_text()))
                if walls.is_file() else None)  # fmt: skip


def load(out, extra=()) -> dict:
    """``{laps: {mu: cell}}`` from ``<out>/laps_*/mu_*`` and the ``extra`` folders' cells
    (a cell of the same budget and mu in both: the one under ``out`` is kept)."""
    data: dict = {}
    paths = [*sorted(Path(out).glob("laps_*/mu_*/results.nc"))]
    for d in extra:
        paths += sorted(Path(d).glob("mu_*/results.nc"))
    for p in paths:
        c = read_cell(p)
        data.setdefault(c["laps"], {}).setdefault(c["mu"], c)
    return data


def summary(data) -> list[dict]:
    """Per budget: the fitted band (or why there is none)."""
    from jaxdrift.analysis.noise_band import band

    rows = []
    for laps in sorted(data):
        cells = [data[laps][m] for m in sorted(data[laps])]
        x = [c["mu"] for c in cells]
        k = [c["k"] for c in cells]
        n = [c["n"] for c in cells]
        try:
            b = band(x, k, n)
        except ValueError as e:
            rows.append(dict(laps=laps, cells=len(cells), instances=sum(n), error=str(e)))
            continue
        rows.append(dict(laps=laps, cells=len(cells), instances=sum(n), **b))
    return rows


def width_text(r) -> str:
    """The width with its interval; only a bound where a step fits the cells as well."""
    hi = "unbounded" if not np.isfinite(r["width_hi"]) else f"{r['width_hi']:.4f}"
    if r["width_lo"] == 0.0:
        return f"at most {hi} (a step fits too)"
    return f"{r['width']:.4f} [{r['width_lo']:.4f}, {hi}]"


def band_text(r) -> str:
    if r["width_lo"] == 0.0:
        return f"centre {r['c']:.4f}, width not resolved"
    return f"{r['lower']:.4f}-{r['upper']:.4f}"


def report(args, data) -> list[dict]:
    from jaxdrift.analysis.replicates import wilson_interval

    print(f"{args.track}, {args.backend}, lambda_x 0.5, perturbation controller.v_follow x "
          f"(1 + {args.size:g} z_k), seed 0; drift within L laps at the nominal "
          "thresholds\n")  # fmt: skip
    print("| L (laps) | mu | drifted / answered | p [95 % Wilson] | first drift laps (min-max) |")
    print("|---:|---:|---:|---|---|")
    for laps in sorted(data):
        for mu in sorted(data[laps]):
            c = data[laps][mu]
            lo, hi = wilson_interval(c["k"], c["n"])
            f = c["first"][c["first"] > 0]
            lap = f"{int(f.min())}-{int(f.max())}" if f.size else "none"
            print(f"| {laps} | {mu:g} | {c['k']} / {c['n']} | {c['k'] / c['n']:.2f} "
                  f"[{lo:.2f}, {hi:.2f}] | {lap} |")  # fmt: skip
    rows = summary(data)
    print("\nlogistic fit over mu per budget; band: P(drift within L) in [0.05, 0.95]\n")
    print("| L (laps) | cells | instances | centre mu (95 %) | band in mu | width (95 %) |")
    print("|---:|---:|---:|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['laps']} | {r['cells']} | {r['instances']} | - | - | {r['error']} |")
            continue
        print(
            f"| {r['laps']} | {r['cells']} | {r['instances']} | {r['c']:.4f} "
            f"[{r['c_lo']:.4f}, {r['c_hi']:.4f}] | {band_text(r)} | {width_text(r)} |"
        )
    fitted = [laps for laps in sorted(data) if any(r["laps"] == laps and "error" not in r
                                                    for r in rows)]  # fmt: skip
    if len(fitted) >= 2:
        from jaxdrift.analysis.noise_band import common_width_p

        groups = [tuple(np.array([[c["mu"], c["k"], c["n"]] for c in data[laps].values()]).T)
                  for laps in fitted]  # fmt: skip
        p = common_width_p(groups)
        print(f"\none width for L = {', '.join(map(str, fitted))} (each its own centre) against "
              f"one each: likelihood-ratio p = {p:.3f}")  # fmt: skip
    for laps in sorted(data):
        got = [c["wall"] for c in data[laps].values() if c["wall"]]
        if got:
            print(f"L = {laps}: {len(got)} cells run here, {sum(got):.0f} s of study wall time "
                  "(serial executor)")  # fmt: skip
    return rows


def figure(data, rows, path: Path):
    """(a) the probability per cell over mu, each budget with its fitted curve and band;
    (b) the same against mu minus each budget's fitted centre, so the widths compare."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.analysis.replicates import wilson_interval

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    fits = {r["laps"]: r for r in rows if "error" not in r}
    for laps in sorted(data):
        mus = np.array(sorted(data[laps]))
        k = np.array([data[laps][m]["k"] for m in mus])
        n = np.array([data[laps][m]["n"] for m in mus])
        lo, hi = wilson_interval(k, n)
        p = k / n
        col = COLOR.get(laps, "k")
        err = [p - lo, hi - p]
        reps = f"{int(n.min())}-{int(n.max())}" if n.min() < n.max() else f"{int(n.max())}"
        ax.errorbar(mus, p, yerr=err, fmt="o", capsize=3, color=col,
                    label=f"L = {laps} ({reps} replicates per cell)")  # fmt: skip
        r = fits.get(laps)
        if r is None:
            continue
        bx.errorbar(mus - r["c"], p, yerr=err, fmt="o", capsize=3, color=col,
                    label=f"L = {laps}: width {width_text(r)}")  # fmt: skip
        if r["width_lo"] > 0:  # a resolved width: the curve and its band
            for a, off in ((ax, 0.0), (bx, r["c"])):
                xs = np.linspace(mus.min(), mus.max(), 200)
                a.plot(xs - off, 1 / (1 + np.exp(-r["s"] * (xs - r["c"]))), color=col, lw=1)
                a.axvspan(r["lower"] - off, r["upper"] - off, color=col, alpha=0.12, lw=0)
    for a in (ax, bx):
        for lev in (0.05, 0.95):
            a.axhline(lev, color="0.7", lw=0.8, ls=":")
        a.set_ylim(-0.04, 1.04)
        if a.get_legend_handles_labels()[0]:  # panel (b) is empty where no budget has a fit
            a.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("mu")
    ax.set_ylabel("P(drift within L laps), 95 % Wilson")
    ax.set_title("(a) paper80, lambda_x 0.5 (shaded: fitted 0.05-0.95 band)")
    bx.set_xlabel("mu - fitted centre of its budget")
    bx.set_title("(b) the budgets side by side")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"figure: {path}")


def write_table(rows, path: Path):
    import csv

    keys = ["laps", "cells", "instances", "c", "c_lo", "c_hi", "lower", "upper", "width",
            "width_lo", "width_hi", "step", "error"]  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    print(f"table: {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mu", default="", help="run (or resume) these cells at --laps first")
    ap.add_argument("--laps", type=int, default=20)
    ap.add_argument("--replicates", type=int, default=16)
    ap.add_argument("--track", default="paper80")
    ap.add_argument("--backend", default="daqp")
    ap.add_argument("--size", type=float, default=1e-5, help="relative perturbation size")
    ap.add_argument("--chunk-size", type=int, default=8)
    ap.add_argument("--with", dest="extra", action="append", default=[],
                    help="more stored cells (a folder of mu_* studies), e.g. "
                         "results/backend_distribution/daqp")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "results" / "lap_budget_band"))
    ap.add_argument("--figure", default=str(ROOT / "studies" / "figures" / "lap_budget_band.png"))
    ap.add_argument("--table", default=str(ROOT / "results" / "lap_budget_band" / "band.csv"))
    args = ap.parse_args(argv)
    for mu in [float(m) for m in args.mu.split(",") if m]:
        wall = run_cell(args, mu)
        print(f"L = {args.laps}: mu = {mu:g}, {args.replicates} replicates, "
              + (f"{wall:.0f} s" if wall else "stored"), file=sys.stderr)  # fmt: skip
    data = load(args.out, args.extra)
    if not data:
        print("no stored study: run with --mu first", file=sys.stderr)
        return 1
    rows = report(args, data)
    figure(data, rows, Path(args.figure))
    write_table(rows, Path(args.table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
