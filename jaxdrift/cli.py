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

    from jaxdrift import jobs
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import load_track

    try:
        vp = VehicleParams(mu=args.mu, lambda_x=args.lambda_x)
        model = None
        if args.model_mu is not None:
            model = VehicleParams(mu=args.model_mu, lambda_x=args.lambda_x)
        cp = ControllerParams()
        track = load_track(args.track)
    except ValueError as err:
        print(f"jaxdrift run: {err}", file=sys.stderr)
        return 2
    bar = tqdm(total=args.laps, desc=f"{args.method} mu={args.mu:g}", unit="lap")

    def progress(done, total):
        bar.update(done - bar.n)

    try:
        out = jobs.run_and_report(vp, cp, track, method=args.method, n_laps=args.laps,
                                  out_dir=Path(args.out), backend=args.backend,
                                  progress=progress, model=model,
                                  model_friction=args.model_friction,
                                  stage=lambda text: bar.write(text))  # fmt: skip
    except KeyboardInterrupt:
        bar.close()
        print("jaxdrift run: interrupted", file=sys.stderr)
        return 130
    bar.close()
    print(out["table"])
    for path in out["paths"]:
        print(f"wrote {path}")
    return 0 if not out["failed"] else 1


def _is_int_axis(name: str) -> bool:
    from jaxdrift.sweep.axes import CONTROLLER_STATIC

    return name.startswith("controller.") and name.split(".", 1)[1] in CONTROLLER_STATIC


def _parse_values(text: str, name: str) -> list:
    """``a:b:n`` (linspace, n points) or a comma list (numbers, or words for ``method``)."""
    try:
        if ":" in text:
            a, b, n = text.split(":")
            import numpy as np

            if int(n) < 1:
                raise ValueError
            return [float(v) for v in np.linspace(float(a), float(b), int(n))]
        out = []
        for v in text.split(","):
            v = v.strip()
            try:
                out.append(int(v) if _is_int_axis(name) else float(v))
            except ValueError:
                out.append(v)  # words (methods); the axis check names bad ones
        return out
    except ValueError as err:
        raise SystemExit(
            f"jaxdrift sweep: --{name}: expected 'start:stop:count' (count >= 1) or "
            f"'v1,v2,...', got {text!r}"
        ) from err


def _sweep_grid(args) -> dict:
    grid = {"mu": _parse_values(args.mu, "mu")} if args.mu else {}
    if args.lambda_x:
        grid["lambda_x"] = _parse_values(args.lambda_x, "lambda-x")
    for item in args.set or []:
        axis, eq, values = item.partition("=")
        if not eq or not axis or not values:
            raise SystemExit(f"jaxdrift sweep: --set {item!r}: expected AXIS=VALUES, e.g. "
                             "--set model.mu=0.4:1.2:5")  # fmt: skip
        grid[axis.strip()] = _parse_values(values, axis.strip())
    methods = args.method.split(",")
    if len(methods) > 1:
        grid["method"] = methods
    if not grid:
        raise SystemExit("jaxdrift sweep: nothing to sweep; give --mu or --set AXIS=VALUES")
    return grid, methods


def _cmd_sweep(args) -> int:
    """A sweep is a study of kind 'sweep' built from the flags: same executors, retries,
    failure records, resume and report."""
    args.name = "sweep"
    grid, methods = _sweep_grid(args)
    data = dict(name="sweep", kind="sweep", track=args.track, laps=args.laps,
                backend=args.backend, output=args.out, sweep=grid)  # fmt: skip
    if len(methods) == 1 and methods[0] != "be_lmpc":
        grid["method"] = methods
    if args.workers is not None:
        data["workers"] = args.workers
    if args.scheduler:
        data["scheduler"] = args.scheduler
    from jaxdrift.sweep.spec import SpecError, parse_spec

    try:
        spec = parse_spec(data, base_dir=Path.cwd())
    except SpecError as err:
        print(f"jaxdrift sweep: {err}", file=sys.stderr)
        return 2
    return _run_spec(spec, args, "sweep")


def _cmd_study(args) -> int:
    from jaxdrift.sweep.executors import SchedulerError
    from jaxdrift.sweep.spec import SpecError, load_spec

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
    return _run_spec(spec, args, "study", executor)


def _run_spec(spec, args, cmd: str, executor=None) -> int:
    """Run (or resume) a study spec with a progress bar, then write its report; exit status
    1 when instances failed (named on stderr), 130 on Ctrl-C."""
    import json
    import time

    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    from tqdm import tqdm

    from jaxdrift.sweep.executors import SchedulerError, TLSFiles, make_executor
    from jaxdrift.sweep.spec import SpecError
    from jaxdrift.sweep.study import run_study
    from jaxdrift.sweep.worker import default_cache_dir

    if executor is None:
        try:
            tls = TLSFiles(args.tls_ca_file or None, args.tls_cert or None, args.tls_key or None)
            executor = make_executor(spec.scheduler, spec.workers, spec.retries,
                                     default_cache_dir(), tls=tls)  # fmt: skip
        except (SpecError, SchedulerError, ValueError) as err:
            print(f"jaxdrift {cmd}: {err}", file=sys.stderr)
            return 2
    bar = tqdm(total=spec.n_instances, desc=spec.name, unit="instance")
    t0 = time.perf_counter()
    try:
        ds = run_study(spec, progress=lambda done, total: bar.update(done - bar.n),
                       log=bar.write, executor=executor)  # fmt: skip
    except SpecError as err:
        bar.close()
        print(f"jaxdrift {cmd}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        bar.close()
        stored = len(list((Path(spec.output) / "chunks").glob("chunk_*.nc")))
        print(f"jaxdrift {cmd}: interrupted; {stored} chunks are stored in {spec.output}; "
              "run the same command again to resume", file=sys.stderr)  # fmt: skip
        return 130
    bar.close()
    failed = json.loads(ds.attrs.get("failed_instances", "[]"))
    if failed:
        print(f"jaxdrift {cmd}: {len(failed)} of {spec.n_instances} instances failed "
              f"(instances {failed}; errors in {Path(spec.output) / 'failed.json'}); "
              "results.nc holds the rest; run the same command again to retry them",
              file=sys.stderr)  # fmt: skip
        return 1
    from jaxdrift.report import write_report

    for path in write_report(spec, ds):
        print(f"wrote {path}")
    print(f"runtime {time.perf_counter() - t0:.1f} s for {spec.n_instances} instances "
          f"({executor.name})")  # fmt: skip
    stopped = ds.failure.stack(case=list(ds.failure.dims)) if ds.failure.dims else ds.failure
    bad = [(dict(zip(stopped.indexes["case"].names, key, strict=True)), str(r))
           for key, code, r in zip(stopped.indexes["case"], stopped.values,
                                   ds.failure_reason.stack(case=list(ds.failure.dims)).values,
                                   strict=True) if code > 0]  # fmt: skip
    if bad:
        for where, reason in bad:
            text = ", ".join(f"{k}={v:g}" if isinstance(v, float | np.floating) else f"{k}={v}"
                             for k, v in where.items())  # fmt: skip
            print(f"jaxdrift {cmd}: instance {text} stopped early: {reason}", file=sys.stderr)
        print(f"jaxdrift {cmd}: {len(bad)} of {spec.n_instances} instances stopped early; "
              "results.nc keeps their completed laps", file=sys.stderr)  # fmt: skip
        return 1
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
    run.add_argument("--backend", default="clarabel", help="QP backend (clarabel, daqp, piqp)")
    run.add_argument(
        "--model-mu",
        type=float,
        default=None,
        help="friction the controller's model believes (default: the road's mu)",
    )
    run.add_argument(
        "--model-friction",
        default="scalar",
        choices=["scalar", "map"],
        help="with a track friction map: does the model know it (map)?",
    )
    run.add_argument("--out", default="results/main", help="output folder")
    run.set_defaults(func=_cmd_run)
    sw = sub.add_parser("sweep", help="batched sweep over any parameters (a study of kind sweep)")
    sw.add_argument("--mu", default="0.4:1.2:64", help="'start:stop:count' or a comma list "
                    "(plant and model together); '' for none")  # fmt: skip
    sw.add_argument("--lambda-x", default="", help="optional second axis, same syntax")
    sw.add_argument("--set", action="append", metavar="AXIS=VALUES",
                    help="any axis: plant.<field>, model.<field>, controller.<field>, "
                    "detector.<field> or a vehicle field, e.g. --set model.mu=0.4:1.2:5 "
                    "(repeatable)")  # fmt: skip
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
    sw.add_argument("--scheduler", default="", help="as for 'study' (default: processes)")
    sw.add_argument("--tls-ca-file", default="")
    sw.add_argument("--tls-cert", default="")
    sw.add_argument("--tls-key", default="")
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
