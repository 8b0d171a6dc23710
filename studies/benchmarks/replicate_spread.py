"""Is an edge cell's verdict noise or sensitivity? One cell, K replicates, at several
perturbation sizes.

Run::

    python studies/benchmarks/replicate_spread.py     # stadium mu = 0.515, 6 laps, 4 sizes
    python studies/benchmarks/replicate_spread.py --track paper80 --mu 0.805 --laps 12
    python studies/benchmarks/replicate_spread.py --sizes 1e-9,1e-5 --replicates 32

Each size is one replicated study of kind ``sweep`` over one cell (``replicates = K``,
``[perturbation] field/size``, seed 0: the same z_k at every size, so replicate k is the
same direction of perturbation scaled by the size) in ``<out>/size_<size>``; a stored
study is reused (delete its folder to run it again). Printed per size: the drift
probability within the lap budget with its 95 % Wilson interval, the first drift lap's
median and range, and the lap-time spread over the replicates at the first learning lap,
at a middle lap and at the last lap every replicate drove; then, replicate by replicate,
whether the verdicts agree across sizes.

Reading it: where the closed loop amplifies any difference to one of order one within the
budget, the spread of outcomes is that of the amplified noise and does not depend on the
size over decades (the late-lap lap-time spread is the same at 1e-9 as at 1e-3, and the
probability is the same within its interval): the edge is noise, and only a probability
answers. Where it does not, the spread scales with the size (the early-lap spread grows
tenfold per decade and the verdicts at small sizes all agree with replicate 0): the edge is
sensitivity, a line that a finer parameter step resolves.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def run_one(args, size: float):
    """The replicated study of one size (stored, or run now); returns its Dataset."""
    import jaxdrift
    from jaxdrift.analysis.dataset import open_dataset

    out = Path(args.out) / f"size_{size:.0e}"
    if (out / "results.nc").is_file():
        return open_dataset(out / "results.nc"), 0.0
    spec = dict(
        name="replicate_spread",
        kind="sweep",
        track=args.track,
        laps=args.laps,
        backend=args.backend,
        output=str(out),
        sweep={"mu": [args.mu]},
        replicates=args.replicates,
        stop=args.stop.split(",") if args.stop else [],
        perturbation={"field": args.field, "size": size, "seed": args.seed},
        bound=False,
    )
    if args.workers:
        spec["workers"] = args.workers
    t0 = time.perf_counter()
    ds = jaxdrift.study(spec, yes=True, progress=False, report=False)
    return ds, time.perf_counter() - t0


def describe(ds) -> dict:
    from jaxdrift.analysis.study_view import StudyView

    view = StudyView(ds)
    got = {k: float(np.ravel(v)[0]) for k, v in view.replicates.items()}
    lt = (
        view.ds["lap_time"]
        .transpose("replicate", "lap", ...)
        .values.reshape(ds.sizes["replicate"], -1)
    )
    driven = np.isfinite(lt).all(axis=0)
    laps = view.laps
    common = laps[driven]
    first_learning = int(view.learning_laps.min()) if view.learning_laps.size else int(laps[0])
    last = int(common.max()) if common.size else first_learning
    mid = (
        int(common[np.argmin(np.abs(common - (first_learning + last) / 2))])
        if common.size
        else first_learning
    )
    spread = {
        lap: float(np.std(lt[:, list(laps).index(lap)], ddof=1))
        for lap in dict.fromkeys((first_learning, mid, last))
    }
    verdict = np.where(np.ravel(view.first) > 0, 1, 0)
    return {**got, "spread": spread, "verdict": verdict, "first": np.ravel(view.first)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--track", default="stadium")
    ap.add_argument("--mu", type=float, default=0.515, help="the edge cell's friction")
    ap.add_argument("--laps", type=int, default=6)
    ap.add_argument("--replicates", type=int, default=16)
    ap.add_argument("--sizes", default="1e-9,1e-7,1e-5,1e-3")
    ap.add_argument("--field", default="controller.v_follow")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stop", default="first_drift", help="stop rules ('' for the budget)")
    ap.add_argument("--backend", default="daqp")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=str(ROOT / "results" / "replicate_spread"))
    args = ap.parse_args(argv)
    sizes = [float(s) for s in args.sizes.split(",")]
    stop = args.stop or "budget"
    print(
        f"{args.track}, mu = {args.mu:g}, {args.laps} laps, {args.replicates} replicates, "
        f"{args.field} x (1 + size z_k), seed {args.seed}, stop {stop}"
    )
    rows = []
    for size in sizes:
        ds, wall = run_one(args, size)
        rows.append((size, describe(ds), wall))
        print(
            f"  size {size:.0e} done ({wall:.0f} s)" if wall else f"  size {size:.0e} stored",
            file=sys.stderr,
        )
    print()
    print(
        "| size | drifted / answered | drift_probability | 95 % Wilson interval | first drift "
        "lap median [min, max] | lap-time std (s) by lap |"
    )
    print("|---:|---:|---:|---|---|---|")
    for size, d, _ in rows:
        first = (
            "-"
            if not np.isfinite(d["first_drift_lap_median"])
            else f"{d['first_drift_lap_median']:g} [{d['first_drift_lap_min']:g}, "
            f"{d['first_drift_lap_max']:g}]"
        )
        spread = ", ".join(f"lap {lap}: {s:.2e}" for lap, s in d["spread"].items())
        print(
            f"| {size:.0e} | {int(d['drift_count'])} / {int(d['replicates_answered'])} | "
            f"{d['drift_probability']:.3f} | [{d['drift_probability_lower']:.3f}, "
            f"{d['drift_probability_upper']:.3f}] | {first} | {spread} |"
        )
    print()
    verdicts = np.stack([d["verdict"] for _, d, _ in rows])
    print("verdict per replicate (1 drift within the budget), rows by size, replicate 0 first:")
    for (size, d, _), v in zip(rows, verdicts, strict=True):
        print(f"  {size:.0e}: {''.join(map(str, v))}   first laps {d['first'].tolist()}")
    same = np.mean(np.all(verdicts == verdicts[:1], axis=0))
    print(f"replicates whose verdict is the same at every size: {same:.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
