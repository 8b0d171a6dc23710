"""Command line: dispatch and print only.

The grammar (every sub-command, option and help text) and the checks the API shares are
in :mod:`jaxdrift.commands`; here each sub-command gets its handler, which checks what is
its own, calls the engine and prints.

A user's mistake (a value out of range, a missing file, a folder that cannot be written)
is reported as one line on stderr naming the option or key, with exit status 2, before
any work; ``--debug`` shows its traceback instead. Ctrl-C exits with status 130.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from jaxdrift.commands import (
    BOUND_LIMITS,
    DEFAULT_SWEEP_MU,
    FRICTION_AXES,
    UsageError,
    checking,
    default_axis_note,
    parse_values,
    preflight,
)
from jaxdrift.commands import build_parser as build_grammar


def _parse_select(text: str) -> dict:
    """``--select mu=0.4,plant.tire=fiala`` -> ``{"mu": "0.4", "plant.tire": "fiala"}``."""
    out = {}
    for item in text.split(","):
        axis, eq, value = item.partition("=")
        if not eq or not axis.strip() or not value.strip():
            raise UsageError(
                f"--select {text!r}: expected AXIS=VALUE,..., e.g. --select mu=0.4,plant.tire=fiala"
            )
        if axis.strip() in out:
            raise UsageError(f"--select {text!r}: {axis.strip()} is given twice")
        out[axis.strip()] = value.strip()
    return out


def _figure_runs(args, n):
    """The ``n`` runs ``figure animate`` / ``compare`` read, checked before any work, each
    with the ``{axis: value}`` it was selected by (empty for a run file). A study file
    (results.nc) gives one of its instances with ``--select``: one for every file, one per
    file, or (compare) one per instance of one file."""
    from jaxdrift import api
    from jaxdrift.analysis.dataset import open_dataset
    from jaxdrift.analysis.study_view import swept_dims

    selects = [_parse_select(t) for t in args.select or []]
    files = list(args.files)
    if n >= 2 and len(files) == 1 and len(selects) == n:  # instances of one study
        files = files * n
    if len(files) != n or n < 1:
        want = (
            "one run file (run.nc)" if n == 1 else "two run files or more (A/run.nc B/run.nc ...)"
        )
        also = (
            " or one study file with an instance (results.nc --select AXIS=VALUE,...)"
            if n == 1
            else " or one study file with a --select for each instance"
        )
        raise UsageError(f"{args.name} reads {want}{also}; got {len(args.files)}")
    if len(selects) not in (0, 1, n):
        raise UsageError(
            f"{args.name}: {len(selects)} --select for {n} files; give one for "
            f"every file or one per file"
        )
    selects = selects * n if len(selects) == 1 else selects or [{}] * n
    runs = []
    for f, where in zip(files, selects, strict=True):
        with checking():  # a missing file, a folder, one that is no NetCDF-4: named
            ds = open_dataset(f)
        if where and not swept_dims(ds):
            raise UsageError(
                f"--select {_select_text(where)}: {f} is a run, not a study; "
                "--select picks an instance of a study file (results.nc)"
            )
        if where or swept_dims(ds):  # an axis of one value is picked without asking
            try:
                ds = api.select(ds, **where)
            except ValueError as err:
                why = str(err).removeprefix("select: ")
                raise UsageError(f"--select {_select_text(where)}: {f}: {why}") from None
        dims = swept_dims(ds)
        if dims:
            left = "; ".join(
                f"{d} in {', '.join(_value_text(v) for v in ds[d].values)}" for d in dims
            )
            first = f"{dims[0]}={_value_text(ds[dims[0]].values[0])}"
            how = (
                f"add them to --select (e.g. {first})"
                if where
                else f"pick one instance with --select, e.g. --select {first}"
            )
            raise UsageError(
                f"{f} is a study over {', '.join(dims)}, not a run"
                f"{' once ' + _select_text(where) + ' is picked' if where else ''}"
                f" ({left}): {how}"
            )
        runs.append((ds, where))
    return runs


def _select_text(where: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in where.items())


def _value_text(v) -> str:
    import numpy as np

    return f"{float(v):g}" if isinstance(v, float | np.floating) else str(v)


def _compare_labels(files, wheres) -> list[str]:
    """Legend names: the values that differ between the selections (``mu = 0.4`` against
    ``mu = 0.8``), after the folder names where the files differ."""
    keys = [
        k
        for k in dict.fromkeys(k for w in wheres for k in w)
        if len({str(w.get(k)) for w in wheres}) > 1
    ]
    paths = [Path(f).resolve() for f in files]
    folders = [p.parent.name or p.stem for p in paths]
    if len(set(folders)) < len(set(paths)):
        folders = [str(f) for f in files]
    names = []
    for folder, w in zip(folders, wheres, strict=True):
        bits = ([folder] if len(set(paths)) > 1 else []) + [f"{k} = {w[k]}" for k in keys if k in w]
        names.append(", ".join(bits) or folder)
    return names


def _file_part(text: str) -> str:
    """A label as part of a file name, without dots (a figure's stem loses what follows its
    last dot to the suffix): ``mu = 0.4, plant.tire = fiala`` -> ``mu0p4_plant_tire-fiala``."""
    text = re.sub(r"\s*=\s*", "=", text.replace(", ", "_"))
    text = re.sub(r"(\d)\.(\d)", r"\1p\2", text).replace(".", "_")
    text = re.sub(r"=(?=\d)", "", text).replace("=", "-")
    return re.sub(r"[^\w+-]+", "-", text).strip("-")


def _cmd_figure(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from jaxdrift import jobs
    from jaxdrift.storage.store import save_figure

    if args.name == "track":
        return _figure_track(args)
    if args.name == "tire" and args.files:
        raise UsageError(
            f"tire draws the tyre law at --mu and reads no file; got {' '.join(args.files)}"
        )
    if args.name == "tire" and args.laps:
        raise UsageError("tire has no laps; --laps is for animate and compare")
    if args.name == "animate" and args.laps:
        twice = next((k for i, k in enumerate(args.laps) if k in args.laps[:i]), None)
        if twice is not None:
            raise UsageError(
                f"--laps {' '.join(map(str, args.laps))}: lap {twice} is given "
                "twice; give each lap once"
            )
    with checking():
        jobs.check_output_dir(args.out)
    if args.name == "tire":
        from jaxdrift.params import VehicleParams
        from jaxdrift.plotting.tire import plot_tire_curves

        with checking():
            vp = VehicleParams(mu=args.mu)
        fig, _, _ = plot_tire_curves(vp)
        for path in save_figure(fig, Path(args.out) / "fig3a_tire"):
            print(f"wrote {path}")
    elif args.name == "animate":
        from jaxdrift.plotting import animate

        ((ds, where),) = _figure_runs(args, 1)
        laps = args.laps or [int(ds["lap"].values[-1])]
        span = animate.lap_span(laps)
        # an instance of a study is named in its film's file: another one does not
        # overwrite it
        which = f"_{_file_part(_select_text(where))}" if where else ""
        path = Path(args.out) / f"animation{which}_laps{span}.{args.format}"
        with checking():  # an .mp4 without ffmpeg is refused here, before any frame
            animate.writer_for(path, args.fps)
            fig, anim, art = animate.animate_laps(ds, laps, max_frames=args.frames, fps=args.fps)
        n = len(art["frames"])
        print(f"drawing {n} frames of laps {span} ({n / args.fps:.0f} s of film)", flush=True)
        animate.save_animation(anim, path, fps=args.fps)
        print(f"wrote {path}")
        if "plans" not in art:
            print(
                "(the run holds no plans: run it with --record-plans to see the "
                "controller's plan and safe set in the film)"
            )
    elif args.name == "compare":
        from jaxdrift.plotting import compare

        # N files, or one study file and a --select per instance
        n = len(args.files) if len(args.files) != 1 else max(len(args.select or []), 2)
        runs = _figure_runs(args, n)
        files = args.files * n if len(args.files) == 1 else args.files
        labels = _compare_labels(files, [w for _, w in runs])
        with checking():
            fig, _, _ = compare(
                *(ds for ds, _ in runs), labels=labels, laps=args.laps if args.laps else None
            )
        # named by what it compares: the next comparison does not overwrite this one
        stem = "fig_compare_" + "_vs_".join(_file_part(x) for x in labels)
        for path in save_figure(fig, Path(args.out) / stem):
            print(f"wrote {path}")
    return 0


def _figure_track(args) -> int:
    from jaxdrift import jobs
    from jaxdrift.plotting.track import plot_track
    from jaxdrift.storage.store import save_figure
    from jaxdrift.track import load_track

    if len(args.files) != 1:
        raise UsageError(f"track draws one track file or name; got {len(args.files)}")
    if args.laps or args.select:
        raise UsageError(
            "track draws a track, not a run; --laps and --select are for animate and compare"
        )
    with checking():
        jobs.check_output_dir(args.out)
        track = load_track(args.files[0])
    fig, _ = plot_track(track)
    for path in save_figure(fig, Path(args.out) / f"track_{_file_part(track.name)}"):
        print(f"wrote {path}")
    return 0


def _cmd_track(args) -> int:
    """``jaxdrift track import``: a centreline file to a track file, then one line on what
    it became (length, pieces, tightest corner, widths)."""
    import numpy as np

    from jaxdrift.track.importer import import_track, write_track

    out = Path(args.out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: a track file ends in .toml")
    if out.is_dir():
        raise UsageError(f"--out {args.out} is a directory; give the track file to write")
    with checking():
        track = import_track(
            args.file,
            args.format,
            scale=args.scale,
            ds=args.ds,
            smoothing=args.smooth,
            half_width=args.half_width,
            name=args.name,
        )
    kappa = np.abs(np.asarray(track.seg_kappa))
    widths = np.concatenate([np.asarray(track.wd_left), np.asarray(track.wd_right)])
    turn = "counter-clockwise" if float(track.total_turn) > 0 else "clockwise"
    print(
        f"{track.name}: {float(track.length):.2f} m, {track.num_segments} pieces, {turn}, "
        f"tightest corner radius {1.0 / kappa.max():.3g} m, half-widths "
        f"{widths.min():.3g}-{widths.max():.3g} m"
    )
    source = (
        f"imported by `jaxdrift track import` from {Path(args.file).name} "
        f"(format {args.format}, scale {args.scale:g}, ds {args.ds:g} m, smooth "
        f"{args.smooth:g} m)"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"wrote {write_track(track, out, source=source)}")
    return 0


def _cmd_figures(args) -> int:
    """Redraw a result's tables and figures from its results.nc (a study: the report of its
    kind, from the spec it stores) or run.nc (a run: laps.md and Figs. 5, 6, 3(b)), into
    its folder or ``--out``; nothing is simulated."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    from jaxdrift import api, jobs

    src = Path(args.result)
    with checking():
        ds = api.result_dataset(src)  # a file, or a folder holding results.nc / run.nc
    out = Path(args.out) if args.out else (src if src.is_dir() else src.parent)
    with checking():
        jobs.check_output_dir(out, "out")
    if "spec" in ds.attrs:
        from jaxdrift.report import write_report
        from jaxdrift.sweep.spec import parse_spec

        with checking():  # a spec of another version names what it no longer reads
            spec = parse_spec({**json.loads(ds.attrs["spec"]), "output": str(out)})
        paths = write_report(spec, ds)
    else:
        from jaxdrift.analysis.study_view import track_of
        from jaxdrift.report.main_case import write_run_report

        with checking():
            track = track_of(ds)
        paths = write_run_report(ds, track, out)
    for path in paths:
        print(f"wrote {path}")
    return 0


def _cmd_run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    from jaxdrift import jobs
    from jaxdrift.report.progress import LapProgress
    from jaxdrift.sim.timings import Timings
    from jaxdrift.storage.cache import CacheDirError

    with checking():
        controller, detector = _run_overrides(args.set, args.mu)
        # shared with jaxdrift.run(): the same checks, in the same words
        vp, model, cp, det, track, track_file = jobs.run_inputs(
            args.mu,
            args.lambda_x,
            args.track,
            args.tire,
            args.kinematics,
            args.mf_sliding,
            args.model_mu,
            args.model_tire,
            args.model_kinematics,
            controller,
            detector,
        )
        jobs.check_run_caches()  # before the first step, not after the last lap
        jobs.check_output_dir(args.out)
    # The bar reads the driver's own counters: "compiling" until its first step has run,
    # then the steps of the lap under way; it closes when the simulation ends. Laps count
    # alike: the main case's follower laps and learning laps took 12-13 s of wall each,
    # the learning laps' fewer steps costing more each (the QP).
    timings = Timings()
    follower_lap = float(track.length) / float(cp.v_follow) / float(cp.Ts)
    bar = LapProgress(
        args.laps,
        f"{args.method} mu={args.mu:g}",
        compiled=lambda: timings.warmup > 0,
        steps=lambda: timings.loop_steps,
        lap_steps=follower_lap,
    )

    def progress(done, total):
        bar.update(done)
        if done >= total:  # the simulation is over: the bar stops counting here
            bar.close()

    def stage(text):
        bar.close()  # every stage comes after the last lap (or a Ctrl-C)
        print(text, file=sys.stderr)

    try:
        out = jobs.run_and_report(
            vp,
            cp,
            track,
            method=args.method,
            n_laps=args.laps,
            out_dir=Path(args.out),
            backend=args.backend,
            progress=progress,
            model=model,
            model_friction=args.model_friction,
            stage=stage,
            on_interrupt="stop",
            track_file=track_file,
            timings=timings,
            detector=det,
            record_plans=args.record_plans,
        )
    except CacheDirError as err:  # made unsafe while the laps ran: they are saved (the note)
        raise UsageError("; ".join([str(err), *getattr(err, "__notes__", [])])) from err
    finally:
        bar.close()
    if out["text"]:
        print(out["text"])
    for path in out["paths"]:
        print(f"wrote {path}")
    if out["interrupted"]:
        saved = (
            f"the completed laps ({out['laps_done']}) are saved, marked partial, in {args.out}"
            if out["laps_done"]
            else "no lap was completed; nothing saved"
        )
        print(f"jaxdrift run: interrupted; {saved}", file=sys.stderr)
        return 130
    return 0 if not out["failed"] else 1


def _run_overrides(items, mu: float = 0.6) -> tuple[dict, dict]:
    """``run --set controller.<field>=V`` / ``detector.<field>=V``: one value each, parsed
    as ``sweep --set`` parses a value (jaxdrift.jobs.run_inputs checks its range). The sweep
    it suggests for several values keeps the run's friction (without ``--mu`` that sweep
    would be refused, the default friction grid multiplying it)."""
    out = {"controller": {}, "detector": {}}
    for item in items or []:
        name, eq, text = item.partition("=")
        name = name.strip()
        ns, _, field = name.partition(".")
        if not eq or not field or not text.strip():
            raise UsageError(f"--set {item!r}: expected NAME=VALUE, e.g. --set controller.N=40")
        if ns not in out:
            raise UsageError(
                f"--set {name}: run takes controller.<field> and "
                "detector.<field>; the vehicle's are --mu, --lambda-x, --tire, "
                "..."
            )
        values = parse_values(text, name)
        if len(values) != 1:
            raise UsageError(
                f"--set {name}={text}: run takes one value; to compare values, "
                f"sweep them: jaxdrift sweep --mu {mu:g} "
                f"--set {name}={text}"
            )
        if field in out[ns]:
            raise UsageError(f"--set {name} is given twice; give it once")
        out[ns][field] = values[0]
    return out["controller"], out["detector"]


def _confirm_default_axis(grid: dict, args) -> None:
    """A sweep the default friction grid would grow (``--set controller.N=20,40`` becomes
    2 x 64 runs) is said so before any work, then run with ``--yes``, asked on a terminal,
    refused otherwise (exit status 2). A sweep of no axis at all is the default grid."""
    if not _adds_default_mu(args):
        return
    if not _named_axes(args):  # the bare command: the default grid is the sweep asked for
        print(
            f"jaxdrift sweep: no axis given: sweeping the default friction grid mu = "
            f"{DEFAULT_SWEEP_MU} ({len(grid['mu'])} values)",
            file=sys.stderr,
        )
        return
    n_named = math.prod(len(v) for a, v in grid.items() if a != "mu")
    note = default_axis_note(_named_axes(args), n_named, len(grid["mu"]))
    if args.yes:
        print(
            f"jaxdrift sweep: {note.replace('would be added', 'is added')} (--yes)", file=sys.stderr
        )
        return
    hint = "give --mu (e.g. --mu 0.6) to sweep without it"
    if not _interactive():
        raise UsageError(f"{note}; add --yes to run them, or {hint}")
    print(f"jaxdrift sweep: {note}; {hint}.", file=sys.stderr)
    print("Run all of them? [y/N] ", end="", file=sys.stderr, flush=True)
    answer = sys.stdin.readline().strip().lower()
    if answer not in ("y", "yes"):
        raise UsageError(f"not started ({note}); {hint}, or add --yes")


def _interactive() -> bool:
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stdin
        return False


def _adds_default_mu(args) -> bool:
    """Whether ``jaxdrift sweep``'s flags leave the friction to the default grid."""
    sets = [item.partition("=")[0].strip() for item in args.set or []]
    return args.mu is None and not any(a in FRICTION_AXES for a in sets)


def _named_axes(args) -> list[str]:
    """The axes the flags name (one value included: ``--set controller.N=40`` asks for one
    run, not 64)."""
    named = [item.partition("=")[0].strip() for item in args.set or []]
    return (["lambda_x"] if args.lambda_x else []) + (["method"] if args.method else []) + named


def _sweep_grid(args) -> dict:
    """The grid of ``jaxdrift sweep``'s flags. An axis given twice (``--mu`` and
    ``--set mu=``, two ``--set`` of one name, ``--method`` and ``--set method=``) is refused;
    the default friction grid applies only when no ``--set`` names a friction."""
    sets = []
    for item in args.set or []:
        axis, eq, values = item.partition("=")
        if not eq or not axis.strip() or not values:
            raise UsageError(f"--set {item!r}: expected AXIS=VALUES, e.g. --set model.mu=0.4:1.2:5")
        sets.append((axis.strip(), values))
    given = {"mu": "--mu"} if args.mu is not None else {}
    if args.method is not None:
        given["method"] = "--method"
    if args.lambda_x:
        given["lambda_x"] = "--lambda-x"
    for axis, _ in sets:
        if axis in given:
            raise UsageError(
                f"axis {axis!r} is given twice ({given[axis]} and --set {axis}=...); give it once"
            )
        given[axis] = f"--set {axis}=..."
    mu = args.mu
    if mu is None and not any(a in FRICTION_AXES for a, _ in sets):
        mu = DEFAULT_SWEEP_MU
    grid = {"mu": parse_values(mu, "mu")} if mu else {}
    if args.lambda_x:
        grid["lambda_x"] = parse_values(args.lambda_x, "lambda-x")
    for axis, values in sets:
        grid[axis] = parse_values(values, axis)
    methods = (args.method or "be_lmpc").split(",")
    if len(methods) > 1:
        grid["method"] = methods
    if not grid:
        raise UsageError("nothing to sweep; give --mu or --set AXIS=VALUES")
    return grid, methods


def _cmd_sweep(args) -> int:
    """A sweep is a study of kind 'sweep' built from the flags: same executors, retries,
    failure records, resume and report."""
    args.name = "sweep"
    grid, methods = _sweep_grid(args)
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
    _confirm_default_axis(grid, args)
    tls = TLSFiles(args.tls_ca_file or None, args.tls_cert or None, args.tls_key or None)
    return _run_spec(spec, args, "sweep", preflight(spec, args, tls, "--out"))


def _cmd_study(args) -> int:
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
    return _run_spec(spec, args, "study", preflight(spec, args, tls, option))


def instances_run(spec, ds) -> int:
    """The instances the study's results hold: a boundary study's evaluated points (its
    ``n_instances`` is the budget it may spend), times the replicates where it has them."""
    if spec.kind == "boundary" and "point" in ds.dims:
        return int(ds.sizes["point"]) * int(ds.sizes.get("replicate", 1))
    return spec.n_instances


def _run_spec(spec, args, cmd: str, executor) -> int:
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
            f"jaxdrift {cmd}: interrupted; {_stored_work(Path(spec.output))} in "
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


# Mesh intervals of `jaxdrift bound`: 8 resolve no corner; past 5000 (12x the default) the
# NLP's memory and time grow past a laptop's, and no lap here needs that resolution.
MESH_RANGE = (8, 5000)


def _cmd_bound(args) -> int:
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import load_track

    try:
        mus = _bound_frictions(args.mu)
        kin = "exact" if args.exact_speed else args.kinematics
        vps = [
            VehicleParams.of(mu=mu, tire=args.tire, kinematics=kin, mf_sliding=args.mf_sliding)
            for mu in mus
        ]
        cp = ControllerParams(**_bound_limits(args.limit))
        track = load_track(args.track)
        from jaxdrift import jobs

        jobs.check_output_dir(args.out)  # before the solve, not after it
        if not MESH_RANGE[0] <= args.mesh <= MESH_RANGE[1]:
            raise ValueError(
                f"--mesh {args.mesh}; allowed: {MESH_RANGE[0]} to {MESH_RANGE[1]} intervals"
            )
    except ValueError as err:
        named = (
            str(err)
            if str(err).startswith(("--out", "--mesh", "--limit", "--mu"))
            else (f"--mu {args.mu!r} / --track / --limit: {err}")
        )
        # raised, not printed: main prints it in one line, or its traceback with --debug
        raise UsageError(named) from err
    allowed = ("centreline", "kinematics", "neighbour", "sliding")
    starts = (
        allowed
        if args.starts == "all"
        else tuple(v.strip() for v in args.starts.split(",") if v.strip())
    )
    if not starts or any(v not in allowed for v in starts):
        raise UsageError(
            f"--starts {args.starts!r}; allowed: all, or a comma list of {', '.join(allowed)}"
        )
    try:
        from jaxdrift.bound import min_time_lap, write_results
    except ImportError as err:
        raise UsageError(str(err)) from err
    try:
        results = [
            _solve_bound(min_time_lap, track, vp, cp, args, f"{i + 1}/{len(vps)}")
            for i, vp in enumerate(vps)
        ]
        if starts != ("centreline",):
            results = _multistart_bounds(track, vps, cp, args, starts, results)
    except ImportError as err:
        raise UsageError(str(err)) from err
    table, paths = write_results(results, Path(args.out), track.name)
    print(table)
    for path in paths:
        print(f"wrote {path}")
    return 0 if all(ds.attrs["success"] for ds in results) else 1


def _solve_bound(min_time_lap, track, vp, cp, args, which: str):
    """One ``jaxdrift bound`` case, with a line on stderr naming the plant before the solve
    (seconds to minutes) and one with its outcome and time after it."""
    import time

    from jaxdrift.bound.gap import plant_text

    print(f"minimum-time bound {which}: {plant_text(track, vp, args.mesh)} ...", file=sys.stderr)
    t0 = time.perf_counter()
    ds = min_time_lap(
        track, vp, cp, n_mesh=args.mesh, use_cache=not args.no_cache, retry_failed=args.retry_failed
    )
    took = time.perf_counter() - t0
    cached = " (from the cache)" if int(ds.attrs.get("from_cache", 0)) else ""
    if int(ds.attrs.get("success", 0)):
        outcome = f"{float(ds.attrs['lap_time_s']):.3f} s, solved in {took:.0f} s{cached}"
    else:
        outcome = (
            f"failed: IPOPT did not converge ({ds.attrs.get('ipopt_status', '?')}) "
            f"after {took:.0f} s{cached}; no lap to report"
        )
    print(f"minimum-time bound {which}: {outcome}", file=sys.stderr)
    return ds


# The steering limit stays below 90 deg: the kinematic blend of the plant takes tan(delta),
# which has its pole there, and no front axle steers that far.
DELTA_MAX_BELOW = math.pi / 2


def _bound_limits(items) -> dict:
    """``--limit NAME=VALUE`` pairs as ControllerParams overrides (validated there), each
    given once, the steering angle below 90 deg."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in BOUND_LIMITS:
            raise ValueError(
                f"--limit {item!r}: NAME=VALUE with NAME one of {', '.join(BOUND_LIMITS)}"
            )
        if name in out:
            raise ValueError(f"--limit {name} is given twice; give it once")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--limit {item!r}: {value!r} is not a number") from None
        if name == "delta_max" and not 0 < v < DELTA_MAX_BELOW:
            raise ValueError(
                f"--limit {name}={value.strip()}: {v:g} rad; allowed: "
                f"(0, {DELTA_MAX_BELOW:.4g}) rad, a steering angle below "
                "90 deg"
            )
        out[name] = v  # the others: positive and finite, checked by ControllerParams
    return out


def _bound_frictions(text: str) -> list[float]:
    """``bound --mu``: a comma list of frictions, each once (a value listed twice would be
    solved and tabled twice)."""
    try:
        mus = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--mu {text!r}: expected a number or a comma list of numbers") from None
    if not mus:
        raise ValueError(f"--mu {text!r}: no value given")
    twice = next((v for i, v in enumerate(mus) if v in mus[:i]), None)
    if twice is not None:
        raise ValueError(f"--mu {text!r}: {twice:g} is listed twice; list each friction once")
    return mus


def _multistart_bounds(track, vps, cp, args, starts, single):
    """Each friction value solved from ``starts``, its neighbours in ``--mu`` (sorted) as the
    neighbour starts; one line per start on stderr."""
    from jaxdrift.bound.multistart import multistart_lap

    order = sorted(range(len(vps)), key=lambda i: float(vps[i].mu))
    out = list(single)
    for rank, i in enumerate(order):
        near = [order[j] for j in (rank - 1, rank + 1) if 0 <= j < len(order)]
        nbs = [single[j] for j in near if int(single[j].attrs["success"])]
        print(f"mu = {float(vps[i].mu):g}: {len(starts)} starts", file=sys.stderr)
        out[i] = multistart_lap(
            track,
            vps[i],
            cp,
            n_mesh=args.mesh,
            starts=starts,
            neighbours=nbs,
            use_cache=not args.no_cache,
            log=lambda m: print(m, file=sys.stderr),
        )
    return out


def _stored_work(out: Path) -> str:
    """What an interrupted study keeps: whole chunks and, of the chunks that were running
    with ``slots``, the instances they had stored (chunks/chunk_NNNNN.parts/)."""
    chunks = len(list((out / "chunks").glob("chunk_*.nc")))
    parts = len(list((out / "chunks").glob("chunk_*.parts/instance_*.nc")))
    text = f"{chunks} chunk{'' if chunks == 1 else 's'} stored"
    if parts:
        text += f" and {parts} instance{'' if parts == 1 else 's'} of unfinished chunks"
    return text


def _dash_hint(argv: list[str], message: str) -> str:
    """argparse takes ``--mu -1,0.6`` for two options; say how to pass such a value."""
    m = re.match(r"argument (-[-\w]+)(?:/\S+)?: expected one argument", message)
    if m and m[1] in argv:
        i = argv.index(m[1])
        if i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            return f"; a value that starts with '-' needs '=': {m[1]}={argv[i + 1]}"
    return ""


def _subcommand(parser, argv: list[str]):
    """The (sub)parser ``argv`` reaches (``figure animate`` included), and its prog."""
    for word in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word.startswith("-"):
            continue
        if word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
    return parser


def _near_hint(parser, argv: list[str], err: UsageError) -> tuple[str, str]:
    """``(prog, hint)`` for an option or a choice that is not there: an unknown option is
    named by the subcommand it was given to (argparse names only ``jaxdrift``) with the
    nearest option of that subcommand, an invalid choice with the nearest allowed one."""
    import difflib

    message, prog = str(err), err.prog
    if message.startswith("unrecognized arguments:"):
        sub = _subcommand(parser, argv)
        prog = sub.prog
        known = [o for a in sub._actions for o in a.option_strings if o.startswith("--")]
        near = {}
        for word in message.split(":", 1)[1].split():
            if word.startswith("-"):
                name = word.split("=")[0]
                match = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
                near.update({name: match[0]} if match else {})
        one = len(near) == 1 and len(re.findall(r"(?:^|\s)-", message.split(":", 1)[1])) == 1
        hint = (
            f"; did you mean {next(iter(near.values()))}?"
            if one
            else "; did you mean " + ", ".join(f"{m} for {w}" for w, m in near.items()) + "?"
            if near
            else ""
        )
        return prog, hint + f" ('{prog} --help' lists its options)"
    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        allowed = re.findall(r"'([^']*)'", m[2])
        match = difflib.get_close_matches(m[1], allowed, n=1, cutoff=0.6)
        return prog, f"; did you mean '{match[0]}'?" if match else ""
    return prog, ""


# The handler of each sub-command (figure and figures included).
HANDLERS = {"run": "_cmd_run", "sweep": "_cmd_sweep", "study": "_cmd_study",
            "figure": "_cmd_figure", "figures": "_cmd_figures", "bound": "_cmd_bound",
            "track": "_cmd_track"}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The grammar (:func:`jaxdrift.commands.build_parser`) with each sub-command's
    handler as its ``func`` (looked up when the parser is built)."""
    parser = build_grammar()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, handler in HANDLERS.items():
        sub.choices[name].set_defaults(func=globals()[handler])
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        prog, near = _near_hint(parser, argv, err)
        print(f"{prog}: {err}{_dash_hint(argv, str(err))}{near}", file=sys.stderr)
        return 2
    except SystemExit as err:  # --help
        return err.code if isinstance(err.code, int) else 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # numpy's BLAS threads fight the JAX phases for the same two cores: the driver's host
    # work per instance measured 740 us with OpenBLAS threads, 104 us with one (workers
    # already run with one). Set before numpy is first imported, which is after this.
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if getattr(args, "no_bound", False):  # read by jaxdrift.bound.gap, workers included
        os.environ["JAXDRIFT_BOUND"] = "off"
    try:
        return args.func(args)
    except UsageError as err:
        if args.debug:
            raise
        print(f"jaxdrift {args.command}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"jaxdrift {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as err:  # the machine's state (a full disk, a folder made read-only)
        if args.debug:
            raise
        where = f" ({err.filename})" if err.filename else ""
        print(
            f"jaxdrift {args.command}: {err.strerror or err}{where}; whatever was written "
            "before it is kept",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
