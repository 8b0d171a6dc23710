"""DAQP, the fused structured step and Clarabel in distribution over the paper80 12-lap drift
edge: does the fast backend answer the same questions as the default?

Run (one process, the serial executor; each cell's study is stored and resumed)::

    python studies/backend_distribution.py --backends daqp,structured_jit --mu 0.805,0.78,0.83
    python studies/backend_distribution.py --backends clarabel --mu 0.805 --replicates 8
    python studies/backend_distribution.py                             # the table and figure

Cells run friction by friction, each backend in turn, so an interrupted run leaves whole
pairs; rerun the same line to resume (a stored cell is read, a cell cut short resumes from
its last stored chunk of ``--chunk-size`` instances).

Each backend and friction value is one replicated study of kind ``sweep`` at ``lambda_x`` 0.5
(the default split, where the edge studies measured the band: 5/16 drift at mu = 0.8047), 12
laps, every lap driven (no stop rule), K replicates with the default perturbation
(``controller.v_follow`` x (1 + 1e-5 z_k), seed 0), one study per cell in
``<out>/<backend>/mu_<mu>`` (run or resumed cell by cell; a stored cell is read, never
rerun). The z_k are the same for every backend and every K (a prefix of one seeded
stream), so replicate k of a Clarabel study with fewer replicates is replicate k of the
others.

The test, per cell and pair of backends:

- drift probabilities: the two-sided Fisher exact test of equal proportions at 5 % on
  the two counts, each cell on its own (no correction over cells, which makes a
  disagreement easier to find, not harder), and whether the two 95 % Wilson intervals
  overlap. They agree where no cell rejects. Over all cells at once: a permutation test
  that shuffles the backend labels of each cell's answers within the cell (the sum over
  cells of the difference in drift fraction; :mod:`jaxdrift.analysis.noise_band`).
  Beside them, not part of the verdict: how many replicates keep their verdict across the
  backends (replicate k is the same perturbation under each) and the exact McNemar p of
  the pairs that disagree, which is sharper than Fisher where the backends' difference is
  too small for the closed loop to amplify fully within the budget.
- lap times, away from the edge (cells where both backends give every replicate the
  same verdict, all drift or none): each replicate's accepted lap times against the
  same replicate's under the other backend (paired by z_k), |a - b| / b over every lap;
  they agree where the largest is at most ``--lap-tol`` (5e-3).

Printed: the per-cell table, the verdict of each test, and each study's wall time; the
figure (``--figure``) draws the probability with its interval per backend over mu and the
paired lap-time differences by lap.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = ("daqp", "structured_jit", "clarabel")
LABEL = {"daqp": "DAQP", "structured_jit": "structured_jit", "clarabel": "Clarabel"}
FLOOR = 1e-13  # where the figure draws equal lap times (below the first differences, ~1e-12)
COLOR = {"daqp": "tab:blue", "structured_jit": "tab:orange", "clarabel": "tab:green"}


def cell_dir(args, backend: str, mu: float) -> Path:
    return Path(args.out) / backend / f"mu_{mu:.4f}"


def spec_of(args, backend: str, mu: float, replicates: int) -> dict:
    # One study per cell: a backend as slow as Clarabel can be run cell by cell, and each
    # cell resumes on its own (a study's identity holds its grid).
    return dict(
        name=f"backend_distribution_{backend}",
        kind="sweep",
        track=args.track,
        laps=args.laps,
        backend=backend,
        output=str(cell_dir(args, backend, mu)),
        sweep={"mu": [float(mu)]},
        replicates=replicates,
        perturbation={"field": "controller.v_follow", "size": args.size, "seed": 0},
        stop="budget",
        bound=False,
        scheduler="serial",
        chunk_size=args.chunk_size,
    )


def run_cell(args, backend: str, mu: float, replicates: int) -> float:
    """Runs (or resumes) one cell's study; its wall time here, also kept beside it."""
    import jaxdrift

    out = cell_dir(args, backend, mu)
    if (out / "results.nc").is_file():
        return 0.0
    t0 = time.perf_counter()
    jaxdrift.study(spec_of(args, backend, mu, replicates), yes=True, progress=True, report=False)
    wall = time.perf_counter() - t0
    log = out / "walls.json"
    walls = json.loads(log.read_text()) if log.is_file() else []
    walls.append(
        {"wall_s": wall, "replicates": replicates, "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
    )
    log.write_text(json.dumps(walls, indent=1))
    return wall


def load(args, backend: str):
    """Per stored cell of a backend: ``{mu: dict(k, n, y, first, times)}``."""
    from jaxdrift.analysis.dataset import open_dataset
    from jaxdrift.analysis.replicates import outcomes
    from jaxdrift.analysis.study_view import StudyView

    cells = {}
    for path in sorted((Path(args.out) / backend).glob("mu_*/results.nc")):
        view = StudyView(open_dataset(path))
        if view.dims != ["mu", "replicate"]:
            raise ValueError(f"{path}: dims {view.dims}; expected one mu cell with replicates")
        failure = view.ds["failure"].transpose(*view.dims).values
        y = outcomes(view.first, failure)[0]
        times = view.ds["lap_time"].transpose("mu", "replicate", "lap").values[0]
        walls = path.parent / "walls.json"
        cells[round(float(view.coords["mu"][0]), 6)] = dict(
            k=int(np.nansum(y)),
            n=int(np.isfinite(y).sum()),
            y=y,
            first=np.asarray(view.first[0]),
            times=np.where(view.accepted[0], times.astype(float), np.nan),
            wall=sum(w["wall_s"] for w in json.loads(walls.read_text()))
            if walls.is_file()
            else None,
        )
    return cells


def fisher_p(k1, n1, k2, n2) -> float:
    from jaxdrift.analysis.noise_band import fisher_p

    return fisher_p(k1, n1, k2, n2)


def paired_rel(a, b):
    """|a - b| / b over the replicates and laps both have (paired by replicate index)."""
    r = min(len(a["times"]), len(b["times"]))
    ta, tb = a["times"][:r], b["times"][:r]
    both = np.isfinite(ta) & np.isfinite(tb)
    rel = np.full(ta.shape, np.nan)
    rel[both] = np.abs(ta[both] - tb[both]) / np.abs(tb[both])
    return rel


def decided(c) -> bool:
    return c["n"] > 0 and c["k"] in (0, c["n"])


def growth(args, data, names, mus):
    """How far the same replicate under two backends has moved apart by lap, at every cell
    (edge cells included): the paired relative lap-time difference's median and max at a
    few laps, beside the replicates' own spread of the last lap (the scale the verdict
    noise saturates at)."""
    if "daqp" not in names:
        return
    last = args.laps
    laps = sorted({3, max(3, last // 2), max(3, last - 3), last})
    print(
        "\nthe same replicate under both backends, |lap time - DAQP's| / DAQP's by lap "
        "(median / max over the replicates)\n"
    )
    head = " | ".join(f"lap {lap}" for lap in laps)
    print(f"| backend | mu | {head} | last lap, replicate std (DAQP; s) |")
    print("|---|---:|" + "---|" * len(laps) + "---:|")
    for b in names:
        if b == "daqp":
            continue
        for mu in mus:
            a, ref = data[b].get(mu), data["daqp"].get(mu)
            if a is None or ref is None:
                continue
            rel = paired_rel(a, ref)
            cols = []
            for lap in laps:
                col = rel[:, lap - 1] if lap <= rel.shape[1] else np.array([np.nan])
                if np.isfinite(col).any():
                    cols.append(f"{np.nanmedian(col):.1e} / {np.nanmax(col):.1e}")
                else:
                    cols.append("-")
            t = ref["times"][:, -1]
            std = f"{np.nanstd(t, ddof=1):.3f}" if np.isfinite(t).sum() > 1 else "-"
            print(f"| {LABEL[b]} | {mu:g} | " + " | ".join(cols) + f" | {std} |")


def report(args, data) -> bool:
    from jaxdrift.analysis.noise_band import mcnemar_p
    from jaxdrift.analysis.replicates import wilson_interval

    names = [b for b in BACKENDS if data.get(b)]
    mus = sorted({m for b in names for m in data[b]})
    print(
        f"{args.track}, lambda_x 0.5, {args.laps} laps, perturbation controller.v_follow "
        f"x (1 + {args.size:g} z_k), seed 0; drift within the budget at the nominal "
        "thresholds\n"
    )
    head = " | ".join(f"{LABEL[b]} drifted / answered, p [95 % Wilson]" for b in names)
    print(f"| mu | {head} | first drift lap (each backend) |")
    print("|---:|" + "---|" * len(names) + "---|")
    for mu in mus:
        row = []
        first = []
        for b in names:
            c = data[b].get(mu)
            if c is None:
                row.append("-")
                first.append("-")
                continue
            lo, hi = wilson_interval(c["k"], c["n"])
            row.append(f"{c['k']} / {c['n']}, {c['k'] / c['n']:.2f} [{lo:.2f}, {hi:.2f}]")
            f = c["first"][c["first"] > 0]
            first.append(f"{int(f.min())}-{int(f.max())}" if f.size else "none")
        print(f"| {mu:g} | " + " | ".join(row) + f" | {' / '.join(first)} |")
    ok = True
    print(
        "\nper cell, against DAQP: Fisher exact two-sided p (equal drift probabilities), "
        "Wilson intervals overlap, paired lap times max |a - b| / b where both decided\n"
    )
    print(
        "| backend | mu | replicates compared | Fisher p | intervals overlap | "
        "lap times: max rel. diff (p99) over accepted laps | verdicts paired equal | "
        "McNemar p (paired) |"
    )
    print("|---|---:|---:|---:|---|---|---:|---:|")
    worst = {}
    for b in names:
        if b == "daqp" or "daqp" not in names:
            continue
        for mu in mus:
            a, ref = data[b].get(mu), data["daqp"].get(mu)
            if a is None or ref is None:
                continue
            p = fisher_p(a["k"], a["n"], ref["k"], ref["n"])
            la, ha = wilson_interval(a["k"], a["n"])
            lr, hr = wilson_interval(ref["k"], ref["n"])
            overlap = bool(la <= hr and lr <= ha)
            lap = "- (edge)"
            if decided(a) and decided(ref) and a["k"] / a["n"] == ref["k"] / ref["n"]:
                rel = paired_rel(a, ref)
                m, q = np.nanmax(rel), np.nanpercentile(rel, 99)
                worst[b] = max(worst.get(b, 0.0), float(m))
                lap = f"{m:.1e} ({q:.1e})"
                ok &= bool(m <= args.lap_tol)
            r = min(len(a["y"]), len(ref["y"]))
            same = int(np.sum(a["y"][:r] == ref["y"][:r]))
            ok &= p >= 0.05
            pm = mcnemar_p(a["y"], ref["y"])
            print(
                f"| {LABEL[b]} | {mu:g} | {r} | {p:.2f} | {'yes' if overlap else 'NO'} | "
                f"{lap} | {same} / {r} | {pm:.2f} |"
            )
    from jaxdrift.analysis.noise_band import stratified_permutation_p

    for b in names:
        if b == "daqp" or "daqp" not in names:
            continue
        pairs = [
            (data[b][m]["k"], data[b][m]["n"], data["daqp"][m]["k"], data["daqp"][m]["n"])
            for m in mus
            if m in data[b] and m in data["daqp"]
        ]
        if pairs:
            p = stratified_permutation_p(pairs)
            ok &= p >= 0.05
            print(
                f"\n{LABEL[b]} vs DAQP over {len(pairs)} cells: permutation p = {p:.3f} "
                "(labels shuffled within each cell; sum of |drift fraction "
                "difference|)"
            )
    growth(args, data, names, mus)
    for b, m in worst.items():
        print(
            f"\n{LABEL[b]} vs DAQP away from the edge: largest paired lap-time difference "
            f"{m:.1e} relative ({'within' if m <= args.lap_tol else 'ABOVE'} "
            f"{args.lap_tol:g})"
        )
    print(
        f"\nverdict: {'the distributions agree' if ok else 'they DIFFER'} (Fisher p >= 0.05 "
        f"at every cell and over all cells, lap times within {args.lap_tol:g} where "
        "decided)"
    )
    for b in names:
        got = [c["wall"] for c in data[b].values() if c["wall"]]
        n = sum(c["n"] for c in data[b].values())
        if got:
            print(
                f"{LABEL[b]}: {len(data[b])} cells, {n} instances answered, "
                f"{sum(got):.0f} s of study wall time (serial executor)"
            )
    return ok


def figure(args, data, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.analysis.replicates import wilson_interval

    names = [b for b in BACKENDS if data.get(b)]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    offs = {b: (i - (len(names) - 1) / 2) * 0.0008 for i, b in enumerate(names)}
    for b in names:
        mus = sorted(data[b])
        k = np.array([data[b][m]["k"] for m in mus])
        n = np.array([data[b][m]["n"] for m in mus])
        lo, hi = wilson_interval(k, n)
        p = k / n
        x = np.array(mus) + offs[b]
        reps = f"{int(n.min())}-{int(n.max())}" if n.min() < n.max() else f"{int(n.max())}"
        ax.errorbar(
            x,
            p,
            yerr=[p - lo, hi - p],
            fmt="o",
            capsize=3,
            color=COLOR[b],
            label=f"{LABEL[b]} ({reps} replicates per cell)",
        )
    ax.axhline(0.5, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("mu")
    ax.set_ylabel(f"P(drift within {args.laps} laps), 95 % Wilson")
    ax.set_ylim(-0.04, 1.04)
    ax.set_title("(a) drift probability over the edge")
    ax.legend(fontsize=8, loc="upper right")
    if "daqp" in names:
        # one colour per backend (what the panel compares), one line per friction cell
        for b in names:
            if b == "daqp":
                continue
            cells = [(mu, c) for mu, c in sorted(data[b].items()) if mu in data["daqp"]]
            drawn = 0
            for mu, c in cells:
                rel = paired_rel(c, data["daqp"][mu])
                if not np.isfinite(rel).any():
                    continue
                laps = np.arange(1, rel.shape[1] + 1)
                # equal lap times (the follower laps: no QP) drawn at the floor
                with np.errstate(all="ignore"):
                    med = np.maximum(np.nanmedian(rel, axis=0), FLOOR)
                    top = np.maximum(np.nanmax(rel, axis=0), FLOOR)
                label = (
                    f"{LABEL[b]}: {len(cells)} cells, mu {cells[0][0]:g}-{cells[-1][0]:g}"
                    if drawn == 0
                    else None
                )
                bx.semilogy(laps, med, "-o", ms=2.5, lw=1.2, color=COLOR[b], alpha=0.8, label=label)
                bx.semilogy(laps, top, ":", lw=0.9, color=COLOR[b], alpha=0.6)
                drawn += 1
        bx.axhline(args.lap_tol, color="k", lw=0.8, ls="--", label=f"{args.lap_tol:g}")
        bx.legend(fontsize=8, loc="upper left")
    bx.set_xlabel("lap")
    bx.set_ylabel(f"|lap time - DAQP's| / DAQP's (0 drawn at {FLOOR:g})")
    bx.set_title("(b) same replicate vs DAQP, per cell (median; dotted: max)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"figure: {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backends", default="", help="run (or resume) these studies first")
    ap.add_argument("--mu", default="0.78,0.79,0.8,0.805,0.81,0.83")
    ap.add_argument("--replicates", type=int, default=16)
    ap.add_argument("--laps", type=int, default=12)
    ap.add_argument("--track", default="paper80")
    ap.add_argument("--size", type=float, default=1e-5, help="relative perturbation size")
    ap.add_argument(
        "--chunk-size",
        type=int,
        default=8,
        help="instances per chunk (resume granularity; one lane group)",
    )
    ap.add_argument("--lap-tol", type=float, default=5e-3)
    ap.add_argument("--out", default=str(ROOT / "results" / "backend_distribution"))
    ap.add_argument(
        "--figure", default=str(ROOT / "studies" / "figures" / "backend_distribution.png")
    )
    args = ap.parse_args(argv)
    mus = [float(m) for m in args.mu.split(",")]
    backends = list(filter(None, args.backends.split(",")))
    for b in backends:
        if b not in BACKENDS:
            ap.error(f"backend {b!r}; allowed: {', '.join(BACKENDS)}")
    # friction outermost: an interrupted run leaves whole pairs of cells, each comparable
    for mu in mus:
        for b in backends:
            wall = run_cell(args, b, mu, args.replicates)
            print(
                f"{b}: mu = {mu:g}, {args.replicates} replicates, "
                + (f"{wall:.0f} s" if wall else "stored"),
                file=sys.stderr,
            )
    data = {b: load(args, b) for b in BACKENDS}
    if not any(data.values()):
        print("no stored study: run with --backends first", file=sys.stderr)
        return 1
    report(args, data)
    figure(args, data, Path(args.figure))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
