"""Minimum-time flying lap of the plant model: multiple shooting over arc length, IPOPT.

Transcription. The lap is cut into ``N`` intervals whose ends include every segment
joint, so the centreline curvature is constant inside an interval and RK4 never steps
across a curvature jump. On each interval the inputs are held (zero-order hold, as the
closed loop holds them over a control period): the applied longitudinal force ``Fx`` and
the steering angle ``delta``. The curvilinear state (``[e_y, e_psi, v, r, beta, t]`` for
the single-track model, with a model's further states before ``t``:
:func:`jaxdrift.bound.model.spatial_state_names`) is carried from node to node by
``substeps`` RK4 steps in ``s`` of :func:`jaxdrift.bound.model.spatial_dynamics`, and the
gaps are equality constraints.

Constraints: ``-right(s) <= e_y <= left(s)`` at the nodes (``|e_y| <= half_width`` on a
constant-width track); ``|delta| <= delta_max``; the steering
rate ``|delta_{k+1} - delta_k| <= ddelta_max`` times the time between the two interval
centres (the closed loop's ``ddelta_max Ts`` for intervals of one period);
``v <= v_max``; eq. 5's limits on ``Fx`` (drive, brake, ``a_d_max m``, ``a_b_max m``,
``mu m g``, and the power limit ``Fx v <= P_max`` at both ends of the interval, so the
plant with ``a_cmd = Fx / m`` applies exactly ``Fx`` throughout); ``v >= v_blend_hi`` so
the low-speed blend stays out of the way. Periodic: every state but time returns to its
start value, and the steering rate wraps across the start line. Objective: lap time. A
state beyond the single-track six starts at, and is bounded by, what the model's
``bound_state_range`` says (0, unbounded by default).

Sideslip. SPEC section 8 bounds neither beta nor r, and with the paper's ``v_dot = a_x``
sliding costs no speed, so the optimum slides far (beyond 80 deg for a moment at low mu).
``|beta| <= beta_guard`` (83 deg) only keeps the NLP away from the singular 90 deg, where
IPOPT stalls; it moves the lap time by under 0.01 % where it binds at all (measured on
paper80 at mu = 0.6 against 1.52 rad). ``envelope=True`` instead applies the controller's
full envelope ``|beta| <= beta_max``, ``|r| <= r_max``: the bound of a lap BE-LMPC could
drive with its envelope fully expanded.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from jaxdrift.bound import model as M
from jaxdrift.params import ControllerParams, VehicleParams
from jaxdrift.vehicle.model import DEFAULT, VehicleModel

# IPOPT's limits per solve, CPU seconds (less sensitive to other jobs than wall time, not
# immune: paper80 took 0.38 s of CPU per iteration at load 6.5 on 2 cores, ~0.1 s idle) and
# wall seconds: measured solves take 3-13 s of CPU (30-150 iterations); one past the limit is
# reported as failed (its bound NaN, with the status) rather than holding a study or a run
# for its full iteration limit; one stopped early by a loaded machine is continued
# (jaxdrift.bound.lap.RESUME_BELOW_ITER).
# Not part of the cache key. Both scale with the mesh (the cost of an iteration does) and
# with ``effort``, which a start far from the optimum asks for (jaxdrift.bound.multistart).
MAX_CPU_S, MAX_WALL_S = 60.0, 300.0
_REFERENCE_MESH = 400


def solve_limits(n_mesh: int, effort: float = 1.0) -> tuple[float, float]:
    """IPOPT's CPU and wall limits (s) for a mesh of ``n_mesh`` intervals."""
    scale = max(1.0, n_mesh / _REFERENCE_MESH) * max(1.0, float(effort))
    return MAX_CPU_S * scale, MAX_WALL_S * scale


@contextmanager
def _interruptible():
    """Ctrl-C during a solve stops it (CasADi ends IPOPT on the KeyboardInterrupt its
    callbacks meet) and is then raised here: CasADi itself swallows it and returns the
    status ``NonIpopt_Exception_Thrown``, which would read as a failed bound."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen = []

    def on_sigint(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if seen:
        raise KeyboardInterrupt


@dataclass(frozen=True)
class BoundOptions:
    """Mesh and solver settings of the minimum-time problem.

    ``n_mesh`` is the requested number of intervals (each segment gets at least
    ``min_per_segment``, so the realised count can be slightly higher); ``substeps`` RK4
    steps per interval; ``envelope`` bounds beta and r by ``ControllerParams.beta_max`` and
    ``r_max``, otherwise ``|beta| <= beta_guard`` (rad) is the only sideslip bound (see the
    module doc).
    """

    n_mesh: int = 400
    substeps: int = 2
    min_per_segment: int = 4
    envelope: bool = False
    beta_guard: float = 1.45
    tol: float = 1e-8
    max_iter: int = 3000

    def key(self) -> dict:
        return asdict(self)


def arc_length_mesh(track, n_mesh: int, min_per_segment: int = 4):
    """Interval ends ``s (N+1,)`` [m] and curvatures ``kappa (N,)`` [1/m] of a lap mesh.

    Segments get intervals in proportion to their length (at least ``min_per_segment``)
    and are split evenly, so every joint is a node.
    """
    lengths = np.asarray(track.seg_length, dtype=np.float64)
    kappas = np.asarray(track.seg_kappa, dtype=np.float64)
    share = n_mesh * lengths / lengths.sum()
    counts = np.maximum(min_per_segment, np.floor(share).astype(int))
    # Hand out what rounding left to the segments that lost most to it.
    for i in np.argsort(counts - share)[: max(0, n_mesh - counts.sum())]:
        counts[i] += 1
    s = [0.0]
    kappa = []
    s0 = np.concatenate([[0.0], np.cumsum(lengths)])
    for i, n in enumerate(counts):
        s.extend(s0[i] + lengths[i] * np.arange(1, n + 1) / n)
        kappa.extend([kappas[i]] * n)
    s = np.asarray(s)
    s[-1] = float(track.length)
    return s, np.asarray(kappa)


def initial_guess(s, kappa, c, mu_int, model: VehicleModel = DEFAULT):
    """Centreline at a constant speed that the tightest corner can about hold; a state
    beyond the single-track six at the model's guess (``bound_state_range``)."""
    k_max = max(float(np.max(np.abs(kappa))), 1e-3)
    v0 = 0.8 * math.sqrt(float(np.min(mu_int)) * c["g"] / k_max)
    N = kappa.shape[0]
    names = M.spatial_state_names(model)
    iz = names.index
    Z = np.zeros((len(names), N + 1))
    Z[iz("v")] = v0
    k_node = np.concatenate([kappa, kappa[:1]])
    Z[iz("r")] = v0 * k_node
    Z[iz("t")] = s / v0
    for name in M.extra_state_names(model):
        Z[iz(name)] = model.bound_state_range(name)[0]
    rolling = c["c_rr"] * c["m"] * c["g"] + c["c_d"] * v0 * v0
    guess = {"Fx": np.full(N, rolling), "delta": (c["lf"] + c["lr"]) * kappa}
    U = np.stack([guess[n] for n in M.SPATIAL_INPUT_NAMES])
    return Z, U


def solve_ocp(
    track,
    vp: VehicleParams,
    cp: ControllerParams | None = None,
    opts: BoundOptions | None = None,
    init: tuple | None = None,
    effort: float = 1.0,
) -> dict:
    """Solve the minimum-time lap; returns plain numpy arrays and solver facts.

    Args:
      track: a :class:`jaxdrift.track.Track` (its friction map, if any, is used).
      vp: one ``VehicleParams`` (not batched; its ``model`` picks the tyre law and the
        speed equation, as in the plant). cp: limits (default ``ControllerParams()``).
      opts: mesh and solver settings. init: optional ``(Z (nz, N+1), U (2, N))`` start.
      effort: multiplies IPOPT's time limits (:func:`solve_limits`).

    Returns a dict with ``s (N+1,)``, ``kappa (N,)``, ``mu (N,)``, ``Z (nz, N+1)``
    (curvilinear states at the nodes, named by ``states``: ``spatial_state_names`` of the
    model, ``nz = 6`` for the single-track model), ``U (2, N)`` (``Fx`` [N], ``delta`` [rad]),
    ``lap_time`` [s], ``solve_time_s``, ``build_time_s``, ``status``, ``success``,
    ``iterations`` and IPOPT's ``timings`` (wall seconds per callback).
    """
    ca = M.import_casadi()
    cp = ControllerParams() if cp is None else cp
    opts = BoundOptions() if opts is None else opts
    c = M.vehicle_constants(vp)
    model = vp.model
    s, kappa = arc_length_mesh(track, opts.n_mesh, opts.min_per_segment)
    N = kappa.shape[0]
    ds = np.diff(s)
    s_mid = 0.5 * (s[:-1] + s[1:])
    mu_int = np.broadcast_to(np.asarray(track.friction(s_mid, c["mu"]), dtype=np.float64), (N,))
    hw = float(track.half_width)
    t_build = time.perf_counter()

    names = M.spatial_state_names(model)
    nz, iz, iu = len(names), names.index, M.input_index
    i_t = iz("t")  # the last: every state before it is periodic

    # One interval: RK4 in s of the curvilinear state with the inputs held.
    z = ca.SX.sym("z", nz)
    u = ca.SX.sym("u", len(M.SPATIAL_INPUT_NAMES))
    prm = ca.SX.sym("p", 3)  # ds, kappa, mu
    h = prm[0] / opts.substeps

    def f(zz):
        delta_, Fx_ = u[iu("delta")], u[iu("Fx")]
        rates, _ = M.spatial_dynamics(ca, zz, delta_, Fx_, prm[1], c, prm[2], model)
        return ca.vertcat(*rates)

    zk = z
    for _ in range(opts.substeps):
        k1 = f(zk)
        k2 = f(zk + 0.5 * h * k1)
        k3 = f(zk + 0.5 * h * k2)
        k4 = f(zk + h * k3)
        zk = zk + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [z, u, prm], [zk]).map(N)

    Zs = ca.MX.sym("Z", nz, N + 1)
    Us = ca.MX.sym("U", len(M.SPATIAL_INPUT_NAMES), N)
    P = ca.DM(np.stack([ds, kappa, mu_int]))
    g, lbg, ubg = [], [], []

    def add(expr, lo, hi):
        g.append(ca.vec(expr))
        n = expr.numel()
        lbg.append(np.broadcast_to(lo, (n,)).astype(float))
        ubg.append(np.broadcast_to(hi, (n,)).astype(float))

    add(step(Zs[:, :N], Us, P) - Zs[:, 1:], 0.0, 0.0)
    add(Zs[:i_t, N] - Zs[:i_t, 0], 0.0, 0.0)
    Fx, delta, v = Us[iu("Fx"), :], Us[iu("delta"), :], Zs[iz("v"), :]
    add(Fx * v[:, :N], -np.inf, c["P_max"])
    add(Fx * v[:, 1:], -np.inf, c["P_max"])
    dt = Zs[i_t, 1:] - Zs[i_t, :N]
    dt_next = ca.horzcat(dt[:, 1:], dt[:, :1])
    d_delta = ca.horzcat(delta[:, 1:], delta[:, :1]) - delta
    rate = float(cp.ddelta_max) * 0.5 * (dt + dt_next)
    add(d_delta - rate, -np.inf, 0.0)
    add(-d_delta - rate, -np.inf, 0.0)
    # The velocity must point along the track for s to be a valid clock.
    add(Zs[iz("e_psi"), :] + Zs[iz("beta"), :], -1.3, 1.3)

    v_lo = max(c["v_blend_hi"], c["v_eps"])
    big = 1e3
    b_b = float(cp.beta_max) if opts.envelope else opts.beta_guard
    r_b = float(cp.r_max) if opts.envelope else big
    box = {
        "e_y": (-hw, hw), "e_psi": (-math.pi / 2, math.pi / 2), "v": (v_lo, float(cp.v_max)),
        "r": (-r_b, r_b), "beta": (-b_b, b_b), "t": (0.0, big),
        **{n: model.bound_state_range(n)[1:] for n in M.extra_state_names(model)},
    }  # fmt: skip
    z_lo = np.array([box[n][0] for n in names], dtype=np.float64)
    z_hi = np.array([box[n][1] for n in names], dtype=np.float64)
    lbz = np.tile(z_lo[:, None], (1, N + 1))
    ubz = np.tile(z_hi[:, None], (1, N + 1))
    ubz[i_t, 0] = 0.0
    if track.has_width_profile:  # the corridor -right(s) <= e_y <= left(s) at every node
        lbz[iz("e_y")] = -np.asarray(track.width_right(s))
        ubz[iz("e_y")] = np.asarray(track.width_left(s))
    weight = mu_int * c["m"] * c["g"]
    f_lo = np.maximum.reduce(
        [np.full(N, -c["F_b_max"]), -weight, np.full(N, -float(cp.a_b_max) * c["m"])]
    )
    f_hi = np.minimum.reduce(
        [np.full(N, c["F_d_max"]), weight, np.full(N, float(cp.a_d_max) * c["m"])]
    )
    dm = float(cp.delta_max)
    lbu = np.stack([{"Fx": f_lo, "delta": np.full(N, -dm)}[n] for n in M.SPATIAL_INPUT_NAMES])
    ubu = np.stack([{"Fx": f_hi, "delta": np.full(N, dm)}[n] for n in M.SPATIAL_INPUT_NAMES])

    # Column-major vec() on both sides keeps variables of one node together.
    w = ca.vertcat(ca.vec(Zs), ca.vec(Us))
    lbx = np.concatenate([lbz.ravel(order="F"), lbu.ravel(order="F")])
    ubx = np.concatenate([ubz.ravel(order="F"), ubu.ravel(order="F")])
    Z0, U0 = initial_guess(s, kappa, c, mu_int, model) if init is None else init
    x0 = np.concatenate([np.asarray(Z0).ravel(order="F"), np.asarray(U0).ravel(order="F")])
    x0 = np.clip(x0, lbx, ubx)
    nlp = {"x": w, "f": Zs[i_t, N], "g": ca.vertcat(*g)}
    cpu_s, wall_s = solve_limits(N, effort)
    solver = ca.nlpsol(
        "bound",
        "ipopt",
        nlp,
        {
            "expand": False,
            "print_time": False,
            "ipopt": {
                "tol": opts.tol,
                "max_iter": opts.max_iter,
                "print_level": 0,
                "sb": "yes",
                "mu_strategy": "adaptive",
                "max_cpu_time": cpu_s,
                "max_wall_time": wall_s,
            },
        },
    )
    build_time = time.perf_counter() - t_build
    t0 = time.perf_counter()
    with _interruptible():
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()
    n_z = nz * (N + 1)
    Z = xs[:n_z].reshape((nz, N + 1), order="F")
    U = xs[n_z:].reshape((len(M.SPATIAL_INPUT_NAMES), N), order="F")
    return dict(
        s=s,
        kappa=kappa,
        mu=mu_int,
        Z=Z,
        U=U,
        states=names,
        lap_time=float(Z[i_t, N]),
        solve_time_s=solve_time,
        build_time_s=build_time,
        status=stats["return_status"],
        success=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        vehicle=c,
        half_width=hw,
        options=opts.key(),
        timings={k: v for k, v in stats.items() if k.startswith("t_wall")},
    )
