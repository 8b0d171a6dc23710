"""Why the receding horizon cycles: what each step's plan intends, against what the loop did.

``steering_activity`` (:mod:`jaxdrift.analysis.steering`) shows *that* the applied steering
reverses at the rate limit; the plans tell *why*. Each control step's QP solution is a
plan over the horizon; three readings of the plans separate the candidate explanations:

- **the plan zigzags** (``zigzag``): the first steering move (from the last applied
  steering) and the second both at the rate limit, in opposite directions, i.e. the first
  two steering-rate rows active on opposite sides. Then the oscillation is what the
  optimiser asks for under its model, not a conflict between successive plans.
- **the next plan overturns this one** (``overturned``): the first move of the plan at
  step t+1 against the second move the plan at step t intended. A receding-horizon
  conflict (each plan smooth, each next one disagreeing) shows here and not in ``zigzag``.
- **the linearisation** (``dv_dbeta``, ``dv_ddelta``, ``speed_error``): the sensitivity of
  the predicted speed to sideslip and to steering in each stage's affine model (the terms
  the paper's ``v_dot = a_x`` does not have), and how far the plan's predicted speed is
  from the speed the same inputs give through the nonlinear model.
- **the plan follows the linearised speed gain** (``along_gain``, ``gain_flip``): the first
  steering move has the sign of the first stage's ``dv_ddelta`` (the move the affine model
  says buys speed), and that entry changes sign from one step to the next. Where the
  speed's true response to steering is concave (the front tyre's lateral force scrubs
  speed, ``F_yf sin(beta - delta)``), a plan that follows a linear gain overshoots its
  peak, the next linearisation point has the opposite gain and the next plan goes back:
  ``gain_flip`` on the steps where the applied steering reverses. The measurement that
  decides it is an intervention: the same controller with that gain removed
  (``controller.speed_sensitivity = 0``) must not oscillate.

:func:`trace_plans` drives one instance and keeps every plan (a recording wrapper around a
full-QP backend); :func:`plan_measures` and :func:`lap_summary` are plain numpy on what it
returns, so they can be read off any recorded sequence of plans.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.control.layout import NU, NX, Layout
from jaxdrift.qp.problem import QPData, QPSolution

V, BETA, DELTA = 3, 5, 1  # speed and sideslip in the state, steering in the input


class PlanTrace(NamedTuple):
    """Every MPC step's plan of one instance, in the order they were solved (``T`` steps).

    ``X (T, N+1, 6)``, ``U (T, N, 2)``: the QP's predicted states and its inputs (NaN where
    the solve failed); ``delta_prev (T,)``: the steering applied at the step before (rad);
    ``rate (T,)``: the largest steering change per step (rad); ``dv_dbeta (T, N)`` and
    ``dv_ddelta (T, N)``: the entries of each stage's affine model that take sideslip and
    steering to the next speed (m/s per rad); ``status (T,)`` the QP status; ``sample
    (T,)`` the record's sample of each step and ``lap (T,)`` its lap (set by
    :func:`trace_plans`; -1 when unknown).
    """

    X: np.ndarray
    U: np.ndarray
    delta_prev: np.ndarray
    rate: np.ndarray
    dv_dbeta: np.ndarray
    dv_ddelta: np.ndarray
    status: np.ndarray
    sample: np.ndarray
    lap: np.ndarray


class PlanRecorder:
    """A full-QP backend that solves with ``inner`` and keeps, of each solve, the plan and
    the parts of the QP that :func:`plan_measures` reads. For one instance at a time: the
    driver solves its QPs in step order."""

    form, runs_on, solves = "full", "host", "each"

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = f"recorded {getattr(inner, 'name', inner)!s}"
        self.steps: list[tuple] = []

    @property
    def structure(self):
        return getattr(self.inner, "structure", False)

    @structure.setter
    def structure(self, value) -> None:
        self.inner.structure = value

    def solve(self, data: QPData) -> QPSolution:
        sol = self.inner.solve(data)
        self.steps.append(read_plan(data, sol))
        return sol

    def trace(self) -> PlanTrace:
        cols = list(zip(*self.steps, strict=True))
        T = len(self.steps)
        return PlanTrace(*(np.stack(c) for c in cols), np.full(T, -1), np.full(T, -1))


def read_plan(data: QPData, sol: QPSolution) -> tuple:
    """``(X, U, delta_prev, rate, dv_dbeta, dv_ddelta, status)`` of one solved full
    BE-LMPC QP (layout :mod:`jaxdrift.control.layout`)."""
    n, n_eq = np.shape(data.q)[0], np.shape(data.b)[0]
    lay = Layout.from_full_sizes(n, n_eq)
    N = lay.N
    z = np.asarray(sol.x, np.float64)
    X = z[: lay.iu].reshape(N + 1, NX)
    U = z[lay.iu : lay.ie].reshape(N, NU)
    l0, u0 = float(data.l[0]), float(data.u[0])  # the first steering-rate row
    A = np.asarray(data.A)
    kk = np.arange(N)
    row_v = NX * (kk + 1) + V  # the dynamics row of v_{k+1}: v_{k+1} - A_k x_k - B_k u_k
    dv_dbeta = -A[row_v, NX * kk + BETA]
    dv_ddelta = -A[row_v, lay.iu + NU * kk + DELTA]
    return (X, U, 0.5 * (l0 + u0), 0.5 * (u0 - l0), dv_dbeta, dv_ddelta, int(sol.status))


def trace_plans(plant, cp, track, n_laps: int, model=None, backend="daqp", **run_kw):
    """Drive one instance (scalar parameters) and keep every MPC step's plan.

    ``backend``: the QP backend that solves (a name or object; a condensed one is asked
    for its full-QP ``solve``, e.g. ``daqp`` condenses each QP on the host). Returns
    ``(run, trace)``: the driver's :class:`~jaxdrift.sim.driver.BatchRun` and the
    :class:`PlanTrace` with each step's sample and lap.
    """
    from jaxdrift.qp import get_backend
    from jaxdrift.sim.driver import run_batch

    inner = get_backend(backend, form="full") if backend == "daqp" else get_backend(backend)
    rec = PlanRecorder(inner)
    run = run_batch(plant, cp, track, n_laps=n_laps, backend=rec, model=model, **run_kw)
    tr = rec.trace()
    solved_at = np.flatnonzero(np.asarray(run.rec.status[0]) >= 0)
    if len(solved_at) != len(tr.status):
        raise RuntimeError(f"{len(tr.status)} plans for {len(solved_at)} MPC samples")
    starts = np.asarray(run.book.lap_start[0])
    lap = np.searchsorted(starts[1:], solved_at, side="right")
    return run, tr._replace(sample=solved_at, lap=lap)


def plan_measures(tr: PlanTrace, at_limit: float = 0.98, still: float = 1e-4) -> dict:
    """Per-step readings of the plans (module docstring), each ``(T,)``.

    ``zigzag``: the plan's first two steering moves both at ``at_limit`` of the rate limit
    and opposite. ``overturned``: the first move of the next plan opposes the second move of
    this one (the last step: False); moves smaller than ``still`` rad count as no move.
    ``plan_reversals``: the share of the plan's own stages whose steering change reverses
    the stage before's. ``valid``: this step (and, for ``overturned``, the next) solved.
    ``along_gain``: the first move (at least ``still``) has the sign of the first stage's
    ``dv_ddelta`` (``moved``: the steps with such a move). ``gain_flip`` and ``reverses``:
    that entry, and the applied steering's change, change sign from the step before
    (``pair_back``: this step and the one before solved and consecutive, both moved).
    """
    ok = np.asarray(tr.status) == 0
    d = tr.U[:, :, DELTA]
    first = d[:, 0] - tr.delta_prev
    second = d[:, 1] - d[:, 0]
    lim = at_limit * tr.rate
    zigzag = (np.abs(first) >= lim) & (np.abs(second) >= lim) & (first * second < 0)
    moves = np.sign(np.where(np.abs(second) >= still, second, 0.0))
    nxt = np.sign(np.where(np.abs(first) >= still, first, 0.0))
    overturned = np.zeros_like(zigzag)
    overturned[:-1] = nxt[1:] * moves[:-1] < 0
    pair = np.zeros_like(ok)
    pair[:-1] = ok[:-1] & ok[1:] & (np.diff(tr.sample) == 1)
    dd = np.diff(np.concatenate([tr.delta_prev[:, None], d], axis=1), axis=1)
    s = np.sign(np.where(np.abs(dd) >= still, dd, 0.0))
    plan_rev = np.mean(s[:, 1:] * s[:, :-1] < 0, axis=1)
    # the first move against the first stage's linearised speed gain; its sign changes
    gain = np.asarray(tr.dv_ddelta)[:, 0]
    moved = ok & (np.abs(first) >= still)
    along = np.sign(first) * np.sign(gain) > 0
    flip = np.zeros_like(ok)
    flip[1:] = gain[1:] * gain[:-1] < 0
    reverses = np.zeros_like(ok)  # the applied steering's change reverses at this step
    reverses[1:] = first[1:] * first[:-1] < 0
    both = np.zeros_like(ok)
    both[1:] = pair[:-1] & moved[1:] & moved[:-1]
    return {
        "zigzag": zigzag & ok,
        "overturned": overturned & pair,
        "pair": pair,
        "plan_reversals": np.where(ok, plan_rev, np.nan),
        "valid": ok,
        "first_move": first,
        "second_move": second,
        "moved": moved,
        "along_gain": along & moved,
        "gain_flip": flip & both,
        "reverses": reverses & both,
        "pair_back": both,
    }


def speed_error(tr: PlanTrace, model, cp, signed: bool = False) -> np.ndarray:
    """``(T,)``: the largest ``|v|`` difference over the horizon between each plan's
    predicted states and the states its inputs give through the nonlinear ``model`` from
    the same start (m/s): how far the affine models' promise is from the model itself.
    ``signed``: instead, the plan's last predicted speed minus the model's (m/s; positive:
    the plan promises speed its inputs do not give)."""

    def one(X, U):
        def body(x, u):
            x = model.model.step(x, u, model, cp.Ts, cp.n_substeps)
            return x, x

        _, Xn = jax.lax.scan(body, X[0], U)
        if signed:
            return X[-1, V] - Xn[-1, V]
        return jnp.max(jnp.abs(Xn[:, V] - X[1:, V]))

    f = jax.jit(jax.vmap(one))
    X = np.nan_to_num(tr.X)
    U = np.nan_to_num(tr.U)
    out = np.concatenate(
        [np.asarray(f(X[i : i + 256], U[i : i + 256])) for i in range(0, len(X), 256)]
    )
    return np.where(np.asarray(tr.status) == 0, out, np.nan)


def lap_summary(tr: PlanTrace, measures: dict | None = None, extra: dict | None = None) -> dict:
    """Per-lap means of :func:`plan_measures` (``zigzag``, ``overturned`` over the pairs of
    consecutive solved steps, ``plan_reversals``, ``along_gain`` over the steps that moved,
    ``gain_flip`` and ``reverses`` over the consecutive pairs that moved, and
    ``flip_when_reversing``: the share of reversing steps whose gain flipped), the median
    ``|dv_dbeta|`` and ``|dv_ddelta|``, and of any ``extra`` per-step arrays;
    ``{name: {lap: value}}``."""
    m = plan_measures(tr) if measures is None else measures
    cols = {"zigzag": (m["zigzag"], m["valid"]), "overturned": (m["overturned"], m["pair"]),
            "plan_reversals": (m["plan_reversals"], m["valid"]),
            "along_gain": (m["along_gain"], m["moved"]),
            "gain_flip": (m["gain_flip"], m["pair_back"]),
            "reverses": (m["reverses"], m["pair_back"]),
            "flip_when_reversing": (m["gain_flip"], m["reverses"])}  # fmt: skip
    med = {"dv_dbeta": np.median(np.abs(tr.dv_dbeta), axis=1),
           "dv_ddelta": np.median(np.abs(tr.dv_ddelta), axis=1)}  # fmt: skip
    out: dict = {name: {} for name in [*cols, *med, *(extra or {})]}
    for lap in np.unique(tr.lap):
        at = tr.lap == lap
        for name, (a, use) in cols.items():
            sel = at & use
            out[name][int(lap)] = float(np.mean(a[sel])) if sel.any() else float("nan")
        for name, a in {**med, **(extra or {})}.items():
            sel = at & m["valid"]
            out[name][int(lap)] = float(np.nanmedian(a[sel])) if sel.any() else float("nan")
    return out


__all__ = ["PlanRecorder", "PlanTrace", "lap_summary", "plan_measures", "read_plan",
           "speed_error", "trace_plans"]  # fmt: skip
