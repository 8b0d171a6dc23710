"""The Python front door: ``jaxdrift.run``, ``jaxdrift.sweep``, ``jaxdrift.study`` and
``jaxdrift.open_dataset``, each returning the Dataset the command line would write.

They are the commands without the terminal: the same defaults (read from the command
line's own parser, so the two cannot drift apart), the same checks before any work, the
same files on disk. A mistake raises ``ValueError`` with the command line's message
(naming the field and what is allowed); nothing compiles before the inputs are checked.

    import jaxdrift
    ds = jaxdrift.run(mu=0.6, laps=4, track="stadium", backend="daqp",
                      controller={"N": 40}, detector={"beta_th_deg": 10})
    sw = jaxdrift.sweep({"mu": [0.4, 0.8]}, laps=4, track="stadium")
    st = jaxdrift.study("studies/friction_sweep.toml")
    df = jaxdrift.instances(st)                     # one row per instance (instances.csv)
    one = jaxdrift.select(sw, mu=0.8)               # plant.mu=... reads plant_mu=...
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import warnings
from collections.abc import Mapping
from pathlib import Path

__all__ = ["instances", "open_dataset", "run", "select", "study", "sweep"]


def open_dataset(path):
    """Read a run (``run.nc``) or study (``results.nc``) file in the current schema; see
    :func:`jaxdrift.analysis.dataset.open_dataset`."""
    from jaxdrift.analysis.dataset import open_dataset as open_

    return open_(path)


def result_dataset(result):
    """A Dataset as given, or read from a file or from a folder holding ``results.nc`` (a
    study) or ``run.nc`` (a run)."""
    import xarray as xr

    if isinstance(result, xr.Dataset):
        return result
    if isinstance(result, str | os.PathLike) and Path(result).is_dir():
        for name in ("results.nc", "run.nc"):
            if (Path(result) / name).is_file():
                return open_dataset(Path(result) / name)
        raise ValueError(f"{result}: holds no results.nc or run.nc")
    return open_dataset(result)


def _spec_of(ds):
    """The study spec a result stores (None for a run)."""
    if "spec" not in ds.attrs:
        return None
    from jaxdrift.sweep.spec import parse_spec

    return parse_spec(json.loads(ds.attrs["spec"]))


def instances(result):
    """One row per instance of a study (or the one of a run) as a pandas DataFrame: every
    axis, ``first_drift_lap``, ``stop_reason``, ``laps_done``, ``final_lap_time_s``,
    ``final_state``, ``lap_time_bound_s``, ``bound_status``, ``bound_ratio``; the table
    every study writes as ``instances.csv``.

    Args:
        result: a Dataset, a ``results.nc`` / ``run.nc`` file or the folder holding one.

    The axes keep the study's names (``plant.mu``): ``df["plant.mu"]``, or
    ``df.query("`plant.mu` == 0.6")``.
    """
    import pandas as pd

    from jaxdrift.report.instances import instance_rows

    ds = result_dataset(result)
    header, rows = instance_rows(_spec_of(ds), ds)
    df = pd.DataFrame(rows, columns=header)
    for name in ("first_drift_lap", "laps_done"):  # laps stay integers beside their gaps
        df[name] = df[name].astype("Int64")
    return df


def keyword_name(dim: str) -> str:
    """A dim's name as a Python keyword: ``plant.mu`` -> ``plant_mu`` (dots to underscores)."""
    return dim.replace(".", "_")


def select(result, **where):
    """The part of a result at the given axis values, by keyword: ``select(ds, mu=0.8)``,
    ``select(ds, plant_mu=0.6, plant_tire="fiala")`` (a dotted axis by its name with ``_``
    for ``.``, or ``**{"plant.mu": 0.6}``). A numeric value (or its text, ``"0.8"``)
    matches the axis value within 1e-9 (relative), so a value of a ``start:stop:count``
    grid may be typed as printed; a boundary study's points are picked by their
    coordinates. The selected dims are dropped. Where one instance is left it reads as a
    run (``jaxdrift figure animate`` / ``compare`` and the plotting functions take it): its
    laps are those it drove, ``mu`` and ``method`` are in its attrs.

    Raises ValueError naming the keyword and what is allowed: an unknown axis, or a value
    the axis does not hold (its values listed).
    """
    import numpy as np

    from jaxdrift.analysis.study_view import swept_dims
    from jaxdrift.sim.results import PLAN_DIMS

    ds = result_dataset(result)
    along = {
        n: c.dims[0]
        for n, c in ds.coords.items()
        if c.ndim == 1 and n not in ("lap", "step", *PLAN_DIMS)
    }
    names = {**{keyword_name(n): n for n in along}, **{n: n for n in along}}
    every = sorted(n for n in along if n != "point")  # named in full, whatever was picked
    for key, value in where.items():
        name = names.get(key)
        if name is None:
            allowed = every
            dotted = [f"{keyword_name(n)} for {n}" for n in allowed if "." in n]
            also = f" (as keywords: {', '.join(dotted)})" if dotted else ""
            raise ValueError(f"select: no axis {key!r}; allowed: {', '.join(allowed)}{also}")
        values = np.atleast_1d(np.asarray(ds[name].values))
        hit = _matches(values, value)
        if not hit.any():
            shown = ", ".join(
                f"{x:g}" if values.dtype.kind == "f" else str(x) for x in np.unique(values).tolist()
            )
            typed = value if isinstance(value, str) and _number(value) else repr(value)
            raise ValueError(f"select: {key} = {typed}; allowed: one of {shown}")
        if name not in along:  # fixed by an earlier keyword (a boundary point's coords)
            continue
        dim = along[name]
        ds = ds.isel({dim: np.flatnonzero(hit)})
        if ds.sizes[dim] == 1:
            ds = ds.isel({dim: 0})
            along = {n: d for n, d in along.items() if d != dim}
    # an axis of one value holds one instance along it: nothing to pick
    ds = ds.isel({d: 0 for d in swept_dims(ds) if ds.sizes[d] == 1})
    return _as_run(ds) if not swept_dims(ds) else ds


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _matches(values, value):
    """Which of an axis's ``values`` equal ``value`` (numbers within 1e-9 relative, words
    and booleans by their text: ``"true"`` is True)."""
    import numpy as np

    if values.dtype.kind == "b":
        return values.astype(str) == str(value).capitalize()
    if values.dtype.kind in "fiu" and not isinstance(value, bool):
        try:
            v = float(value)
        except (TypeError, ValueError):
            return np.zeros(values.shape, bool)
        return np.isclose(values.astype(float), v, rtol=1e-9, atol=1e-12)
    return values.astype(str) == str(value)


def _as_run(one):
    """One instance of a study read as a run: the laps it drove (a stop rule leaves the
    rest empty), ``mu`` and ``method`` in the attrs as a run file has them."""
    import numpy as np

    done = int(one["laps_done"]) if "laps_done" in one and one["laps_done"].ndim == 0 else 0
    if done > 0:
        one = one.isel(lap=slice(0, done))
    attrs = {}
    if "plant_mu" in one and one["plant_mu"].ndim == 0:
        attrs["mu"] = float(one["plant_mu"])
    if "method" in one.coords and one["method"].ndim == 0:
        attrs["method"] = str(np.asarray(one["method"].values).item())
    return one.assign_attrs(**attrs)


def _path(key: str, value, allowed: str = "a folder path (str or os.PathLike)") -> str:
    """A path argument as text: ``str`` or ``os.PathLike`` (``pathlib.Path``), else a
    ValueError naming ``key`` (not the TypeError or AttributeError of the first use)."""
    if isinstance(value, str | os.PathLike):
        text = os.fspath(value)
        if isinstance(text, str):
            return text
    raise ValueError(f"{key} = {value!r}; allowed: {allowed}")


_PATHS = {
    "track": "a track name or a .toml file path (str or os.PathLike)",
    "out": "a folder path (str or os.PathLike)",
}


def _flag(key: str, value) -> bool:
    """A yes/no argument: ``True``/``False`` (numpy's too); ``"no"`` is not taken as true."""
    import numpy as np

    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise ValueError(f"{key} = {value!r}; allowed: True, False")


def _table(key: str, value) -> dict | None:
    """A table argument (``controller={"N": 40}``): a mapping or None."""
    if value is None or isinstance(value, Mapping):
        return value
    raise ValueError(
        f"{key} = {value!r}; allowed: a dict of field -> value, e.g. {key}={{...}}, or None"
    )


def _progress(value):
    if value is None or isinstance(value, bool) or callable(value):
        return value
    raise ValueError(
        f"progress = {value!r}; allowed: True (a text bar), False, None, or a "
        "callable (done, total)"
    )


def _command(name: str) -> argparse.ArgumentParser:
    from jaxdrift import commands

    parser = commands.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _options(name: str, given: dict, skip=(), own=()) -> argparse.Namespace:
    """The command line's defaults for ``jaxdrift <name>``, with ``given`` checked against
    each option's choices and type (``laps`` in [3, 100], a backend of the registry, ...)."""
    parser = _command(name)
    actions = {a.dest: a for a in parser._actions if a.option_strings and a.dest not in skip}
    args = parser.parse_args([])
    for key, value in given.items():
        action = actions.get(key)
        if action is None or key in ("help", "debug"):
            allowed = sorted({*own, *(k for k in actions if k not in ("help", "debug"))})
            raise TypeError(
                f"{name}() got an unexpected keyword argument {key!r}; allowed: "
                f"{', '.join(allowed)}"
            )
        if action.nargs == 0 and not isinstance(value, bool):  # a flag: True or False only
            raise ValueError(f"{key} = {value!r}; allowed: True, False")
        if value is not None and action.choices is not None and value not in action.choices:
            raise ValueError(f"{key} = {value!r}; allowed: {', '.join(map(str, action.choices))}")
        if value is not None and action.type is not None:
            try:
                if isinstance(value, bool):
                    raise ValueError(f"{value!r} is not a number")
                value = action.type(str(value))
            except (argparse.ArgumentTypeError, ValueError) as err:
                raise ValueError(f"{key}: {err}") from None
        setattr(args, key, value)
    return args


@contextlib.contextmanager
def _bound(on: bool):
    """``bound=False`` is ``--no-bound``: no minimum-time solve (its workers included)."""
    from jaxdrift.bound.gap import BOUND_ENV

    before = os.environ.get(BOUND_ENV)
    if not on:
        os.environ[BOUND_ENV] = "off"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(BOUND_ENV, None)
        else:
            os.environ[BOUND_ENV] = before


def _bar(progress, total: int, desc: str, laps: int | None = None):
    """``progress``: True for a bar, a callable ``(done, total)``, or None/False. The bar is
    the command line's (:class:`~jaxdrift.report.progress.LapProgress`: rate measured after
    compilation, closed at the last lap), drawn as a widget in a live Jupyter kernel
    (:func:`~jaxdrift.report.progress.bar_class`)."""
    if callable(progress):
        return progress, lambda: None
    if not progress:
        return None, lambda: None
    from jaxdrift.report.progress import LapProgress

    laps = laps or total
    bar = LapProgress(total, desc, instances=max(total // laps, 1))  # laps alike, as the CLI's
    return bar, bar.close  # the bar is the callback (a study also feeds it its steps)


def run(
    mu: float = 0.6,
    *,
    controller: dict | None = None,
    detector: dict | None = None,
    bound: bool = True,
    progress=True,
    **options,
):
    """One closed-loop run, as ``jaxdrift run`` makes it: the laps, then ``run.nc``,
    ``laps.md`` and the figures in ``out``. Returns the run's Dataset (dims ``lap`` x
    ``step``).

    Args:
        mu: tyre-road friction.
        controller: ``ControllerParams`` fields, e.g. ``{"N": 40}`` (``--set controller.N=40``).
        detector: drift thresholds, e.g. ``{"beta_th_deg": 10}`` (``--set detector...``).
        bound: attach the minimum-time bound (False: ``--no-bound``).
        progress: True for a progress bar (a widget in a Jupyter kernel), a callable
            ``(laps_done, laps)``, or False.
        **options: the other options of ``jaxdrift run``, by their Python names and with
            its defaults: ``method`` ("be_lmpc"), ``laps`` (12), ``track`` ("paper80"),
            ``lambda_x`` (0.5), ``backend`` ("clarabel"), ``model_mu``, ``tire``,
            ``kinematics``, ``mf_sliding``, ``model_tire``, ``model_kinematics``,
            ``model_friction`` ("scalar"), ``out`` ("results/main"), ``record_plans``
            (False; True keeps every step's plan in ``run.nc`` for the film).

    Raises:
        ValueError: a value the command line refuses, in its words, before any work.
    """
    from jaxdrift import jobs

    bound, progress = _flag("bound", bound), _progress(progress)
    controller, detector = _table("controller", controller), _table("detector", detector)
    for key in ("track", "out"):
        if key in options:
            options[key] = _path(key, options[key], _PATHS[key])
    args = _options(
        "run",
        {"mu": mu, **options},
        skip=("set", "no_bound"),
        own=("controller", "detector", "bound", "progress"),
    )
    inputs = jobs.run_inputs(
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
    jobs.check_output_dir(args.out, "out")
    step, close = _bar(progress, args.laps, f"{args.method} mu={args.mu:g}")
    try:
        with _bound(bound):
            out = jobs.run_and_report(
                inputs.vp,
                inputs.cp,
                inputs.track,
                method=args.method,
                n_laps=args.laps,
                out_dir=Path(args.out),
                backend=args.backend,
                progress=step,
                model=inputs.model,
                model_friction=args.model_friction,
                track_file=inputs.track_file,
                detector=inputs.detector,
                record_plans=args.record_plans,
            )
    finally:
        close()
    return out["dataset"]


def sweep(
    axes: dict | None = None,
    *,
    controller: dict | None = None,
    detector: dict | None = None,
    vehicle: dict | None = None,
    bound: bool = True,
    progress=True,
    yes: bool = False,
    recompute: bool = False,
    perturbation: dict | None = None,
    **options,
):
    """A batched sweep, as ``jaxdrift sweep`` runs it (a study of kind ``sweep``). Returns
    the study's Dataset (the swept dims, then ``lap``, ``step``).

    Args:
        axes: axis name -> values, the names of ``--set`` (``"mu"``, ``"plant.mu"``,
            ``"controller.N"``, ``"detector.t_d"``, ``"method"``, ...); values a list or
            the command line's ``"start:stop:count"`` / ``"a,b"`` text. Without axes the
            sweep is the default friction grid (``mu`` 0.4:1.2:64); axes none of which
            names a friction are refused (ValueError naming the grid it would add and the
            sweep's size) unless ``yes=True`` adds that grid to them.
        controller, detector, vehicle: fixed overrides, a study spec's ``[controller]``,
            ``[detector]`` and ``[vehicle]`` tables.
        bound, progress, yes, recompute: as for :func:`run` and ``--yes`` /
            ``--recompute`` (``yes`` also starts a sweep the default friction grid grows).
        perturbation: with ``replicates``, a study spec's ``[perturbation]`` table
            (``field``, ``size``, ``seed``; default the path follower's speed at 1e-5,
            seed 0).
        **options: ``laps`` (12), ``track`` ("paper80"), ``backend`` ("daqp"), ``out``
            ("results/sweep"), ``workers``, ``scheduler``, ``stop`` (a list of rules),
            ``settle_tol``, ``slots``, ``replicates`` (1; K >= 2 runs K replicates of each
            cell and adds the ``replicate`` dim and the drift probability per cell).
    """
    from jaxdrift import commands

    if axes is not None and not isinstance(axes, Mapping):
        raise ValueError(
            f"axes = {axes!r}; allowed: a dict of axis name -> values, e.g. "
            '{"mu": [0.4, 0.8]} or {"mu": "0.4:1.2:9"}'
        )
    controller, detector = _table("controller", controller), _table("detector", detector)
    vehicle, perturbation = _table("vehicle", vehicle), _table("perturbation", perturbation)
    bound, yes, recompute = _flag("bound", bound), _flag("yes", yes), _flag("recompute", recompute)
    for key in ("track", "out"):
        if key in options:
            options[key] = _path(key, options[key], _PATHS[key])
    stop = options.pop("stop", None)
    args = _options(
        "sweep",
        options,
        skip=(
            "mu",
            "lambda_x",
            "set",
            "method",
            "no_bound",
            "yes",
            "recompute",
            "stop",
            "tls_ca_file",
            "tls_cert",
            "tls_key",
        ),
        own=(
            "axes",
            "controller",
            "detector",
            "vehicle",
            "bound",
            "progress",
            "yes",
            "recompute",
            "stop",
            "perturbation",
        ),
    )
    grid = {}
    for name, values in (axes or {}).items():
        if isinstance(values, str):
            try:
                values = commands.parse_values(values, name)
            except commands.UsageError as err:  # its words, less the option's dashes
                raise ValueError(str(err).replace(f"--{name}", name, 1)) from None
        grid[name] = list(values) if isinstance(values, list | tuple | range) else values
    grows = bool(grid) and not any(name in commands.FRICTION_AXES for name in grid)
    if not any(name in commands.FRICTION_AXES for name in grid):
        grid = {"mu": commands.parse_values(commands.DEFAULT_SWEEP_MU, "mu"), **grid}
    data = dict(
        name="sweep",
        kind="sweep",
        track=str(args.track),
        laps=args.laps,
        backend=args.backend,
        output=str(args.out),
        sweep=grid,
    )
    for key, table in (("controller", controller), ("detector", detector), ("vehicle", vehicle)):
        if table:
            data[key] = dict(table)
    for key in ("workers", "settle_tol", "slots"):
        if getattr(args, key) is not None:
            data[key] = getattr(args, key)
    if args.scheduler:
        data["scheduler"] = args.scheduler
    if stop:
        data["stop"] = [stop] if isinstance(stop, str) else list(stop)
    if args.replicates > 1:
        data["replicates"] = args.replicates
    if perturbation is not None:  # the spec refuses a bad one (or one without replicates)
        is_table = isinstance(perturbation, dict)
        data["perturbation"] = dict(perturbation) if is_table else perturbation
    if grows and not yes:
        _refuse_default_axis(data)
    # out= again, so that a folder that cannot be written is named as the caller named it
    return study(data, out=args.out, bound=bound, progress=progress, yes=yes, recompute=recompute)


def _refuse_default_axis(data: dict) -> None:
    """The ValueError of a sweep whose axes the default friction grid would multiply
    unasked, after the spec's own checks (a bad value is named first, as on the command
    line)."""
    from jaxdrift import commands
    from jaxdrift.sweep.spec import parse_spec

    parse_spec(dict(data), base_dir=Path.cwd())
    axes = {k: v for k, v in data["sweep"].items() if k != "mu"}
    cells = 1
    for values in axes.values():
        cells *= len(values) if isinstance(values, list) else 1
    note = commands.default_axis_note(list(axes), cells, len(data["sweep"]["mu"]))
    raise ValueError(
        f"{note}; give a friction axis (e.g. {{'mu': [0.6], ...}}) to sweep "
        "without it, or yes=True to add it"
    )


def study(
    spec,
    *,
    out=None,
    workers: int | None = None,
    scheduler: str | None = None,
    bound: bool = True,
    progress=True,
    yes: bool = False,
    recompute: bool = False,
    report: bool = True,
):
    """Run (or resume) a study, as ``jaxdrift study`` does: from a spec file (TOML) or the
    same mapping as a dict (relative paths in it are relative to the working directory).
    Returns the study's Dataset, also stored as ``<output>/results.nc``; ``report`` writes
    the study's tables and figures beside it.

    Instances that failed every try are named in a warning (their errors in
    ``<output>/failed.json``) and no report is written, as on the command line.
    """
    from jaxdrift import commands, jobs
    from jaxdrift.sweep.scheduler_checks import TLSFiles
    from jaxdrift.sweep.spec import load_spec, parse_spec

    bound, yes, recompute = _flag("bound", bound), _flag("yes", yes), _flag("recompute", recompute)
    report, progress = _flag("report", report), _progress(progress)
    if out is not None:
        out = _path("out", out)
    if isinstance(spec, Mapping):
        parsed = parse_spec(dict(spec), base_dir=Path.cwd())
    else:
        parsed = load_spec(_path("spec", spec, "a spec file path (str or os.PathLike) or a dict"))
    if out is not None:
        parsed.output = Path(out)
    if scheduler is not None and not isinstance(scheduler, str):
        raise ValueError(
            f"scheduler = {scheduler!r}; allowed: a scheduler string, e.g. "
            "'serial', 'processes', 'local:2', 'tls://HOST:PORT'"
        )
    if scheduler:
        parsed.scheduler = scheduler
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers = {workers!r}; allowed: integer >= 1")
        parsed.workers = workers
    tls = TLSFiles(parsed.tls_ca_file, parsed.tls_cert, parsed.tls_key)
    with _bound(bound):
        try:
            executor = commands.preflight(
                parsed, argparse.Namespace(yes=yes), tls, "out" if out is not None else "output"
            )
        except commands.UsageError as err:
            raise ValueError(str(err)) from None
        step, close = _bar(progress, parsed.n_instances * parsed.laps, parsed.name, parsed.laps)
        try:  # another study in the folder, a refused scheduler: their own exceptions
            ds = jobs.run_study(
                parsed,
                progress=step,
                recompute=recompute,
                log=print if progress else (lambda *_: None),
                executor=executor,
            )
        finally:
            close()
    failed = json.loads(ds.attrs.get("failed_instances", "[]"))
    if failed:
        warnings.warn(
            f"{len(failed)} of {parsed.n_instances} instances failed (instances "
            f"{failed}; errors in {Path(parsed.output) / 'failed.json'}); the "
            "Dataset holds the rest; run it again to retry them",
            stacklevel=2,
        )
    elif report:
        from jaxdrift.report import write_report

        write_report(parsed, ds)
    return ds
