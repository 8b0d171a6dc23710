"""``jaxdrift sweep`` and ``study``: a study from the flags or a spec, run with a bar,
then its report and what failed or stopped early."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from jaxdrift.commands import (
    DEFAULT_SWEEP_MU,
    UsageError,
    adds_default_mu,
    checking,
    default_axis_note,
    instances_run,
    named_axes,
    preflight,
    stored_work,
    sweep_grid,
)


def confirm_default_axis(grid: dict, args) -> None:
    """A sweep the default friction grid would grow (``--set controller.N=20,40`` becomes
    2 x 64 runs) is said so before any work, then run with ``--yes``, asked on a terminal,
    refused otherwise (exit status 2). A sweep of no axis at all is the default grid."""
    if not adds_default_mu(args):
        return
    if not named_axes(args):  # the bare command: the default grid is the sweep asked for
        print(
            f"jaxdrift sweep: no axis given: sweeping the default friction grid mu = "
            f"{DEFAULT_SWEEP_MU} ({len(grid['mu'])} values)",
            file=sys.stderr,
        )
        return
    n_named = math.prod(len(v) for a, v in grid.items() if a != "mu")
    note = default_axis_note(named_axes(args), n_named, len(grid["mu"]))
    if args.yes:
        print(
            f"jaxdrift sweep: {note.replace('would be added', 'is added')} (--yes)", file=sys.stderr
        )
        return
    hint = "give --mu (e.g. --mu 0.6) to sweep without it"
    if not interactive():
        raise UsageError(f"{note}; add --yes to run them, or {hint}")
    print(f"jaxdrift sweep: {note}; {hint}.", file=sys.stderr)
    print("Run all of them? [y/N] ", end="", file=sys.stderr, flush=True)
    answer = sys.stdin.readline().strip().lower()
    if answer not in ("y", "yes"):
        raise UsageError(f"not started ({note}); {hint}, or add --yes")


def interactive() -> bool:
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stdin
        return False


def cmd_sweep(args) -> int:
    """A sweep is a study of kind 'sweep' built from the flags: same executors, retries,
    failure records, resume and report."""
    args.name = "sweep"
    grid, methods = sweep_grid(args)
    data = dict(
        name="sweep",
        kind="sweep",
        track=args.track,
        laps=args.laps,
        backend=args.backend,
        output=args.out,
        sweep=grid,
    )
    if len(methods) == 1 and methods[0] != "be_lmpc":
        grid["method"] = methods
    if args.workers is not None:
        data["workers"] = args.workers
    if args.scheduler:
        data["scheduler"] = args.scheduler
    if args.stop:
        data["stop"] = [r.strip() for r in args.stop.split(",")]
    if args.settle_tol is not None:
        data["settle_tol"] = args.settle_tol
    if args.slots is not None:
        data["slots"] = args.slots
    if args.replicates > 1:  # 1 is one run per cell, the spec's default (no replicate dim)
        data["replicates"] = args.replicates
    from jaxdrift.sweep.scheduler_checks import TLSFiles
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.track import load_track

    with checking():
        # Before the spec resolves it to an absolute path: the message shows it as typed.
        load_track(args.track)
        spec = parse_spec(data, base_dir=Path.cwd())
    # After the values are checked (a typo is named first) and before anything is made.
    confirm_default_axis(grid, args)
    tls = TLSFiles(args.tls_ca_file or None, args.tls_cert or None, args.tls_key or None)
    return run_spec(spec, args, "sweep", preflight(spec, args, tls, "--out"))


def cmd_study(args) -> int:
    from jaxdrift.sweep.scheduler_checks import TLSFiles
    from jaxdrift.sweep.spec import load_spec

    with checking():
        spec = load_spec(args.spec)
    if args.out:
        spec.output = Path(args.out)
    if args.scheduler:
        spec.scheduler = args.scheduler
    if args.workers is not None:
        spec.workers = args.workers
    tls = TLSFiles(
        args.tls_ca_file or spec.tls_ca_file,
        args.tls_cert or spec.tls_cert,
        args.tls_key or spec.tls_key,
    )
    option = "--out" if args.out else "output"
    return run_spec(spec, args, "study", preflight(spec, args, tls, option))


def run_spec(spec, args, cmd: str, executor) -> int:
    """Run (or resume) a study spec with a progress bar, then write its report; exit status
    1 when instances failed (named on stderr), 130 on Ctrl-C."""
    import json
    import time

    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    from jaxdrift.jobs import run_study
    from jaxdrift.report.progress import LapProgress
    from jaxdrift.storage.lock import FolderInUse
    from jaxdrift.sweep.scheduler_checks import SchedulerError
    from jaxdrift.sweep.spec import SpecError

    # Counted in instance-laps, inside the chunks in flight (jaxdrift.sweep.progress), whose
    # steps tell the bar when they stand still (compiling); the bar closes when the last
    # lap is in, and the bounds and the export then print lines.
    waiting = "starting workers and compiling"
    bar = LapProgress(
        spec.n_instances * spec.laps, spec.name, instances=spec.n_instances, waiting=waiting
    )
    t0 = time.perf_counter()
    try:
        ds = run_study(
            spec,
            progress=bar,
            recompute=bool(getattr(args, "recompute", False)),
            log=bar.write,
            executor=executor,
        )
    except (SpecError, FolderInUse, SchedulerError) as err:  # a refused client, say
        bar.close()
        raise UsageError(str(err)) from err
    except KeyboardInterrupt:
        bar.close()
        print(
            f"jaxdrift {cmd}: interrupted; {stored_work(Path(spec.output))} in "
            f"{spec.output}; run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    bar.close()
    failed = json.loads(ds.attrs.get("failed_instances", "[]"))
    if failed:
        print(
            f"jaxdrift {cmd}: {len(failed)} of {spec.n_instances} instances failed "
            f"(instances {failed}; errors in {Path(spec.output) / 'failed.json'}); "
            "results.nc holds the rest; run the same command again to retry them",
            file=sys.stderr,
        )
        return 1
    from jaxdrift.report import write_report

    for path in write_report(spec, ds):
        print(f"wrote {path}")
    if spec.kind == "sweep":
        from jaxdrift.report.sweep import summary_text

        print("\n" + summary_text(spec, ds))
    elif spec.kind == "boundary":  # the crossing to the digits its bracket supports, warnings
        from jaxdrift.report.boundary import summary_text

        text = summary_text(spec, ds)
        if text:
            print("\n" + text)
    # results.nc's (and run_record.json's) wall_time_s is the simulation's, summed over
    # every run of the study; this command also solved bounds and wrote the report
    sim = float(ds.attrs.get("wall_time_s", float("nan")))
    print(
        f"runtime {time.perf_counter() - t0:.1f} s for {instances_run(spec, ds)} instances "
        f"({executor.name}); simulation {sim:.1f} s over every run of this study "
        "(wall_time_s in results.nc and run_record.json)"
    )
    stopped = ds.failure.stack(case=list(ds.failure.dims)) if ds.failure.dims else ds.failure
    bad = [
        (dict(zip(stopped.indexes["case"].names, key, strict=True)), str(r))
        for key, code, r in zip(
            stopped.indexes["case"],
            stopped.values,
            ds.failure_reason.stack(case=list(ds.failure.dims)).values,
            strict=True,
        )
        if code > 0
    ]
    if bad:
        for where, reason in bad:
            text = ", ".join(
                f"{k}={v:g}" if isinstance(v, float | np.floating) else f"{k}={v}"
                for k, v in where.items()
            )
            print(f"jaxdrift {cmd}: instance {text} stopped early: {reason}", file=sys.stderr)
        print(
            f"jaxdrift {cmd}: {len(bad)} of {spec.n_instances} instances stopped early; "
            "results.nc keeps their completed laps",
            file=sys.stderr,
        )
        return 1
    return 0
