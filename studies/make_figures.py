"""Regenerate the README's thumbnails from the current results and the current code.

    python studies/make_figures.py            # after `jaxdrift run` and the study commands
    python studies/make_figures.py --only main_overview friction_sweep
    python studies/make_figures.py --no-render   # rescale the report PNGs as they are

First each source report is drawn again from its stored data (results/main/run.nc, or
results/<study>/results.nc with the spec.json beside it), so a figure changed in the code
shows in the README without rerunning any controller; then each thumbnail is that report
figure scaled to 900 px wide into studies/figures/. The README's pictures thus always come
from the code that made its numbers. Studies without results are skipped (and named). The
combined figure shows where drift emerges over (mu, lambda_x) and over (road mu, model mu).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS, FIGURES = ROOT / "results", ROOT / "studies" / "figures"
WIDTH = 900
# thumbnail name -> the report figure it is made from
SOURCES = {
    "main_overview": "main/fig5_overview.png",
    "friction_sweep": "friction_sweep/fig7_friction.png",
    "method_ablation": "method_ablation/fig8_methods.png",
    "detector_sensitivity": "detector_sensitivity/fig_detector_maps.png",
    "mu_grid": "mu_grid/fig_mu_grid.png",
    "reachability": "reachability/fig_reach_arc_lap.png",
    "mismatch": "mismatch/fig_mismatch_methodbe_lmpc.png",
    "friction_patch": "friction_patch/fig_friction_patch.png",
    "envelope_grid": "envelope_grid/fig_envelope_mu0p6.png",
    "drivetrain": "drivetrain/fig_drivetrain.png",
    "speed_equation": "speed_equation/fig_speed_equation.png",
    "long_run": "long_run/fig_long_run.png",
    "long_run_profile": "long_run/fig_long_run_profile.png",
    "learning_rate": "learning_rate/fig_learning_rate.png",
    "drift_boundary": "drift_boundary/boundary.png",
    "tyre_model": "tyre_model/fig_tyre_model.png",
    "tyre_curves": "tyre_model/fig_tyre_curves.png",
    "exact_optimum": "exact_physics/fig_optimum_mu0p6.png",
    "exact_physics_runs": "exact_physics/fig_exact_physics_runs.png",
    "exact_steering": "exact_physics/fig_exact_steering.png",
    "learner_gates": "learner_gates/fig_learner_gates.png",
}


def thumbnail(src: Path, dst: Path) -> None:
    img = plt.imread(src)
    h, w = img.shape[:2]
    fig = plt.figure(figsize=(WIDTH / 100, WIDTH / 100 * h / w), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(img, interpolation="lanczos")
    ax.axis("off")
    fig.savefig(dst, dpi=100)
    plt.close(fig)


def combined(out: Path) -> bool:
    """First drift lap over (mu, lambda_x) and over (plant mu, model mu), side by side."""
    from jaxdrift.analysis.study_view import StudyView
    from jaxdrift.plotting.heatmaps import plot_first_drift_map
    from jaxdrift.storage.store import load_dataset

    paths = [RESULTS / "drivetrain" / "results.nc", RESULTS / "mismatch" / "results.nc"]
    if not all(p.is_file() for p in paths):
        return False
    drive, mism = (load_dataset(p) for p in paths)
    if "method" in mism.dims:
        mism = mism.sel({"method": "be_lmpc"})  # sel(method=...) is sel's own argument
    fig, ax = plt.subplots(1, 2, figsize=(11.0, 4.4), squeeze=False)
    v = StudyView(drive)
    hi = int(v.laps.max())
    first = v.first if v.dims[0] == "mu" else v.first.T  # (mu, lambda_x)
    plot_first_drift_map(
        v.coords["mu"],
        v.coords["lambda_x"],
        first,
        (3, hi),
        ax=ax[0, 0],
        xlabel=r"friction $\mu$ (-)",
        ylabel=r"front drive share $\lambda_x$ (-)",
        title="(a) drive split: 0 rear, 1 front drive",
    )
    v = StudyView(mism)
    first = v.first if v.dims[0] == "plant.mu" else v.first.T  # (plant, model)
    plot_first_drift_map(
        v.coords["plant.mu"],
        v.coords["model.mu"],
        first,
        (3, hi),
        ax=ax[0, 1],
        xlabel=r"road $\mu$ (plant)",
        ylabel=r"believed $\hat\mu$ (model)",
        title="(b) friction mismatch (dashed: matched)",
    )
    both = np.intersect1d(v.coords["plant.mu"], v.coords["model.mu"])
    ax[0, 1].plot(both, both, "k--", lw=1.2)
    fig.suptitle(
        f"Where BE-LMPC drift emerges within {hi} laps on paper80 "
        "(first accepted drift lap; hatched: none)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return True


def render(name: str, rel: str) -> bool:
    """Draw a thumbnail's source report again from its stored data; False when absent."""
    from jaxdrift.sim.results import upgrade  # files of an earlier schema read as current
    from jaxdrift.storage.store import load_dataset

    folder = RESULTS / Path(rel).parent
    if name == "main_overview":
        from jaxdrift.analysis.study_view import track_of
        from jaxdrift.report.main_case import write_run_report

        if not (folder / "run.nc").is_file():
            return False
        ds = upgrade(load_dataset(folder / "run.nc"))
        write_run_report(ds, track_of(ds), folder)
        return True
    from jaxdrift.report import write_report
    from jaxdrift.sweep.spec import parse_spec

    if not ((folder / "results.nc").is_file() and (folder / "spec.json").is_file()):
        return False
    data = json.loads((folder / "spec.json").read_text())
    data["output"] = str(folder)  # stored relative to where the study ran
    write_report(parse_spec(data, base_dir=ROOT), upgrade(load_dataset(folder / "results.nc")))
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Redraw the report figures the README shows from results/ (no controller "
        "is rerun) and write their thumbnails into studies/figures/.",
    )
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        choices=sorted(SOURCES) + ["where_drift_emerges"],
        help="thumbnails to make (default: all)",
    )
    parser.add_argument(
        "--no-render",
        action="store_true",
        help="scale the report PNGs already in results/ instead of redrawing "
        "them from the stored data",
    )
    args = parser.parse_args(argv)
    wanted = set(args.only or list(SOURCES) + ["where_drift_emerges"])
    FIGURES.mkdir(parents=True, exist_ok=True)
    missing, failed = [], []
    rendered, broken = set(), set()  # a study's report draws all its figures at once
    for name, rel in SOURCES.items():
        folder = Path(rel).parent
        if name not in wanted or folder in broken:
            continue
        if not args.no_render and folder not in rendered:
            try:
                found = render(name, rel)
            except Exception as err:  # one broken report must not stop the others
                # Its old thumbnail stays: rescaling the stale PNG would hide the failure.
                failed.append(f"{name}: {type(err).__name__}: {err}")
                broken.add(folder)
                continue
            if not found:
                missing.append(rel)
                continue
            rendered.add(folder)
        src = RESULTS / rel
        if src.is_file():
            thumbnail(src, FIGURES / f"{name}.png")
            print(f"wrote {FIGURES / name}.png from {src.relative_to(ROOT)}")
        elif rel not in missing:
            missing.append(rel)
    if "where_drift_emerges" in wanted:
        if combined(FIGURES / "where_drift_emerges.png"):
            print(f"wrote {FIGURES / 'where_drift_emerges.png'}")
        else:
            missing.append("drivetrain and mismatch results (combined figure)")
    for rel in missing:
        print(f"skipped: results/{rel} and its data not found", file=sys.stderr)
    for line in failed:
        print(f"failed, thumbnail left as it was: {line}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
