"""The command line's grammar and its checks, below both front doors.

The parser (every sub-command, option, default, help text and one-line refusal), the
option values' readers and the pre-flight of a study live here: :mod:`jaxdrift.cli`
attaches a handler to each sub-command and prints, and :mod:`jaxdrift.api` reads the same
defaults and runs the same checks, so neither imports the other's private names and the
two cannot disagree about an option.

Nothing here loads JAX at import (``jaxdrift --help`` must stay fast).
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

# jaxdrift.track.importer.FORMATS, spelt here so the parser loads no jax (jaxdrift.track's
# package imports its geometry); a test keeps the two equal.
TRACK_FORMATS = ("tum", "f1tenth")


class UsageError(Exception):
    """A mistake in the command line, a spec or the environment: one line, exit status 2."""

    def __init__(self, message: str, prog: str | None = None):
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    """argparse without the multi-line usage dump: an error is one line (see ``main``), and
    without prefixes of options (``--lap 3`` read as ``--laps 3`` started a 12-lap default
    run unasked; an unknown option is named with its nearest match instead)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(message, self.prog)


@contextlib.contextmanager
def checking():
    """While the command's input is checked, a ValueError (SpecError, AxisError, a
    parameter's range, a track file, ...) is the user's mistake, not a bug."""
    try:
        yield
    except ValueError as err:
        raise UsageError(str(err)) from err


def int_in(lo: int, hi: int | None = None):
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


REGISTRY = Path(__file__).parent / "qp" / "backends" / "registry.py"


def backend_names() -> list[str]:
    """The names in the QP backend registry (``BACKENDS``).

    Importing the registry loads JAX (a backend is jitted), a second and more on every
    ``--help``; until something has imported it, its names are read from the dict literal
    in its source, falling back to the import if that literal is not found.
    """
    import ast

    loaded = sys.modules.get("jaxdrift.qp.backends.registry")
    if loaded is None:
        with contextlib.suppress(OSError, SyntaxError):
            for node in ast.parse(REGISTRY.read_text()).body:
                target = (
                    node.target
                    if isinstance(node, ast.AnnAssign)
                    else (node.targets[0] if isinstance(node, ast.Assign) else None)
                )
                if (
                    isinstance(target, ast.Name)
                    and target.id == "BACKENDS"
                    and isinstance(node.value, ast.Dict)
                ):
                    keys = [k.value for k in node.value.keys if isinstance(k, ast.Constant)]
                    if keys and len(keys) == len(node.value.keys):
                        return sorted(keys)
        from jaxdrift.qp.backends import registry as loaded
    return sorted(loaded.BACKENDS)


def model_flags(p) -> None:
    """The plant's model: tyre law, speed equation, and the magic formula's fall-off."""
    p.add_argument(
        "--tire",
        default="fiala",
        choices=TIRE_NAMES,
        help="lateral tyre law (jaxdrift.vehicle.tires)",
    )
    p.add_argument(
        "--kinematics",
        default="paper",
        choices=KINEMATICS_NAMES,
        help="speed equation: paper (v_dot = a_x) or exact (SPEC sec. 8)",
    )
    p.add_argument(
        "--mf-sliding",
        type=float,
        default=1.0,
        help="magic formula: force at full sliding over the peak, in (0, 1] (1: no fall-off)",
    )


def is_int_axis(name: str) -> bool:
    from jaxdrift.sweep.axes import CONTROLLER_STATIC

    return name.startswith("controller.") and name.split(".", 1)[1] in CONTROLLER_STATIC


def is_bool_axis(name: str) -> bool:
    return name.rsplit(".", 1)[-1] == "exact_kinematics"


def parse_values(text: str, name: str) -> list:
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
                raise UsageError(
                    f"--{name} {text}: the distance from start to stop overflows "
                    "a float; allowed: a range of finite width"
                )
            if is_int_axis(name):
                bad = [v for v in vals if v != round(v)]
                if bad:
                    raise UsageError(
                        f"--set {name}={text}: {bad[0]:g} is not an integer; "
                        "give a range of integer points or a comma list"
                    )
                vals = [int(round(v)) for v in vals]
            return vals
        out = []
        for v in text.split(","):
            v = v.strip()
            if is_bool_axis(name) and v.lower() in ("true", "false"):
                out.append(v.lower() == "true")
                continue
            try:
                out.append(int(v) if is_int_axis(name) else float(v))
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
    return (
        f"no axis names a friction, so the default friction grid mu = {DEFAULT_SWEEP_MU} "
        f"({n_default} values) would be added to {', '.join(named)}: {n_named} x "
        f"{n_default} = {n_named * n_default} instances"
    )


def duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.3g} h"
    return f"{seconds / 86400:,.0f} days"


def check_settle_tol(spec, args) -> None:
    """A settling tolerance without the 'settled' rule would be ignored: refused, naming the
    flag (``sweep --settle-tol``) or the spec key. A spec's own value is told apart from the
    default it is filled with (spec.json stores that default beside any stop rule)."""
    from jaxdrift.sim.stop import DEFAULT_SETTLE_TOL

    if "settled" in spec.stop:
        return
    flag = getattr(args, "settle_tol", None)
    if flag is not None:
        raise UsageError(
            f"--settle-tol {flag:g} applies to the 'settled' stop rule only; add "
            "--stop settled (or --stop first_drift,settled), or drop it"
        )
    if spec.settle_tol != DEFAULT_SETTLE_TOL:
        raise UsageError(
            f"settle_tol = {spec.settle_tol:g} applies to the 'settled' stop rule "
            'only; add it to stop (stop = ["settled"] or ["first_drift", '
            '"settled"]), or drop settle_tol'
        )


def warn_open_key(tls) -> None:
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
        print(
            f"jaxdrift: warning: the TLS key {key} can be read by other users (mode "
            f"{mode & 0o7777:04o}); anyone who reads it can act as this client on the "
            f"cluster: chmod 600 {key}",
            file=sys.stderr,
        )


def preflight(spec, args, tls, out_option: str):
    """Check everything the study needs before its first chunk (environment, track, the
    size of the job, the output folder, the scheduler); returns its executor."""
    import math

    from jaxdrift import jobs
    from jaxdrift.params import ControllerParams
    from jaxdrift.sweep import calibration
    from jaxdrift.sweep.axes import parse_axis
    from jaxdrift.sweep.executors import make_executor
    from jaxdrift.sweep.run import default_workers, env_workers
    from jaxdrift.sweep.scheduler_checks import parse_scheduler
    from jaxdrift.sweep.study_parts import default_chunk_size
    from jaxdrift.sweep.worker import default_cache_dir
    from jaxdrift.track import load_track

    check_settle_tol(spec, args)
    with checking():
        jobs.check_report(spec)  # a grid its report cannot use: before any estimate
        env_workers()  # a bad JAXDRIFT_WORKERS is named here, not deep in an executor
        load_track(spec.track)  # a bad track is named before anything runs
        kind, value = parse_scheduler(spec.scheduler)
        if kind == "tls":
            warn_open_key(tls)
        workers = {"serial": 1, "processes": spec.workers or default_workers(), "local": value}.get(
            kind
        )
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
        # a track axis of real circuits runs 5x paper80's laps: its lengths, not the base's
        est = jobs.estimate_study(
            n,
            spec.laps,
            jobs.mean_track_length(spec),
            spec.backend,
            workers,
            n_chunks,
            stored,
            cp,
            lanes=spec.slots or size,
            calibration=calibration.load(),
            shapes=groups,
            bound_s=bound_s,
        )
    where = (
        f"on {workers} worker{'s' if workers > 1 else ''}"
        if workers
        else "of worker time (divide by the cluster's workers)"
    )
    resumed = f" ({stored} of {n_chunks} chunks stored)" if stored else ""
    steps = float(f"{est.instance_steps:.3g}")  # an estimate: three figures at most
    most = "at most " if spec.stop or spec.boundary else ""  # stop rules end runs early
    size = (
        f"{n:,} instances{resumed}, ~{steps:,.0f} instance-steps to run, "
        f"estimated {most}{duration(est.wall_s)} {where} with {spec.backend}"
    )
    # The output folder is made last, so a refused study leaves nothing behind (executors
    # start their workers only when they map).
    if workers and est.wall_s > jobs.CONFIRM_ABOVE_S and not args.yes:
        raise UsageError(
            f"{size}: above {duration(jobs.CONFIRM_ABOVE_S)}; add --yes to "
            "start it, or sweep fewer values"
        )
    with checking():
        executor = make_executor(
            spec.scheduler, spec.workers, spec.retries, default_cache_dir(), tls=tls
        )
        jobs.check_output_dir(spec.output, out_option)
    print(f"{size} ({est.parts()}; step cost {est.source}; an estimate)", file=sys.stderr)
    if bounds is not None:
        print(bounds.describe(), file=sys.stderr)
    return executor


BOUND_LIMITS = ("delta_max", "ddelta_max", "a_d_max", "a_b_max", "v_max")


class Once(argparse.Action):
    """An option that takes one value and refuses a second (argparse keeps the last one
    silently): ``bound --mu 0.6 --mu 0.8`` would solve 0.8 alone."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen, first = f"_{self.dest}_given", getattr(namespace, self.dest)
        if getattr(namespace, seen, False):
            hint = f"give one comma list: {option_string} {first},{values}"
            raise argparse.ArgumentError(self, f"given twice ({first}, then {values}); {hint}")
        setattr(namespace, seen, True)
        setattr(namespace, self.dest, values)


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
ffmpeg is installed), two runs overlaid, or a track with its widths and curvature."""


TRACK_DESCRIPTION = """\
Import a circuit from a centreline file into a track file of this project's own format
(TOML), usable wherever a track is (--track FILE, a study's track, a track axis, the
bound). The centreline is scaled, fitted with a periodic smoothing spline, resampled into
pieces of constant curvature that close the loop to round-off, and its left and right
widths become a width profile. Refused in one line: too few points, an open line, a track
that overlaps itself (a figure-of-eight), a corner whose inner border crosses itself or
that is tighter than the car can steer.

formats:
  tum      TUM racetrack-database tracks/*.csv: x_m, y_m, w_tr_right_m, w_tr_left_m
  f1tenth  F1TENTH racetracks: *_centerline.csv (the same four columns) or a raceline
           s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2 (give --half-width)"""


TRACK_EPILOG = """\
examples:
  jaxdrift track import Spielberg.csv --format tum --scale 0.1 --out spielberg.toml
  jaxdrift figure track spielberg.toml
  jaxdrift run --track spielberg.toml --laps 4 --mu 0.8"""


FIGURE_EPILOG = """\
examples:
  jaxdrift figure tire --mu 0.8
  jaxdrift figure animate results/main/run.nc --laps 7 8          laps 7 and 8 as a GIF
  jaxdrift figure animate results/main/run.nc --laps 11 --format mp4   (needs ffmpeg)
  jaxdrift figure compare results/main/run.nc results/grip/run.nc  lap times, v(s), beta(s)
  jaxdrift figure track spielberg.toml                 a track, its widths and curvature"""


FIGURES_DESCRIPTION = """\
Redraw the tables and figures of a stored result with this version's report: a study's
(from results.nc and the spec it stores) or a run's (run.nc). Nothing is simulated."""


FIGURES_EPILOG = """\
examples:
  jaxdrift figures results/sweep                 the sweep's report, again, in its folder
  jaxdrift figures results/main/run.nc --out figs   a run's laps.md and Figs. 5, 6, 3(b)"""


class Formatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples as written, and each option's default after its help.

    A default that means "not given" (None, False, "") is not shown: the help text says
    what happens then.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or default is argparse.SUPPRESS
            or default in (None, "")
            or isinstance(default, bool)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


def build_parser() -> argparse.ArgumentParser:
    from jaxdrift import __version__

    parser = Parser(
        prog="jaxdrift", description=DESCRIPTION, epilog=EPILOG, formatter_class=Formatter
    )
    parser.add_argument("--version", action="version", version=f"jaxdrift {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of any error, a mistake's included"
    )
    # Also accepted after the command; SUPPRESS keeps the sub-parser's default from
    # overwriting a --debug given before it.
    debug = Parser(add_help=False)
    debug.add_argument(
        "--debug",
        action="store_true",
        default=argparse.SUPPRESS,
        help="show the traceback of any error",
    )
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")

    def command(name, help, description, epilog, parents=(debug,)):  # noqa: A002
        return sub.add_parser(
            name,
            help=help,
            description=description,
            epilog=epilog,
            parents=list(parents),
            formatter_class=Formatter,
        )

    backends = backend_names()
    run = command(
        "run", "one BE-LMPC lap run (default: the paper's main case)", RUN_DESCRIPTION, RUN_EPILOG
    )
    run.add_argument("--mu", type=float, default=0.6, help="tyre-road friction coefficient")
    run.add_argument(
        "--method",
        default="be_lmpc",
        choices=METHOD_NAMES,
        help="envelope rule: be_lmpc (paper), grip (sideslip bound held), fixed (envelope held)",
    )
    run.add_argument(
        "--laps",
        type=int_in(3, 100),
        default=12,
        help="total laps incl. the 2 path-following laps (3-100)",
    )
    run.add_argument(
        "--track", default="paper80", help="a named track (paper80, stadium) or a track .toml file"
    )
    run.add_argument(
        "--lambda-x", type=float, default=0.5, help="front share of the longitudinal force (0-1)"
    )
    run.add_argument(
        "--backend",
        default="clarabel",
        choices=backends,
        help="QP solver: clarabel is the reference, daqp fast, structured_jit fastest per "
        "step (the whole step in one jitted loop; its first run compiles it for 15-20 s, "
        "later runs load it from the compilation cache: it pays off only for long runs or "
        "once cached)",
    )
    run.add_argument(
        "--model-mu",
        type=float,
        default=None,
        help="friction the controller's model believes (default: the road's --mu)",
    )
    model_flags(run)
    run.add_argument(
        "--model-tire",
        default=None,
        choices=TIRE_NAMES,
        help="tyre law of the controller's model (default: --tire)",
    )
    run.add_argument(
        "--model-kinematics",
        default=None,
        choices=KINEMATICS_NAMES,
        help="speed equation of the controller's model (default: --kinematics)",
    )
    run.add_argument(
        "--model-friction",
        default="scalar",
        choices=["scalar", "map"],
        help="with a track friction map: the model believes one value "
        "(scalar) or knows the map (map)",
    )
    run.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="a controller or detector setting, e.g. --set controller.N=40 or "
        "--set detector.beta_th_deg=10 (repeatable; one value each)",
    )
    run.add_argument("--out", default="results/main", help="output folder")
    run.add_argument(
        "--no-bound",
        action="store_true",
        help="skip the minimum-time bound (the 'time / bound' column)",
    )
    run.add_argument(
        "--record-plans",
        action="store_true",
        help="keep in run.nc the plan the controller made at every step (N+1 "
        "states a sample) and where its safe set was read: the film "
        "(jaxdrift figure animate) then draws the plan and the local safe "
        "set",
    )
    sw = command(
        "sweep",
        "batched sweep over any parameters (a study of kind sweep)",
        SWEEP_DESCRIPTION,
        SWEEP_EPILOG,
    )
    sw.add_argument(
        "--mu",
        default=None,
        metavar="VALUES",
        help="friction of plant and model together; '' for none (default "
        f"{DEFAULT_SWEEP_MU} unless a --set axis names a friction)",
    )
    sw.add_argument(
        "--lambda-x",
        default="",
        metavar="VALUES",
        help="optional second axis: front share of the longitudinal force",
    )
    sw.add_argument(
        "--set",
        action="append",
        metavar="AXIS=VALUES",
        help="any axis: plant.<field>, model.<field>, controller.<field>, "
        "detector.<field> or a vehicle field, e.g. --set model.mu=0.4:1.2:5 "
        "(repeatable)",
    )
    sw.add_argument(
        "--method",
        default=None,
        help=f"one method or a comma list of {', '.join(METHOD_NAMES)} (default be_lmpc)",
    )
    sw.add_argument(
        "--laps",
        type=int_in(3, 100),
        default=12,
        help="total laps incl. the 2 path-following laps (3-100)",
    )
    sw.add_argument("--track", default="paper80", help="as for 'run'")
    sw.add_argument(
        "--backend",
        default="daqp",
        choices=backends,
        help="QP solver: daqp, structured_jit (faster per step: the whole step "
        "in one jitted loop, compiled for 15-20 s on its first run and loaded from "
        "the compilation cache later, so it pays off only for long or large "
        "sweeps or once cached), clarabel (the reference)",
    )
    sw.add_argument(
        "--workers",
        type=int_in(1),
        default=None,
        help="worker processes (default: one per core, or env JAXDRIFT_WORKERS)",
    )
    sw.add_argument(
        "--stop",
        default="",
        metavar="RULES",
        help="when an instance is done before its laps: budget (default), "
        "first_drift, settled, or a comma list (first_drift,settled)",
    )
    sw.add_argument(
        "--settle-tol",
        type=float,
        default=None,
        metavar="TOL",
        help="'settled': lap time changed by less than TOL (relative) over 3 "
        "consecutive laps (default 0.001)",
    )
    sw.add_argument(
        "--slots",
        type=int_in(1),
        default=None,
        metavar="N",
        help="lanes per batch: a finished instance's lane is taken by the next "
        "one of its chunk (default: one lane per instance)",
    )
    sw.add_argument(
        "--replicates",
        type=int_in(1, 1000),
        default=1,
        metavar="K",
        help="K runs of each cell, replicate k > 0 with the path follower's "
        "speed (the initial speed) x (1 + 1e-5 z_k), the same z_k at every cell: "
        "drift probability per cell, 95%% Wilson interval",
    )
    sw.add_argument(
        "--yes",
        action="store_true",
        help="start even if the estimated wall time is above an hour, or if the "
        "default friction grid (no --mu) multiplies the axes given",
    )
    sw.add_argument(
        "--recompute",
        action="store_true",
        help="when --out holds chunks of other inputs, compute them again",
    )
    sw.add_argument("--scheduler", default="", help="as for 'study' (default: processes)")
    sw.add_argument("--tls-ca-file", default="", help="tls:// scheduler: the cluster's CA (PEM)")
    sw.add_argument("--tls-cert", default="", help="tls:// scheduler: this client's certificate")
    sw.add_argument("--tls-key", default="", help="tls:// scheduler: its key (if not in the cert)")
    sw.add_argument("--out", default="results/sweep", help="output folder")
    sw.add_argument(
        "--no-bound",
        action="store_true",
        help="skip the minimum-time bounds (lap_time_bound, the gap columns)",
    )
    st = command(
        "study", "run a study spec (TOML) with resumable storage", STUDY_DESCRIPTION, STUDY_EPILOG
    )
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
        type=int_in(1),
        default=None,
        help="local worker processes (default: the spec's, else one per core)",
    )
    st.add_argument(
        "--yes", action="store_true", help="start even if the estimated wall time is above an hour"
    )
    st.add_argument(
        "--recompute",
        action="store_true",
        help="when the inputs changed since the chunks were stored (track file, "
        "overrides, versions), compute them again instead of refusing",
    )
    st.add_argument("--tls-ca-file", default="", help="tls:// scheduler: the cluster's CA (PEM)")
    st.add_argument("--tls-cert", default="", help="tls:// scheduler: this client's certificate")
    st.add_argument("--tls-key", default="", help="tls:// scheduler: its key (if not in the cert)")
    fig = command("figure", "write a stand-alone figure", FIGURE_DESCRIPTION, FIGURE_EPILOG)
    fig.add_argument(
        "name",
        choices=["tire", "animate", "compare", "track"],
        help="tire: paper Fig. 3(a), tyre curves; animate: the car driving laps "
        "of RUN.nc; compare: two runs or more overlaid; track: a track file or "
        "name with its widths and curvature",
    )
    fig.add_argument(
        "files",
        nargs="*",
        metavar="RUN.nc",
        help="animate: one run file (or a study's results.nc with --select); "
        "compare: two or more; track: one track file or name",
    )
    fig.add_argument(
        "--select",
        action="append",
        metavar="AXIS=VALUE,...",
        help="animate, compare: the instance of a study file (results.nc) to "
        "draw, e.g. mu=0.4,plant.tire=fiala; one for every file, one per file, "
        "or (compare) one per instance with one file",
    )
    fig.add_argument("--mu", type=float, default=0.6, help="tire: tyre-road friction coefficient")
    fig.add_argument(
        "--laps",
        type=int_in(1),
        nargs="+",
        default=None,
        metavar="LAP",
        help="animate: the laps to drive, e.g. 7 8 (default: the last); "
        "compare: the lap of every run, or one of each",
    )
    fig.add_argument(
        "--format",
        choices=["gif", "mp4"],
        default="gif",
        help="animate: gif (nothing to install) or mp4 (needs ffmpeg)",
    )
    fig.add_argument("--fps", type=int_in(1, 60), default=20, help="animate: frames per second")
    fig.add_argument(
        "--frames",
        type=int_in(2),
        default=300,
        help="animate: at most this many frames (every k-th sample past)",
    )
    fig.add_argument("--out", default="results", help="output folder")
    figs = command(
        "figures",
        "redraw a result's tables and figures (nothing is simulated)",
        FIGURES_DESCRIPTION,
        FIGURES_EPILOG,
    )
    figs.add_argument(
        "result", metavar="RESULT", help="a result folder (with results.nc or run.nc), or the file"
    )
    figs.add_argument("--out", default="", help="write them here (default: beside the result)")
    tk = command(
        "track",
        "import a circuit from a centreline file (TUM, F1TENTH)",
        TRACK_DESCRIPTION,
        TRACK_EPILOG,
    )
    tk.add_argument("action", choices=["import"], help="import: write a track file")
    tk.add_argument("file", metavar="FILE", help="the centreline file (CSV)")
    tk.add_argument(
        "--format", choices=list(TRACK_FORMATS), required=True, help="the file's format (see above)"
    )
    tk.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="factor on coordinates and widths (0.1: a full-scale circuit for the 1/10-scale car)",
    )
    tk.add_argument(
        "--ds",
        type=float,
        default=0.5,
        help="length of the constant-curvature pieces, m after scaling",
    )
    tk.add_argument(
        "--smooth",
        type=float,
        default=0.0,
        help="RMS distance the spline may keep from the points, m after scaling "
        "(0: through every point)",
    )
    tk.add_argument(
        "--half-width",
        type=float,
        default=None,
        help="one half-width on both sides, m of the file (replaces its widths; "
        "needed for an F1TENTH raceline)",
    )
    tk.add_argument("--name", default=None, help="the track's name (default: the file's stem)")
    tk.add_argument(
        "--out", required=True, metavar="TRACK_FILE", help="the track file to write (.toml)"
    )
    bd = command(
        "bound",
        "minimum-time lap of the plant model (needs the bound extra)",
        BOUND_DESCRIPTION,
        BOUND_EPILOG,
    )
    bd.add_argument("--mu", default="0.6", action=Once, help="friction, one value or a comma list")
    bd.add_argument("--track", default="paper80", help="'paper80', 'stadium' or a .toml")
    bd.add_argument("--mesh", type=int, default=400, help="mesh intervals over the lap")
    model_flags(bd)
    bd.add_argument("--exact-speed", action="store_true", help="the same as --kinematics exact")
    bd.add_argument(
        "--starts",
        default="centreline",
        help="IPOPT starts, best kept: 'all' or a comma list of centreline, "
        "kinematics, neighbour, sliding (jaxdrift.bound.multistart)",
    )
    bd.add_argument(
        "--limit",
        action="append",
        metavar="NAME=VALUE",
        help="a controller limit the bound obeys, e.g. ddelta_max=3.0 (rad/s); "
        f"NAME: {', '.join(BOUND_LIMITS)}; repeatable",
    )
    bd.add_argument("--no-cache", action="store_true", help="solve again, ignore the cache")
    bd.add_argument(
        "--retry-failed",
        action="store_true",
        help="solve again the cases whose failure is cached (a failed solve is "
        "kept with its reason, so it is not repeated on every run)",
    )
    bd.add_argument("--out", default="results/bound", help="output folder")
    return parser


# The option values' readers: what a flag's text means, shared by the command line and
# checked by the tests directly; each raises UsageError (or ValueError, for the bound's
# flags, named by the handler) and loads no JAX.


def parse_select(text: str) -> dict:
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


def select_text(where: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in where.items())


def value_text(v) -> str:
    import numpy as np

    return f"{float(v):g}" if isinstance(v, float | np.floating) else str(v)


def compare_labels(files, wheres) -> list[str]:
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


def file_part(text: str) -> str:
    """A label as part of a file name, without dots (a figure's stem loses what follows its
    last dot to the suffix): ``mu = 0.4, plant.tire = fiala`` -> ``mu0p4_plant_tire-fiala``."""
    text = re.sub(r"\s*=\s*", "=", text.replace(", ", "_"))
    text = re.sub(r"(\d)\.(\d)", r"\1p\2", text).replace(".", "_")
    text = re.sub(r"=(?=\d)", "", text).replace("=", "-")
    return re.sub(r"[^\w+-]+", "-", text).strip("-")


def run_overrides(items, mu: float = 0.6) -> tuple[dict, dict]:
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


def adds_default_mu(args) -> bool:
    """Whether ``jaxdrift sweep``'s flags leave the friction to the default grid."""
    sets = [item.partition("=")[0].strip() for item in args.set or []]
    return args.mu is None and not any(a in FRICTION_AXES for a in sets)


def named_axes(args) -> list[str]:
    """The axes the flags name (one value included: ``--set controller.N=40`` asks for one
    run, not 64)."""
    named = [item.partition("=")[0].strip() for item in args.set or []]
    return (["lambda_x"] if args.lambda_x else []) + (["method"] if args.method else []) + named


def sweep_grid(args) -> dict:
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


# Mesh intervals of `jaxdrift bound`: 8 resolve no corner; past 5000 (12x the default) the
# NLP's memory and time grow past a laptop's, and no lap here needs that resolution.
MESH_RANGE = (8, 5000)


# The steering limit stays below 90 deg: the kinematic blend of the plant takes tan(delta),
# which has its pole there, and no front axle steers that far.
DELTA_MAX_BELOW = math.pi / 2


def bound_limits(items) -> dict:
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


def bound_frictions(text: str) -> list[float]:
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


def instances_run(spec, ds) -> int:
    """The instances the study's results hold: a boundary study's evaluated points (its
    ``n_instances`` is the budget it may spend), times the replicates where it has them."""
    if spec.kind == "boundary" and "point" in ds.dims:
        return int(ds.sizes["point"]) * int(ds.sizes.get("replicate", 1))
    return spec.n_instances


def stored_work(out: Path) -> str:
    """What an interrupted study keeps: whole chunks and, of the chunks that were running
    with ``slots``, the instances they had stored (chunks/chunk_NNNNN.parts/)."""
    chunks = len(list((out / "chunks").glob("chunk_*.nc")))
    parts = len(list((out / "chunks").glob("chunk_*.parts/instance_*.nc")))
    text = f"{chunks} chunk{'' if chunks == 1 else 's'} stored"
    if parts:
        text += f" and {parts} instance{'' if parts == 1 else 's'} of unfinished chunks"
    return text
