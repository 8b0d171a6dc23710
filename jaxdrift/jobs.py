"""The main job: one run through the closed-loop driver, saved with its report; and what a
command checks and estimates before it starts one."""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.track.geometry import Track

# Wall seconds per instance-step (one control period of one instance: linearise, assemble,
# solve, plant step) on one worker, from the 2-core machine of docs/benchmarks.md:
# daqp: 0.58 ms per instance-step on 2 worker processes at B = 64 (1.16 ms per worker),
# 1.35 ms with chunks of 2 on one worker (bench_executors.py, worker start included);
# chunks hold up to 16, hence 1.4 ms. clarabel: ~7 ms, the main case (a batch of one,
# ~9,300 steps in 61-70 s, compilation included). piqp was not timed in the engine:
# clarabel's cost less the difference of their QP solves in bench_qp.py (3.9 vs 1.0 ms).
# structured_jit: daqp's over the ratio of the 64-point 12-lap paper80 sweep's wall times
# measured in one sitting (2 workers, chunks of 16, compilation included: 245.6 s against
# 431.2 s); structured (the host loop): daqp's over the closed-loop ratio of
# bench_structured.py at B = 64 (1.41x; 1.8-2.1x measured since). Without them a
# structured_jit sweep was estimated at clarabel's cost: 34 min for a 4-minute sweep.
# Other machines, batch sizes and friction values differ: an estimate.
STEP_COST_S = {"daqp": 1.4e-3, "clarabel": 7.0e-3, "piqp": 4.0e-3, "structured": 1.0e-3,
               "structured_jit": 8.0e-4}  # fmt: skip
# Learning laps 3-12 of the main case (docs/findings/index.md) as fractions of the
# follower laps' time (66.99 s): lap times fall as the car learns; later laps as lap 12.
LAP_TIME_RATIO = (0.731, 0.601, 0.526, 0.483, 0.452, 0.430, 0.412, 0.398, 0.386, 0.375)
# A study estimated to run longer than this is started only when asked (``--yes``).
CONFIRM_ABOVE_S = 3600.0


# What a study spends besides its instance-steps, per worker (measured on the 2-core
# machine, CPU seconds, so that a loaded machine's figure does not stand for an idle one):
# starting a worker process (importing JAX, the engine and the solvers: 3.7 s), and
# compiling the step functions for one batch shape (the main case's first run in a fresh
# process: 60.5 s against 36.9 s for the same laps again, docs/benchmarks.md; about a
# quarter of that when the persistent compilation cache already holds them).
WORKER_START_S = 4.0
COMPILE_S = 24.0
# The fused step (structured_jit) compiles its whole chunk before the first step, the
# learning laps' work included: 30-34 CPU seconds per worker in a 2-instance stadium sweep
# where DAQP's phases took 19 (cold, 2 workers; bench_compile.py, one process: 1.5x DAQP's).
BACKEND_COMPILE_S = {"structured_jit": 40.0}


def compile_s(backend: str) -> float:
    """Seconds a worker spends compiling the step functions of one batch shape."""
    return BACKEND_COMPILE_S.get(backend, COMPILE_S)


class Estimate(NamedTuple):
    """What a study will cost: ``wall_s`` on ``workers`` (None: a cluster of unknown size,
    ``wall_s`` is then the worker time in all). ``wall_s`` is the sum of the simulation
    (``sim_s``), starting the workers and compiling on each (``overhead_s``) and the
    minimum-time bounds solved after it (``bound_s``)."""

    instances: int
    instance_steps: float
    wall_s: float
    workers: int | None
    source: str = "from the timings in docs/benchmarks.md"
    sim_s: float = 0.0
    overhead_s: float = 0.0
    bound_s: float = 0.0

    def parts(self) -> str:
        """The terms of ``wall_s``, for the line a command prints."""
        out = [f"simulation {_short(self.sim_s)}"]
        if self.overhead_s:
            out.append(f"start-up and compilation {_short(self.overhead_s)}")
        if self.bound_s:
            out.append(f"bounds {_short(self.bound_s)}")
        return ", ".join(out)


def _short(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


def lap_weights(laps: int) -> list[float]:
    """Expected steps of each lap of an instance over a follower lap's: the two follower
    laps, then the main case's learning laps (:data:`LAP_TIME_RATIO`, later laps as the
    last)."""
    learning = list(LAP_TIME_RATIO[: max(laps - 2, 0)])
    learning += [LAP_TIME_RATIO[-1]] * (laps - 2 - len(learning))
    return [1.0] * min(laps, 2) + learning


def steps_per_instance(track_length_m: float, laps: int, cp: ControllerParams) -> float:
    """Control steps of one instance: two follower laps at ``cp.v_follow``, then learning
    laps timed as the main case's (:func:`lap_weights`)."""
    follower_lap = track_length_m / float(cp.v_follow) / float(cp.Ts)
    return follower_lap * sum(lap_weights(laps))


def mean_track_length(spec) -> float:
    """The lap length [m] a study's instances run on, on average: its track's, or the mean
    of a ``track`` axis' (every value takes the same share of the instances)."""
    from jaxdrift.track import load_track

    names = spec.sweep.get("track") or [spec.track]
    return sum(float(load_track(v).length) for v in names) / len(names)


def estimate_study(
    n_instances: int,
    laps: int,
    track_length_m: float,
    backend: str,
    workers: int | None,
    n_chunks: int,
    stored_chunks: int = 0,
    cp: ControllerParams | None = None,
    lanes: int | None = None,
    calibration: dict | None = None,
    shapes: int = 1,
    bound_s: float = 0.0,
) -> Estimate:
    """An estimate of a study's instance-steps and wall time.

    Chunks run whole on one worker each, so ``n_chunks`` on ``workers`` take
    ``ceil(n_chunks / workers)`` rounds; chunks already stored are not run again. The cost
    of an instance-step is this machine's, measured by earlier studies, for the backend,
    horizon and batch width ``lanes`` (``calibration``, see
    :mod:`jaxdrift.sweep.calibration`); without one, :data:`STEP_COST_S`. Each worker that
    runs a chunk starts once (:data:`WORKER_START_S`) and compiles once for each of the
    ``shapes`` batch shapes it may meet (:func:`compile_s`, at most one per chunk it runs);
    ``bound_s``: the bound solves after the simulation (:func:`bound_plan`).
    """
    cp = cp if cp is not None else ControllerParams()
    left = max(n_chunks - stored_chunks, 0)
    per_chunk = steps_per_instance(track_length_m, laps, cp) * n_instances / max(n_chunks, 1)
    cost = STEP_COST_S.get(backend, max(STEP_COST_S.values()))
    source = Estimate._field_defaults["source"]
    if calibration:
        from jaxdrift.sweep.calibration import step_cost

        width = lanes or max(1, round(n_instances / max(n_chunks, 1)))
        cost, source = step_cost(backend, cp.N, width, cost, calibration)
        if source.startswith("from the timings"):
            cost = STEP_COST_S.get(backend, max(STEP_COST_S.values()))
    busy = max(min(workers or left, left), 1)  # workers that get a chunk
    rounds = math.ceil(left / busy) if left else 0
    compiles = min(max(int(shapes), 1), rounds)
    overhead = (WORKER_START_S + compile_s(backend) * compiles) if left else 0.0
    if workers is None:  # worker time in all: every busy worker pays its own start-up
        sim, overhead = left * per_chunk * cost, overhead * busy
    else:
        sim = rounds * per_chunk * cost
    return Estimate(
        n_instances,
        left * per_chunk,
        sim + overhead + bound_s,
        workers,
        source,
        sim,
        overhead,
        bound_s,
    )


# Plants counted against the bound cache before a study starts, at most (a million-cell
# grid is refused by its estimate, not held up by this count).
BOUND_PLAN_MAX = 2000


def bound_plan(spec):
    """The minimum-time bound solves a study will make after its simulation
    (:func:`jaxdrift.bound.gap.plan`), or None: bounds off, not asked for, a boundary study
    (whose points are not known before it runs), or more than :data:`BOUND_PLAN_MAX`
    distinct plants. Only the axes a bound depends on are expanded: the plant's, the
    track and the controller's limits (model, detector and method axes share a bound)."""
    if not spec.bound or spec.boundary:
        return None
    from jaxdrift.bound import gap
    from jaxdrift.sweep.axes import parse_axis
    from jaxdrift.sweep.run import expand_grid
    from jaxdrift.sweep.study_parts import bound_cases

    if not gap.enabled()[0]:
        return None
    grid = {}
    for name, values in spec.sweep.items():
        axis = parse_axis(name)
        if axis.target in ("vehicle", "plant", "track") or (
            axis.target == "controller" and axis.field in gap.LIMITS
        ):
            grid[name] = values
    if math.prod(len(v) for v in grid.values()) > BOUND_PLAN_MAX:
        return None
    names, instances = expand_grid(grid) if grid else ([], [()])
    found = gap.plan(bound_cases(spec, names, instances), bound=spec.bound)
    if found is not None and spec.bound == "multistart":
        from jaxdrift.bound.multistart import STARTS

        found = found._replace(each_s=found.each_s * len(STARTS))
    return found


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Make sure ``path`` is a folder results can be written to, before any work.

    The folder is created if missing (writable by this user only,
    :data:`~jaxdrift.storage.store.OUTPUT_MODE`) and a temporary file is written and
    removed there: a permission check alone is blind to read-only mounts, ``/proc`` and
    the like. A folder another user could change, or one above it that lets them rename
    it, is refused as the caches are (:func:`~jaxdrift.storage.cache.check_output_folder`):
    they could link the files written there to files of yours.

    Raises:
        ValueError: naming ``option``, the path and why it cannot be used.
    """
    from jaxdrift.storage.cache import check_output_folder, make_folders
    from jaxdrift.storage.store import OUTPUT_MODE

    if not str(path).strip():
        raise ValueError(f"{option}: expected a folder path, got an empty string")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a file; the output must be a folder")
    if path.resolve() == Path(path.resolve().anchor):
        raise ValueError(
            f"{option} {str(path)!r} is the root of the file system; name a folder for the results"
        )
    check_output_folder(path, option)  # a CacheDirError is a ValueError, in these words
    try:
        make_folders(path, OUTPUT_MODE)
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise ValueError(f"{option} {str(path)!r}: cannot write there ({why})") from None
    check_output_folder(path, option)  # the folder made: its own mode and owner
    try:
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise ValueError(f"{option} {str(path)!r}: cannot write there ({why})") from None
    return path


def _use_compilation_cache(stage) -> None:
    """The persistent XLA cache studies use, for a run too: a first run in a fresh process
    spends ~24 s compiling (measured, the same 4 laps twice in one process: 60.5 s, then
    36.9 s), a later one loads the executables."""
    from jaxdrift.storage.cache import (
        CacheDirError,
        default_cache_dir,
        enable_compilation_cache,
        secure_cache_dir,
    )

    cache = default_cache_dir()
    if cache:
        try:
            enable_compilation_cache(secure_cache_dir(cache))
        except CacheDirError as err:  # an unsafe folder is not used, the run goes on
            stage(f"compilation cache not used: {err}")


def run_study(spec, **kwargs):
    """Run (or resume) a study with its minimum-time bounds: the study runner
    (:func:`jaxdrift.sweep.study.run_study`, which takes the same arguments) given
    :mod:`jaxdrift.bound.gap` as its bound provider. This layer is the one that knows both
    (and the reports: a grid its report cannot use is refused first, :func:`check_report`)."""
    from jaxdrift.bound import gap
    from jaxdrift.sweep.study import run_study as run

    check_report(spec)
    return run(spec, bounds=kwargs.pop("bounds", gap), **kwargs)


def check_report(spec) -> None:
    """Raise :class:`~jaxdrift.sweep.spec.SpecError` (one line, the kind named) when the
    report of ``spec.kind`` cannot be written from its grid: before any work, not after."""
    from jaxdrift.report import grid_problem
    from jaxdrift.sweep.spec import SpecError

    problem = grid_problem(spec)
    if problem:
        raise SpecError(problem)


def run_and_report(
    vp: VehicleParams,
    cp: ControllerParams,
    track: Track,
    method="be_lmpc",
    n_laps=12,
    out_dir=Path("results/main"),
    backend="clarabel",
    progress=None,
    model: VehicleParams | None = None,
    model_friction: str = "scalar",
    stage=None,
    on_interrupt: str = "raise",
    track_file: str | None = None,
    timings=None,
    detector=None,
    record_plans: bool = False,
) -> dict:
    """Run laps as a batch of one, write ``run.nc``, ``laps.md`` and the figures.

    ``track_file``: the file ``track`` was read from, if any; stored in ``run.nc`` (path
    and digest) so the run can be drawn later without naming its track again.

    The caches the run will use after its laps are checked before its first step
    (:func:`check_run_caches`), and the laps are saved (``run.nc``, ``laps.md``) as soon as
    they are driven: an error after them (the bound's solve, a figure) is raised with a
    note saying so, and never costs the laps.

    Args:
      progress: ``progress(laps_done, n_laps)`` as laps finish.
      timings: a :class:`~jaxdrift.sim.timings.Timings` the driver adds its counters to
        while it runs (:func:`~jaxdrift.sim.driver.run_batch`), e.g. for a progress bar.
      stage: ``stage(text)`` before each post-run step (saving, figures).
      detector: the drift thresholds the laps are labelled with (``DetectorParams``;
        None: the nominal ones).
      record_plans: keep every step's plan in ``run.nc`` (``run_batch(record_plans=)``).
      on_interrupt: ``"stop"``: Ctrl-C ends the run after the current step and the laps
        completed so far are saved (``run.nc`` with attrs ``partial = 1``, and
        ``laps.md``; no figures), nothing at all when no lap was completed. See
        :func:`jaxdrift.sim.driver.run_batch`.
    Returns ``dict(dataset, table, text, paths, failed, interrupted, laps_done)``: ``table``
    the Markdown summary (``laps.md``), ``text`` the same as a plain table for a terminal.
    """
    from jaxdrift.report.main_case import run_summary
    from jaxdrift.sim.driver import run_batch
    from jaxdrift.sim.metrics import run_to_dataset
    from jaxdrift.storage import store

    stage = stage or (lambda text: None)
    check_run_caches()
    _use_compilation_cache(stage)
    t0 = time.perf_counter()
    run = run_batch(
        vp,
        cp,
        track,
        methods=method,
        n_laps=n_laps,
        backend=backend,
        model=model,
        model_friction=model_friction,
        progress=progress,
        on_interrupt=on_interrupt,
        timings=timings,
        record_plans=record_plans,
    )
    wall = time.perf_counter() - t0
    interrupted = run.timings.interrupted
    ds = run_to_dataset(
        run,
        vp,
        cp,
        track,
        method=method,
        model=model,
        model_friction=model_friction,
        detector=detector,
    )
    ds.attrs["wall_time_s"] = wall
    if track_file:
        from jaxdrift.storage.identity import track_digest

        ds.attrs.update(
            track_file=str(Path(track_file).resolve()), track_digest=track_digest(track)
        )
    out_dir = Path(out_dir)
    if interrupted:
        return _save_partial(ds, n_laps, out_dir, stage, in_bound=False)
    # Saved before anything that may fail after them, then saved again complete.
    stage(f"saving the laps in {out_dir / 'run.nc'} and {out_dir / 'laps.md'}")
    store.save_dataset(ds, out_dir / "run.nc")
    store.save_text(run_summary(ds) + "\n", out_dir / "laps.md")
    try:
        return _finish_run(ds, track, vp, cp, out_dir, stage, on_interrupt, n_laps)
    except Exception as err:
        err.add_note(
            f"the {int(ds['laps_done'])} completed laps are saved in "
            f"{out_dir / 'run.nc'} and {out_dir / 'laps.md'} (without what failed "
            "after them)"
        )
        raise


def check_run_caches() -> None:
    """Refuse a bound cache another user could change
    (:class:`~jaxdrift.storage.cache.CacheDirError`, a ``ValueError`` naming the folder and
    ``JAXDRIFT_BOUND_CACHE``) before a run's first step: the bound is read after every lap,
    and found unsafe there it cost them. Nothing is checked with bounds off (``--no-bound``,
    ``JAXDRIFT_BOUND=off``, no CasADi), when the cache is not used."""
    from jaxdrift.bound import cache, gap

    if gap.enabled()[0]:
        cache.checked(cache.default_cache_dir())


def _summaries(ds) -> tuple[str, str]:
    """The run's Markdown summary (``laps.md``) and the same as a plain table."""
    from jaxdrift.report.main_case import run_summary
    from jaxdrift.sim.metrics import lap_table

    table, md = run_summary(ds), lap_table(ds)
    # The summary is the Markdown lap table and its footer; the terminal gets the plain
    # table with the same footer.
    text = lap_table(ds, "plain") + table[len(md) :] if table.startswith(md) else table
    return table, text


def _result(ds, table, text, interrupted, paths=()) -> dict:
    return dict(
        dataset=ds,
        table=table,
        text=text,
        paths=list(paths),
        failed=ds.attrs["failed"],
        interrupted=interrupted,
        laps_done=int(ds["laps_done"]),
    )


def _save_partial(ds, n_laps, out_dir, stage, in_bound: bool) -> dict:
    """A run Ctrl-C stopped: its completed laps (``run.nc``, marked partial unless every lap
    was complete, and ``laps.md``), nothing at all when no lap was completed."""
    from jaxdrift.storage import store

    laps_done = int(ds["laps_done"])
    if not laps_done:
        return _result(ds, "", "", True)
    note = (
        f"\n\ninterrupted after {laps_done} of {n_laps} laps (partial run)"
        if not in_bound
        else "\n\ninterrupted during the minimum-time bound: every lap is complete, no "
        "bound is attached"
    )
    table, text = (part + note for part in _summaries(ds))
    ds.attrs["partial"] = int(not in_bound)
    stage(f"saving the completed laps ({laps_done}) in {out_dir / 'run.nc'}")
    paths = [store.save_dataset(ds, out_dir / "run.nc"),
             store.save_text(table + "\n", out_dir / "laps.md")]  # fmt: skip
    return _result(ds, table, text, True, paths)


def _finish_run(ds, track, vp, cp, out_dir, stage, on_interrupt, n_laps) -> dict:
    """After the laps: the gap to the minimum-time lap (:mod:`jaxdrift.bound.gap`, cached),
    then ``run.nc`` again and the report."""
    from jaxdrift.bound import gap
    from jaxdrift.report.main_case import write_run_report
    from jaxdrift.storage import store

    if gap.enabled()[0]:  # (--no-bound: nothing is solved, and nothing is announced)
        stage("minimum-time bound of this plant (cached after the first solve)")
    try:
        ds = gap.attach_run(ds, track, vp, cp)
    except KeyboardInterrupt:
        if on_interrupt != "stop":
            raise
        return _save_partial(ds, n_laps, out_dir, stage, in_bound=True)
    table, text = _summaries(ds)
    stage(f"saving {out_dir / 'run.nc'}")
    paths = [store.save_dataset(ds, out_dir / "run.nc")]
    stage("writing the lap table and figures")
    paths += write_run_report(ds, track, out_dir)
    return _result(ds, table, text, False, paths)


class RunInputs(NamedTuple):
    """The checked inputs of one run (``jaxdrift run``, :func:`jaxdrift.run`)."""

    vp: VehicleParams
    model: VehicleParams | None  # None: the controller's model is the plant (matched)
    cp: ControllerParams
    detector: object  # jaxdrift.sim.detector.DetectorParams
    track: Track
    track_file: str | None  # the track's file, None for a named track


def run_inputs(
    mu: float = 0.6,
    lambda_x: float = 0.5,
    track: str = "paper80",
    tire: str = "fiala",
    kinematics: str = "paper",
    mf_sliding: float = 1.0,
    model_mu: float | None = None,
    model_tire: str | None = None,
    model_kinematics: str | None = None,
    controller: dict | None = None,
    detector: dict | None = None,
) -> RunInputs:
    """Build and check what a run drives, before anything compiles: the command line and
    the Python API share this, so both refuse the same values with the same words.

    ``controller``: ``ControllerParams`` fields (``{"N": 40}``); ``detector``: the drift
    thresholds of a study's ``[detector]`` table (``beta_th_deg``, ``r_th``, ``rho_th``,
    ``t_d``). Each value is checked as a sweep axis of that name (``controller.N``, ...)
    would be, so a message names the field and its allowed range.

    Raises:
        ValueError: naming the field (``controller.N: 500; allowed: integer in [2, 200]``).
    """
    from jaxdrift.sweep.axes import DETECTOR_RANGES, check_values, detector_params
    from jaxdrift.track import NAMED_TRACKS, load_track

    checked = {}
    for ns, given in (("controller", controller or {}), ("detector", detector or {})):
        if not isinstance(given, dict):
            raise ValueError(f"{ns}: expected a dict of field -> value, got {given!r}")
        for field, value in given.items():
            if ns == "detector" and field not in DETECTOR_RANGES:
                raise ValueError(
                    f"detector.{field}: unknown; allowed: {', '.join(DETECTOR_RANGES)}"
                )
            if isinstance(value, list | tuple):
                raise ValueError(
                    f"{ns}.{field} = {value!r}: a run takes one value; a list of values is a sweep"
                )
            checked[(ns, field)] = check_values(f"{ns}.{field}", [value])[0]
    world = dict(tire=tire, kinematics=kinematics, mf_sliding=mf_sliding, lambda_x=lambda_x)
    vp = VehicleParams.of(mu=mu, **world)
    belief = {"mu": model_mu, "tire": model_tire, "kinematics": model_kinematics}
    model = None
    if any(v is not None for v in belief.values()):
        given = {k: v for k, v in belief.items() if v is not None}
        model = VehicleParams.of(**{**world, "mu": mu, **given})
    cp = ControllerParams(**{f: v for (ns, f), v in checked.items() if ns == "controller"})
    det = detector_params(None, {f: v for (ns, f), v in checked.items() if ns == "detector"})
    loaded = load_track(track)
    return RunInputs(vp, model, cp, det, loaded, None if track in NAMED_TRACKS else track)
