"""Command line: parse and dispatch only."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_figure(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from jaxdrift.params import VehicleParams
    from jaxdrift.plotting.tire import plot_tire_curves
    from jaxdrift.sweep.store import save_figure

    if args.name == "tire":
        fig, _, _ = plot_tire_curves(VehicleParams(mu=args.mu))
        for path in save_figure(fig, Path(args.out) / "fig3a_tire"):
            print(f"wrote {path}")
    return 0


def _cmd_run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from tqdm import tqdm

    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.sim import main_job
    from jaxdrift.track import load_track

    vp = VehicleParams(mu=args.mu, lambda_x=args.lambda_x)
    cp = ControllerParams()
    track = load_track(args.track)
    bar = tqdm(total=args.laps, desc=f"{args.method} mu={args.mu:g}", unit="lap")

    def progress(lap, info):
        bar.set_postfix(lap=lap, t=f"{info['time']:.2f}s", ok=info["accepted"])
        bar.update(1)

    out = main_job.run_and_report(vp, cp, track, method=args.method, n_laps=args.laps,
                                  out_dir=Path(args.out), backend=args.backend,
                                  progress=progress)  # fmt: skip
    bar.close()
    print(out["table"])
    for path in out["paths"]:
        print(f"wrote {path}")
    return 0 if not out["failed"] else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxdrift", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="BE-LMPC lap run (default: the paper's main case)")
    run.add_argument("--mu", type=float, default=0.6, help="tyre-road friction (default 0.6)")
    run.add_argument("--method", default="be_lmpc", choices=["be_lmpc", "grip", "fixed"])
    run.add_argument("--laps", type=int, default=12, help="total laps incl. the 2 initial laps")
    run.add_argument("--track", default="paper80", help="'paper80' or a track .toml file")
    run.add_argument("--lambda-x", type=float, default=0.5, help="front share of Fx")
    run.add_argument("--backend", default="clarabel", help="QP backend (clarabel, piqp)")
    run.add_argument("--out", default="results/main", help="output folder")
    run.set_defaults(func=_cmd_run)
    fig = sub.add_parser("figure", help="write a stand-alone figure")
    fig.add_argument("name", choices=["tire"], help="tire: paper Fig. 3(a)")
    fig.add_argument("--mu", type=float, default=0.6)
    fig.add_argument("--out", default="results")
    fig.set_defaults(func=_cmd_figure)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
