"""Sweep axes: any parameter of the plant, the controller's model, the controller or the
detector, named by a namespace and a field.

=======================  ================================================================
``mu`` (bare field)      a ``VehicleParams`` field for plant and model together (matched)
``plant.<field>``        the world only: the controller's model keeps its value
``model.<field>``        the controller's prediction model only
``controller.<field>``   a ``ControllerParams`` field; floats are batched leaves, the
                         shape-fixing integers (``N``, ``n_ss``, ...) compile once per value
``detector.<field>``     an offline drift-detector threshold (``beta_th_deg``, ``r_th``,
                         ``rho_th``, ``t_d``): relabels the laps, never re-drives them
``method``               ``be_lmpc``, ``grip`` or ``fixed``
``track``                a named track or a track TOML file (e.g. one friction map each)
``model_friction``       ``scalar`` (the model believes its mu) or ``map`` (it knows the map)
=======================  ================================================================

An axis keeps its spelling as the result's dimension name (``plant.mu``, ...). Adding a
parameter field makes it sweepable with no code here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from jaxdrift.params import INT_RANGES, ControllerParams, VehicleParams
from jaxdrift.sim.detector import DetectorParams
from jaxdrift.sim.rules import METHODS
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import KINEMATICS
from jaxdrift.vehicle.tires import TIRES, law_constants

# The model's choices (jaxdrift.vehicle.model) are axes like any field; exact_kinematics is
# the boolean spelling of kinematics that earlier studies and their results use.
MODEL_KEYS = ("tire", "kinematics", "exact_kinematics")
VEHICLE_FIELDS = tuple(f.name for f in fields(VehicleParams) if f.name != "model") + MODEL_KEYS
VEHICLE_STATIC = MODEL_KEYS
CONTROLLER_FLOATS = tuple(f.name for f in fields(ControllerParams) if not f.metadata.get("static"))
CONTROLLER_STATIC = tuple(f.name for f in fields(ControllerParams) if f.metadata.get("static"))
# Offline thresholds: name -> (lower, upper) of the allowed values.
DETECTOR_RANGES = {"beta_th_deg": (0.0, 90.0), "r_th": (0.0, 50.0), "rho_th": (0.0, 2.0),
                   "t_d": (0.0, 10.0)}  # fmt: skip
NAMESPACES = ("plant", "model", "controller", "detector")


class AxisError(ValueError):
    """An axis name or value that cannot be swept; the message names it."""


@dataclass(frozen=True)
class Axis:
    """One parsed axis: ``target`` in vehicle (plant and model), plant, model, controller,
    detector, method; ``field`` the parameter's name."""

    name: str
    target: str
    field: str

    @property
    def static(self) -> bool:
        """Changes array shapes or the traced graph (compiled once per value; a chunk never
        mixes two values)."""
        if self.target in ("track", "model_friction"):
            return True
        if self.target in ("vehicle", "plant", "model"):
            return self.field in VEHICLE_STATIC
        return self.target == "controller" and self.field in CONTROLLER_STATIC

    @property
    def simulated(self) -> bool:
        """Changes what is driven (a detector axis only relabels)."""
        return self.target != "detector"


def allowed_names() -> str:
    return (
        "method, track, model_friction, <vehicle field> (plant and model), "
        "plant.<field>, model.<field>, controller.<field>, detector.<field>"
    )


def parse_axis(name: str) -> Axis:
    """Resolve an axis name; ``AxisError`` lists what is allowed."""
    if name in ("method", "track", "model_friction"):
        return Axis(name, name, name)
    if name in VEHICLE_FIELDS:
        return Axis(name, "vehicle", name)
    ns, _, fld = name.partition(".")
    if ns in ("plant", "model") and fld in VEHICLE_FIELDS:
        return Axis(name, ns, fld)
    if ns == "controller" and fld in CONTROLLER_FLOATS + CONTROLLER_STATIC:
        return Axis(name, ns, fld)
    if ns == "detector" and fld in DETECTOR_RANGES:
        return Axis(name, ns, fld)
    if ns in ("plant", "model"):
        raise AxisError(
            f"sweep axis {name!r}: {fld!r} is not a VehicleParams field; allowed: "
            f"{', '.join(VEHICLE_FIELDS)}"
        )
    if ns == "controller":
        raise AxisError(
            f"sweep axis {name!r}: {fld!r} is not a ControllerParams field; "
            f"allowed: {', '.join(CONTROLLER_FLOATS + CONTROLLER_STATIC)}"
        )
    if ns == "detector":
        raise AxisError(
            f"sweep axis {name!r}: allowed detector fields: {', '.join(DETECTOR_RANGES)}"
        )
    raise AxisError(f"sweep axis {name!r} is unknown; allowed: {allowed_names()}")


def check_values(name: str, values: list) -> list:
    """Validate an axis's values (types, ranges, no duplicates); returns them normalised."""
    ax = parse_axis(name)
    if not values:
        raise AxisError(f"sweep axis {name!r} has no values")
    if ax.target == "method":
        bad = [m for m in values if m not in METHODS]
        if bad:
            raise AxisError(f"{name}: {bad[0]!r} unknown; allowed: {', '.join(METHODS)}")
        out = list(values)
    elif ax.target == "model_friction":
        bad = [m for m in values if m not in ("scalar", "map")]
        if bad:
            raise AxisError(f"{name}: {bad[0]!r} unknown; allowed: scalar, map")
        out = list(values)
    elif ax.target == "track":
        from jaxdrift.track import load_track

        for v in values:
            if not isinstance(v, str):
                raise AxisError(f"{name}: {v!r}; expected a track name or a .toml path")
            try:
                load_track(v)
            except ValueError as err:
                raise AxisError(f"{name}: {err}") from None
        out = list(values)
    elif ax.static and ax.field in VEHICLE_STATIC:
        out = [check_model_value(name, ax.field, v) for v in values]
    elif ax.static:
        lo, hi = INT_RANGES.get(ax.field, (1, None))
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi and v > hi):
                allowed = f"integer in [{lo}, {hi}]" if hi else f"integer >= {lo}"
                raise AxisError(f"{name}: {v!r}; allowed: {allowed}")
        out = [int(v) for v in values]
    else:
        out = []
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise AxisError(f"{name}: {v!r} is not a finite number")
            out.append(float(v))
        if ax.target == "detector":
            lo, hi = DETECTOR_RANGES[ax.field]
            if any(not lo <= v <= hi for v in out):
                raise AxisError(f"{name}: values must lie in [{lo:g}, {hi:g}]")
        else:
            cls = ControllerParams if ax.target == "controller" else VehicleParams
            try:
                cls(**{ax.field: np.asarray(out)})
            except ValueError as err:
                raise AxisError(f"{name}: {err}") from None
    seen: set = set()
    for v in out:  # linear: a million-point axis must reach the size estimate
        if v in seen:
            raise AxisError(f"{name}: value {v!r} is listed more than once")
        seen.add(v)
    return out


def check_model_value(where: str, key: str, value):
    """One value of a model choice (``tire``, ``kinematics``, ``exact_kinematics``)."""
    allowed = {"tire": tuple(TIRES), "kinematics": tuple(KINEMATICS)}.get(key)
    if allowed is None:
        if not isinstance(value, bool):
            raise AxisError(f"{where}: {value!r}; allowed: true, false")
    elif not isinstance(value, str) or value not in allowed:
        raise AxisError(f"{where}: {value!r}; allowed: {', '.join(allowed)}")
    return value


def check_model_keys(names, vehicle: dict, model: dict) -> None:
    """Refuse a speed equation named twice for one side (``kinematics`` and its boolean
    spelling ``exact_kinematics``, by axes or fixed overrides): before any work, not in a
    worker."""
    named = {"plant": set(), "model": set()}
    for n in names:
        ax = parse_axis(n)
        if ax.target in ("vehicle", "plant", "model"):
            for side in ("plant", "model") if ax.target == "vehicle" else (ax.target,):
                named[side].add((ax.field, n))
    for k in vehicle:
        named["plant"].add((k, f"vehicle.{k}"))
        named["model"].add((k, f"vehicle.{k}"))
    for k in model:
        named["model"].add((k, f"model.{k}"))
    for side, keys in named.items():
        kin = sorted(w for f, w in keys if f in ("kinematics", "exact_kinematics"))
        if {f for f, _ in keys} >= {"kinematics", "exact_kinematics"}:
            raise AxisError(
                f"the {side}'s speed equation is given twice ({', '.join(kin)}); "
                "give kinematics or exact_kinematics, not both"
            )


def check_clashes(names, vehicle: dict, model: dict, controller: dict) -> None:
    """Refuse two axes, or an axis and a fixed override, that set the same field of the same
    side: the result would be labelled with a value that did not run (``mu`` with
    ``plant.mu``: the plant runs at ``plant.mu`` while the ``mu`` dimension says otherwise).
    ``mu`` sets plant and model, ``plant.mu`` / ``model.mu`` one side, ``[vehicle]`` both
    sides, ``[model]`` the model's. Before any work, in one line."""
    check_model_keys(names, vehicle, model)
    setters: dict[tuple[str, str], list[str]] = {}

    def add(side, fld, source):
        setters.setdefault((side, fld), []).append(source)

    for n in names:
        ax = parse_axis(n)
        if ax.target == "vehicle":
            add("plant", ax.field, n)
            add("model", ax.field, n)
        elif ax.target in ("plant", "model", "controller", "detector"):
            add(ax.target, ax.field, n)
    for k in vehicle:
        add("plant", k, f"[vehicle] {k}")
        add("model", k, f"[vehicle] {k}")
    for k in model:
        add("model", k, f"[model] {k}")
    for k in controller:
        add("controller", k, f"[controller] {k}")
    for (side, fld), who in setters.items():
        axes_ = [w for w in who if not w.startswith("[")]
        if len(who) > 1 and axes_:  # two fixed overrides are layered (vehicle, then model)
            raise AxisError(
                f"{who[0]} and {who[1]} both set the {side}'s {fld}; set it once "
                "(e.g. plant.mu and model.mu, not mu, for a mismatch)"
            )


def static_key(names, row) -> tuple:
    """The shape-fixing controller values of one instance (chunks never mix them)."""
    return tuple((n, v) for n, v in zip(names, row, strict=True) if parse_axis(n).static)


def sim_key(names, row, vehicle: dict | None = None, model: dict | None = None) -> tuple:
    """What one instance drives: its detector values left out, and so is a tyre law's own
    constant (``mf_sliding``, ...) where the law of that side does not read it, so that the
    Fiala cells of a sweep over the magic formula's fall-off are driven once.
    ``vehicle``/``model``: the fixed overrides (which may name the tyres)."""
    laws = side_tires(names, row, vehicle or {}, model or {})
    own = law_constants()
    key = []
    for n, v in zip(names, row, strict=True):
        ax = parse_axis(n)
        if not ax.simulated:
            continue
        if ax.target in ("vehicle", "plant", "model") and ax.field in own:
            sides = ("plant", "model") if ax.target == "vehicle" else (ax.target,)
            if not any(ax.field in TIRES[laws[s]].CONSTANTS for s in sides):
                v = None
        key.append(v)
    return tuple(key)


def side_tires(names, row, vehicle: dict, model: dict) -> dict[str, str]:
    """``{"plant": tire, "model": tire}`` of one instance (axes over fixed overrides)."""
    values = dict(zip(names, row, strict=True))
    base = vehicle.get("tire", DEFAULT_MODEL.tire)
    plant = values.get("plant.tire", values.get("tire", base))
    fixed = model.get("tire", base)
    mdl = values.get("model.tire", values.get("tire", fixed))
    return {"plant": plant, "model": mdl}


def batch_params(names, rows, vehicle: dict, controller: dict, model: dict | None = None):
    """``(plant, model, cp, methods)`` of a batch, one instance per row of swept values.

    ``vehicle``/``controller`` are the fixed overrides (``model`` the model's own, if any);
    swept float fields become leading-axis leaves, static controller fields must agree over
    the rows (the caller groups chunks by :func:`static_key`). ``model`` is returned as
    None when no axis and no override separates it from the plant (the matched case).
    """
    axes = [parse_axis(n) for n in names]
    col = {ax.name: [r[j] for r in rows] for j, ax in enumerate(axes)}
    plant_kw, model_kw = dict(vehicle), {**vehicle, **(model or {})}
    ctrl_kw = dict(controller)
    split = bool(model)
    for ax in axes:
        vals = col[ax.name]
        if ax.target in ("vehicle", "plant", "model"):
            if ax.static:
                if len(set(vals)) > 1:
                    raise ValueError(f"a batch mixes {ax.name} values {sorted(set(vals))}")
                arr = vals[0]
            else:
                arr = np.asarray(vals, np.float64)
            if ax.target in ("vehicle", "plant"):
                plant_kw[ax.field] = arr
            if ax.target in ("vehicle", "model"):
                model_kw[ax.field] = arr
            split |= ax.target != "vehicle"
        elif ax.target == "controller":
            if ax.static:
                if len(set(vals)) > 1:
                    raise ValueError(f"a batch mixes {ax.name} values {sorted(set(vals))}")
                ctrl_kw[ax.field] = int(vals[0])
            else:
                ctrl_kw[ax.field] = np.asarray(vals, np.float64)
    methods = col.get("method", "be_lmpc")
    plant = VehicleParams.of(**plant_kw)
    return (
        plant,
        (VehicleParams.of(**model_kw) if split else None),
        ControllerParams(**ctrl_kw),
        methods,
    )


def detector_rows(names, rows, nominal: dict):
    """Per-instance detector thresholds ``{beta_th_deg, r_th, rho_th, t_d: (B,)}`` or None
    when no detector axis is swept."""
    axes = [parse_axis(n) for n in names]
    if not any(ax.target == "detector" for ax in axes):
        return None
    nom = DetectorParams()
    defaults = {"beta_th_deg": math.degrees(float(nom.beta_th_rad)), "r_th": float(nom.r_th),
                "rho_th": float(nom.rho_th), "t_d": float(nom.t_d)}  # fmt: skip
    out = {k: np.full(len(rows), float(nominal.get(k, d))) for k, d in defaults.items()}
    for j, ax in enumerate(axes):
        if ax.target == "detector":
            out[ax.field] = np.asarray([r[j] for r in rows], np.float64)
    return out


def detector_params(rows: dict | None, nominal: dict):
    """``DetectorParams`` from per-instance rows (batched leaves) or the nominal values."""
    src = rows if rows is not None else nominal
    kw = {}
    if "beta_th_deg" in src:
        kw["beta_th_rad"] = np.radians(np.asarray(src["beta_th_deg"], np.float64))
    kw.update({k: np.asarray(src[k], np.float64) for k in ("r_th", "rho_th", "t_d") if k in src})
    return DetectorParams(**kw)
