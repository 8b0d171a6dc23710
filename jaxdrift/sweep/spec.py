"""Study specifications: TOML files validated before any work is done.

(Just over 300 lines: every key's validation in one place, so that a message names the
key wherever it came from.)

A study names its track, swept values, fixed overrides, detector thresholds (nominal and a
relabelling grid), laps, backend and output folder::

    name = "friction_sweep"
    kind = "friction_sweep"          # which tables/figures the report writes
    track = "paper80"
    laps = 12
    output = "../results/friction_sweep"   # relative to this file's folder, as track is
    [sweep]                          # outer product, in this order
    mu = [0.6, 0.8, 1.0, 1.2]        # a list, or {linspace = [a, b, n]}, {logspace = [a, b, n]}
    method = ["be_lmpc"]
    "model.mu" = [0.6, 0.8]          # any axis of jaxdrift.sweep.axes (plant./model./...)
    [vehicle]                        # fixed VehicleParams overrides (plant and model)
    [model]                          # fixed overrides of the controller's model only
    [controller]                     # fixed ControllerParams overrides (N, n_ss too)
    [detector]                       # nominal thresholds
    [thresholds]                     # relabelling grid (lists or ranges)
    bound = "auto"                   # minimum-time lap per instance: true, false, "auto",
                                     # "multistart" (the best of several IPOPT starts)

Execution keys (``scheduler``, ``workers``, ``retries``, and ``tls_ca_file``, ``tls_cert``,
``tls_key`` for a ``tls://`` scheduler) say where and how a study runs and are not part of
its identity: a study started serial may be resumed on a Dask cluster. Report keys
(``name``, ``kind``, ``[thresholds]``, ``[reachability]``, ``bound``; :data:`REPORT_KEYS`)
are not part of what is computed either: changing them reuses the stored chunks and
rewrites the report.

Unknown keys, wrong types and out-of-range values raise :class:`SpecError` naming the key.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.sweep.axes import (
    CONTROLLER_STATIC,
    VEHICLE_STATIC,
    AxisError,
    check_clashes,
    check_model_value,
    check_values,
    parse_axis,
)
from jaxdrift.sweep.scheduler_checks import SchedulerError, parse_scheduler
from jaxdrift.track import NAMED_TRACKS
from jaxdrift.vehicle.model import model_class_of, model_entry

KINDS = ("friction_sweep", "method_ablation", "detector_sensitivity", "mu_grid", "reachability",
         "sweep", "mismatch", "friction_patch", "envelope_grid", "drivetrain",
         "speed_equation", "long_run", "learning_rate", "boundary", "tyre_model",
         "exact_physics", "learner_gates", "sensitivity")  # fmt: skip
_TOP = {"name", "kind", "track", "laps", "backend", "output", "workers", "chunk_size",
        "scheduler", "retries", "tls_ca_file", "tls_cert", "tls_key",
        "sweep", "vehicle", "controller", "detector", "thresholds", "reachability", "model",
        "model_friction", "bound", "stop", "settle_tol", "slots", "boundary", "replicates",
        "perturbation", "sensitivity"}  # fmt: skip
_VEHICLE = tuple(f.name for f in fields(VehicleParams) if f.name != "model")
_CONTROLLER = tuple(f.name for f in fields(ControllerParams))  # the static integers too
_DETECTOR = ("beta_th_deg", "r_th", "rho_th", "t_d")
# [reachability] (read by jaxdrift.report.reachability): key -> (one value or an axis, unit)
_REACH = {"v_att": ("one", "m/s"), "kappa_max": ("one", "1/m"), "mu": ("axis", ""),
          "kappa": ("axis", "1/m"), "v_range": ("axis", "m/s")}  # fmt: skip
# Keys that only shape the report: changing them reuses every computed chunk.
REPORT_KEYS = ("name", "kind", "thresholds", "reachability", "bound")


class SpecError(ValueError):
    """A study file that cannot be run; the message names the offending key."""


@dataclass
class StudySpec:
    """A validated study (all ranges expanded to lists)."""

    name: str
    kind: str
    track: str
    laps: int
    backend: str
    output: Path
    sweep: dict  # name -> list of values (outer product in this order)
    vehicle: dict = field(default_factory=dict)
    controller: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)  # the controller's model, where it differs
    model_friction: str = "scalar"  # "map": the model knows the track's friction map
    detector: dict = field(default_factory=dict)
    thresholds: dict = field(default_factory=dict)
    reachability: dict = field(default_factory=dict)
    # lap_time_bound and bound_ratio in results.nc: True, False or "auto" (jaxdrift.bound.gap)
    bound: bool | str = "auto"
    chunk_size: int | None = None  # None: two chunks or more, <= 16 instances each
    # Where it runs (not part of what is computed, so not compared on resume):
    scheduler: str | None = None  # see jaxdrift.sweep.scheduler_checks.parse_scheduler
    workers: int | None = None  # local processes (default: one per core)
    retries: int = 2  # further tries of a chunk whose worker died or that raised
    tls_ca_file: str | None = None  # a tls:// scheduler's CA, this client's cert and key
    tls_cert: str | None = None
    tls_key: str | None = None
    # Stop rules (jaxdrift.sim.stop): () is the lap budget alone; lanes per batch (None:
    # a chunk is one batch; n: its instances run n at a time, a finished one's lane refilled)
    stop: tuple = ()
    settle_tol: float = 1e-3
    slots: int | None = None
    # kind = "boundary": continuous axes, target, budget, ... (jaxdrift.sweep.boundary_spec)
    boundary: dict = field(default_factory=dict)
    # K copies of each cell, replicate k > 0 perturbed (jaxdrift.sweep.run.Perturbation:
    # field, size, seed); 1 is one run per cell and no replicate dim
    replicates: int = 1
    perturbation: dict = field(default_factory=dict)
    # kind = "sensitivity": factors, design and outputs (jaxdrift.sweep.sensitivity_spec)
    sensitivity: dict = field(default_factory=dict)
    source: str = ""

    @property
    def n_instances(self) -> int:
        """Instances of the grid; for a boundary study, the most it may run."""
        grid = math.prod(len(v) for v in self.sweep.values())
        if self.sensitivity:
            from jaxdrift.sweep.sensitivity_spec import n_runs

            return grid * n_runs(self.sensitivity)
        return grid * self.boundary["budget"] if self.boundary else grid * self.replicates

    def to_dict(self) -> dict:
        """What the study computes (the chunk layout included), not where it runs."""
        d = {
            k: getattr(self, k)
            for k in (
                "name",
                "kind",
                "track",
                "laps",
                "backend",
                "sweep",
                "vehicle",
                "controller",
                "detector",
                "thresholds",
                "reachability",
                "chunk_size",
                "model",
                "bound",
                "model_friction",
            )
        }
        # Keys added later join only where set, so earlier studies keep their identity.
        if self.stop:
            d.update(stop=list(self.stop), settle_tol=self.settle_tol)
        if self.slots is not None:
            d["slots"] = self.slots
        if self.boundary:
            d["boundary"] = self.boundary
        if self.sensitivity:
            d["sensitivity"] = self.sensitivity
        if self.replicates > 1:
            d.update(replicates=self.replicates, perturbation=dict(self.perturbation))
        d["output"] = str(self.output)
        return d

    def report_dict(self) -> dict:
        """The keys that change only the report (never a computed chunk)."""
        return {k: getattr(self, k) for k in REPORT_KEYS}

    def simulation_dict(self) -> dict:
        """The keys that change the computed chunks: every key of :meth:`to_dict` but the
        report's and the output folder (a key added to ``to_dict`` lands here, the safe
        side). The track is named, not described: see :mod:`jaxdrift.storage.identity`.
        A boundary study's ``budget`` is left out: it says only when to stop asking, the
        rounds asked before it are the same under a larger one, so a raised budget resumes
        on the stored rounds (a round the smaller budget cut short asks other points, which
        the chunk check computes)."""
        sim = {k: v for k, v in self.to_dict().items() if k not in REPORT_KEYS and k != "output"}
        if "boundary" in sim:
            sim["boundary"] = {k: v for k, v in sim["boundary"].items() if k != "budget"}
        if "sensitivity" in sim:  # outputs and intervals are read from the runs, not run
            from jaxdrift.sweep.sensitivity_spec import DESIGN_KEYS

            sim["sensitivity"] = {k: v for k, v in sim["sensitivity"].items() if k in DESIGN_KEYS}
        return sim


def axis_values(key: str, raw) -> list:
    """A list, or a ``{linspace|logspace = [a, b, n]}`` table, as a list of values."""
    if isinstance(raw, dict):
        if len(raw) != 1 or next(iter(raw)) not in ("linspace", "logspace"):
            raise SpecError(
                f"{key}: a range is {{linspace = [a, b, n]}} or {{logspace = [a, b, n]}}"
            )
        kind, args = next(iter(raw.items()))
        ok = isinstance(args, list) and len(args) == 3 and isinstance(args[2], int)
        if not (ok and all(isinstance(a, int | float) for a in args[:2]) and args[2] >= 1):
            raise SpecError(f"{key}.{kind}: expected [start, stop, count>=1]")
        fn = np.linspace if kind == "linspace" else np.logspace
        return [float(v) for v in fn(float(args[0]), float(args[1]), args[2])]
    if isinstance(raw, int | float | str) and not isinstance(raw, bool):
        return [raw]
    if not isinstance(raw, list) or not raw:
        raise SpecError(f"{key}: expected a non-empty list or a range table")
    return list(raw)


def axis_numbers(key: str, vals: list) -> list[float]:
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise SpecError(f"{key}: {v!r} is not a finite number")
        out.append(float(v))
    return out


def _check_params(section: str, cls, values: dict, allowed) -> None:
    for k in values:
        if k not in allowed:
            raise SpecError(f"[{section}] unknown key {k!r}; allowed: {', '.join(allowed)}")
    try:
        for k, v in values.items():
            cls(**{k: np.asarray(axis_numbers(f"{section}.{k}", axis_values(f"{section}.{k}", v)))})
    except ValueError as err:
        if isinstance(err, SpecError):
            raise
        raise SpecError(f"[{section}] {err}") from err


def _reachability(raw) -> dict:
    """``[reachability]``: positive numbers, one per scalar key, two or more per axis."""
    if not isinstance(raw, dict):
        raise SpecError("[reachability] must be a table")
    out = {}
    for k, v in raw.items():
        if k not in _REACH:
            raise SpecError(f"[reachability] unknown key {k!r}; allowed: {', '.join(_REACH)}")
        what, unit = _REACH[k]
        vals = axis_numbers(f"reachability.{k}", axis_values(f"reachability.{k}", v))
        if any(x <= 0 for x in vals):
            raise SpecError(f"reachability.{k}: values must be positive ({unit or 'friction'})")
        if what == "one" and len(vals) != 1:
            raise SpecError(f"reachability.{k}: expected one number")
        if what == "axis" and len(vals) < 2:
            raise SpecError(f"reachability.{k}: an axis needs two values or more")
        out[k] = vals[0] if what == "one" else vals
    return out


MAX_REPLICATES = 1000
MAX_PERTURBATION = 1e-2  # relative; larger is another cell, not the same cell perturbed
_PERTURBATION = ("field", "size", "seed")


def _replicates(data: dict, sweep: dict, sections: dict, ranges=None) -> tuple[int, dict]:
    """``replicates`` and ``[perturbation]`` (resolved, defaults filled) of a spec mapping.

    The field is a float parameter named as an axis; it may be swept (each cell's value is
    perturbed) but not set by another axis as well, and its value must be nonzero wherever
    it is perturbed (the size is relative)."""
    from jaxdrift.sweep.run import Perturbation, base_value, expand_grid

    k = data.get("replicates", 1)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_REPLICATES:
        raise SpecError(f"replicates = {k!r}; allowed: integer in [1, {MAX_REPLICATES}]")
    raw = data.get("perturbation")
    if raw is None:
        raw = {}
    elif not isinstance(raw, dict):
        raise SpecError("[perturbation] must be a table (field, size, seed)")
    for key in raw:
        if key not in _PERTURBATION:
            raise SpecError(
                f"[perturbation] unknown key {key!r}; allowed: {', '.join(_PERTURBATION)}"
            )
    if raw and k == 1:
        raise SpecError(
            "[perturbation] perturbs replicates 1..K-1: set replicates = K "
            f"(an integer in [2, {MAX_REPLICATES}]) or drop the table"
        )
    if k == 1:
        return 1, {}
    default = Perturbation()
    fld = raw.get("field", default.field)
    floats = "mu, lambda_x, ... (plant and model), plant.<field>, model.<field>, controller.<float>"
    try:
        ax = parse_axis(fld) if isinstance(fld, str) else None
    except AxisError:
        ax = None
    if ax is None or ax.static or ax.target not in ("vehicle", "plant", "model", "controller"):
        raise SpecError(f"perturbation.field = {fld!r}; allowed: a float parameter axis ({floats})")
    size = raw.get("size", default.size)
    if (
        isinstance(size, bool)
        or not isinstance(size, int | float)
        or not (0 < size <= MAX_PERTURBATION)
    ):
        raise SpecError(
            f"perturbation.size = {size!r}; allowed: a number in (0, "
            f"{MAX_PERTURBATION:g}] (relative)"
        )
    seed = raw.get("seed", default.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError(f"perturbation.seed = {seed!r}; allowed: integer >= 0")
    vehicle, model, controller = sections["vehicle"], sections["model"], sections["controller"]
    ranges = ranges or {}  # a boundary study's continuous axes: swept too
    if fld not in sweep and fld not in ranges:
        # Another axis setting the same side's field would label cells with a value that did
        # not run; the field's own fixed override is its base value, not a clash.
        try:
            check_clashes(list(sweep) + list(ranges) + [fld], {}, {}, {})
        except AxisError as err:
            raise SpecError(f"perturbation.field = {fld!r}: {err}") from None
        if ax.target == "vehicle" and ax.field in model:
            raise SpecError(
                f"perturbation.field = {fld!r} sets plant and model, but [model] "
                f"{ax.field} sets the model's apart; perturb plant.{ax.field} "
                f"or model.{ax.field}"
            )
    pert = Perturbation(fld, float(size), seed)
    names, cells = expand_grid({fld: sweep[fld]}) if fld in sweep else ([], [()])
    bases = sorted({base_value(fld, names, c, vehicle, model, controller) for c in cells})
    if fld in ranges:  # a range holding 0 has a point where the perturbation does nothing
        lo, hi = ranges[fld]
        bases = [lo, hi] if lo * hi > 0 else [0.0]
    if 0.0 in bases:
        raise SpecError(
            f"perturbation.field = {fld!r} is 0 in some cells: a relative "
            "perturbation of 0 changes nothing; perturb another field"
        )
    factors = pert.factors(k)
    cls = ControllerParams if ax.target == "controller" else VehicleParams
    try:  # every perturbed value within the field's range (a bound it sits on, say)
        cls(**{ax.field: np.asarray([b * f for b in bases for f in factors])})
    except ValueError as err:
        raise SpecError(
            f"perturbation: {err} (size {size:g} moves {fld} out of its range)"
        ) from None
    return k, pert.as_dict()


# What [vehicle] model takes: the refusal and the spec-keys reference both say it.
MODEL_KEY = (
    '"FILE.py:CLASS", a Python file (relative to the spec\'s folder) and the VehicleModel '
    "subclass it defines; the plant's and the controller's model alike"
)


def _model_file(value, base_dir: Path | None) -> dict:
    """``[vehicle] model = "FILE.py:CLASS"``: the file (relative to the spec's folder, as a
    track file is) read now and kept as text with its digest, and the class checked."""
    if not isinstance(value, str) or not re.fullmatch(r"[^:]+\.py:[A-Za-z_][A-Za-z0-9_]*", value):
        raise SpecError(f"vehicle.model = {value!r}; allowed: {MODEL_KEY}")
    file, _, class_name = value.rpartition(":")
    path = Path(file)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    try:
        source = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise SpecError(f"vehicle.model: cannot read {str(path)!r} ({err})") from None
    entry = model_entry(file, class_name, source)
    try:
        model_class_of(entry)
    except ValueError as err:
        raise SpecError(str(err)) from None
    return entry


def parse_spec(data: dict, base_dir: Path | None = None) -> StudySpec:
    """Validate a study mapping (as read from TOML) and expand its ranges."""
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise SpecError(f"unknown key {unknown[0]!r}; allowed: {', '.join(sorted(_TOP))}")
    for key in ("name", "kind", "sweep"):
        if key not in data:
            raise SpecError(f"missing required key {key!r}")
    name, kind = data["name"], data["kind"]
    if not isinstance(name, str) or not name:
        raise SpecError("name: expected a non-empty string")
    if kind not in KINDS:
        raise SpecError(f"kind = {kind!r}; allowed: {', '.join(KINDS)}")
    laps = data.get("laps", 12)
    if isinstance(laps, bool) or not isinstance(laps, int) or not 3 <= laps <= 100:
        raise SpecError(f"laps = {laps!r}; allowed: integer in [3, 100]")
    backend = data.get("backend", "daqp")
    from jaxdrift.qp.backends.registry import BACKENDS  # the registry, not a copy of it

    if backend not in BACKENDS:
        raise SpecError(f"backend = {backend!r}; allowed: {', '.join(sorted(BACKENDS))}")
    track = data.get("track", "paper80")
    if not isinstance(track, str):
        raise SpecError(f"track: expected one of {', '.join(NAMED_TRACKS)} or a track .toml path")
    if track not in NAMED_TRACKS and base_dir is not None and not Path(track).is_absolute():
        track = str((base_dir / track).resolve())
    workers = data.get("workers")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise SpecError(f"workers = {workers!r}; allowed: integer >= 1")
    retries = data.get("retries", 2)
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 10:
        raise SpecError(f"retries = {retries!r}; allowed: integer in [0, 10]")
    scheduler = data.get("scheduler")
    if scheduler is not None:
        if not isinstance(scheduler, str):
            raise SpecError(f"scheduler = {scheduler!r}; expected a string")
        try:
            parse_scheduler(scheduler)
        except SchedulerError as err:
            raise SpecError(str(err)) from None
    tls = {}
    for key in ("tls_ca_file", "tls_cert", "tls_key"):
        path = data.get(key)
        if path is not None and (not isinstance(path, str) or not path):
            raise SpecError(f"{key} = {path!r}; expected a file path (relative to the spec)")
        if path and base_dir is not None and not Path(path).is_absolute():
            path = str((base_dir / path).resolve())
        tls[key] = path
    chunk = data.get("chunk_size")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise SpecError(f"chunk_size = {chunk!r}; allowed: integer >= 1")

    sweep_raw = data["sweep"]
    if not isinstance(sweep_raw, dict) or not sweep_raw:
        raise SpecError("[sweep] must name at least one swept value")
    from jaxdrift.sweep.boundary_spec import parse_boundary, stop_keys

    stop, settle_tol, slots = stop_keys(data, SpecError)
    boundary = {}
    if kind == "boundary" or "boundary" in data:
        sweep_raw, boundary = parse_boundary(data, sweep_raw, laps, SpecError)
    sensitivity = {}
    if kind == "sensitivity" or "sensitivity" in data:
        from jaxdrift.sweep.sensitivity_spec import parse_sensitivity

        sweep_raw, sensitivity = parse_sensitivity(data, sweep_raw, laps, SpecError)
    sweep = {}
    for k, raw in sweep_raw.items():
        try:
            parse_axis(k)
        except AxisError as err:
            raise SpecError(f"[sweep] unknown key {k!r} ({err})") from None
        raw_vals = axis_values(f"sweep.{k}", raw)
        if k == "track" and base_dir is not None:  # files relative to the spec, like `track`
            raw_vals = [
                v
                if not isinstance(v, str) or v in NAMED_TRACKS or Path(v).is_absolute()
                else str((base_dir / v).resolve())
                for v in raw_vals
            ]
        try:
            sweep[k] = check_values(k, raw_vals)
        except AxisError as err:
            raise SpecError(f"sweep.{err}") from None
    sections = {}
    for section, cls, allowed in (
        ("vehicle", VehicleParams, _VEHICLE),
        ("model", VehicleParams, _VEHICLE),
        ("controller", ControllerParams, _CONTROLLER),
    ):
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise SpecError(f"[{section}] must be a table")
        model_file = None
        if section in ("vehicle", "model") and "model" in values:
            if section == "model":
                raise SpecError(
                    "model.model: the controller predicts the plant's states, so plant and "
                    'model share one model class; give it as [vehicle] model = "FILE.py:CLASS"'
                )
            values = dict(values)
            model_file = _model_file(values.pop("model"), base_dir)
        names = CONTROLLER_STATIC if section == "controller" else VEHICLE_STATIC
        static = {k: v for k, v in values.items() if k in names}
        for k, v in static.items():
            try:
                if section == "controller":  # the shape-fixing integers (N, n_ss, ...)
                    static[k] = check_values(f"controller.{k}", [v])[0]
                else:
                    check_model_value(f"{section}.{k}", k, v)
            except AxisError as err:
                raise SpecError(str(err)) from None
        values = {k: v for k, v in values.items() if k not in static}
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                axis = k if section == "vehicle" else f"{section}.{k}"
                raise SpecError(
                    f"{section}.{k} = {v!r}; expected one number (to sweep it, "
                    f'list it in [sweep] as "{axis}")'
                )
        _check_params(section, cls, values, allowed)
        sections[section] = {**{k: float(v) for k, v in values.items()}, **static}
        if model_file is not None:
            sections[section]["model"] = model_file
    try:  # a boundary study's range axes set their fields as a grid axis does
        check_clashes(
            list(sweep) + list(boundary.get("ranges", {})) + list(sensitivity.get("ranges", {})),
            sections["vehicle"],
            sections["model"],
            sections["controller"],
        )
    except AxisError as err:
        raise SpecError(str(err)) from None
    model_friction = data.get("model_friction", "scalar")
    if model_friction not in ("scalar", "map"):
        raise SpecError(f"model_friction = {model_friction!r}; allowed: scalar, map")
    detector, thresholds = data.get("detector", {}), data.get("thresholds", {})
    for section, values in (("detector", detector), ("thresholds", thresholds)):
        if not isinstance(values, dict):
            raise SpecError(f"[{section}] must be a table")
        for k, v in values.items():
            if k not in _DETECTOR:
                raise SpecError(f"[{section}] unknown key {k!r}; allowed: {', '.join(_DETECTOR)}")
            vals = axis_numbers(f"{section}.{k}", axis_values(f"{section}.{k}", v))
            if section == "detector" and len(vals) != 1:
                raise SpecError(f"detector.{k}: expected one number")
            lo, hi = {"beta_th_deg": (0, 90), "r_th": (0, 50), "rho_th": (0, 2), "t_d": (0, 10)}[k]
            if any(not lo <= x <= hi for x in vals):
                raise SpecError(f"{section}.{k}: values must lie in [{lo}, {hi}]")
    replicates, perturbation = _replicates(data, sweep, sections, boundary.get("ranges"))
    reach = _reachability(data.get("reachability", {}))
    # A sensitivity study's samples are each their own plant: bounds only where asked.
    bound = data.get("bound", False if sensitivity else "auto")
    if bound not in (True, False, "auto", "multistart") or (
        isinstance(bound, int) and not isinstance(bound, bool)
    ):
        raise SpecError(f'bound = {bound!r}; allowed: true, false, "auto", "multistart"')
    output = data.get("output", f"results/{name}")
    if not isinstance(output, str) or not output.strip():
        raise SpecError(f"output = {output!r}; expected a folder path (a non-empty string)")
    output = Path(output)
    if base_dir is not None and "output" in data and not output.is_absolute():
        # Like the track: relative to the spec's folder, so a spec run from anywhere finds
        # (and resumes) the same study. The default, results/<name>, is where you run it.
        output = Path(base_dir) / output
    return StudySpec(
        name=name,
        kind=kind,
        track=track,
        laps=laps,
        backend=backend,
        output=output,
        sweep=sweep,
        vehicle=sections["vehicle"],
        controller=sections["controller"],
        model=sections["model"],
        model_friction=model_friction,
        detector={k: axis_numbers(k, axis_values(k, v))[0] for k, v in detector.items()},
        thresholds={k: axis_numbers(k, axis_values(k, v)) for k, v in thresholds.items()},
        reachability=reach,
        bound=bound,
        workers=workers,
        chunk_size=chunk,
        scheduler=scheduler,
        retries=retries,
        stop=stop,
        settle_tol=settle_tol,
        slots=slots,
        boundary=boundary,
        replicates=replicates,
        perturbation=perturbation,
        sensitivity=sensitivity,
        **tls,
    )


def load_spec(path: str | Path) -> StudySpec:
    """Read and validate a study TOML file."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"study file {str(path)!r} not found")
    raw = path.read_bytes()
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise SpecError(f"{path}: the file is UTF-16 text; TOML is UTF-8: save it as UTF-8")
    try:
        text = raw.decode("utf-8-sig")  # an editor's UTF-8 byte-order mark is no syntax error
    except UnicodeDecodeError as err:
        raise SpecError(f"{path}: not UTF-8 text (byte {err.start}); save it as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"{path}: not valid TOML: {err}") from err
    return parse_spec(data, base_dir=path.parent)
