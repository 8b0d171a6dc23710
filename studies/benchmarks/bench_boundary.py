"""Questions, not grids: three studies asked both ways, side by side in one sitting.

Run::

    python studies/benchmarks/bench_boundary.py            # runs what is not stored, then compares
    python studies/benchmarks/bench_boundary.py --rerun    # runs all six studies afresh
    python studies/benchmarks/bench_boundary.py --only 2d --rerun adaptive

1. 2-D: where drift within 12 laps begins over mu in [0.4, 1.2] x lambda_x in [0, 1]
   (paper80, BE-LMPC): the dense 33 x 11 grid at the full budget
   (``boundary_dense.toml``) against ``kind = "boundary"`` (``studies/drift_boundary.toml``).
   The boundary of each (the 0.5 contour of the label, linearly interpolated from the
   points each evaluated) is compared in units of the dense spacing (0.025, 0.1): the
   largest distance from either line to the other.
2. 1-D: the lowest mu with no drift within 12 laps to +-0.005 (``boundary_1d.toml``,
   k-section in rounds of 16, at most 48 instances; a dense grid at that spacing has 161),
   checked against the dense grid's lambda_x = 0.5 column.
3. Stop rules: 16 friction values x 60 laps at the full budget (``stop_budget.toml``)
   against ``stop = ["first_drift", "settled"]`` in 4 refilled lanes (``stop_rules.toml``):
   instance-laps, wall time, slot occupancy, and whether the first drift laps agree.

Each study is one ``jaxdrift study`` process with the default executor (a worker per core);
wall = the study's own ``wall_time_s`` (chunks run, workers started, files written) and the
command's process time. The compilation cache is the user's (a study's first chunk on a
fresh machine includes compiling). A figure of the 2-D comparison is written to
``results/bench_boundary.png``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPECS = {
    "dense": ROOT / "studies/benchmarks/boundary_dense.toml",
    "adaptive": ROOT / "studies/drift_boundary.toml",
    "1d": ROOT / "studies/benchmarks/boundary_1d.toml",
    "budget": ROOT / "studies/benchmarks/stop_budget.toml",
    "stop": ROOT / "studies/benchmarks/stop_rules.toml",
}
GROUPS = {"2d": ("dense", "adaptive"), "1d": ("1d", "dense"), "stop": ("budget", "stop")}


def _study(key: str, rerun) -> tuple:
    """``(results Dataset, process seconds or None when it was stored)``; ``rerun``: a
    set of study keys to run afresh."""
    from jaxdrift.storage.store import load_dataset
    from jaxdrift.sweep.spec import load_spec

    spec = load_spec(SPECS[key])
    out = ROOT / spec.output
    seconds = None
    rerun = key in rerun
    if rerun or not (out / "results.nc").is_file():
        cmd = [
            sys.executable,
            "-m",
            "jaxdrift.cli",
            "study",
            str(SPECS[key]),
            "--yes",
            "--out",
            str(out),
        ] + (["--recompute"] if rerun else [])
        if rerun and out.exists():
            import shutil

            shutil.rmtree(out)
        print(f"running {SPECS[key].name} ...", flush=True)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        seconds = time.perf_counter() - t0
        if done.returncode != 0:
            sys.exit(f"{SPECS[key].name} failed:\n{done.stderr[-3000:]}")
    return spec, load_dataset(out / "results.nc"), seconds


def _wall(ds, seconds) -> str:
    study = float(ds.attrs.get("wall_time_s", np.nan))
    return f"{study:.0f} s" + (f" ({seconds:.0f} s command)" if seconds else " (stored)")


def _dense_label(ds):
    """Dense grid -> (points (n, 2), drift within the budget 0/1 (n,))."""
    first = ds["first_drift_lap"].transpose("mu", "lambda_x").values
    mu, lx = np.meshgrid(ds["mu"].values, ds["lambda_x"].values, indexing="ij")
    return np.stack([mu.ravel(), lx.ravel()], axis=1), (first.ravel() > 0).astype(float)


def compare_2d(rerun: bool) -> None:
    from jaxdrift.report.boundary import learner_results
    from jaxdrift.sweep.boundary_lines import boundary_lines, lines_distance

    _, dense, t_dense = _study("dense", rerun)
    spec, ada, t_ada = _study("adaptive", rerun)
    axes, per = learner_results(spec, ada)
    _, P, V, R, laps_ada = per[0]
    Pd, Vd = _dense_label(dense)
    lines_d = boundary_lines(axes, Pd, Vd, 0.5)
    lines_a = boundary_lines(axes, P, V, 0.5)
    scale = (0.025, 0.1)
    d_ad = lines_distance(lines_a, lines_d, scale)
    d_da = lines_distance(lines_d, lines_a, scale)
    laps_dense = int(dense["laps_done"].sum())
    print("\n## 2-D: drift within 12 laps over mu x lambda_x")
    print(
        f"dense 33 x 11:  {Pd.shape[0]} instances, {laps_dense} instance-laps, "
        f"wall {_wall(dense, t_dense)}"
    )
    print(
        f"boundary:       {len(V)} instances in {R.max()} rounds, {laps_ada} instance-laps "
        f"({laps_ada / laps_dense:.1%} of the dense grid's), wall {_wall(ada, t_ada)}, "
        f"slot occupancy {ada.attrs['slot_occupancy']:.1%}"
    )
    ratio = float(ada.attrs["wall_time_s"]) / float(dense.attrs["wall_time_s"])
    print(f"wall time ratio boundary / dense: {ratio:.2f}")
    print(f"boundary lines: {len(lines_a)} (adaptive), {len(lines_d)} (dense)")
    print(
        f"largest distance, in dense spacings: adaptive -> dense {d_ad:.2f}, "
        f"dense -> adaptive {d_da:.2f} (within one spacing: {max(d_ad, d_da) <= 1.0})"
    )
    _figure(axes, P, V, R, lines_a, Pd, Vd, lines_d)


def _figure(axes, P, V, R, lines_a, Pd, Vd, lines_d) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from jaxdrift.plotting.boundary import plot_boundary
    from jaxdrift.sweep.boundary_lines import grid_map

    fig, ax, _ = plot_boundary(
        [a.name for a in axes],
        P,
        V,
        0.5,
        lines_a,
        grid=grid_map(axes, Pd, Vd),
        round_of=R,
        labels=["mu", "lambda_x (front share of drive)"],
        value_label="drifts within 12 laps (dense grid)",
        title="boundary study (points, red) over the dense grid (map, dashed)",
    )
    for k, line in enumerate(lines_d):
        ax.plot(
            line[:, 0],
            line[:, 1],
            color="white",
            lw=1.4,
            ls="--",
            zorder=7,
            label="dense 33 x 11" if k == 0 else None,
        )
    ax.legend(fontsize=7, loc="upper right", framealpha=0.85)
    path = ROOT / "results" / "bench_boundary.png"
    path.parent.mkdir(exist_ok=True)
    fig.savefig(path, dpi=150)
    print(f"figure: {path.relative_to(ROOT)}")


def compare_1d(rerun: bool) -> None:
    import json

    spec, one, t_one = _study("1d", rerun)
    _, dense, _ = (
        _study("dense", set())
        if (ROOT / "results/boundary_dense/results.nc").is_file()
        else (None, None, None)
    )
    s = json.loads(one.attrs["samplers"])[0]
    mu, target = one["mu"].values, one["target"].values
    lo, hi = s["bracket"] if s["bracket"] else (np.nan, np.nan)
    print("\n## 1-D: the lowest mu with no drift within 12 laps (lambda_x = 0.5)")
    print(
        f"k-section: {len(mu)} instances in {one.attrs['rounds']} rounds (dense at 0.005: "
        f"161), {int(one['laps_done'].sum())} instance-laps, wall {_wall(one, t_one)}"
    )
    print(
        f"no drift from mu = {(lo + hi) / 2:.4f} +- {(hi - lo) / 2:.4f} "
        f"(drifts at {lo:.4f}, not at {hi:.4f})"
    )
    if dense is not None:
        col = dense.sel(lambda_x=0.5, method="nearest")
        drift = col["first_drift_lap"].values > 0
        m = col["mu"].values
        print(
            f"dense grid at lambda_x = 0.5: drifts up to mu = {m[drift].max():.3f}, "
            f"not from {m[~drift & (m > m[drift].max())].min():.3f}; "
            f"drifting points above the k-section's answer: {int(np.sum(m[drift] > hi))}"
        )
    order = np.argsort(mu)
    mono = np.all(np.diff(target[order]) <= 0)
    print(f"label monotone in mu over the k-section's points: {bool(mono)}")
    if not mono:
        band = mu[(target == 1) & (mu > hi)]
        print(
            f"drifts again above the answer, up to mu = {band.max():.4f}: the 12-lap label "
            f"changes over a band [{lo:.4f}, {band.max():.4f}], not at one point"
        )
    for w in s["warnings"]:
        print(f"sampler: {w}")


def compare_stop(rerun: bool) -> None:
    _, full, t_full = _study("budget", rerun)
    _, stop, t_stop = _study("stop", rerun)
    lf, ls = int(full["laps_done"].sum()), int(stop["laps_done"].sum())
    ff, fs = full["first_drift_lap"].values, stop["first_drift_lap"].values
    print("\n## Stop rules: 16 mu values x 60 laps")
    print(
        f"full budget:  {lf} instance-laps, wall {_wall(full, t_full)}, "
        f"slot occupancy {full.attrs['slot_occupancy']:.1%}"
    )
    print(
        f"stop rules:   {ls} instance-laps ({ls / lf:.1%}), wall {_wall(stop, t_stop)}, "
        f"slot occupancy {stop.attrs['slot_occupancy']:.1%}"
    )
    ratio = float(stop.attrs["wall_time_s"]) / float(full.attrs["wall_time_s"])
    print(f"wall time ratio stop / full: {ratio:.2f}")
    print(f"first drift laps, full:  {ff.tolist()}")
    print(f"first drift laps, stop:  {fs.tolist()}  identical: {bool(np.array_equal(ff, fs))}")
    names, counts = np.unique(stop["stop_reason"].values, return_counts=True)
    reasons = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    print(f"stop reasons: {reasons}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--rerun",
        nargs="*",
        choices=list(SPECS),
        default=None,
        help="run these studies afresh (no names: every one)",
    )
    p.add_argument("--only", nargs="*", choices=list(GROUPS), default=list(GROUPS))
    args = p.parse_args()
    rerun = set() if args.rerun is None else set(args.rerun or SPECS)
    for group in ("2d", "1d", "stop"):
        if group in args.only:
            {"2d": compare_2d, "1d": compare_1d, "stop": compare_stop}[group](rerun)


if __name__ == "__main__":
    main()
