"""Regenerate the README's thumbnails from the current results, and the combined figure.

    python studies/make_figures.py            # after `jaxdrift run` and the study commands

Each thumbnail is the study's own report figure (written by `jaxdrift study`), scaled to
900 px wide into studies/figures/, so the README's pictures always come from the code that
made its numbers. Studies without results are skipped (and named). The combined figure
shows where drift emerges over (mu, lambda_x) and over (road mu, model mu).
"""

from __future__ import annotations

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
    from jaxdrift.sweep.store import load_dataset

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
    plot_first_drift_map(v.coords["mu"], v.coords["lambda_x"], first, (3, hi), ax=ax[0, 0],
                         xlabel=r"friction $\mu$ (-)", ylabel=r"front drive share $\lambda_x$ (-)",
                         title="(a) drive split: 0 rear, 1 front drive")  # fmt: skip
    v = StudyView(mism)
    first = v.first if v.dims[0] == "plant.mu" else v.first.T  # (plant, model)
    plot_first_drift_map(v.coords["plant.mu"], v.coords["model.mu"], first, (3, hi),
                         ax=ax[0, 1], xlabel=r"road $\mu$ (plant)",
                         ylabel=r"believed $\hat\mu$ (model)",
                         title="(b) friction mismatch (dashed: matched)")  # fmt: skip
    both = np.intersect1d(v.coords["plant.mu"], v.coords["model.mu"])
    ax[0, 1].plot(both, both, "k--", lw=1.2)
    fig.suptitle(f"Where BE-LMPC drift emerges within {hi} laps on paper80 "
                 "(first accepted drift lap; hatched: none)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return True


def main() -> int:
    FIGURES.mkdir(parents=True, exist_ok=True)
    missing = []
    for name, rel in SOURCES.items():
        src = RESULTS / rel
        if src.is_file():
            thumbnail(src, FIGURES / f"{name}.png")
            print(f"wrote {FIGURES / name}.png from {src.relative_to(ROOT)}")
        else:
            missing.append(rel)
    if combined(FIGURES / "where_drift_emerges.png"):
        print(f"wrote {FIGURES / 'where_drift_emerges.png'}")
    else:
        missing.append("drivetrain and mismatch results (combined figure)")
    for rel in missing:
        print(f"skipped: results/{rel} not found", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
