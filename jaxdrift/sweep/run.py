"""Sweep grids and their Datasets: the outer product of axes, chunks grouped by shape, and
chunk files combined into one Dataset whose padding follows the schema.

Where chunks run is the executors' business (:mod:`jaxdrift.sweep.executors`); what one
chunk does is :func:`jaxdrift.sweep.chunk.simulate_chunk`.
"""

from __future__ import annotations

import itertools
import json
import os
from dataclasses import dataclass, fields

import numpy as np

from jaxdrift.sweep.axes import AxisError, check_values, parse_axis, static_key

REPLICATE = "replicate"  # the dim of a replicated study's copies of each cell (the last swept)


def env_workers() -> int | None:
    """``JAXDRIFT_WORKERS`` as a worker count, or None when unset."""
    env = os.environ.get("JAXDRIFT_WORKERS")
    if env is None or env == "":
        return None
    try:
        value = int(env)
    except ValueError:
        raise ValueError(f"JAXDRIFT_WORKERS = {env!r}; allowed: integer >= 1") from None
    if value < 1:
        raise ValueError(f"JAXDRIFT_WORKERS = {env!r}; allowed: integer >= 1")
    return value


def default_workers() -> int:
    """One worker per available core (``JAXDRIFT_WORKERS`` overrides)."""
    env = env_workers()
    if env is not None:
        return env
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, cores or 1)


def expand_grid(grid: dict) -> tuple[list[str], list[tuple]]:
    """Outer product of ``{axis: values}`` in the given order -> (names, instance tuples).

    Axis names and values are checked (:func:`jaxdrift.sweep.axes.check_values`): unknown
    names, out-of-range values and duplicates raise ``ValueError`` before any work.
    """
    names = list(grid)
    for name in names:
        try:
            check_values(name, list(grid[name]))
        except AxisError as err:
            raise ValueError(str(err)) from None
    return names, list(itertools.product(*(list(grid[n]) for n in names)))


@dataclass(frozen=True)
class Perturbation:
    """What makes the replicates of a cell differ: replicate ``k > 0`` runs with the float
    parameter ``field`` (an axis name: ``controller.v_follow``, ``mu``, ``plant.mu``, ...)
    multiplied by ``1 + size * z[k]``, ``z`` standard normals from
    ``numpy.random.default_rng(seed)``; replicate 0 runs the cell as it is. The same ``z``
    at every cell (common random numbers), so neighbouring cells are paired.

    The default field, the path follower's speed, is also the car's initial speed: it moves
    the initial state and the follower laps that fill the initial safe set, and nothing the
    learner is told about the car or the road.
    """

    field: str = "controller.v_follow"
    # On both edges measured (studies/benchmarks/replicate_spread.py: paper80 12 laps,
    # stadium 6 laps) the drift probability is the same from 1e-5 to 1e-3, while at
    # 1e-7 and below the stadium's replicates all keep replicate 0's verdict.
    size: float = 1e-5
    seed: int = 0

    def z(self, replicates: int) -> np.ndarray:
        """``(replicates,)``: 0 for replicate 0, then ``replicates - 1`` standard normals drawn
        in one call. Numpy draws them one after another, so the first ``k`` of a longer
        series are those of a shorter one: more replicates later keep the earlier ones."""
        rng = np.random.default_rng(self.seed)
        return np.concatenate([[0.0], rng.standard_normal(max(int(replicates) - 1, 0))])

    def factors(self, replicates: int) -> np.ndarray:
        """The multiplier of each replicate, ``1 + size * z`` (exactly 1.0 for replicate 0)."""
        return 1.0 + self.size * self.z(replicates)

    def as_dict(self) -> dict:
        return {"field": self.field, "size": self.size, "seed": self.seed}


def field_default(name: str) -> float:
    """The parameter's default value (``ControllerParams`` or ``VehicleParams``)."""
    from jaxdrift.params import ControllerParams, VehicleParams

    ax = parse_axis(name)
    cls = ControllerParams if ax.target == "controller" else VehicleParams
    return float(next(f.default for f in fields(cls) if f.name == ax.field))


def base_value(name: str, names, row, vehicle: dict, model: dict, controller: dict) -> float:
    """The value the parameter ``name`` (an axis name) has in the cell ``row`` (over
    ``names``): its swept value, else the fixed override that sets it (``[model]`` over
    ``[vehicle]`` for the model's side), else its default."""
    if name in names:
        return float(row[list(names).index(name)])
    ax = parse_axis(name)
    if ax.target == "controller":
        table = controller
    elif ax.target == "model":
        table = {**vehicle, **model}
    else:
        table = vehicle
    return float(table[ax.field]) if ax.field in table else field_default(name)


def replicate_rows(
    names,
    cells,
    replicates: int,
    perturbation: Perturbation,
    vehicle: dict,
    model: dict,
    controller: dict,
):
    """The instances a replicated grid hands to the engine.

    Returns ``(names, rows, values)``: ``names`` the grid's axes, with the perturbed field
    appended where it is not swept; one row per (cell, replicate), replicate fastest (C
    order over the cells, then ``replicate``), each the cell's row with the field's column
    set to ``base * (1 + size * z[k])`` (replicate 0: the base itself, the unreplicated
    cell's value); ``values`` the field's value of each row. Rows never differ in a
    shape-fixing value from their cell's, so chunks group them as they group the cells.
    """
    field = perturbation.field
    out_names = list(names) + ([] if field in names else [field])
    at = out_names.index(field)
    factors = perturbation.factors(replicates)
    rows, values = [], []
    for row in cells:
        base = base_value(field, names, row, vehicle, model, controller)
        padded = list(row) + ([] if field in names else [base])
        for k in range(replicates):
            value = base if k == 0 else base * float(factors[k])
            padded[at] = value
            rows.append(tuple(padded))
            values.append(value)
    return out_names, rows, np.asarray(values, np.float64)


def study_grid(spec):
    """``(cell names, cells, engine names, engine rows, perturbed values or None)`` of a
    spec: without replicates the engine's rows are the cells; with ``replicates = K``
    each cell is K rows (:func:`replicate_rows`)."""
    names, cells = expand_grid(spec.sweep)
    k = getattr(spec, "replicates", 1)
    if k <= 1:
        return names, cells, names, cells, None
    pert = Perturbation(**spec.perturbation)
    eng_names, rows, values = replicate_rows(
        names, cells, k, pert, spec.vehicle, spec.model, spec.controller
    )
    return names, cells, eng_names, rows, values


def with_replicates(ds, names, replicates: int, perturbation: Perturbation, values):
    """A combined Dataset over ``instance`` (cell-major, replicate fastest) with each
    instance's cell values and replicate number as coordinates, ready for
    :func:`by_swept_dims` over ``names + [replicate]``; the perturbation is recorded in
    ``perturbed_value`` (the field's value each instance ran with), ``perturbation_z`` (over
    ``replicate``) and the attrs ``perturbation_field``, ``perturbation_size``,
    ``perturbation_seed``, so that a reader can redo any replicate."""
    n = ds.sizes["instance"]
    k = np.arange(n) % replicates
    ds = ds.assign_coords({REPLICATE: ("instance", k)})
    ds["perturbed_value"] = ("instance", np.asarray(values, np.float64))
    ds.attrs.update(
        perturbation_field=perturbation.field,
        perturbation_size=float(perturbation.size),
        perturbation_seed=int(perturbation.seed),
        replicates=int(replicates),
        perturbation=(
            f"replicate k > 0 runs {perturbation.field} x (1 + size * "
            "z[k]), z = numpy.random.default_rng(seed)."
            "standard_normal(replicates - 1) after z[0] = 0; the "
            "same z at every cell"
        ),
    )
    return ds


def add_perturbation_z(ds, replicates: int, perturbation: Perturbation):
    """``ds`` (a swept Dataset with the ``replicate`` dim) with ``perturbation_z``."""
    from jaxdrift.sim.results import annotate, axis_meta

    ds = annotate(ds.assign(perturbation_z=(REPLICATE, perturbation.z(replicates))), [REPLICATE])
    units = (axis_meta(perturbation.field) or ("1", ""))[0]
    if "perturbed_value" in ds and units:  # the field's own units, not the schema's "1"
        ds["perturbed_value"].attrs["units"] = units
    return ds


def chunk_layout(names, instances, size: int) -> list[list[int]]:
    """Chunks of at most ``size`` instances that never mix shape-fixing values (``N``,
    ``n_ss``, ...), in grid order within each shape group. Depends on the grid alone."""
    groups: dict[tuple, list[int]] = {}
    for i, row in enumerate(instances):
        groups.setdefault(static_key(names, row), []).append(i)
    out = []
    for idx in groups.values():
        out += [idx[a : a + size] for a in range(0, len(idx), size)]
    return out


def reindex_schema(ds, **indexers):
    """``ds.reindex`` with each variable padded by its schema fill (never NaN in an int)."""
    from jaxdrift.sim.results import fill_value

    fills = {v: fill_value(ds[v].dtype) for v in ds.data_vars}
    out = ds.reindex(indexers, fill_value=fills)
    for v in ds.data_vars:  # reindex may still promote; restore the schema dtype
        if out[v].dtype != ds[v].dtype:
            out[v] = out[v].astype(ds[v].dtype)
    return out


def combine_chunks(parts: list, n_instances: int | None = None):
    """Concatenate chunk Datasets along ``instance``, padding laps and steps by the schema.

    Chunks may differ in lap count (a failed instance stops early) and step count (laps of
    different length); every variable is padded to the common extent with its fill. With
    ``n_instances``, instances no chunk holds (failed chunks) are added, filled likewise.
    """
    import xarray as xr

    from jaxdrift.sim.results import upgrade

    parts = [upgrade(p) for p in parts]  # chunks stored by an earlier schema combine too
    n_lap = max(int(p.sizes["lap"]) for p in parts)
    n_step = max(int(p.sizes["step"]) for p in parts)
    laps, steps = np.arange(1, n_lap + 1), np.arange(n_step)
    padded = [reindex_schema(p, lap=laps, step=steps) for p in parts]
    ds = xr.concat(
        padded,
        dim="instance",
        join="outer",
        combine_attrs="override",
        data_vars="all",
        coords="different",
        compat="equals",
    )
    ds = ds.sortby("instance")
    # A part's checksum describes that part, never their combination.
    ds.attrs.pop("data_sha256", None)
    if n_instances is not None and ds.sizes["instance"] != n_instances:
        ds = reindex_schema(ds, instance=np.arange(n_instances))
    return ds


def with_track_axis(ds, load_track):
    """A study over a ``track`` axis described per track, not by its first chunk's: each
    track's name, length and half width as variables over ``track`` (``track_name``,
    ``track_length``, ``track_half_width``), the attrs naming every track; ``ds`` unchanged
    without such an axis. ``load_track(name)`` loads a swept track by name or path."""
    if "track" not in ds.dims:
        return ds
    values = [str(v) for v in ds["track"].values]
    tracks = [load_track(v) for v in values]
    ds = ds.assign(
        track_name=("track", [t.name for t in tracks]),
        track_length=("track", [float(t.length) for t in tracks]),
        track_half_width=("track", [float(t.half_width) for t in tracks]),
    )
    ds["track_length"].attrs.update(units="m", long_name="lap length of the track")
    ds["track_half_width"].attrs.update(
        units="m", long_name="half width of the track (with a width profile: its widest)"
    )
    names = ", ".join(t.name for t in tracks)
    for key in ("track_length", "half_width"):
        ds.attrs.pop(key, None)  # one chunk's, not the study's: the variables hold each
    ds.attrs["track"] = f"swept: {names}"
    cfg = json.loads(ds.attrs.get("config", "{}") or "{}")
    cfg["track"] = {"swept": values}
    ds.attrs["config"] = json.dumps(cfg, sort_keys=True)
    if "title" in ds.attrs:
        ds.attrs["title"] = f"BE-LMPC laps on {len(tracks)} tracks ({names})"
    return ds


def by_swept_dims(ds, names):
    """Turn the ``instance`` dim of a complete sweep into the swept axes as dims, in the
    schema (docs/reference/schema.md): swept dims first (grid order), then ``lap``,
    ``step``; a ``method`` axis of one value beside others a scalar coordinate (it varies
    nothing); each swept coordinate with its units and long_name."""
    from jaxdrift.sim.results import add_history, annotate

    ds = ds.sortby("instance")
    if len(names) == 1:
        ds = ds.swap_dims(instance=names[0]).drop_vars("instance")
    else:
        # Instances run in grid order (C order), so each axis's values first appear in the
        # order the grid lists them; unstack sorts them, and the grid order is put back, as
        # a single axis keeps it. By position, never by ``sel``: xarray reads a list of
        # booleans (``exact_kinematics = [false, true]``) as a mask, not as labels, and a
        # boolean axis would lose a value.
        order = {n: list(dict.fromkeys(ds[n].values.tolist())) for n in names}
        ds = ds.drop_vars("instance").set_index(instance=list(names)).unstack("instance")
        ds = ds.isel({n: ds.indexes[n].get_indexer(v) for n, v in order.items()})
    # kept when it is the only axis: a study always has one swept dim
    dims = [n for n in names if not (n == "method" and ds.sizes[n] == 1 and len(names) > 1)]
    if len(dims) < len(names):
        ds = ds.isel(method=0)
    ds = annotate(ds.transpose(*dims, ...), names)
    ds.attrs["title"] = f"BE-LMPC laps on {ds.attrs.get('track', 'a track')} over {', '.join(dims)}"
    shape = " x ".join(str(ds.sizes[d]) for d in dims)
    return add_history(ds, f"combined into the swept dims {', '.join(dims)} ({shape})")


__all__ = ["REPLICATE", "Perturbation", "by_swept_dims", "chunk_layout", "combine_chunks",
           "default_workers", "expand_grid", "reindex_schema", "replicate_rows",
           "study_grid"]  # fmt: skip
