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


def _parse_values(text: str, name: str) -> list:
    """``a:b:n`` (linspace, n points) or a comma list."""
    try:
        if ":" in text:
            a, b, n = text.split(":")
            import numpy as np

            return [float(v) for v in np.linspace(float(a), float(b), int(n))]
        return [float(v) for v in text.split(",")]
    except ValueError as err:
        raise SystemExit(
            f"--{name}: expected 'start:stop:count' or 'v1,v2,...', got {text!r}"
        ) from err


def _cmd_sweep(args) -> int:
    import time

    from tqdm import tqdm

    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.sweep import store
    from jaxdrift.sweep.run import run_sweep, sweep_dataset
    from jaxdrift.track import load_track

    grid = {"mu": _parse_values(args.mu, "mu")}
    if args.lambda_x:
        grid["lambda_x"] = _parse_values(args.lambda_x, "lambda-x")
    methods = args.method.split(",")
    if len(methods) > 1:
        grid["method"] = methods
    base = VehicleParams()
    cp = ControllerParams()
    n_inst = 1
    for v in grid.values():
        n_inst *= len(v)
    bar = tqdm(total=n_inst, desc="sweep", unit="instance")
    t0 = time.perf_counter()
    names, inst, results = run_sweep(
        grid, track=args.track, base=base, cp=cp, n_laps=args.laps, backend=args.backend,
        workers=args.workers, progress=lambda done, total: bar.update(done - bar.n),
    )  # fmt: skip
    bar.close()
    wall = time.perf_counter() - t0
    if len(methods) == 1:
        for r in results:
            r.method = methods[0]
    ds = sweep_dataset(names, inst, results, cp, load_track(args.track), base)
    ds.attrs["wall_time_s"] = wall
    path = store.save_dataset(ds, Path(args.out) / "sweep.nc")
    steps = sum(len(r.X) for r in results)
    print(f"{n_inst} instances, {steps} instance-steps in {wall:.1f} s "
          f"({1e3 * wall / steps:.3f} ms wall per instance-step)")  # fmt: skip
    print(f"wrote {path}")
    return 0


def _cmd_study(args) -> int:
    import json
    import time

    import matplotlib

    matplotlib.use("Agg")
    from tqdm import tqdm

    from jaxdrift.sweep.executors import SchedulerError
    from jaxdrift.sweep.spec import SpecError, load_spec
    from jaxdrift.sweep.study import run_study

    try:
        spec = load_spec(args.spec)
        if args.out:
            spec.output = Path(args.out)
        if args.scheduler:
            spec.scheduler = args.scheduler
        if args.workers is not None:
            spec.workers = args.workers
        from jaxdrift.sweep.executors import TLSFiles, make_executor
        from jaxdrift.sweep.worker import default_cache_dir

        tls = TLSFiles(args.tls_ca_file or spec.tls_ca_file, args.tls_cert or spec.tls_cert,
                       args.tls_key or spec.tls_key)  # fmt: skip
        executor = make_executor(spec.scheduler, spec.workers, spec.retries, default_cache_dir(),
                                 tls=tls)  # fmt: skip
    except (SpecError, SchedulerError) as err:
        print(f"jaxdrift study: {err}", file=sys.stderr)
        return 2
    bar = tqdm(total=spec.n_instances, desc=spec.name, unit="instance")
    t0 = time.perf_counter()
    try:
        ds = run_study(spec, progress=lambda done, total: bar.update(done - bar.n),
                       log=bar.write, executor=executor)  # fmt: skip
    except SpecError as err:
        bar.close()
        print(f"jaxdrift study: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        bar.close()
        stored = len(list((Path(spec.output) / "chunks").glob("chunk_*.nc")))
        print(f"jaxdrift study: interrupted; {stored} chunks are stored in {spec.output}; "
              "run the same command again to resume", file=sys.stderr)  # fmt: skip
        return 130
    bar.close()
    failed = json.loads(ds.attrs.get("failed_instances", "[]"))
    if failed:
        print(f"jaxdrift study: {len(failed)} of {spec.n_instances} instances failed "
              f"(instances {failed}; errors in {Path(spec.output) / 'failed.json'}); "
              "results.nc holds the rest; run the same command again to retry them",
              file=sys.stderr)  # fmt: skip
        return 1
    from jaxdrift.report import write_report

    for path in write_report(spec, ds):
        print(f"wrote {path}")
    print(f"runtime {time.perf_counter() - t0:.1f} s for {spec.n_instances} instances "
          f"({executor.name})")  # fmt: skip
    return 0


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
    sw = sub.add_parser("sweep", help="batched sweep over mu (x lambda_x x method)")
    sw.add_argument("--mu", default="0.4:1.2:64", help="'start:stop:count' or a comma list")
    sw.add_argument("--lambda-x", default="", help="optional second axis, same syntax")
    sw.add_argument("--method", default="be_lmpc", help="one method or a comma list")
    sw.add_argument("--laps", type=int, default=12)
    sw.add_argument("--track", default="paper80")
    sw.add_argument("--backend", default="daqp", help="daqp (fast, condensed) or clarabel")
    sw.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes (default: one per core; env JAXDRIFT_WORKERS)",
    )
    sw.add_argument("--out", default="results/sweep")
    sw.set_defaults(func=_cmd_sweep)
    st = sub.add_parser("study", help="run a study spec (TOML) with resumable storage")
    st.add_argument("spec", help="studies/<name>.toml")
    st.add_argument("--out", default="", help="override the spec's output folder")
    st.add_argument(
        "--scheduler",
        default="",
        help="serial | processes (default) | local[:N] (Dask LocalCluster) | tls://HOST:PORT "
        "(a Dask scheduler over TLS) | tcp://HOST:PORT (trusted networks only)",
    )
    st.add_argument("--workers", type=int, default=None, help="local worker processes")
    st.add_argument("--tls-ca-file", default="", help="tls:// scheduler: the cluster's CA (PEM)")
    st.add_argument("--tls-cert", default="", help="tls:// scheduler: this client's certificate")
    st.add_argument("--tls-key", default="", help="tls:// scheduler: its key (if not in the cert)")
    st.set_defaults(func=_cmd_study)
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
