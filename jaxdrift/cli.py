"""Command line: parse and dispatch only.

(Over 300 lines: five sub-commands with their arguments, help texts and one-line error
paths; splitting it per command would spread one parser over several files.)

A user's mistake (a value out of range, a missing file, a folder that cannot be written)
is reported as one line on stderr naming the option or key, with exit status 2, before
any work; ``--debug`` shows its traceback instead. Ctrl-C exits with status 130.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from pathlib import Path

from jaxdrift.vehicle.model import KINEMATICS
from jaxdrift.vehicle.tires import TIRES


class UsageError(Exception):
    """A mistake in the command line, a spec or the environment: one line, exit status 2."""

    def __init__(self, message: str, prog: str | None = None):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse without the multi-line usage dump: an error is one line (see ``main``), and
    without prefixes of options (``--lap 3`` read as ``--laps 3`` started a 12-lap default
    run unasked; an unknown option is named with its nearest match instead)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(message, self.prog)


@contextlib.contextmanager
def _checking():
    """While the command's input is checked, a ValueError (SpecError, AxisError, a
    parameter's range, a track file, ...) is the user's mistake, not a bug."""
    try:
        yield
    except ValueError as err:
        raise UsageError(str(err)) from err


def _int_in(lo: int, hi: int | None = None):
    """An argparse type: an integer in ``[lo, hi]``, refused with the allowed range."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            allowed = f"integer >= {lo}" if hi is None else f"integer in [{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"{text}; allowed: {allowed}")
        return value

    return parse


# The method names of jaxdrift.sim.rules.METHODS (a test holds them equal): that module
# loads JAX, which the help path must not.
METHOD_NAMES = ("be_lmpc", "grip", "fixed")
# The tyre registry and the kinematics names load no JAX either.
TIRE_NAMES, KINEMATICS_NAMES = tuple(TIRES), tuple(KINEMATICS)
_REGISTRY = Path(__file__).parent / "qp" / "backends" / "registry.py"


def _backend_names() -> list[str]:
    """The names in the QP backend registry (``BACKENDS``).

    Importing the registry loads JAX (a backend is jitted), a second and more on every
    ``--help``; until something has imported it, its names are read from the dict literal
    in its source, falling back to the import if that literal is not found.
    """
    import ast

    loaded = sys.modules.get("jaxdrift.qp.backends.registry")
    if loaded is None:
        with contextlib.suppress(OSError, SyntaxError):
            for node in ast.parse(_REGISTRY.read_text()).body:
                target = node.target if isinstance(node, ast.AnnAssign) else (
                    node.targets[0] if isinstance(node, ast.Assign) else None)  # fmt: skip
                if (isinstance(target, ast.Name) and target.id == "BACKENDS"
                        and isinstance(node.value, ast.Dict)):  # fmt: skip
                    keys = [k.value for k in node.value.keys if isinstance(k, ast.Constant)]
                    if keys and len(keys) == len(node.value.keys):
                        return sorted(keys)
        from jaxdrift.qp.backends import registry as loaded
    return sorted(loaded.BACKENDS)


def _parse_select(text: str) -> dict:
    """``--select mu=0.4,plant.tire=fiala`` -> ``{"mu": "0.4", "plant.tire": "fiala"}``."""
    out = {}
    for item in text.split(","):
        axis, eq, value = item.partition("=")
        if not eq or not axis.strip() or not value.strip():
            raise UsageError(f"--select {text!r}: expected AXIS=VALUE,..., e.g. --select "
                             "mu=0.4,plant.tire=fiala")  # fmt: skip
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
        want = ("one run file (run.nc)" if n == 1 else
                "two run files or more (A/run.nc B/run.nc ...)")  # fmt: skip
        also = (" or one study file with an instance (results.nc --select AXIS=VALUE,...)"
                if n == 1 else " or one study file with a --select for each instance")  # fmt: skip
        raise UsageError(f"{args.name} reads {want}{also}; got {len(args.files)}")
    if len(selects) not in (0, 1, n):
        raise UsageError(f"{args.name}: {len(selects)} --select for {n} files; give one for "
                         f"every file or one per file")  # fmt: skip
    selects = selects * n if len(selects) == 1 else selects or [{}] * n
    runs = []
    for f, where in zip(files, selects, strict=True):
        with _checking():  # a missing file, a folder, one that is no NetCDF-4: named
            ds = open_dataset(f)
        if where and not swept_dims(ds):
            raise UsageError(f"--select {_select_text(where)}: {f} is a run, not a study; "
                             "--select picks an instance of a study file (results.nc)")  # fmt: skip
        if where or swept_dims(ds):  # an axis of one value is picked without asking
            try:
                ds = api.select(ds, **where)
            except ValueError as err:
                why = str(err).removeprefix("select: ")
                raise UsageError(f"--select {_select_text(where)}: {f}: {why}") from None
        dims = swept_dims(ds)
        if dims:
            left = "; ".join(f"{d} in {', '.join(_value_text(v) for v in ds[d].values)}"
                             for d in dims)  # fmt: skip
            first = f"{dims[0]}={_value_text(ds[dims[0]].values[0])}"
            how = (f"add them to --select (e.g. {first})" if where else
                   f"pick one instance with --select, e.g. --select {first}")  # fmt: skip
            raise UsageError(f"{f} is a study over {', '.join(dims)}, not a run"
                             f"{' once ' + _select_text(where) + ' is picked' if where else ''}"
                             f" ({left}): {how}")  # fmt: skip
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
    keys = [k for k in dict.fromkeys(k for w in wheres for k in w)
            if len({str(w.get(k)) for w in wheres}) > 1]  # fmt: skip
    paths = [Path(f).resolve() for f in files]
    folders = [p.parent.name or p.stem for p in paths]
    if len(set(folders)) < len(set(paths)):
        folders = [str(f) for f in files]
    names = []
    for folder, w in zip(folders, wheres, strict=True):
        bits = ([folder] if len(set(paths)) > 1 else []) + [f"{k} = {w[k]}" for k in keys
                                                              if k in w]  # fmt: skip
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

    if args.name == "tire" and args.files:
        raise UsageError(f"tire draws the tyre law at --mu and reads no file; got "
                         f"{' '.join(args.files)}")  # fmt: skip
    if args.name == "tire" and args.laps:
        raise UsageError("tire has no laps; --laps is for animate and compare")
    if args.name == "animate" and args.laps:
        twice = next((k for i, k in enumerate(args.laps) if k in args.laps[:i]), None)
        if twice is not None:
            raise UsageError(f"--laps {' '.join(map(str, args.laps))}: lap {twice} is given "
                             "twice; give each lap once")  # fmt: skip
    with _checking():
        jobs.check_output_dir(args.out)
    if args.name == "tire":
        from jaxdrift.params import VehicleParams
        from jaxdrift.plotting.tire import plot_tire_curves

        with _checking():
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
        with _checking():  # an .mp4 without ffmpeg is refused here, before any frame
            animate.writer_for(path, args.fps)
            fig, anim, art = animate.animate_laps(ds, laps, max_frames=args.frames,
                                                  fps=args.fps)  # fmt: skip
        n = len(art["frames"])
        print(f"drawing {n} frames of laps {span} ({n / args.fps:.0f} s of film)", flush=True)
        animate.save_animation(anim, path, fps=args.fps)
        print(f"wrote {path}")
    elif args.name == "compare":
        from jaxdrift.plotting import compare

        # N files, or one study file and a --select per instance
        n = len(args.files) if len(args.files) != 1 else max(len(args.select or []), 2)
        runs = _figure_runs(args, n)
        files = args.files * n if len(args.files) == 1 else args.files
        labels = _compare_labels(files, [w for _, w in runs])
        with _checking():
            fig, _, _ = compare(*(ds for ds, _ in runs), labels=labels,
                                laps=args.laps if args.laps else None)  # fmt: skip
        # named by what it compares: the next comparison does not overwrite this one
        stem = "fig_compare_" + "_vs_".join(_file_part(x) for x in labels)
        for path in save_figure(fig, Path(args.out) / stem):
            print(f"wrote {path}")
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
    with _checking():
        ds = api._result(src)  # a file, or a folder holding results.nc / run.nc
    out = Path(args.out) if args.out else (src if src.is_dir() else src.parent)
    with _checking():
        jobs.check_output_dir(out, "out")
    if "spec" in ds.attrs:
        from jaxdrift.report import write_report
        from jaxdrift.sweep.spec import parse_spec

        with _checking():  # a spec of another version names what it no longer reads
            spec = parse_spec({**json.loads(ds.attrs["spec"]), "output": str(out)})
        paths = write_report(spec, ds)
    else:
        from jaxdrift.analysis.study_view import track_of
        from jaxdrift.report.main_case import write_run_report

        with _checking():
            track = track_of(ds)
        paths = write_run_report(ds, track, out)
    for path in paths:
        print(f"wrote {path}")
    return 0


def _model_flags(p) -> None:
    """The plant's model: tyre law, speed equation, and the magic formula's fall-off."""
    p.add_argument("--tire", default="fiala", choices=TIRE_NAMES,
                   help="lateral tyre law (jaxdrift.vehicle.tires)")  # fmt: skip
    p.add_argument("--kinematics", default="paper", choices=KINEMATICS_NAMES,
                   help="speed equation: paper (v_dot = a_x) or exact (SPEC sec. 8)")  # fmt: skip
    p.add_argument("--mf-sliding", type=float, default=1.0,
                   help="magic formula: force at full sliding over the peak, in (0, 1] "
                   "(1: no fall-off)")  # fmt: skip


def _cmd_run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    from jaxdrift import jobs
    from jaxdrift.report.progress import LapProgress
    from jaxdrift.storage.cache import CacheDirError

    with _checking():
        controller, detector = _run_overrides(args.set, args.mu)
        # shared with jaxdrift.run(): the same checks, in the same words
        vp, model, cp, det, track, track_file = jobs.run_inputs(
            args.mu, args.lambda_x, args.track, args.tire, args.kinematics, args.mf_sliding,
            args.model_mu, args.model_tire, args.model_kinematics, controller, detector,
        )  # fmt: skip
        jobs.check_run_caches()  # before the first step, not after the last lap
        jobs.check_output_dir(args.out)
    # The bar reads the driver's own counters: "compiling" until its first step has run,
    # then the steps of the lap under way; it closes when the simulation ends. Laps count
    # alike: the main case's follower laps and learning laps took 12-13 s of wall each,
    # the learning laps' fewer steps costing more each (the QP).
    timings: dict = {}
    follower_lap = float(track.length) / float(cp.v_follow) / float(cp.Ts)
    bar = LapProgress(args.laps, f"{args.method} mu={args.mu:g}",
                      compiled=lambda: timings.get("advance", 0) > 0,
                      steps=lambda: timings.get("loop_steps", 0),
                      lap_steps=follower_lap)  # fmt: skip

    def progress(done, total):
        bar.update(done)
        if done >= total:  # the simulation is over: the bar stops counting here
            bar.close()

    def stage(text):
        bar.close()  # every stage comes after the last lap (or a Ctrl-C)
        print(text, file=sys.stderr)

    try:
        out = jobs.run_and_report(vp, cp, track, method=args.method, n_laps=args.laps,
                                  out_dir=Path(args.out), backend=args.backend,
                                  progress=progress, model=model,
                                  model_friction=args.model_friction, stage=stage,
                                  on_interrupt="stop", track_file=track_file,
                                  timings=timings, detector=det)  # fmt: skip
    except CacheDirError as err:  # made unsafe while the laps ran: they are saved (the note)
        raise UsageError("; ".join([str(err), *getattr(err, "__notes__", [])])) from err
    finally:
        bar.close()
    if out["text"]:
        print(out["text"])
    for path in out["paths"]:
        print(f"wrote {path}")
    if out["interrupted"]:
        saved = (f"the completed laps ({out['laps_done']}) are saved, marked partial, in {args.out}"
                 if out["laps_done"] else "no lap was completed; nothing saved")  # fmt: skip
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
            raise UsageError(f"--set {name}: run takes controller.<field> and "
                             "detector.<field>; the vehicle's are --mu, --lambda-x, --tire, "
                             "...")  # fmt: skip
        values = _parse_values(text, name)
        if len(values) != 1:
            raise UsageError(f"--set {name}={text}: run takes one value; to compare values, "
                             f"sweep them: jaxdrift sweep --mu {mu:g} "
                             f"--set {name}={text}")  # fmt: skip
        if field in out[ns]:
            raise UsageError(f"--set {name} is given twice; give it once")
        out[ns][field] = values[0]
    return out["controller"], out["detector"]


def _is_int_axis(name: str) -> bool:
    from jaxdrift.sweep.axes import CONTROLLER_STATIC

    return name.startswith("controller.") and name.split(".", 1)[1] in CONTROLLER_STATIC


def _is_bool_axis(name: str) -> bool:
    return name.rsplit(".", 1)[-1] == "exact_kinematics"


def _parse_values(text: str, name: str) -> list:
    """``a:b:n`` (linspace, n points) or a comma list (numbers, or words for ``method``)."""
    try:
        if ":" in text:
            a, b, n = text.split(":")
            import numpy as np

            if int(n) < 1:
                raise ValueError
            with np.errstate(all="ignore"):  # a span past the float range: named below
                vals = [float(v) for v in np.linspace(float(a), float(b), int(n))]
            ends = (float(a), float(b))
            if all(map(math.isfinite, ends)) and not all(map(math.isfinite, vals)):
                raise UsageError(f"--{name} {text}: the distance from start to stop overflows "
                                 "a float; allowed: a range of finite width")  # fmt: skip
            if _is_int_axis(name):
                bad = [v for v in vals if v != round(v)]
                if bad:
                    raise UsageError(f"--set {name}={text}: {bad[0]:g} is not an integer; "
                                     "give a range of integer points or a comma list")  # fmt: skip
                vals = [int(round(v)) for v in vals]
            return vals
        out = []
        for v in text.split(","):
            v = v.strip()
            if _is_bool_axis(name) and v.lower() in ("true", "false"):
                out.append(v.lower() == "true")
                continue
            try:
                out.append(int(v) if _is_int_axis(name) else float(v))
            except ValueError:
                out.append(v)  # words (methods); the axis check names bad ones
        return out
    except ValueError as err:
        raise UsageError(
            f"--{name}: expected 'start:stop:count' (count >= 1) or 'v1,v2,...', got {text!r}"
        ) from err


DEFAULT_SWEEP_MU = "0.4:1.2:64"
FRICTION_AXES = ("mu", "plant.mu", "model.mu")


def default_axis_note(named, n_named: int, n_default: int) -> str:
    """What adding the default friction grid to the axes ``named`` (``n_named`` cells) does
    to a sweep's size, in words: the text of the CLI's question and of the refusal in
    :func:`jaxdrift.sweep`."""
    return (f"no axis names a friction, so the default friction grid mu = {DEFAULT_SWEEP_MU} "
            f"({n_default} values) would be added to {', '.join(named)}: {n_named} x "
            f"{n_default} = {n_named * n_default} instances")  # fmt: skip


def _confirm_default_axis(grid: dict, args) -> None:
    """A sweep the default friction grid would grow (``--set controller.N=20,40`` becomes
    2 x 64 runs) is said so before any work, then run with ``--yes``, asked on a terminal,
    refused otherwise (exit status 2). A sweep of no axis at all is the default grid."""
    if not _adds_default_mu(args):
        return
    if not _named_axes(args):  # the bare command: the default grid is the sweep asked for
        print(f"jaxdrift sweep: no axis given: sweeping the default friction grid mu = "
              f"{DEFAULT_SWEEP_MU} ({len(grid['mu'])} values)", file=sys.stderr)  # fmt: skip
        return
    n_named = math.prod(len(v) for a, v in grid.items() if a != "mu")
    note = default_axis_note(_named_axes(args), n_named, len(grid["mu"]))
    if args.yes:
        print(f"jaxdrift sweep: {note.replace('would be added', 'is added')} (--yes)",
              file=sys.stderr)  # fmt: skip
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
            raise UsageError(f"--set {item!r}: expected AXIS=VALUES, e.g. "
                             "--set model.mu=0.4:1.2:5")  # fmt: skip
        sets.append((axis.strip(), values))
    given = {"mu": "--mu"} if args.mu is not None else {}
    if args.method is not None:
        given["method"] = "--method"
    if args.lambda_x:
        given["lambda_x"] = "--lambda-x"
    for axis, _ in sets:
        if axis in given:
            raise UsageError(f"axis {axis!r} is given twice ({given[axis]} and --set "
                             f"{axis}=...); give it once")  # fmt: skip
        given[axis] = f"--set {axis}=..."
    mu = args.mu
    if mu is None and not any(a in FRICTION_AXES for a, _ in sets):
        mu = DEFAULT_SWEEP_MU
    grid = {"mu": _parse_values(mu, "mu")} if mu else {}
    if args.lambda_x:
        grid["lambda_x"] = _parse_values(args.lambda_x, "lambda-x")
    for axis, values in sets:
        grid[axis] = _parse_values(values, axis)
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
    data = dict(name="sweep", kind="sweep", track=args.track, laps=args.laps,
                backend=args.backend, output=args.out, sweep=grid)  # fmt: skip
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
    from jaxdrift.sweep.executors import TLSFiles
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.track import load_track

    with _checking():
        # Before the spec resolves it to an absolute path: the message shows it as typed.
        load_track(args.track)
        spec = parse_spec(data, base_dir=Path.cwd())
    # After the values are checked (a typo is named first) and before anything is made.
    _confirm_default_axis(grid, args)
    tls = TLSFiles(args.tls_ca_file or None, args.tls_cert or None, args.tls_key or None)
    return _run_spec(spec, args, "sweep", _preflight(spec, args, tls, "--out"))


def _cmd_study(args) -> int:
    from jaxdrift.sweep.executors import TLSFiles
    from jaxdrift.sweep.spec import load_spec

    with _checking():
        spec = load_spec(args.spec)
    if args.out:
        spec.output = Path(args.out)
    if args.scheduler:
        spec.scheduler = args.scheduler
    if args.workers is not None:
        spec.workers = args.workers
    tls = TLSFiles(args.tls_ca_file or spec.tls_ca_file, args.tls_cert or spec.tls_cert,
                   args.tls_key or spec.tls_key)  # fmt: skip
    option = "--out" if args.out else "output"
    return _run_spec(spec, args, "study", _preflight(spec, args, tls, option))


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.3g} h"
    return f"{seconds / 86400:,.0f} days"


def _check_settle_tol(spec, args) -> None:
    """A settling tolerance without the 'settled' rule would be ignored: refused, naming the
    flag (``sweep --settle-tol``) or the spec key. A spec's own value is told apart from the
    default it is filled with (spec.json stores that default beside any stop rule)."""
    from jaxdrift.sim.stop import DEFAULT_SETTLE_TOL

    if "settled" in spec.stop:
        return
    flag = getattr(args, "settle_tol", None)
    if flag is not None:
        raise UsageError(f"--settle-tol {flag:g} applies to the 'settled' stop rule only; add "
                         "--stop settled (or --stop first_drift,settled), or drop it")  # fmt: skip
    if spec.settle_tol != DEFAULT_SETTLE_TOL:
        raise UsageError(f"settle_tol = {spec.settle_tol:g} applies to the 'settled' stop rule "
                         'only; add it to stop (stop = ["settled"] or ["first_drift", '
                         '"settled"]), or drop settle_tol')  # fmt: skip


def _warn_open_key(tls) -> None:
    """A warning when the TLS client key (or the certificate holding it) can be read by
    other users of this machine: whoever reads it can act as this client on the cluster.
    Dask takes such a key; the study goes on."""
    key = tls and (tls.key or tls.cert)
    try:
        mode = os.stat(key).st_mode if key else 0
        if mode and not tls.key:  # a certificate is public; one holding its key is not
            with open(key, "rb") as f:
                mode = mode if b"PRIVATE KEY-----" in f.read(1 << 20) else 0
    except OSError:
        return  # a missing or unreadable file is named by the TLS checks that follow
    if mode & 0o044:  # group or others may read it
        print(f"jaxdrift: warning: the TLS key {key} can be read by other users (mode "
              f"{mode & 0o7777:04o}); anyone who reads it can act as this client on the "
              f"cluster: chmod 600 {key}", file=sys.stderr)  # fmt: skip


def _preflight(spec, args, tls, out_option: str):
    """Check everything the study needs before its first chunk (environment, track, the
    size of the job, the output folder, the scheduler); returns its executor."""
    import math

    from jaxdrift import jobs
    from jaxdrift.params import ControllerParams
    from jaxdrift.sweep import calibration
    from jaxdrift.sweep.axes import parse_axis
    from jaxdrift.sweep.executors import make_executor, parse_scheduler
    from jaxdrift.sweep.run import default_workers, env_workers
    from jaxdrift.sweep.study_parts import default_chunk_size
    from jaxdrift.sweep.worker import default_cache_dir
    from jaxdrift.track import load_track

    _check_settle_tol(spec, args)
    with _checking():
        jobs.check_report(spec)  # a grid its report cannot use: before any estimate
        env_workers()  # a bad JAXDRIFT_WORKERS is named here, not deep in an executor
        track = load_track(spec.track)
        kind, value = parse_scheduler(spec.scheduler)
        if kind == "tls":
            _warn_open_key(tls)
        workers = {"serial": 1, "processes": spec.workers or default_workers(),
                   "local": value}.get(kind)  # fmt: skip
        n = spec.n_instances
        # chunks never mix shape-fixing values: one group per combination of them
        groups = math.prod(len(v) for k, v in spec.sweep.items() if parse_axis(k).static)
        if spec.boundary:  # rounds of batch points per learner, each round in chunks
            b = spec.boundary
            per_round = n // b["budget"] * b["batch"]
            size = spec.chunk_size or default_chunk_size(per_round, spec.slots)
            n_chunks = math.ceil(b["budget"] / b["batch"]) * math.ceil(per_round / size)
        else:
            size = spec.chunk_size or default_chunk_size(n, spec.slots)
            n_chunks = groups * math.ceil(n // groups / size)
        stored = Path(spec.output) / "chunks"
        stored = len(list(stored.glob("chunk_*.nc"))) if stored.is_dir() else 0
        cp = ControllerParams(**spec.controller)
        bounds = jobs.bound_plan(spec)
        bound_s = bounds.new * bounds.each_s if bounds and bounds.solved else 0.0
        est = jobs.estimate_study(n, spec.laps, float(track.length), spec.backend, workers,
                                  n_chunks, stored, cp, lanes=spec.slots or size,
                                  calibration=calibration.load(), shapes=groups,
                                  bound_s=bound_s)  # fmt: skip
    where = (f"on {workers} worker{'s' if workers > 1 else ''}" if workers
             else "of worker time (divide by the cluster's workers)")  # fmt: skip
    resumed = f" ({stored} of {n_chunks} chunks stored)" if stored else ""
    steps = float(f"{est.instance_steps:.3g}")  # an estimate: three figures at most
    most = "at most " if spec.stop or spec.boundary else ""  # stop rules end runs early
    size = (f"{n:,} instances{resumed}, ~{steps:,.0f} instance-steps to run, "
            f"estimated {most}{_duration(est.wall_s)} {where} with {spec.backend}")  # fmt: skip
    # The output folder is made last, so a refused study leaves nothing behind (executors
    # start their workers only when they map).
    if workers and est.wall_s > jobs.CONFIRM_ABOVE_S and not args.yes:
        raise UsageError(f"{size}: above {_duration(jobs.CONFIRM_ABOVE_S)}; add --yes to "
                         "start it, or sweep fewer values")  # fmt: skip
    with _checking():
        executor = make_executor(spec.scheduler, spec.workers, spec.retries,
                                 default_cache_dir(), tls=tls)  # fmt: skip
        jobs.check_output_dir(spec.output, out_option)
    print(f"{size} ({est.parts()}; step cost {est.source}; an estimate)", file=sys.stderr)
    if bounds is not None:
        print(bounds.describe(), file=sys.stderr)
    return executor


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
    from jaxdrift.sweep.executors import SchedulerError
    from jaxdrift.sweep.spec import SpecError

    # Counted in instance-laps, inside the chunks in flight (jaxdrift.sweep.progress); the
    # bar closes when the last lap is in, and the bounds and the export then print lines.
    waiting = "starting workers and compiling"
    bar = LapProgress(spec.n_instances * spec.laps, spec.name, instances=spec.n_instances,
                      waiting=waiting)  # fmt: skip

    def progress(done, total):
        bar.update(done)
        if done >= bar.total:
            bar.close()

    t0 = time.perf_counter()
    try:
        ds = run_study(spec, progress=progress,
                       recompute=bool(getattr(args, "recompute", False)),
                       log=bar.write, executor=executor)  # fmt: skip
    except (SpecError, FolderInUse, SchedulerError) as err:  # a refused client, say
        bar.close()
        raise UsageError(str(err)) from err
    except KeyboardInterrupt:
        bar.close()
        print(f"jaxdrift {cmd}: interrupted; {_stored_work(Path(spec.output))} in "
              f"{spec.output}; run the same command again to resume", file=sys.stderr)  # fmt: skip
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
    if spec.kind == "sweep":
        from jaxdrift.report.sweep import summary_text

        print("\n" + summary_text(spec, ds))
    elif spec.kind == "boundary":  # the crossing to the digits its bracket supports, warnings
        from jaxdrift.report.boundary import summary_text

        text = summary_text(spec, ds)
        if text:
            print("\n" + text)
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


# Mesh intervals of `jaxdrift bound`: 8 resolve no corner; past 5000 (12x the default) the
# NLP's memory and time grow past a laptop's, and no lap here needs that resolution.
MESH_RANGE = (8, 5000)


def _cmd_bound(args) -> int:
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import load_track

    try:
        mus = _bound_frictions(args.mu)
        kin = "exact" if args.exact_speed else args.kinematics
        vps = [VehicleParams.of(mu=mu, tire=args.tire, kinematics=kin,
                                mf_sliding=args.mf_sliding) for mu in mus]  # fmt: skip
        cp = ControllerParams(**_bound_limits(args.limit))
        track = load_track(args.track)
        from jaxdrift import jobs

        jobs.check_output_dir(args.out)  # before the solve, not after it
        if not MESH_RANGE[0] <= args.mesh <= MESH_RANGE[1]:
            raise ValueError(f"--mesh {args.mesh}; allowed: {MESH_RANGE[0]} to {MESH_RANGE[1]} "
                             "intervals")  # fmt: skip
    except ValueError as err:
        named = str(err) if str(err).startswith(("--out", "--mesh", "--limit", "--mu")) else (
            f"--mu {args.mu!r} / --track / --limit: {err}")  # fmt: skip
        # raised, not printed: main prints it in one line, or its traceback with --debug
        raise UsageError(named) from err
    allowed = ("centreline", "kinematics", "neighbour", "sliding")
    starts = allowed if args.starts == "all" else tuple(
        v.strip() for v in args.starts.split(",") if v.strip())  # fmt: skip
    if not starts or any(v not in allowed for v in starts):
        raise UsageError(f"--starts {args.starts!r}; allowed: all, or a comma list of "
                         f"{', '.join(allowed)}")  # fmt: skip
    try:
        from jaxdrift.bound import min_time_lap, write_results
    except ImportError as err:
        raise UsageError(str(err)) from err
    try:
        results = [_solve_bound(min_time_lap, track, vp, cp, args, f"{i + 1}/{len(vps)}")
                   for i, vp in enumerate(vps)]  # fmt: skip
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
    ds = min_time_lap(track, vp, cp, n_mesh=args.mesh, use_cache=not args.no_cache,
                      retry_failed=args.retry_failed)  # fmt: skip
    took = time.perf_counter() - t0
    cached = " (from the cache)" if int(ds.attrs.get("from_cache", 0)) else ""
    if int(ds.attrs.get("success", 0)):
        outcome = f"{float(ds.attrs['lap_time_s']):.3f} s, solved in {took:.0f} s{cached}"
    else:
        outcome = (f"failed: IPOPT did not converge ({ds.attrs.get('ipopt_status', '?')}) "
                   f"after {took:.0f} s{cached}; no lap to report")  # fmt: skip
    print(f"minimum-time bound {which}: {outcome}", file=sys.stderr)
    return ds


BOUND_LIMITS = ("delta_max", "ddelta_max", "a_d_max", "a_b_max", "v_max")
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
            raise ValueError(f"--limit {item!r}: NAME=VALUE with NAME one of "
                             f"{', '.join(BOUND_LIMITS)}")  # fmt: skip
        if name in out:
            raise ValueError(f"--limit {name} is given twice; give it once")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--limit {item!r}: {value!r} is not a number") from None
        if name == "delta_max" and not 0 < v < DELTA_MAX_BELOW:
            raise ValueError(f"--limit {name}={value.strip()}: {v:g} rad; allowed: "
                             f"(0, {DELTA_MAX_BELOW:.4g}) rad, a steering angle below "
                             "90 deg")  # fmt: skip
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


class _Once(argparse.Action):
    """An option that takes one value and refuses a second (argparse keeps the last one
    silently): ``bound --mu 0.6 --mu 0.8`` would solve 0.8 alone."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen, first = f"_{self.dest}_given", getattr(namespace, self.dest)
        if getattr(namespace, seen, False):
            hint = f"give one comma list: {option_string} {first},{values}"
            raise argparse.ArgumentError(self, f"given twice ({first}, then {values}); {hint}")
        setattr(namespace, seen, True)
        setattr(namespace, self.dest, values)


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
        out[i] = multistart_lap(track, vps[i], cp, n_mesh=args.mesh, starts=starts,
                                neighbours=nbs, use_cache=not args.no_cache,
                                log=lambda m: print(m, file=sys.stderr))  # fmt: skip
    return out


DESCRIPTION = """\
Simulate BE-LMPC laps of a 1:10 car and study when drift emerges.

'run' drives one case lap by lap, 'sweep' and 'study' run batched grids of cases
(resumable, on local processes or a Dask cluster); each writes a NetCDF Dataset,
Markdown and CSV tables and PNG/PDF figures into its output folder."""

EPILOG = """\
examples:
  jaxdrift run                                  the paper's main case (mu 0.6, 12 laps)
  jaxdrift run --mu 0.8 --method grip --out results/grip08
  jaxdrift sweep --mu 0.4:1.2:9 --laps 8        nine friction values, batched
  jaxdrift study studies/friction_sweep.toml    a study spec (Table 4, Fig. 7)
  jaxdrift bound --mu 0.6,1.0                   minimum-time laps (the bound extra)
  jaxdrift figure tire                          paper Fig. 3(a)
  jaxdrift figures results/sweep                redraw a stored result's tables and figures

'jaxdrift COMMAND --help' lists a command's options and their defaults."""

RUN_DESCRIPTION = """\
Drive one case lap by lap: two path-following laps, then BE-LMPC learning laps. Prints
the lap table and writes run.nc (the Dataset), laps.md and Figs. 5, 6 and 3(b)."""
RUN_EPILOG = """\
examples:
  jaxdrift run                                  the paper's main case
  jaxdrift run --mu 1.0 --laps 8 --backend daqp
  jaxdrift run --mu 0.6 --model-mu 0.8          a model that over-estimates friction
  jaxdrift run --set controller.N=40 --set detector.beta_th_deg=10
  jaxdrift run --track studies/tracks/paper80_patch_hairpin.toml --model-friction map"""

SWEEP_DESCRIPTION = """\
A batched sweep over any parameters, run as a study of kind 'sweep': the same executors,
retries, resume and report. Prints a per-instance summary and writes results.nc, the
per-lap and summary tables (Markdown, CSV) and a figure of lap events, lap times and
rear-axle utilisation into --out.

VALUES are 'start:stop:count' (evenly spaced) or a comma list."""
SWEEP_EPILOG = """\
examples:
  jaxdrift sweep --mu 0.4:1.2:9
  jaxdrift sweep --mu 0.6,1.0 --method be_lmpc,grip,fixed
  jaxdrift sweep --set plant.mu=0.6 --set model.mu=0.4:1.2:5   plant 0.6, model varied
  jaxdrift sweep --mu '' --set controller.beta_max=0.5,0.66 --laps 8"""

STUDY_DESCRIPTION = """\
Run a study spec (TOML): its grid in chunks stored as they finish, so the same command
resumes an interrupted study; then the report of its kind (tables and figures)."""
STUDY_EPILOG = """\
examples:
  jaxdrift study studies/friction_sweep.toml
  jaxdrift study studies/mu_grid.toml --scheduler local:4
  jaxdrift study studies/mu_grid.toml --scheduler tls://10.0.0.5:8786 --tls-ca-file ca.pem"""

BOUND_DESCRIPTION = """\
The minimum-time flying lap of the plant model at each friction value (CasADi + IPOPT),
replayed through the plant; writes its table (Markdown, CSV) and profiles (NetCDF).
Needs the bound extra: pip install -e ".[bound]"."""
BOUND_EPILOG = """\
examples:
  jaxdrift bound --mu 0.6
  jaxdrift bound --mu 0.4,0.6,0.8,1.0 --mesh 200"""

FIGURE_DESCRIPTION = """\
Write a stand-alone figure (PNG and PDF), a film of laps of a run (GIF, or MP4 where
ffmpeg is installed), or two runs overlaid."""
FIGURE_EPILOG = """\
examples:
  jaxdrift figure tire --mu 0.8
  jaxdrift figure animate results/main/run.nc --laps 7 8          laps 7 and 8 as a GIF
  jaxdrift figure animate results/main/run.nc --laps 11 --format mp4   (needs ffmpeg)
  jaxdrift figure compare results/main/run.nc results/grip/run.nc  lap times, v(s), beta(s)"""


FIGURES_DESCRIPTION = """\
Redraw the tables and figures of a stored result with this version's report: a study's
(from results.nc and the spec it stores) or a run's (run.nc). Nothing is simulated."""
FIGURES_EPILOG = """\
examples:
  jaxdrift figures results/sweep                 the sweep's report, again, in its folder
  jaxdrift figures results/main/run.nc --out figs   a run's laps.md and Figs. 5, 6, 3(b)"""


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples as written, and each option's default after its help.

    A default that means "not given" (None, False, "") is not shown: the help text says
    what happens then.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or default is argparse.SUPPRESS or default in (None, "")
                or isinstance(default, bool) or not action.option_strings):  # fmt: skip
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


def _stored_work(out: Path) -> str:
    """What an interrupted study keeps: whole chunks and, of the chunks that were running
    with ``slots``, the instances they had stored (chunks/chunk_NNNNN.parts/)."""
    chunks = len(list((out / "chunks").glob("chunk_*.nc")))
    parts = len(list((out / "chunks").glob("chunk_*.parts/instance_*.nc")))
    text = f"{chunks} chunk{'' if chunks == 1 else 's'} stored"
    if parts:
        text += f" and {parts} instance{'' if parts == 1 else 's'} of unfinished chunks"
    return text


def build_parser() -> argparse.ArgumentParser:
    from jaxdrift import __version__

    parser = _Parser(prog="jaxdrift", description=DESCRIPTION, epilog=EPILOG,
                     formatter_class=_Formatter)  # fmt: skip
    parser.add_argument("--version", action="version", version=f"jaxdrift {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of any error, a mistake's included")  # fmt: skip
    # Also accepted after the command; SUPPRESS keeps the sub-parser's default from
    # overwriting a --debug given before it.
    debug = _Parser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of any error")  # fmt: skip
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    def command(name, help, description, epilog, parents=(debug,)):  # noqa: A002
        return sub.add_parser(name, help=help, description=description, epilog=epilog,
                              parents=list(parents), formatter_class=_Formatter)  # fmt: skip

    backends = _backend_names()
    run = command("run", "one BE-LMPC lap run (default: the paper's main case)",
                  RUN_DESCRIPTION, RUN_EPILOG)  # fmt: skip
    run.add_argument("--mu", type=float, default=0.6, help="tyre-road friction coefficient")
    run.add_argument("--method", default="be_lmpc", choices=METHOD_NAMES,
                     help="envelope rule: be_lmpc (paper), grip (sideslip bound held), fixed "
                     "(envelope held)")  # fmt: skip
    run.add_argument("--laps", type=_int_in(3, 100), default=12,
                     help="total laps incl. the 2 path-following laps (3-100)")  # fmt: skip
    run.add_argument("--track", default="paper80",
                     help="a named track (paper80, stadium) or a track .toml file")  # fmt: skip
    run.add_argument("--lambda-x", type=float, default=0.5,
                     help="front share of the longitudinal force (0-1)")  # fmt: skip
    run.add_argument(
        "--backend",
        default="clarabel",
        choices=backends,
        help="QP solver: clarabel is the reference, daqp fast, structured_jit fastest per "
        "step (the whole step in one jitted loop; its first run compiles it for 15-20 s, "
        "later runs load it from the compilation cache: it pays off only for long runs or "
        "once cached)",
    )
    run.add_argument("--model-mu", type=float, default=None,
                     help="friction the controller's model believes (default: the road's "
                     "--mu)")  # fmt: skip
    _model_flags(run)
    run.add_argument("--model-tire", default=None, choices=TIRE_NAMES,
                     help="tyre law of the controller's model (default: --tire)")  # fmt: skip
    run.add_argument("--model-kinematics", default=None, choices=KINEMATICS_NAMES,
                     help="speed equation of the controller's model "
                     "(default: --kinematics)")  # fmt: skip
    run.add_argument("--model-friction", default="scalar", choices=["scalar", "map"],
                     help="with a track friction map: the model believes one value "
                     "(scalar) or knows the map (map)")  # fmt: skip
    run.add_argument("--set", action="append", metavar="NAME=VALUE",
                     help="a controller or detector setting, e.g. --set controller.N=40 or "
                     "--set detector.beta_th_deg=10 (repeatable; one value each)")  # fmt: skip
    run.add_argument("--out", default="results/main", help="output folder")
    run.add_argument(
        "--no-bound",
        action="store_true",
        help="skip the minimum-time bound (the 'time / bound' column)",
    )
    run.set_defaults(func=_cmd_run)
    sw = command("sweep", "batched sweep over any parameters (a study of kind sweep)",
                 SWEEP_DESCRIPTION, SWEEP_EPILOG)  # fmt: skip
    sw.add_argument("--mu", default=None, metavar="VALUES",
                    help="friction of plant and model together; '' for none (default "
                    f"{DEFAULT_SWEEP_MU} unless a --set axis names a friction)")  # fmt: skip
    sw.add_argument(
        "--lambda-x",
        default="",
        metavar="VALUES",
        help="optional second axis: front share of the longitudinal force",
    )
    sw.add_argument("--set", action="append", metavar="AXIS=VALUES",
                    help="any axis: plant.<field>, model.<field>, controller.<field>, "
                    "detector.<field> or a vehicle field, e.g. --set model.mu=0.4:1.2:5 "
                    "(repeatable)")  # fmt: skip
    sw.add_argument(
        "--method",
        default=None,
        help=f"one method or a comma list of {', '.join(METHOD_NAMES)} (default be_lmpc)",
    )
    sw.add_argument("--laps", type=_int_in(3, 100), default=12,
                    help="total laps incl. the 2 path-following laps (3-100)")  # fmt: skip
    sw.add_argument("--track", default="paper80", help="as for 'run'")
    sw.add_argument("--backend", default="daqp", choices=backends,
                    help="QP solver: daqp, structured_jit (faster per step: the whole step "
                    "in one jitted loop, compiled for 15-20 s on its first run and loaded from "
                    "the compilation cache later, so it pays off only for long or large "
                    "sweeps or once cached), clarabel (the reference)")  # fmt: skip
    sw.add_argument(
        "--workers",
        type=_int_in(1),
        default=None,
        help="worker processes (default: one per core, or env JAXDRIFT_WORKERS)",
    )
    sw.add_argument("--stop", default="", metavar="RULES",
                    help="when an instance is done before its laps: budget (default), "
                    "first_drift, settled, or a comma list (first_drift,settled)")  # fmt: skip
    sw.add_argument("--settle-tol", type=float, default=None, metavar="TOL",
                    help="'settled': lap time changed by less than TOL (relative) over 3 "
                    "consecutive laps (default 0.001)")  # fmt: skip
    sw.add_argument("--slots", type=_int_in(1), default=None, metavar="N",
                    help="lanes per batch: a finished instance's lane is taken by the next "
                    "one of its chunk (default: one lane per instance)")  # fmt: skip
    sw.add_argument("--replicates", type=_int_in(1, 1000), default=1, metavar="K",
                    help="K runs of each cell, replicate k > 0 with the path follower's "
                    "speed (the initial speed) x (1 + 1e-5 z_k), the same z_k at every cell: "
                    "drift probability per cell, 95%% Wilson interval")  # fmt: skip
    sw.add_argument("--yes", action="store_true",
                    help="start even if the estimated wall time is above an hour, or if the "
                    "default friction grid (no --mu) multiplies the axes given")  # fmt: skip
    sw.add_argument("--recompute", action="store_true",
                    help="when --out holds chunks of other inputs, compute them again")  # fmt: skip
    sw.add_argument("--scheduler", default="",
                    help="as for 'study' (default: processes)")  # fmt: skip
    sw.add_argument("--tls-ca-file", default="", help="tls:// scheduler: the cluster's CA (PEM)")
    sw.add_argument("--tls-cert", default="", help="tls:// scheduler: this client's certificate")
    sw.add_argument("--tls-key", default="", help="tls:// scheduler: its key (if not in the cert)")
    sw.add_argument("--out", default="results/sweep", help="output folder")
    sw.add_argument(
        "--no-bound",
        action="store_true",
        help="skip the minimum-time bounds (lap_time_bound, the gap columns)",
    )
    sw.set_defaults(func=_cmd_sweep)
    st = command("study", "run a study spec (TOML) with resumable storage",
                 STUDY_DESCRIPTION, STUDY_EPILOG)  # fmt: skip
    st.add_argument("spec", help="a study spec, e.g. studies/friction_sweep.toml")
    st.add_argument("--out", default="", help="output folder (default: the spec's 'output')")
    st.add_argument(
        "--scheduler",
        default="",
        help="serial | processes | local[:N] (Dask LocalCluster) | tls://HOST:PORT "
        "(a Dask scheduler over TLS) | tcp://HOST:PORT (trusted networks only) (default: "
        "the spec's 'scheduler', else processes)",
    )
    st.add_argument(
        "--workers",
        type=_int_in(1),
        default=None,
        help="local worker processes (default: the spec's, else one per core)",
    )
    st.add_argument("--yes", action="store_true",
                    help="start even if the estimated wall time is above an hour")  # fmt: skip
    st.add_argument("--recompute", action="store_true",
                    help="when the inputs changed since the chunks were stored (track file, "
                    "overrides, versions), compute them again instead of refusing")  # fmt: skip
    st.add_argument("--tls-ca-file", default="", help="tls:// scheduler: the cluster's CA (PEM)")
    st.add_argument("--tls-cert", default="", help="tls:// scheduler: this client's certificate")
    st.add_argument("--tls-key", default="", help="tls:// scheduler: its key (if not in the cert)")
    st.set_defaults(func=_cmd_study)
    fig = command("figure", "write a stand-alone figure", FIGURE_DESCRIPTION, FIGURE_EPILOG)
    fig.add_argument("name", choices=["tire", "animate", "compare"],
                     help="tire: paper Fig. 3(a), tyre curves; animate: the car driving laps "
                     "of RUN.nc; compare: two runs or more overlaid")  # fmt: skip
    fig.add_argument("files", nargs="*", metavar="RUN.nc",
                     help="animate: one run file (or a study's results.nc with --select); "
                     "compare: two or more")  # fmt: skip
    fig.add_argument("--select", action="append", metavar="AXIS=VALUE,...",
                     help="animate, compare: the instance of a study file (results.nc) to "
                     "draw, e.g. mu=0.4,plant.tire=fiala; one for every file, one per file, "
                     "or (compare) one per instance with one file")  # fmt: skip
    fig.add_argument("--mu", type=float, default=0.6, help="tire: tyre-road friction coefficient")
    fig.add_argument("--laps", type=_int_in(1), nargs="+", default=None, metavar="LAP",
                     help="animate: the laps to drive, e.g. 7 8 (default: the last); "
                     "compare: the lap of every run, or one of each")  # fmt: skip
    fig.add_argument("--format", choices=["gif", "mp4"], default="gif",
                     help="animate: gif (nothing to install) or mp4 (needs ffmpeg)")  # fmt: skip
    fig.add_argument("--fps", type=_int_in(1, 60), default=20, help="animate: frames per second")
    fig.add_argument("--frames", type=_int_in(2), default=300,
                     help="animate: at most this many frames (every k-th sample past)")  # fmt: skip
    fig.add_argument("--out", default="results", help="output folder")
    fig.set_defaults(func=_cmd_figure)
    figs = command("figures", "redraw a result's tables and figures (nothing is simulated)",
                   FIGURES_DESCRIPTION, FIGURES_EPILOG)  # fmt: skip
    figs.add_argument("result", metavar="RESULT",
                      help="a result folder (with results.nc or run.nc), or the file")  # fmt: skip
    figs.add_argument("--out", default="", help="write them here (default: beside the result)")
    figs.set_defaults(func=_cmd_figures)
    bd = command("bound", "minimum-time lap of the plant model (needs the bound extra)",
                 BOUND_DESCRIPTION, BOUND_EPILOG)  # fmt: skip
    bd.add_argument("--mu", default="0.6", action=_Once,
                    help="friction, one value or a comma list")  # fmt: skip
    bd.add_argument("--track", default="paper80", help="'paper80', 'stadium' or a .toml")
    bd.add_argument("--mesh", type=int, default=400, help="mesh intervals over the lap")
    _model_flags(bd)
    bd.add_argument("--exact-speed", action="store_true",
                    help="the same as --kinematics exact")  # fmt: skip
    bd.add_argument("--starts", default="centreline",
                    help="IPOPT starts, best kept: 'all' or a comma list of centreline, "
                         "kinematics, neighbour, sliding (jaxdrift.bound.multistart)")  # fmt: skip
    bd.add_argument("--limit", action="append", metavar="NAME=VALUE",
                    help="a controller limit the bound obeys, e.g. ddelta_max=3.0 (rad/s); "
                         f"NAME: {', '.join(BOUND_LIMITS)}; repeatable")  # fmt: skip
    bd.add_argument("--no-cache", action="store_true", help="solve again, ignore the cache")
    bd.add_argument("--retry-failed", action="store_true",
                    help="solve again the cases whose failure is cached (a failed solve is "
                         "kept with its reason, so it is not repeated on every run)")  # fmt: skip
    bd.add_argument("--out", default="results/bound", help="output folder")
    bd.set_defaults(func=_cmd_bound)
    return parser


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
        hint = (f"; did you mean {next(iter(near.values()))}?" if one else
                "; did you mean " + ", ".join(f"{m} for {w}" for w, m in near.items()) + "?"
                if near else "")  # fmt: skip
        return prog, hint + f" ('{prog} --help' lists its options)"
    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if m:
        allowed = re.findall(r"'([^']*)'", m[2])
        match = difflib.get_close_matches(m[1], allowed, n=1, cutoff=0.6)
        return prog, f"; did you mean '{match[0]}'?" if match else ""
    return prog, ""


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
        print(f"jaxdrift {args.command}: {err.strerror or err}{where}; whatever was written "
              "before it is kept", file=sys.stderr)  # fmt: skip
        return 1


if __name__ == "__main__":
    sys.exit(main())
