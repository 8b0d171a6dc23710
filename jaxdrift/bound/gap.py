"""The optimality gap: every learned lap against the minimum-time lap of the same plant.

A study (or a run) gains ``lap_time_bound`` per instance (s) and ``bound_ratio`` per lap
(lap time / bound). The bound is that of the *plant* (the world the car drives in), on the
instance's track with its friction map, solved once per distinct (track, vehicle, limits)
content and cached on disk (:mod:`jaxdrift.bound.cache`), so a threshold or model axis
costs nothing. A completed lap faster than the bound is impossible for a correct engine and
raises :class:`BoundViolation` rather than being written.

Each instance's ``bound_status`` says whether its bound is there: ``solved``, ``failed:
<reason>`` or ``not computed: <reason>`` (:mod:`jaxdrift.analysis.bound_status`, which every
table, figure and CSV reads). Bounds are skipped, NaN with ``not computed: ...``, when CasADi
is not installed, when ``JAXDRIFT_BOUND=off``, when a study sets
``bound = false``, or, with the default ``bound = "auto"``, when more than
:data:`AUTO_MAX_NEW` plants would need a new solve (a 64-point friction sweep would spend
minutes on them; ``bound = true`` asks for them); a failed IPOPT solve is NaN with
``failed: <IPOPT's status>``. The variable's ``note`` attribute joins the distinct reasons.
"""

from __future__ import annotations

import os
import time
from typing import NamedTuple

import jax
import numpy as np
import xarray as xr

from jaxdrift.analysis.bound_status import status_of_note
from jaxdrift.params import ControllerParams, VehicleParams

BOUND_ENV = "JAXDRIFT_BOUND"
AUTO_MAX_NEW = 8  # new solves a study makes unasked (bound = "auto"), 3-40 s each
# The closed loop measures a lap at the control period (0.05 s) and the bound carries the
# mesh's discretisation error (< 0.05 % between 400 and 800 intervals); a lap more than this
# fraction below the bound cannot be explained by either.
VIOLATION_TOL = 0.01
# Limits the minimum-time problem reads from the controller when the envelope is off; the
# envelope fields (beta_max, r_max) are left at their defaults so that an envelope axis does
# not ask for identical solves.
LIMITS = ("delta_max", "ddelta_max", "a_d_max", "a_b_max", "v_max")


class BoundViolation(AssertionError):
    """A completed closed-loop lap faster than the minimum-time lap: a bug, never data."""


def enabled() -> tuple[bool, str]:
    """Whether bounds can be computed here, and why not."""
    if os.environ.get(BOUND_ENV, "").lower() in ("off", "0", "false", "no"):
        return False, f"not computed ({BOUND_ENV}=off)"
    try:
        import casadi  # noqa: F401
    except ImportError:
        from jaxdrift.bound.model import INSTALL_HINT

        return False, f"not computed (needs CasADi: {INSTALL_HINT})"
    return True, ""


def _one(tree):
    """The first instance of a batched parameter pytree, as plain floats."""
    return jax.tree_util.tree_map(lambda a: float(np.asarray(a).reshape(-1)[0]), tree)


def bound_limits(cp: ControllerParams) -> ControllerParams:
    """The controller limits that enter the bound (see ``LIMITS``), nothing else."""
    cp = _one(cp)
    return ControllerParams(**{k: getattr(cp, k) for k in LIMITS})


def lap_time_bounds(
    cases,
    log=None,
    n_mesh: int = 400,
    max_new: int | None = None,
    solutions: dict | None = None,
    starts=None,
) -> tuple[np.ndarray, list[str]]:
    """Minimum lap times of ``cases``, a list of ``(track, VehicleParams, ControllerParams)``.

    Equal cases are solved once, through the disk cache, each from the centreline start of
    :func:`~jaxdrift.bound.min_time_lap` (starting IPOPT from a neighbouring friction's
    solution was measured slower: 93-862 iterations against 32-71 cold). ``max_new``: when
    more than this many distinct cases are not cached yet, none is solved (NaN, and a note
    saying how to ask for them). ``solutions``: a dict that receives
    each solved case's Dataset (profiles over ``s``) by its cache key. ``starts``: solve
    each case from these starts as well (:func:`~jaxdrift.bound.multistart.multistart_lap`;
    the ``neighbour`` start takes the cases that differ from it in friction alone, the
    nearest below and above) and report the best. Returns ``(times,
    notes)``: NaN and a note for a case whose solve failed; all NaN with the reason when
    bounds are off.
    """
    from jaxdrift.bound import cache as _cache
    from jaxdrift.bound import min_time_lap
    from jaxdrift.bound.lap import case_key

    ok, why = enabled()
    if not ok:
        return np.full(len(cases), np.nan), [why] * len(cases)
    keyed = []
    for track, vp, cp in cases:
        vp, lim = _one(vp), bound_limits(cp)
        keyed.append((case_key(track, vp, lim, n_mesh), track, vp, lim))
    distinct = {k: (t, v, c) for k, t, v, c in keyed}
    where = _cache.default_cache_dir()
    new = [k for k in distinct if _cache.load(k, where) is None]
    if max_new is not None and len(new) > max_new:
        note = (
            f"not computed: {len(new)} new plants to solve (3-40 s each); set bound = true in "
            "the spec to solve them"
        )
        return np.full(len(cases), np.nan), [note] * len(cases)
    solved: dict[str, tuple[float, str]] = {}
    for key in sorted(distinct, key=lambda k: float(distinct[k][1].mu)):
        track, vp, lim = distinct[key]
        what = f"minimum-time bound {new.index(key) + 1}/{len(new)}" if key in new else ""
        if log and what:
            # Solves take seconds to minutes each: the terminal names the plant being solved
            # (a tyre axis makes several of one friction) before it starts.
            log(f"{what}: {plant_text(track, vp, n_mesh)} ...")
        t0 = time.perf_counter()
        ds = min_time_lap(track, vp, lim, n_mesh=n_mesh)
        if int(ds.attrs.get("success", 0)):
            solved[key] = (float(ds.attrs["lap_time_s"]), "")
            if solutions is not None:
                solutions[key] = ds
        else:
            solved[key] = (np.nan, failure_note(ds))
        if log and what:
            took = time.perf_counter() - t0
            log(
                f"{what}: "
                + (
                    f"{solved[key][0]:.2f} s, solved in {took:.0f} s"
                    if np.isfinite(solved[key][0])
                    else f"{solved[key][1]} (after {took:.0f} s)"
                )
            )
    if starts == "all":
        from jaxdrift.bound.multistart import STARTS as starts
    if starts:
        solved = _multistart(distinct, solved, starts, n_mesh, log, solutions)
    times = np.array([solved[k][0] for k, *_ in keyed])
    return times, [solved[k][1] for k, *_ in keyed]


# What a new solve costs where this machine has solved none yet: measured solves take
# 3-13 s of CPU on the 2-core machine (30-150 IPOPT iterations, mesh 400), build included.
TYPICAL_SOLVE_S = 15.0
# Cached solves read for their times, the most recent first (their attributes alone).
PAST_SOLVES_READ = 200
# Which past solves stand for a new one, in the order they are tried: a solve's cost
# depends most on its track and mesh (the same IPOPT problem size on paper80 and on a
# 400 m circuit took 5 s and 40-190 s), then on the tyre law and speed equation; other
# tracks at the same mesh, then any solve, say only how fast this machine is.
SOLVE_MATCHES = (
    (("track", "mesh", "model"), "of this track, mesh and model"),
    (("track", "mesh"), "of this track and mesh"),
    (("mesh",), "at this mesh on other tracks"),
    ((), "of other meshes"),
)


class BoundPlan(NamedTuple):
    """The bound solves a study or run will make: ``new`` of its ``distinct`` plants are not
    cached; ``each_s`` is what one is expected to take here (the mean over the new plants of
    the median time of the past solves most like each, :data:`SOLVE_MATCHES`, or
    :data:`TYPICAL_SOLVE_S`); ``source`` says which past solves were used; ``solved``:
    whether they will be solved (False when ``bound = "auto"`` finds more than
    :data:`AUTO_MAX_NEW`)."""

    distinct: int
    new: int
    each_s: float
    solved: bool
    source: str

    def describe(self) -> str:
        if not self.new:
            return f"bounds: {self.distinct} plant{'s' * (self.distinct != 1)}, all cached"
        what = f"{self.new} new minimum-time bound{'s' * (self.new != 1)}"
        if not self.solved:
            return (
                f"bounds: {what} not solved (more than {AUTO_MAX_NEW} new; set bound = true "
                "to solve them)"
            )
        return (
            f"bounds: {what} to solve after the simulation, about {self.new * self.each_s:.0f} "
            f"s ({self.each_s:.0f} s each, {self.source})"
        )


def past_solves(where, n: int = PAST_SOLVES_READ) -> list[dict]:
    """What the ``n`` most recent single-start solves in the bound cache ``where`` took:
    ``dict(track, intervals, mesh, model, seconds)`` (solve and build time, whether IPOPT
    converged or not: a failed solve costs its time too)."""
    from jaxdrift.bound import cache as _cache
    from jaxdrift.storage.store import load_attrs

    folder = _cache.checked(where)
    if folder is None:
        return []
    paths = sorted(folder.glob("*.nc"), key=lambda q: q.stat().st_mtime, reverse=True)
    out = []
    for path in paths[:n]:
        try:
            a = load_attrs(path)
            if int(a.get("multistart", 0)) or "solve_time_s" not in a:
                continue
            mesh = a.get("option_n_mesh")
            out.append(
                dict(
                    track=a.get("track"),
                    intervals=a.get("n_intervals"),
                    mesh=None if mesh is None else int(mesh),
                    model=a.get("model"),
                    seconds=float(a["solve_time_s"]) + float(a.get("build_time_s", 0.0)),
                )
            )
        except (OSError, ValueError, TypeError, KeyError):  # unreadable: not a timing
            continue
    return out


def solve_estimate(track, vp, n_mesh: int, seen: list[dict]) -> tuple[float, str]:
    """Seconds a new solve of ``(track, vp)`` at ``n_mesh`` is expected to take here, and
    which past solves say so: the median of those ``seen`` (:func:`past_solves`) that match
    it best, in the order of :data:`SOLVE_MATCHES`; :data:`TYPICAL_SOLVE_S` without any."""
    from jaxdrift.bound.ocp import arc_length_mesh

    this = dict(
        track=getattr(track, "name", None),
        mesh=int(n_mesh),
        model=vp.model.name,
        intervals=len(arc_length_mesh(track, n_mesh)[1]),
    )

    def same(past, field):
        if field == "track":  # a name and its mesh: two files may share a name
            return past["track"] == this["track"] and past["intervals"] == this["intervals"]
        return past[field] == this[field]

    for fields, words in SOLVE_MATCHES:
        times = sorted(p["seconds"] for p in seen if all(same(p, f) for f in fields))
        if times:
            return times[len(times) // 2], f"median of {len(times)} solve" + (
                "s" * (len(times) != 1)
            ) + f" {words} here"
    return TYPICAL_SOLVE_S, "a typical solve"


def plan(cases, n_mesh: int = 400, bound="auto") -> BoundPlan | None:
    """What :func:`lap_time_bounds` would solve for ``cases`` (the same keys, the same
    cache), without solving; None when bounds are off here or not asked for. Each new
    plant is timed from the past solves most like it (:func:`solve_estimate`)."""
    from jaxdrift.bound import cache as _cache
    from jaxdrift.bound.lap import case_key

    if not bound or not enabled()[0]:
        return None
    keyed = {}
    for t, v, c in cases:
        vp, lim = _one(v), bound_limits(c)
        keyed[case_key(t, vp, lim, n_mesh)] = (t, vp, lim)
    where = _cache.default_cache_dir()
    if bound == "multistart":  # each plant's multi-start solve is cached on a key of its own
        from jaxdrift.bound.multistart import STARTS

        new = _multistart_new(keyed, STARTS, n_mesh, where)
    else:
        new = [k for k in keyed if _cache.load(k, where) is None]
    seen = past_solves(where) if new else []
    each = [solve_estimate(*keyed[k][:2], n_mesh, seen) for k in new]
    sources = {}
    for _, source in each:
        sources[source] = sources.get(source, 0) + 1
    source = ", ".join(sources) or "nothing to solve"
    if len(sources) > 1:
        source = "the mean of: " + ", ".join(f"{w} for {n}" for w, n in sources.items())
    mean = sum(t for t, _ in each) / len(each) if each else TYPICAL_SOLVE_S
    solved = not (bound == "auto" and len(new) > AUTO_MAX_NEW)
    return BoundPlan(len(keyed), len(new), mean, solved, source)


def plant_text(track, vp, n_mesh: int) -> str:
    """The plant a bound is solved for, as the terminal names it: friction, tyre law (with
    the magic formula's sliding ratio), speed equation, track and mesh."""
    model = vp.model
    tyre = model.tire
    if tyre != "fiala":
        tyre += f" (sliding {float(np.asarray(vp.mf_sliding).reshape(-1)[0]):g})"
    return (
        f"mu = {float(vp.mu):g}, tyre {tyre}, {model.kinematics} kinematics, "
        f"{getattr(track, 'name', 'track')}, {n_mesh} intervals"
    )


def failure_note(ds) -> str:
    """What a table shows for a bound that failed: ``failed: <IPOPT's status>``, and for a
    failure read from the cache how to have it solved again."""
    note = f"failed: IPOPT did not converge ({ds.attrs.get('ipopt_status', '?')})"
    if int(ds.attrs.get("from_cache", 0)):
        from jaxdrift.bound.lap import RETRY_ENV

        note += (
            f"; cached from an earlier solve ({RETRY_ENV}=1 or `jaxdrift bound "
            "--retry-failed` solves it again)"
        )
    return note


def _neighbour_keys(distinct: dict) -> dict:
    """``{key: the keys of its neighbour start's cases}`` over the distinct cases ``{key:
    (track, vp, limits)}``: the cases that differ from it in friction alone, the nearest
    below and above (:func:`~jaxdrift.bound.multistart.friction_neighbours`), in friction
    order."""
    from jaxdrift.bound.model import vehicle_constants
    from jaxdrift.bound.multistart import friction_neighbours

    def family(key):  # what a neighbouring friction must share: all but mu
        track, vp, lim = distinct[key]
        c = {k: v for k, v in vehicle_constants(vp).items() if k != "mu"}
        return (
            id(track),
            vp.model.name,
            tuple(sorted(c.items())),
            tuple(float(getattr(lim, f)) for f in LIMITS),
        )

    keys = sorted(distinct, key=lambda k: float(distinct[k][1].mu))
    out = {}
    for key in keys:
        same = [k for k in keys if family(k) == family(key)]
        mus = [float(distinct[k][1].mu) for k in same]
        out[key] = [same[j] for j in friction_neighbours(mus, same.index(key))]
    return out


def _multistart_new(distinct: dict, starts, n_mesh: int, where) -> list:
    """The distinct cases whose multi-start solve from ``starts`` is not cached: those
    whose own or neighbours' single-start solve is not cached yet either, and those whose
    multi-start key (made from the neighbours' cached solutions, as the solve makes it)
    misses the cache, as it does where a start did not converge last time."""
    from jaxdrift.bound import cache as _cache
    from jaxdrift.bound.multistart import multistart_key

    new = []
    for key, near in _neighbour_keys(distinct).items():
        found = [_cache.load(k, where) for k in [key, *near]]
        if any(ds is None for ds in found):
            new.append(key)
            continue
        nbs = [ds for ds in found[1:] if int(ds.attrs.get("success", 0))]
        track, vp, lim = distinct[key]
        if _cache.load(multistart_key(track, vp, lim, n_mesh, starts, nbs), where) is None:
            new.append(key)
    return new


def _multistart(distinct: dict, single: dict, starts, n_mesh, log, solutions):
    """Each distinct case solved from ``starts`` (its single-start solve already done)."""
    from jaxdrift.bound import min_time_lap
    from jaxdrift.bound.multistart import multistart_lap

    out = {}
    neighbours = _neighbour_keys(distinct)
    for n, (key, near) in enumerate(neighbours.items()):
        track, vp, lim = distinct[key]
        nbs = []
        for k in near:
            ds = min_time_lap(distinct[k][0], distinct[k][1], distinct[k][2], n_mesh=n_mesh)
            if int(ds.attrs.get("success", 0)):
                nbs.append(ds)
        if log:
            mu = float(vp.mu)
            log(f"minimum-time bound, multi-start {n + 1}/{len(neighbours)} (mu = {mu:g})")
        ds = multistart_lap(track, vp, lim, n_mesh=n_mesh, starts=starts, neighbours=nbs)
        if int(ds.attrs.get("success", 0)):
            out[key] = (float(ds.attrs["lap_time_s"]), "")
            if solutions is not None:
                solutions[key] = ds
        else:
            out[key] = (np.nan, "failed: IPOPT did not converge from any start "
                                f"({ds.attrs.get('start_status', '?')})")  # fmt: skip
    return out


def attach(ds: xr.Dataset, bound, notes, dims=()) -> xr.Dataset:
    """``ds`` with ``lap_time_bound`` (over ``dims``) and ``bound_ratio`` (lap time / bound).

    Raises:
      BoundViolation: a completed lap (finite ``lap_time``) below the bound by more than
        :data:`VIOLATION_TOL`, naming the instance and lap.
    """
    bound = xr.DataArray(
        np.asarray(bound, np.float64), dims=tuple(dims), coords={d: ds[d] for d in dims}
    )
    note = "; ".join(sorted({n for n in np.ravel(np.asarray(notes, dtype=object)) if n}))
    bound.attrs.update(
        units="s",
        long_name="minimum-time lap of the plant (jaxdrift bound)",
        note=note or "IPOPT solution, 400 mesh intervals",
    )
    each = np.asarray(notes, dtype=object)
    each = (
        each.reshape(bound.shape)
        if each.size == bound.size
        else np.broadcast_to(each.reshape(-1)[:1], bound.shape)
    )
    status = xr.DataArray(
        np.vectorize(status_of_note, otypes=[object])(bound.values, each).astype(str),
        dims=bound.dims,
        coords=bound.coords,
        attrs={
            "long_name": "status of the minimum-time lap: solved, failed: <reason> or "
            "not computed: <reason>"
        },
    )
    ratio = ds["lap_time"] / bound
    ratio.attrs.update(units="1", long_name="lap time / minimum-time lap")
    low = (ratio < 1.0 - VIOLATION_TOL).values
    if np.any(low):
        at = np.argwhere(low)[0]
        where = {
            d: ratio[d].values[i].item()
            for d, i in zip(ratio.dims, at, strict=True)
            if d in ratio.coords
        }
        raise BoundViolation(
            f"a lap faster than the minimum-time bound at {where}: "
            f"{float(ds['lap_time'].values[tuple(at)]):.3f} s < "
            f"{float(bound.broadcast_like(ratio).values[tuple(at)]):.3f} s; the engine or the "
            "bound is wrong"
        )
    return ds.assign(lap_time_bound=bound, bound_status=status, bound_ratio=ratio)


def attach_run(
    ds: xr.Dataset, track, vp: VehicleParams, cp: ControllerParams, log=None
) -> xr.Dataset:
    """A single run's Dataset with its bound (a scalar) and ratio per lap."""
    times, notes = lap_time_bounds([(track, vp, cp)], log=log)
    return attach(ds, times[0], notes)


__all__ = [
    "BOUND_ENV",
    "BoundPlan",
    "BoundViolation",
    "attach",
    "attach_run",
    "enabled",
    "lap_time_bounds",
    "plan",
]
