"""A bound that is a bound: the minimum-time lap solved from several starts, best kept.

IPOPT returns a local optimum, and the lap-time landscape of a sliding car has several
(the exact-kinematics problem more than the paper's). The lap time the engine calls a bound
is the best of the local optima found from the starts of :data:`STARTS`:

- ``centreline``: on the centreline at a constant speed, no sideslip (the single-start
  default of :func:`~jaxdrift.bound.min_time_lap`; its solution is the cached one);
- ``kinematics``: the solution of the same plant with the other speed equation
  (paper <-> exact), solved from the centreline;
- ``neighbour``: the solutions at the neighbouring friction values given (one start each);
- ``sliding``: the centreline start with the car already sliding through every corner,
  ``beta = -sign(kappa) SLIDE_BETA`` and the heading turned so the velocity stays on the
  track (``e_psi = -beta``).

Two further starts, asked for by name (not in the default set, whose cached bounds they
would otherwise all invalidate; :data:`EXTRA_STARTS`):

- ``continuation``: the solution of the same problem with the steering-rate limit relaxed
  :data:`RELAX_RATE` times (solved from the centreline, cached under its own key), tightened
  back: its lap is the start of the real problem. The relaxed problem is the easier one
  (its optimum is lower: a bound on the real one from below) and its slides need not be
  reachable under the real limit, so this is a start, not a bound.
- ``deep_sliding``: the sliding start at ``DEEP_SLIDE_BETA`` (40 deg, the exact optimum's
  sideslip at the hairpin entry) instead of 20 deg.

The result is the best start's Dataset (replayed through the plant as usual) with the whole
set in its attributes: ``starts``, ``start_lap_times_s``, ``start_success``,
``start_iterations``, ``start_solve_time_s``, ``best_start``, ``reached_best`` (the starts
that found the best optimum, within :data:`SAME_OPTIMUM_S`), ``spread_s`` (largest minus
smallest converged lap time) and ``n_local_optima`` (converged times more than
:data:`SAME_OPTIMUM_S` apart). It is cached under a key that names the starts and what each
start was made from.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time

import equinox as eqx
import numpy as np
import xarray as xr

from jaxdrift.bound import cache as _cache
from jaxdrift.bound.lap import bound_dataset, case_key, min_time_lap, resampled_guess
from jaxdrift.bound.model import SPATIAL_INPUT_NAMES, spatial_state_names, vehicle_constants
from jaxdrift.bound.ocp import BoundOptions, arc_length_mesh, initial_guess, solve_ocp
from jaxdrift.bound.replay import replay_solution
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.vehicle.model import VehicleModel

STARTS = ("centreline", "kinematics", "neighbour", "sliding")
EXTRA_STARTS = ("continuation", "deep_sliding")
SLIDE_BETA = 0.35  # rad (20 deg): beyond the detector's 8 deg, short of the 38 deg envelope
DEEP_SLIDE_BETA = 0.70  # rad (40 deg): the exact optimum's sideslip entering paper80's hairpin
RELAX_RATE = 4.0  # the continuation start's relaxed steering-rate limit, times the real one
# Lap times of converged starts closer than this are one optimum (IPOPT's tol is 1e-8 on a
# scaled problem; measured repeat solves agree to ~1e-7 s).
SAME_OPTIMUM_S = 1e-4
# A start far from the optimum (another model's lap, a slide) needs more IPOPT iterations
# than the centreline: measured 140+ s of CPU for some on paper80 on a loaded machine,
# against 60 s for the centreline limit.
START_EFFORT = 4.0
# What a start may beat the reported bound by: the best is kept, so only a solve that was
# reported but not compared could exceed it; kept for the tests and for callers that
# re-solve a start on their own.
START_TOL_S = 1e-6


def sliding_guess(track, vp: VehicleParams, opts: BoundOptions, beta: float = SLIDE_BETA):
    """``(Z, U)``: the centreline start, sliding at ``beta`` through every corner."""
    c = vehicle_constants(vp)
    s, kappa = arc_length_mesh(track, opts.n_mesh, opts.min_per_segment)
    s_mid = 0.5 * (s[:-1] + s[1:])
    mu_int = np.broadcast_to(np.asarray(track.friction(s_mid, c["mu"]), np.float64), kappa.shape)
    Z, U = initial_guess(s, kappa, c, mu_int, vp.model)
    iz = spatial_state_names(vp.model).index
    turn = -np.sign(np.concatenate([kappa, kappa[:1]]))
    Z[iz("beta")] = beta * turn
    Z[iz("e_psi")] = -Z[iz("beta")]  # the velocity, at psi + beta, stays along the centreline
    return Z, U


def relaxed_rate(cp: ControllerParams, factor: float = RELAX_RATE) -> ControllerParams:
    """The same controller limits with the steering-rate limit ``factor`` times wider."""
    return eqx.tree_at(lambda c: c.ddelta_max, cp, cp.ddelta_max * factor)


def other_kinematics(vp: VehicleParams) -> VehicleParams:
    """The same vehicle with the other speed equation (paper <-> exact)."""
    kin = "paper" if vp.model.exact else "exact"
    return dataclasses.replace(vp, model=dataclasses.replace(vp.model, kinematics=kin))


def _key(base: str, sources: list[tuple[str, str]]) -> str:
    content = {"single_start": base, "starts": sources, "slide_beta": float(SLIDE_BETA).hex()}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def friction_neighbours(mus, i: int) -> list[int]:
    """The indices of the frictions next to ``mus[i]`` once ``mus`` is sorted (one below,
    one above where there is one): whose solutions the ``neighbour`` start reads."""
    order = sorted(range(len(mus)), key=lambda j: float(mus[j]))
    rank = order.index(i)
    return [order[j] for j in (rank - 1, rank + 1) if 0 <= j < len(order)]


def _start_plan(track, vp, cp, n_mesh, starts, neighbours):
    """Each start of a multi-start solve as ``(label, what it is made from: a cache key or
    a rule, how: what builds its initial guess)``, and the solve's cache key."""
    base_key = case_key(track, vp, cp, n_mesh)
    plan: list[tuple[str, str, object]] = []
    if "centreline" in starts:
        plan.append(("centreline", "centreline", None))
    if "kinematics" in starts:
        ovp = other_kinematics(vp)
        plan.append(("kinematics", case_key(track, ovp, cp, n_mesh), ovp))
    if "neighbour" in starts:
        for nb in neighbours:
            plan.append(
                (
                    f"neighbour mu={float(nb.attrs['mu_base']):g}",
                    str(nb.attrs.get("cache_key", "")),
                    nb,
                )
            )
    if "sliding" in starts:
        plan.append(("sliding", "sliding", "sliding"))
    if "continuation" in starts:
        rcp = relaxed_rate(cp)
        plan.append(("continuation", case_key(track, vp, rcp, n_mesh), rcp))
    if "deep_sliding" in starts:
        plan.append(("deep_sliding", f"sliding beta={DEEP_SLIDE_BETA!r}", "deep_sliding"))
    return plan, _key(base_key, [(label, src) for label, src, _ in plan])


def multistart_key(
    track, vp: VehicleParams, cp: ControllerParams, n_mesh: int, starts, neighbours=()
) -> str:
    """The bound cache's key of :func:`multistart_lap` with these arguments (a plan reads
    it to tell a cached multi-start solve from one still to make)."""
    return _start_plan(track, vp, cp, n_mesh, starts, neighbours)[1]


def multistart_lap(
    track,
    vp: VehicleParams,
    cp: ControllerParams | None = None,
    n_mesh: int = 400,
    starts=STARTS,
    neighbours=(),
    use_cache: bool = True,
    cache_dir=None,
    log=None,
) -> xr.Dataset:
    """The best minimum-time lap of ``vp`` on ``track`` over the starts ``starts``.

    Args:
      track, vp, cp, n_mesh: as :func:`~jaxdrift.bound.min_time_lap` (substeps 2, no
        envelope).
      starts: a subset of :data:`STARTS` and :data:`EXTRA_STARTS`.
      neighbours: solutions (Datasets of ``min_time_lap``) of the same plant at other
        friction values, for the ``neighbour`` start; none given, that start is skipped.
      use_cache / cache_dir: as ``min_time_lap``; the single-start solutions the starts
        are made from are cached under their own keys.
      log: ``log(str)`` for one line per start.

    Returns the best converged start's Dataset with the per-start attributes of the module
    doc; ``success == 0`` only when no start converged (then the centreline's). Cached only
    when every start converged, so a start that hit IPOPT's limits is tried again.
    """
    allowed = STARTS + EXTRA_STARTS
    unknown = [s for s in starts if s not in allowed]
    if unknown or not starts:
        raise ValueError(f"starts {list(starts)!r}; allowed: a non-empty subset of {allowed}")
    cp = ControllerParams() if cp is None else cp
    opts = BoundOptions(n_mesh=n_mesh)
    where = _cache.default_cache_dir() if cache_dir is None else cache_dir
    base_key = case_key(track, vp, cp, n_mesh)
    plan, key = _start_plan(track, vp, cp, n_mesh, starts, neighbours)
    if use_cache:
        hit = _cache.load(key, where)
        if hit is not None:
            hit.attrs["from_cache"] = 1
            return hit

    sols, labels = [], []
    for label, _src, how in plan:
        t0 = time.perf_counter()
        if how is None:
            # The cached single-start solution, when there is one, is this start's result.
            ds = min_time_lap(
                track, vp, cp, n_mesh, use_cache=use_cache, cache_dir=cache_dir, check_replay=False
            )
            sol = _solution_of(ds, vp.model)
        else:
            if how == "sliding":
                init = sliding_guess(track, vp, opts)
            elif how == "deep_sliding":
                init = sliding_guess(track, vp, opts, DEEP_SLIDE_BETA)
            elif isinstance(how, ControllerParams):  # the relaxed problem's lap, tightened
                relaxed = min_time_lap(
                    track,
                    vp,
                    how,
                    n_mesh,
                    use_cache=use_cache,
                    cache_dir=cache_dir,
                    check_replay=False,
                )
                init = resampled_guess(relaxed, track, opts, vp.model)
            elif isinstance(how, VehicleParams):
                other = min_time_lap(
                    track,
                    how,
                    cp,
                    n_mesh,
                    use_cache=use_cache,
                    cache_dir=cache_dir,
                    check_replay=False,
                )
                init = resampled_guess(other, track, opts, vp.model)
            else:
                init = resampled_guess(how, track, opts, vp.model)
            sol = solve_ocp(track, vp, cp, opts, init=init, effort=START_EFFORT)
        sol["start"] = label
        sols.append(sol)
        labels.append(label)
        if log:
            state = "ok" if sol["success"] else f"failed ({sol['status']})"
            log(
                f"  start {label}: {sol['lap_time']:.4f} s, {state}, "
                f"{time.perf_counter() - t0:.1f} s"
            )

    ok = [i for i, s in enumerate(sols) if s["success"]]
    best = min(ok, key=lambda i: sols[i]["lap_time"]) if ok else 0
    sol = sols[best]
    rep = replay_solution(track, vp, sol["s"], sol["Z"], sol["U"], sol["mu"])
    ds = bound_dataset(track, vp, sol, rep, key)
    times = np.array([s["lap_time"] for s in sols], np.float64)
    conv = np.sort(times[ok]) if ok else np.array([])
    ds.attrs.update(
        exact_kinematics=int(vp.model.exact),
        model=vp.model.name,
        single_start_key=base_key,
        starts=";".join(labels),
        start_lap_times_s=times,
        start_success=np.array([int(s["success"]) for s in sols]),
        start_iterations=np.array([s["iterations"] for s in sols]),
        start_solve_time_s=np.array([s["solve_time_s"] for s in sols], np.float64),
        start_status=";".join(s["status"] for s in sols),
        best_start=labels[best],
        reached_best=";".join(
            lab
            for lab, s in zip(labels, sols, strict=True)
            if s["success"] and s["lap_time"] <= sol["lap_time"] + SAME_OPTIMUM_S
        ),
        spread_s=float(conv[-1] - conv[0]) if conv.size else float("nan"),
        n_local_optima=int(1 + np.sum(np.diff(conv) > SAME_OPTIMUM_S)) if conv.size else 0,
    )
    if use_cache and len(ok) == len(sols):  # a start that failed is tried again next time
        _cache.save(key, ds, where)
    ds.attrs["from_cache"] = 0
    return ds


def _solution_of(ds: xr.Dataset, model: VehicleModel) -> dict:
    """The ``solve_ocp`` dict of a stored solution of ``model`` (what ``bound_dataset``
    needs to rebuild it)."""
    a = ds.attrs
    names = spatial_state_names(model)
    return dict(
        s=ds["s"].values,
        kappa=ds["kappa"].values,
        mu=ds["mu"].values,
        Z=np.stack([ds[k].values for k in names]),
        U=np.stack([ds[k].values for k in SPATIAL_INPUT_NAMES]),
        states=names,
        lap_time=float(a["lap_time_s"]),
        solve_time_s=float(a["solve_time_s"]),
        build_time_s=float(a["build_time_s"]),
        status=str(a["ipopt_status"]),
        success=bool(int(a["success"])),
        iterations=int(a["iterations"]),
        vehicle={"mu": float(a["mu_base"])},
        options={k[len("option_") :]: v for k, v in a.items() if k.startswith("option_")},
    )


__all__ = ["DEEP_SLIDE_BETA", "EXTRA_STARTS", "RELAX_RATE", "SAME_OPTIMUM_S", "SLIDE_BETA",
           "STARTS", "multistart_lap", "other_kinematics", "relaxed_rate",
           "sliding_guess"]  # fmt: skip
