"""``jaxdrift figure``, ``figures`` and ``track``: draw, redraw and import; print what was
written."""

from __future__ import annotations

from pathlib import Path

from jaxdrift.commands import (
    UsageError,
    checking,
    compare_labels,
    file_part,
    parse_select,
    select_text,
    value_text,
)


def figure_runs(args, n):
    """The ``n`` runs ``figure animate`` / ``compare`` read, checked before any work, each
    with the ``{axis: value}`` it was selected by (empty for a run file). A study file
    (results.nc) gives one of its instances with ``--select``: one for every file, one per
    file, or (compare) one per instance of one file."""
    from jaxdrift import api
    from jaxdrift.analysis.dataset import open_dataset
    from jaxdrift.analysis.study_view import swept_dims

    selects = [parse_select(t) for t in args.select or []]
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
                f"--select {select_text(where)}: {f} is a run, not a study; "
                "--select picks an instance of a study file (results.nc)"
            )
        if where or swept_dims(ds):  # an axis of one value is picked without asking
            try:
                ds = api.select(ds, **where)
            except ValueError as err:
                why = str(err).removeprefix("select: ")
                raise UsageError(f"--select {select_text(where)}: {f}: {why}") from None
        dims = swept_dims(ds)
        if dims:
            left = "; ".join(
                f"{d} in {', '.join(value_text(v) for v in ds[d].values)}" for d in dims
            )
            first = f"{dims[0]}={value_text(ds[dims[0]].values[0])}"
            how = (
                f"add them to --select (e.g. {first})"
                if where
                else f"pick one instance with --select, e.g. --select {first}"
            )
            raise UsageError(
                f"{f} is a study over {', '.join(dims)}, not a run"
                f"{' once ' + select_text(where) + ' is picked' if where else ''}"
                f" ({left}): {how}"
            )
        runs.append((ds, where))
    return runs


def cmd_figure(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from jaxdrift import jobs
    from jaxdrift.storage.store import save_figure

    if args.name == "track":
        return figure_track(args)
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

        ((ds, where),) = figure_runs(args, 1)
        laps = args.laps or [int(ds["lap"].values[-1])]
        span = animate.lap_span(laps)
        # an instance of a study is named in its film's file: another one does not
        # overwrite it
        which = f"_{file_part(select_text(where))}" if where else ""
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
        runs = figure_runs(args, n)
        files = args.files * n if len(args.files) == 1 else args.files
        labels = compare_labels(files, [w for _, w in runs])
        with checking():
            fig, _, _ = compare(
                *(ds for ds, _ in runs), labels=labels, laps=args.laps if args.laps else None
            )
        # named by what it compares: the next comparison does not overwrite this one
        stem = "fig_compare_" + "_vs_".join(file_part(x) for x in labels)
        for path in save_figure(fig, Path(args.out) / stem):
            print(f"wrote {path}")
    return 0


def figure_track(args) -> int:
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
    for path in save_figure(fig, Path(args.out) / f"track_{file_part(track.name)}"):
        print(f"wrote {path}")
    return 0


def cmd_track(args) -> int:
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


def cmd_figures(args) -> int:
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
