"""``min_time_lap``: the minimum-time flying lap of the plant model as a labelled Dataset."""

from __future__ import annotations

import dataclasses
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxdrift.bound import cache as _cache
from jaxdrift.bound.model import (
    SPATIAL_INPUT_NAMES,
    extra_state_names,
    input_index,
    spatial_state_names,
    vehicle_constants,
)
from jaxdrift.bound.ocp import BoundOptions, arc_length_mesh, solve_limits, solve_ocp
from jaxdrift.bound.replay import cartesian_states, plant_inputs, replay_solution
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.vehicle.model import DEFAULT, VehicleModel

# Set to 1 to solve again the cases whose failure is cached (e.g. after a loaded machine).
RETRY_ENV = "JAXDRIFT_BOUND_RETRY"


@jax.jit
def _forces(vp: VehicleParams, x, u, mu):
    one = lambda xx, uu, m: vp.model.diagnostics(xx, uu, eqx.tree_at(lambda p: p.mu, vp, m))  # noqa: E731
    return jax.vmap(one)(x, u, mu)


def _node_forces(vp: VehicleParams, x_nodes, U, mu_nodes) -> dict:
    """The plant's own forces and utilisations at the nodes, each node with the input of
    the interval it starts (the last node closes the lap, so it takes the first one)."""
    u = plant_inputs(np.concatenate([U, U[:, :1]], axis=1), float(vp.m), vp.model)
    out = _forces(vp, jnp.asarray(x_nodes), jnp.asarray(u), jnp.asarray(mu_nodes))
    return {k: np.asarray(v) for k, v in out.items()}


def bound_dataset(track, vp, sol: dict, rep: dict | None, key: str) -> xr.Dataset:
    s, Z, U, mu = sol["s"], sol["Z"], sol["U"], sol["mu"]
    vm = vp.model
    x_nodes = cartesian_states(track, s, Z, vm)
    F = _node_forces(vp, x_nodes, U, np.concatenate([mu, mu[:1]]))
    z = dict(zip(spatial_state_names(vm), Z, strict=True))
    node = {
        "t": ("s", z["t"], "s"), "e_y": ("s", z["e_y"], "m"), "e_psi": ("s", z["e_psi"], "rad"),
        "v": ("s", z["v"], "m/s"), "r": ("s", z["r"], "rad/s"), "beta": ("s", z["beta"], "rad"),
        # a model's further states, as it names them (it gives no units)
        **{n: ("s", z[n], None) for n in extra_state_names(vm)},
        "X": ("s", vm.position(x_nodes)[0], "m"),
        "Y": ("s", vm.position(x_nodes)[1], "m"),
        "psi": ("s", vm.heading(x_nodes), "rad"),
    }  # fmt: skip
    for name, unit in (
        ("rho_f", "1"),
        ("rho_r", "1"),
        ("alpha_f", "rad"),
        ("alpha_r", "rad"),
        ("Fyf", "N"),
        ("Fyr", "N"),
        ("Fzf", "N"),
        ("Fzr", "N"),
    ):
        node[name] = ("s", F[name], unit)
    s_mid = 0.5 * (s[:-1] + s[1:])
    fx, delta = U[input_index("Fx")], U[input_index("delta")]
    # the plant's inputs by name (the model's mapping from the bound's force and steering)
    held = vp.model.inputs_of_force(fx, delta, float(vp.m))
    units = {"a_cmd": "m/s^2", "delta": "rad"}
    interval = {n: (held[n], units.get(n, "")) for n in vp.model.input_names}
    interval.update({
        "Fx": (fx, "N"), "dt": (np.diff(z["t"]), "s"), "mu": (mu, "1"),
        "kappa": (sol["kappa"], "1/m"),
    })  # fmt: skip
    data = {k: (dim, val, {"units": unit} if unit else {}) for k, (dim, val, unit) in node.items()}
    data.update({k: ("s_interval", val, {"units": unit}) for k, (val, unit) in interval.items()})
    attrs = {
        "lap_time_s": sol["lap_time"], "solve_time_s": sol["solve_time_s"],
        "build_time_s": sol["build_time_s"], "ipopt_status": sol["status"],
        "success": int(sol["success"]), "iterations": sol["iterations"],
        "n_intervals": int(U.shape[1]), "track": track.name, "mu_base": sol["vehicle"]["mu"],
        "peak_speed_mps": float(np.max(z["v"])),
        "max_abs_beta_rad": float(np.max(np.abs(z["beta"]))),
        "max_rho_r": float(np.max(F["rho_r"])), "cache_key": key,
        "formulation": _cache.FORMULATION, "start": sol.get("start", "centreline"),
        "resumed": int(sol.get("resumed", 0)),
    }  # fmt: skip
    attrs.update(
        {f"option_{k}": (int(v) if isinstance(v, bool) else v) for k, v in sol["options"].items()}
    )
    if rep is not None:
        gap = rep["max_state_gap"]
        attrs.update(
            replay_lap_time_s=rep["lap_time"],
            replay_lap_time_error=rep["lap_time_error"],
            replay_max_position_gap_m=float(max(gap[vm.index("X")], gap[vm.index("Y")])),
            replay_max_speed_gap_mps=float(gap[vm.index("v")]),
            replay_max_beta_gap_rad=float(gap[vm.index("beta")]),
            replay_max_abs_e_y_m=rep["max_abs_e_y"],
            open_loop_on_track_m=rep["open_loop_on_track_m"],
            open_loop_lap_time_s=rep["open_loop_lap_time"],
            open_loop_max_abs_e_y_m=rep["open_loop_max_abs_e_y"],
        )
    return xr.Dataset(
        data,
        coords={"s": ("s", s, {"units": "m"}), "s_interval": ("s_interval", s_mid, {"units": "m"})},
        attrs=attrs,
    )


def resampled_guess(
    init: xr.Dataset, track, opts: BoundOptions, model: VehicleModel = DEFAULT
) -> tuple:
    """A previous solution interpolated in ``s`` onto this problem's mesh, for ``model``'s
    curvilinear state; a state the solution lacks (another model's) at the model's guess
    (``bound_state_range``)."""
    s, _ = arc_length_mesh(track, opts.n_mesh, opts.min_per_segment)
    s_mid = 0.5 * (s[:-1] + s[1:])
    s_old = init["s"].values
    Z0 = np.stack(
        [
            np.interp(s, s_old, init[k].values)
            if k in init
            else np.full(s.shape, model.bound_state_range(k)[0])
            for k in spatial_state_names(model)
        ]
    )
    U0 = np.stack(
        [
            np.interp(s_mid, init["s_interval"].values, init[k].values, period=float(track.length))
            for k in SPATIAL_INPUT_NAMES
        ]
    )
    return Z0, U0


def case_key(
    track,
    vp: VehicleParams,
    cp: ControllerParams | None = None,
    n_mesh: int = 400,
    substeps: int = 2,
    envelope: bool = False,
) -> str:
    """The cache key of :func:`min_time_lap` for these arguments (equal keys, equal laps)."""
    cp = ControllerParams() if cp is None else cp
    opts = BoundOptions(n_mesh=n_mesh, substeps=substeps, envelope=envelope)
    extra = {"exact_kinematics": vp.model.exact}
    if vp.model.tire != DEFAULT.tire:  # the Fiala's keys stay what they were
        extra["tire"] = vp.model.tire
    if type(vp.model) is not VehicleModel:  # another model's equations (the registered keep theirs)
        extra["model"] = vp.model.name
        extra["states"] = list(vp.model.state_names)
    return _cache.case_key(track, vehicle_constants(vp), cp, {**opts.key(), **extra})


# IPOPT's time limits stand for an iteration budget, and a loaded machine spends more CPU
# per iteration (paper80 at mu = 0.7: 0.38 s per iteration at load 6.5 on 2 cores, ~0.1 s
# idle; it hit the 60 s cap after 158 iterations). A solve stopped by a time limit before
# this many iterations (4x the most a converging solve took here, 150) is continued from
# its last iterate with limits sized by the time per iteration it measured; past it, the
# problem rather than the machine is slow and the failure stands.
RESUME_BELOW_ITER = 600
TIME_LIMITS = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


def _resumed(sol: dict, track, vp, cp, opts) -> dict:
    """``sol`` or, when a time limit stopped it early (:data:`RESUME_BELOW_ITER`), the solve
    continued from its last iterate, given time for the iterations left at the rate the
    first one managed: iterations and solve times summed, ``resumed`` = 1."""
    k = int(sol.get("iterations", 0))
    if sol["success"] or sol.get("status") not in TIME_LIMITS or k >= RESUME_BELOW_ITER:
        return sol
    # The limit that stopped it was spent on k iterations: time for the rest, at that rate,
    # with a margin (the limits scale together, so the CPU one is what it was, k-fold).
    effort = 1.5 * (RESUME_BELOW_ITER - k) / max(k, 1)
    more = solve_ocp(track, vp, cp, opts, init=(sol["Z"], sol["U"]), effort=effort)
    more["iterations"] = k + int(more.get("iterations", 0))
    more["solve_time_s"] += sol["solve_time_s"]
    more["resumed"] = 1
    return more


def min_time_lap(
    track,
    vp: VehicleParams,
    cp: ControllerParams | None = None,
    n_mesh: int = 400,
    substeps: int = 2,
    envelope: bool = False,
    use_cache: bool = True,
    cache_dir=None,
    check_replay: bool = True,
    init: xr.Dataset | None = None,
    retry_failed: bool | None = None,
) -> xr.Dataset:
    """Minimum-time flying lap of the plant model on ``track`` for one vehicle.

    Args:
      track: a ``Track`` (with its friction map, if any). vp: one ``VehicleParams``; its
        ``model`` (tyre law, kinematics) is the one the bound optimises, as the plant's.
      cp: the input, rate and speed limits (default ``ControllerParams()``).
      n_mesh: mesh intervals over the lap (about; see ``BoundOptions``). substeps: RK4
        steps per interval. envelope: also bound beta and r by ``cp.beta_max``/``r_max``.
      use_cache / cache_dir: read and write ``cache_dir`` (default
        ``~/.cache/jaxdrift/bound``, env ``JAXDRIFT_BOUND_CACHE``; ``off`` disables).
      check_replay: replay the inputs through ``plant_step`` (see :mod:`.replay`).
      init: a previous solution to start from (e.g. a coarser mesh or a neighbouring mu),
        interpolated in ``s`` onto this mesh. Without one the start is the centreline at a
        constant speed; should that fail with exact kinematics (IPOPT's restoration phase
        does, on some cases), the solve is repeated from the paper model's solution.
      retry_failed: a failed solve is cached too (its IPOPT status and the time limits it
        ran under in its attrs), so the same case does not fail again at full cost on every
        run; True solves it again (default: ``$JAXDRIFT_BOUND_RETRY`` = 1, else False).

    Returns an ``xarray.Dataset`` over ``s`` (nodes, m) with ``t, v, beta, r, e_y, e_psi,
    X, Y, psi, rho_f, rho_r, ...`` (and a model's further states, by their names) and over
    ``s_interval`` (interval centres) with the held inputs ``a_cmd, delta, Fx``; attrs hold
    ``lap_time_s``, ``solve_time_s``, the IPOPT status, and the replay errors.
    ``success == 0`` marks a solve IPOPT did not finish.
    """
    cp = ControllerParams() if cp is None else cp
    opts = BoundOptions(n_mesh=n_mesh, substeps=substeps, envelope=envelope)
    exact = vp.model.exact
    key = case_key(track, vp, cp, n_mesh, substeps, envelope)
    where = _cache.default_cache_dir() if cache_dir is None else cache_dir
    if retry_failed is None:
        retry_failed = os.environ.get(RETRY_ENV, "") == "1"
    if use_cache:
        hit = _cache.load(key, where)
        if (
            hit is not None
            and (hit.attrs.get("replay_lap_time_s") is not None or not check_replay)
            and (int(hit.attrs.get("success", 0)) or not retry_failed)
        ):
            hit.attrs["from_cache"] = 1
            return hit
    start = None if init is None else resampled_guess(init, track, opts, vp.model)
    sol = _resumed(solve_ocp(track, vp, cp, opts, init=start), track, vp, cp, opts)
    sol["start"] = "given" if init is not None else "centreline"
    if not sol["success"] and init is None and exact:
        paper_vp = dataclasses.replace(vp, model=dataclasses.replace(vp.model, kinematics="paper"))
        paper = min_time_lap(
            track,
            paper_vp,
            cp,
            n_mesh,
            substeps,
            envelope,
            use_cache,
            cache_dir,
            check_replay=False,
        )
        retry = solve_ocp(track, vp, cp, opts, init=resampled_guess(paper, track, opts, vp.model))
        retry["solve_time_s"] += sol["solve_time_s"]
        sol = {**retry, "start": "paper-model solution, after a failed centreline start"}
    rep = None
    if check_replay:
        rep = replay_solution(track, vp, sol["s"], sol["Z"], sol["U"], sol["mu"])
    ds = bound_dataset(track, vp, sol, rep, key)
    ds.attrs["exact_kinematics"] = int(exact)
    ds.attrs["model"] = vp.model.name
    cpu_s, wall_s = solve_limits(opts.n_mesh)
    ds.attrs.update(cpu_limit_s=cpu_s, wall_limit_s=wall_s, solved_at=time.time())
    if use_cache and (sol["success"] or init is None):  # a failure from the default start too
        _cache.save(key, ds, where)
    ds.attrs["from_cache"] = 0
    return ds
