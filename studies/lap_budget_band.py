"""The noise band of the paper80 drift edge against the lap budget and the drive split: how
wide is the friction range where drift within L laps is neither certain nor excluded, at
L = 12, 20, 30, and at another front/rear split?

Run (one process, the serial executor; each cell's study is stored and resumed)::

    python studies/lap_budget_band.py --laps 20 --mu 1.0,1.025,1.05 --replicates 8
    python studies/lap_budget_band.py --laps 12 --lambda-x 0 --mu 0.8,0.815 --replicates 16
    python studies/lap_budget_band.py                  # the table and figure of what is stored

Each budget L and friction value is one replicated study of kind ``sweep`` in
``<out>/laps_<L>/mu_<mu>``: paper80, DAQP, ``lambda_x`` 0.5 (the default split), L laps,
the stop rule ``first_drift`` (a replicate's answer is settled by its first drift lap, so
the laps after it are not driven), K replicates with the default perturbation
(``controller.v_follow`` x (1 + 1e-5 z_k), seed 0: replicate k is the same draw in every
cell and every budget). ``--with DIR`` adds stored 12-lap cells of the same spec but every
lap driven (``studies/backend_distribution.py``'s DAQP cells, the same replicates): the
answer "drift within 12 laps" is read the same way from either. ``--lambda-x X`` (the
front share of the drive force; 0 is rear drive) puts the cells in
``<out>/lambda_x_<X>/laps_<L>/mu_<mu>`` with ``vehicle.lambda_x = X`` fixed; every other
key is the same, so the groups differ only in the split.

Per group (budget and split): the counts per cell with their Wilson intervals; a logistic
curve in mu fitted to every replicate (:mod:`jaxdrift.analysis.noise_band`), the band where
it lies in [0.05, 0.95] with its width and the 95 % profile-likelihood interval of that
width; and the first drift lap's range over the replicates of each cell. Whether the groups
share one width: the likelihood-ratio test of one common width (each group its own centre)
against one width each, over every group and over the splits of one budget
(:func:`jaxdrift.analysis.noise_band.common_width_p`).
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


LAMBDA_X = 0.5  # the paper's drive split, whose cells sit directly under <out>/laps_<L>


def cell_dir(out, laps: int, mu: float, lambda_x: float = LAMBDA_X) -> Path:
    base = Path(out) if lambda_x == LAMBDA_X else Path(out) / f"lambda_x_{lambda_x:.2f}"
    return base / f"laps_{laps}" / f"mu_{mu:.4f}"


def group_name(key) -> str:
    laps, lx = key
    return f"L = {laps}" + ("" if lx == LAMBDA_X else f", lambda_x {lx:g}")


def spec_of(args, mu: float) -> dict:
    lx = getattr(args, "lambda_x", LAMBDA_X)
    return dict(
        name=f"lap_budget_band_{args.laps}",
        kind="sweep",
        track=args.track,
        laps=args.laps,
        backend=args.backend,
        output=str(cell_dir(args.out, args.laps, mu, lx)),
        sweep={"mu": [float(mu)]},
        replicates=args.replicates,
        vehicle={} if lx == LAMBDA_X else {"lambda_x": float(lx)},
        perturbation={"field": "controller.v_follow", "size": args.size, "seed": 0},
        stop="first_drift",
        bound=False,
        scheduler="serial",
        chunk_size=args.chunk_size,
    )


def run_cell(args, mu: float) -> float:
    """Runs (or resumes) one cell's study; its wall time, also kept in ``walls.json``."""
    import jaxdrift

    out = cell_dir(args.out, args.laps, mu, getattr(args, "lambda_x", LAMBDA_X))
    if (out / "results.nc").is_file():
        return 0.0
    t0 = time.perf_counter()
    jaxdrift.study(spec_of(args, mu), yes=True, progress=True, report=False)
    wall = time.perf_counter() - t0
    log = out / "walls.json"
    walls = json.loads(log.read_text()) if log.is_file() else []
    walls.append(
        {
            "wall_s": wall,
            "replicates": args.replicates,
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
    )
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
    spec = json.loads(spec.read_text()) if spec.is_file() else {}
    laps = spec.get("laps", view.ds.sizes["lap"])
    lx = float(spec.get("vehicle", {}).get("lambda_x", LAMBDA_X))
    return dict(
        mu=round(float(view.coords["mu"][0]), 6),
        laps=int(laps),
        lambda_x=lx,
        y=y,
        k=int(np.nansum(y)),
        n=int(np.isfinite(y).sum()),
        first=np.asarray(view.first[0]),
        wall=sum(w["wall_s"] for w in json.loads(walls.read_text())) if walls.is_file() else None,
    )


def load(out, extra=()) -> dict:
    """``{(laps, lambda_x): {mu: cell}}`` from ``<out>/laps_*/mu_*``,
    ``<out>/lambda_x_*/laps_*/mu_*`` and the ``extra`` folders' cells (a cell of the same
    group and mu in both: the one under ``out`` is kept)."""
    data: dict = {}
    paths = [*sorted(Path(out).glob("laps_*/mu_*/results.nc")),
             *sorted(Path(out).glob("lambda_x_*/laps_*/mu_*/results.nc"))]  # fmt: skip
    for d in extra:
        paths += sorted(Path(d).glob("mu_*/results.nc"))
    for p in paths:
        c = read_cell(p)
        data.setdefault((c["laps"], c["lambda_x"]), {}).setdefault(c["mu"], c)
    return data


def summary(data) -> list[dict]:
    """Per group (budget and drive split): the fitted band (or why there is none)."""
    from jaxdrift.analysis.noise_band import band

    rows = []
    for key in sorted(data):
        laps, lx = key
        cells = [data[key][m] for m in sorted(data[key])]
        x = [c["mu"] for c in cells]
        k = [c["k"] for c in cells]
        n = [c["n"] for c in cells]
        try:
            b = band(x, k, n)
        except ValueError as e:
            rows.append(
                dict(laps=laps, lambda_x=lx, cells=len(cells), instances=sum(n), error=str(e))
            )
            continue
        rows.append(dict(laps=laps, lambda_x=lx, cells=len(cells), instances=sum(n), **b))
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


def common_width_lines(data, rows) -> list[str]:
    """The likelihood-ratio test of one common width over every fitted group, and over the
    drive splits of each budget that has more than one."""
    from jaxdrift.analysis.noise_band import common_centre_p, common_width_p

    fitted = [(r["laps"], r["lambda_x"]) for r in rows if "error" not in r]
    sets = [("every group", fitted, False)] if len(fitted) >= 2 else []
    budgets = [k for k in fitted if k[1] == LAMBDA_X]
    if 2 <= len(budgets) < len(fitted):
        sets.append((f"the budgets at lambda_x {LAMBDA_X:g}", budgets, False))
    if len(budgets) >= 3:  # which budgets differ: every pair
        sets += [
            (f"{group_name(a)} and {group_name(b)}", [a, b], False)
            for i, a in enumerate(budgets)
            for b in budgets[i + 1 :]
        ]
    for laps in sorted({k[0] for k in fitted}):
        same = [k for k in fitted if k[0] == laps]
        if 2 <= len(same) < len(fitted):
            # the splits of one budget may also share a centre (the budgets cannot)
            sets.append((f"the drive splits at L = {laps}", same, True))
    out = []
    for what, keys, centre in sets:
        groups = [
            tuple(np.array([[c["mu"], c["k"], c["n"]] for c in data[k].values()]).T) for k in keys
        ]
        names = "; ".join(group_name(k) for k in keys)
        p = common_width_p(groups)
        out.append(
            f"one width for {what} ({names}), each its own centre, against one each: "
            f"likelihood-ratio p = {p:.3f}"
        )
        if centre:
            p = common_centre_p(groups)
            out.append(
                f"one centre for {what} ({names}), each its own width, against one "
                f"each: likelihood-ratio p = {p:.2g}"
            )
    return out


def compare_lines(data, other, name: str) -> list[str]:
    """The cells stored in both ``data`` and ``other`` (another perturbation size, say):
    counts side by side, Fisher's p per cell and the permutation p over the shared cells of
    each group (:mod:`jaxdrift.analysis.noise_band`)."""
    from jaxdrift.analysis.noise_band import fisher_p, stratified_permutation_p

    out = []
    for key in sorted(set(data) & set(other)):
        mus = sorted(set(data[key]) & set(other[key]))
        if not mus:
            continue

        pairs = [
            (other[key][m]["k"], other[key][m]["n"], data[key][m]["k"], data[key][m]["n"])
            for m in mus
        ]
        cells = ", ".join(
            f"mu {m:g}: {a} / {b} against {c} / {d} (Fisher p {fisher_p(a, b, c, d):.2f})"
            for m, (a, b, c, d) in zip(mus, pairs, strict=True)
        )
        p = stratified_permutation_p(pairs)
        out.append(
            f"{name} against these cells, {group_name(key)}: {cells}; "
            f"permutation p over the {len(mus)} cells = {p:.3f}"
        )
    return out


def report(args, data) -> list[dict]:
    from jaxdrift.analysis.replicates import wilson_interval

    print(
        f"{args.track}, {args.backend}, perturbation controller.v_follow x "
        f"(1 + {args.size:g} z_k), seed 0; drift within L laps at the nominal "
        "thresholds\n"
    )
    print(
        "| L (laps) | lambda_x | mu | drifted / answered | p [95 % Wilson] "
        "| first drift laps (min-max) |"
    )
    print("|---:|---:|---:|---:|---|---|")
    for key in sorted(data):
        for mu in sorted(data[key]):
            c = data[key][mu]
            lo, hi = wilson_interval(c["k"], c["n"])
            f = c["first"][c["first"] > 0]
            lap = f"{int(f.min())}-{int(f.max())}" if f.size else "none"
            print(
                f"| {key[0]} | {key[1]:g} | {mu:g} | {c['k']} / {c['n']} | "
                f"{c['k'] / c['n']:.2f} [{lo:.2f}, {hi:.2f}] | {lap} |"
            )
    rows = summary(data)
    print("\nlogistic fit over mu per group; band: P(drift within L) in [0.05, 0.95]\n")
    print(
        "| L (laps) | lambda_x | cells | instances | centre mu (95 %) | band in mu | width (95 %) |"
    )
    print("|---:|---:|---:|---:|---|---|---|")
    for r in rows:
        head = f"| {r['laps']} | {r['lambda_x']:g} | {r['cells']} | {r['instances']} |"
        if "error" in r:
            print(f"{head} - | - | {r['error']} |")
            continue
        print(
            f"{head} {r['c']:.4f} [{r['c_lo']:.4f}, {r['c_hi']:.4f}] | {band_text(r)} "
            f"| {width_text(r)} |"
        )
    lines = common_width_lines(data, rows)
    if lines:
        print()
    for line in lines:
        print(line)
    for key in sorted(data):
        got = [c["wall"] for c in data[key].values() if c["wall"]]
        if got:
            print(
                f"{group_name(key)}: {len(got)} cells run here, {sum(got):.0f} s of study "
                "wall time (serial executor)"
            )
    return rows


def figure(data, rows, path: Path):
    """(a) the probability per cell over mu, each group (budget and drive split) with its
    fitted curve and band; (b) the same against mu minus each group's fitted centre, so the
    widths compare."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.analysis.replicates import wilson_interval

    # a budget measured at several drive splits gets a panel of its own, zoomed on its edge
    split_budgets = sorted({k[0] for k in data if sum(j[0] == k[0] for j in data) > 1})
    n_panels = 2 + bool(split_budgets)
    fig, axs = plt.subplots(1, n_panels, figsize=(5.5 * n_panels, 4.2))
    ax, bx = axs[0], axs[1]
    fits = {(r["laps"], r["lambda_x"]): r for r in rows if "error" not in r}
    # the paper's split keeps its colour per budget; other splits are told by marker and line
    markers = {}
    for key in sorted(data):
        laps, lx = key
        markers.setdefault(lx, "osD^v"[len(markers) % 5])
        if split_budgets and lx != LAMBDA_X:  # drawn in panel (c)
            continue
        mus = np.array(sorted(data[key]))
        k = np.array([data[key][m]["k"] for m in mus])
        n = np.array([data[key][m]["n"] for m in mus])
        lo, hi = wilson_interval(k, n)
        p = k / n
        col = COLOR.get(laps, "k")
        mk = markers[lx]
        ls = "-" if lx == LAMBDA_X else "--"
        err = [p - lo, hi - p]
        reps = f"{int(n.min())}-{int(n.max())}" if n.min() < n.max() else f"{int(n.max())}"
        ax.errorbar(
            mus,
            p,
            yerr=err,
            fmt=mk,
            capsize=3,
            color=col,
            label=f"{group_name(key)} ({reps} replicates per cell)",
        )
        r = fits.get(key)
        if r is None:
            continue
        bx.errorbar(
            mus - r["c"],
            p,
            yerr=err,
            fmt=mk,
            capsize=3,
            color=col,
            label=f"{group_name(key)}: width {width_text(r)}",
        )
        if r["width_lo"] > 0:  # a resolved width: the curve and its band
            for a, off in ((ax, 0.0), (bx, r["c"])):
                xs = np.linspace(mus.min(), mus.max(), 200)
                a.plot(xs - off, 1 / (1 + np.exp(-r["s"] * (xs - r["c"]))), color=col, lw=1, ls=ls)
                a.axvspan(r["lower"] - off, r["upper"] - off, color=col, alpha=0.12, lw=0)
    if split_budgets:
        cx = axs[2]
        laps = split_budgets[0]
        split_colour = dict(
            zip(
                sorted(k[1] for k in data if k[0] == laps),
                ["tab:red", "tab:blue", "tab:purple", "tab:brown", "tab:olive"],
                strict=False,
            )
        )
        for key in sorted(k for k in data if k[0] == laps):
            mus = np.array(sorted(data[key]))
            k = np.array([data[key][m]["k"] for m in mus])
            n = np.array([data[key][m]["n"] for m in mus])
            lo, hi = wilson_interval(k, n)
            col = split_colour[key[1]]
            r = fits.get(key)
            label = f"lambda_x {key[1]:g}" + (
                f": centre {r['c']:.4f}, width {width_text(r)}" if r else ""
            )
            cx.errorbar(
                mus,
                k / n,
                yerr=[k / n - lo, hi - k / n],
                fmt=markers[key[1]],
                capsize=3,
                color=col,
                label=label,
            )
            if r is not None and r["width_lo"] > 0:
                xs = np.linspace(mus.min(), mus.max(), 200)
                cx.plot(xs, 1 / (1 + np.exp(-r["s"] * (xs - r["c"]))), color=col, lw=1)
                cx.axvline(r["c"], color=col, lw=0.8, ls="--")
        cx.set_xlabel("mu")
        cx.legend(fontsize=7, loc="lower left")
        cx.set_title(f"(c) L = {laps}: the drive split (0 rear, 1 front drive)", fontsize=9)
    for a in axs:
        for lev in (0.05, 0.95):
            a.axhline(lev, color="0.7", lw=0.8, ls=":")
        a.set_ylim(-0.04, 1.04)
        own_legend = split_budgets and a is axs[2]  # panel (c) placed its own
        if not own_legend and a.get_legend_handles_labels()[0]:  # (b) is empty without a fit
            a.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("mu")
    ax.set_ylabel("P(drift within L laps), 95 % Wilson")
    ax.set_title(
        "(a) paper80, lambda_x 0.5 unless named (shaded: fitted 0.05-0.95 band)", fontsize=9
    )
    bx.set_xlabel("mu - fitted centre of its group")
    bx.set_title("(b) the groups side by side", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"figure: {path}")


def write_table(rows, path: Path):
    import csv

    keys = ["laps", "lambda_x", "cells", "instances", "c", "c_lo", "c_hi", "lower", "upper",
            "width", "width_lo", "width_hi", "step", "error"]  # fmt: skip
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
    ap.add_argument(
        "--lambda-x",
        type=float,
        default=LAMBDA_X,
        help="the drive split of the cells --mu runs (front share; 0.5 the paper's)",
    )
    ap.add_argument("--size", type=float, default=1e-5, help="relative perturbation size")
    ap.add_argument("--chunk-size", type=int, default=8)
    ap.add_argument(
        "--with",
        dest="extra",
        action="append",
        default=[],
        help="more stored cells (a folder of mu_* studies), e.g. results/backend_distribution/daqp",
    )
    ap.add_argument(
        "--against",
        action="append",
        default=[],
        help="another --out folder (e.g. another --size): its cells that match "
        "stored ones are compared, cell by cell and over the cells",
    )
    ap.add_argument("--out", default=str(ROOT / "results" / "lap_budget_band"))
    ap.add_argument("--figure", default=str(ROOT / "studies" / "figures" / "lap_budget_band.png"))
    ap.add_argument("--table", default=str(ROOT / "results" / "lap_budget_band" / "band.csv"))
    args = ap.parse_args(argv)
    for mu in [float(m) for m in args.mu.split(",") if m]:
        wall = run_cell(args, mu)
        print(
            f"{group_name((args.laps, args.lambda_x))}: mu = {mu:g}, "
            f"{args.replicates} replicates, " + (f"{wall:.0f} s" if wall else "stored"),
            file=sys.stderr,
        )
    data = load(args.out, args.extra)
    if not data:
        print("no stored study: run with --mu first", file=sys.stderr)
        return 1
    rows = report(args, data)
    for other in args.against:
        for line in compare_lines(data, load(other), other):
            print(line)
    figure(data, rows, Path(args.figure))
    write_table(rows, Path(args.table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
