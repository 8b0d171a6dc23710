"""Structure-exploiting backend: the condensed BE-LMPC QP solved in JAX, with a KKT
certificate per instance and DAQP as the fallback.

The condensed QP (:func:`jaxdrift.control.condensed.build_condensed_qp`, index layout in
:mod:`jaxdrift.control.layout`) has a diagonal Hessian ``D`` on ``y = [u (2N), eps (N),
lambda (M), e (6)]``, zero on lambda. Recorded closed-loop QPs end with about 37 active
constraints: lambda bounds, the terminal rows and ``sum(lambda) = 1``, mostly no input
bound or envelope row, in 10-20 % of them one or two steering-rate rows (on 752 QPs of the
first MPC laps on the stadium, mu = 0.6 and 1.0, a rate row binds in 18 %, that of the
last stage in most of them) and, once the car runs at the track's edges (the drift laps of
paper80), a few track rows. Relax the input bounds and the envelope rows (keep the
terminal set, the simplex, the steering-rate and the track rows); then

- ``e >= |r|`` with ``r = G z + g - X lambda`` (the terminal rows, ``G`` their input
  part, ``X`` the safe-set states, ``g`` the free response; ``z = [u, eps]``, ``G`` is
  zero on eps) and ``e`` costs ``0.5 q e^2``, so ``e = |r|`` and the terminal cost is the
  smooth ``0.5 r' Q_e r``;
- with a set ``A`` of steering-rate and track rows held as equalities (``R_A z = c_A``,
  each at one of its bounds; a rate row is ``delta_k - delta_{k-1}``, the first one from
  the last applied steering, a track row ``n_k' p_{k+1}(u) +- eps_k``), ``z = -D_z^{-1}
  (f_z + G' pi + R_A' nu)`` with the terminal multiplier ``pi = Q_e r`` and the row
  multipliers ``nu``; eliminating ``nu`` replaces ``D_z^{-1}`` by the reduced inverse
  ``P = D_z^{-1} - D_z^{-1} R_A' S^{-1} R_A D_z^{-1}`` (``S = R_A D_z^{-1} R_A'``, one row
  per held row), and ``pi = W^{-1} (b - X lambda)`` with ``W = Q_e^{-1} + G P G'`` (6 x
  6) and ``b = g - G P f_z + G D_z^{-1} R_A' S^{-1} c_A``; a slack is positive only where
  a held track row needs it (``f_eps = 0``: a soft row that binds is crossed by
  ``eps = |nu| / q_s``);
- what remains is ``min 0.5 ||C^{-1} (b - X lambda)||^2 + f_lambda' lambda`` over the
  simplex (``W = C C'``): a QP in M variables whose Hessian has rank <= 6.

The set ``A`` is found by an outer active set of fixed shapes (:data:`HELD_SLOTS` slots
of rows, at most :data:`HELD_ITER` inner solves; an ``S`` of a few slots costs a fifth of
what one of N x N did, measured): start with no row; after each inner solve drop the held
row whose multiplier has the most wrong sign, or else add the most violated row (on the
side it crosses), and solve again from the previous lambda support. These rows are thus
the solver's own constraints, with its own multipliers; recorded stadium QPs need one
inner solve (no row binds) or two or three (one or two rate rows).

The input-rate cost (``R_da``, ``R_ddelta``; the ``rate`` field of the condensed QP) couples
each input with its neighbours in time, so the Hessian on u is ``D_u + E' diag(rate) E``
(``E`` the change from one stage to the next, stage 0 from the last applied input):
tridiagonal per input, no longer diagonal. Nothing above needs ``D_z`` diagonal, only
products ``X D_z^{-1}`` of a few rows (the terminal rows' G, the held rows, one vector);
with the cost they are ``X H_z^{-1}``, by the Woodbury identity on ``F = diag(sqrt(rate))
E`` (one Cholesky factor of ``I + F D^{-1} F'``, 2N rows, per QP; :func:`_inverse_rows`).
The inputs stay the decision variables and the layout stays as it is. At zero weight the
correction is an exact zero (the same bits), but the factor costs time: on 8 recorded
paper80 QPs a batch took 4.0 ms at best with ``rate`` zeros against 0.55 ms without, so
the driver sends ``rate = None`` where no instance has a rate cost
(:func:`~jaxdrift.sim.driver.has_rate_cost`) and the default controller runs the graph it
ran before. A dense ``H`` (a full QP condensed by :meth:`DaqpBackend.condense`) is read the same
way: its coupling between consecutive stages of an input is taken as a rate cost, and any
other coupling fails the check below (the fallback then solves it). A trust region on the
steering (``delta_trust``) narrows the input bounds, which are relaxed here: where it
binds, the instance is flagged and solved by the fallback.

That simplex QP is solved by a primal active-set method of fixed shapes (:func:`_simplex`),
started at the best vertex. Its support ``F`` keeps the lifted points ``[V_j; 1]``
(``V = C^{-1} X``) linearly independent, so each step's KKT system is regular: at a
minimiser on ``F`` the index with the most negative reduced gradient ``w_j`` is freed
along the direction that keeps ``F`` stationary (an exact line search, zero curvature
included, stopped by the first support index that reaches zero); elsewhere a Newton step
on ``F`` is taken up to the first blocking index. It is finite without degeneracy and
capped otherwise (``max_iter``); the cap only costs the instance a fallback.

Exactness is checked, not assumed (:func:`kkt_check`): the solution is tested on the FULL
condensed QP, every row and bound. The row multipliers are the solver's (``nu`` on the
held rows, ``pi`` on the terminal rows, the simplex's on the sum row, zero
elsewhere); the bound multipliers are the ones that make stationarity exact, so what they
cannot absorb (a sign no bound allows) is the dual residual, and the complementarity sum
bounds the objective error of a feasible point. A relaxed row that the solution violates
fails the primal check; such instances, and any other that fails, are solved again by
:class:`~jaxdrift.qp.backends.daqp.DaqpBackend` (warm-started from the structured active
sets of earlier steps).

:func:`solve_one` is pure JAX for one instance (no host work: it can sit inside a jitted
step); :func:`batch_solver` is its jitted vmap, compiled once per shape and settings.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.qp.backends.daqp import BatchSolution, DaqpBackend, WarmStarts
from jaxdrift.qp.condense import CondensedQP, hessian_times
from jaxdrift.qp.lanes import COMPILER_OPTIONS, group_rows
from jaxdrift.qp.problem import (
    QPData,
    QPSolution,
    QPStatus,
    failed_solution,
    finish_solution,
    nonfinite_input,
)
from jaxdrift.qp.structure import StageStructure

# The layout of a QP whose structure is not given (the single-track model's BE-LMPC QP):
# states (terminal rows per side), inputs per stage, and states the envelope bounds. With a
# StageStructure the sizes are its own (Sizes.of): any model's QP is solved.
NX, NU, NB = 6, 2, 3

# Acceptance of a structured solution (kkt_check): absolute primal violation, dual
# residual relative to the gradient's scale, complementarity sum relative to max(1, |J|).
PRIMAL_TOL = 1e-9
DUAL_TOL = 1e-9
GAP_TOL = 1e-10
# Optimality test of the simplex active set: reduced gradients above -SIMPLEX_TOL * scale.
SIMPLEX_TOL = 1e-12
MAX_ITER = 64  # simplex active-set iterations (recorded closed-loop QPs: 4 mean, 11 max)
# The outer active set over the steering-rate and track rows: HELD_ITER inner solves at
# most (the first one holds no row), HELD_SLOTS rows held at most; a row enters when
# violated by more than HELD_ADD_TOL (absolute, below PRIMAL_TOL so that what is left
# passes the check) and leaves when its multiplier has the wrong sign by more than
# HELD_DROP_TOL times the gradient's scale.
HELD_ITER = 10
HELD_SLOTS = 8
HELD_ADD_TOL = 1e-11
HELD_DROP_TOL = 1e-12


class Sizes(NamedTuple):
    """Static sizes of a condensed BE-LMPC QP: horizon ``N``, safe-set points ``M``, and the
    model's states ``nx``, inputs ``nu`` and bounded states ``nb``."""

    N: int
    M: int
    nx: int = NX
    nu: int = NU
    nb: int = NB

    @property
    def m(self) -> int:
        return (self.nu + 1) * self.N + self.M + self.nx

    @property
    def il(self) -> int:
        """Where lambda starts: after the inputs and the slacks (``z = [u, eps]``)."""
        return (self.nu + 1) * self.N

    @property
    def it(self) -> int:
        """Where the terminal rows start: after the steering-rate and the two track rows."""
        return 3 * self.N

    @property
    def rows(self) -> int:
        return (3 + self.nb) * self.N + 2 * self.nx + 1

    @property
    def slots(self) -> int:
        """The simplex's support slots: affinely independent points of R^nx are at most
        nx + 1; one more absorbs a point that rounding lets in."""
        return self.nx + 2

    @property
    def layout(self) -> tuple[int, int, int]:
        return self.nx, self.nu, self.nb

    @classmethod
    def of(cls, m: int, rows: int, structure: StageStructure | None = None) -> Sizes:
        """The sizes of a QP with ``m`` variables and ``rows`` general rows, laid out as
        ``structure`` says (None: the single-track model's layout)."""
        if structure is None:
            nx, nu, nb = NX, NU, NB
        else:
            nx, nu = structure.nx, structure.nu
            nb = len(structure.state_idx) // max(structure.N, 1)
        N = (rows - 2 * nx - 1) // (3 + nb)
        sizes = cls(N, m - (nu + 1) * N - nx, nx, nu, nb)
        if N < 1 or sizes.M < 1 or sizes.rows != rows:
            raise ValueError(f"a QP of {m} variables and {rows} rows is no BE-LMPC QP")
        return sizes


class StructuredResult(NamedTuple):
    """One instance's solution (any field may carry a leading batch axis).

    ``y (m,)`` the condensed solution; ``ok`` whether it passed :func:`kkt_check` on the
    full QP; ``iterations`` simplex active-set iterations; ``converged`` whether the
    active set stopped before its cap; ``primal``, ``dual``, ``gap``: the residuals of
    :func:`kkt_check`; ``objective`` ``0.5 y'Hy + f'y + c0``; ``row_mult (k,)`` and
    ``bound_mult (m,)`` the multipliers (positive on an upper side, negative on a lower
    one, DAQP's convention); ``support (M,)`` the lambda support; ``held_solves`` the
    inner solves made by the outer active set over the steering-rate and track rows,
    ``held_rows`` how many of those rows it holds as equalities at the end.
    """

    y: jax.Array
    ok: jax.Array
    iterations: jax.Array
    converged: jax.Array
    primal: jax.Array
    dual: jax.Array
    gap: jax.Array
    objective: jax.Array
    row_mult: jax.Array
    bound_mult: jax.Array
    support: jax.Array
    held_solves: jax.Array
    held_rows: jax.Array


class _Simplex(NamedTuple):
    it: jax.Array
    idx: jax.Array  # (SLOTS,) the support's points, in slots
    used: jax.Array  # (SLOTS,) which slots hold one
    lam: jax.Array  # (SLOTS,) their weights
    stat: jax.Array  # lam minimises the QP on the support's affine hull
    done: jax.Array
    overflow: jax.Array  # a point had to enter with every slot taken


# Support slots: affinely independent points of R^nx are at most nx + 1; one more absorbs a
# point that rounding lets in (Sizes.slots). A support that would grow beyond them ends the
# solve unconverged (fallback).


def _simplex(V, bb, fl, max_iter: int, warm=None):
    """``min 0.5 ||bb - V lam||^2 + fl' lam`` over the simplex, by a primal active set.

    The support is held in ``nx + 2`` slots (``V`` is ``(nx, M)``), so each step solves a
    KKT system of ``nx + 3`` rows whatever ``M`` is (identity rows for empty slots); ``Q = V'V``
    is never formed. ``warm``: ``(idx, used, lam, valid)``, a support to start from where
    ``valid`` (that of the same QP before a held row changed the input space: it
    stays affinely independent, as ``V`` only changes by a linear map); else, or None, the
    best vertex.
    Returns ``(lam (M,), support (M,), mu, iterations, converged, (idx, used, lam))``;
    ``mu`` is the common reduced gradient on the support (the sum row's multiplier is
    ``-mu``).
    """
    M = fl.shape[0]
    SLOTS = V.shape[0] + 2  # Sizes.slots
    f64 = V.dtype
    c = fl - V.T @ bb
    eye = jnp.eye(SLOTS, dtype=f64)
    sl = jnp.arange(SLOTS)
    col2 = jnp.sum(jnp.square(V), axis=0)
    tol = SIMPLEX_TOL * (1.0 + jnp.max(jnp.abs(c)) + jnp.max(col2))
    j0 = jnp.argmin(0.5 * col2 + c).astype(jnp.int32)  # the best vertex
    start = _Simplex(
        jnp.int32(0),
        jnp.zeros(SLOTS, jnp.int32).at[0].set(j0),
        sl == 0,
        (sl == 0).astype(f64),
        jnp.array(True),
        jnp.array(False),
        jnp.array(False),
    )
    if warm is not None:  # not stationary on the new hull: the first step is a Newton step
        idx, used, lam, valid = warm
        given = _Simplex(start.it, idx, used, lam, jnp.sum(used) == 1, start.done, start.overflow)
        start = jax.tree_util.tree_map(lambda a, b: jnp.where(valid, a, b), given, start)

    def gradient(s: _Simplex):
        lam = jnp.where(s.used, s.lam, 0.0)
        VK = V[:, s.idx]
        g = V.T @ (VK @ lam) + c
        uf = s.used.astype(f64)
        return VK, lam, uf, g, jnp.sum(g[s.idx] * uf) / jnp.sum(uf)

    def step(s: _Simplex) -> _Simplex:
        VK, lam, uf, g, mu = gradient(s)
        w = (g - mu).at[s.idx].max(jnp.where(s.used, jnp.inf, -jnp.inf))  # support: inf
        j = jnp.argmin(w).astype(jnp.int32)
        optimal = s.stat & (w[j] >= -tol)
        # KKT matrix of the QP on the support's affine hull
        K = jnp.where(s.used[:, None] & s.used[None, :], VK.T @ VK, 0.0) + eye * (1.0 - uf)[None, :]
        K = jnp.block([[K, uf[:, None]], [uf[None, :], jnp.zeros((1, 1), f64)]])
        vj = V[:, j]
        free_rhs = jnp.concatenate([-(VK.T @ vj) * uf, -jnp.ones(1, f64)])
        newton_rhs = jnp.concatenate([-c[s.idx] * uf, jnp.ones(1, f64)])
        x = jnp.linalg.solve(K, jnp.where(s.stat, free_rhs, newton_rhs))[:SLOTS] * uf
        # at a minimiser: free j along the direction that keeps the support stationary
        # (slope w_j, d_j = 1); elsewhere: the Newton step to the minimiser on the support
        d = jnp.where(s.stat, x, x - lam)
        curv = jnp.sum(jnp.square(VK @ d + jnp.where(s.stat, vj, 0.0)))
        t_max = jnp.where(s.stat, jnp.where(curv > 0.0, -w[j] / curv, jnp.inf), 1.0)
        ratio = jnp.where(s.used & (d < 0.0), lam / -jnp.where(d < 0.0, d, -1.0), jnp.inf)
        i = jnp.argmin(ratio)
        blocked = ratio[i] < t_max
        t = jnp.minimum(t_max, ratio[i])
        t = jnp.where(jnp.isfinite(t), t, 0.0)
        lam = jnp.where(s.stat | blocked, lam + t * d, x)  # a full Newton step lands on x
        used = s.used & ~(blocked & (sl == i))
        free = jnp.argmin(s.used)  # the first empty slot (before i leaves)
        enter = s.stat & (sl == free)
        overflow = s.stat & jnp.all(s.used)
        idx = jnp.where(enter, j, s.idx)
        lam = jnp.where(enter, t, lam)
        used = used | enter
        lam = jnp.where(used, jnp.maximum(lam, 0.0), 0.0)
        new = _Simplex(s.it + 1, idx, used, lam, ~blocked, overflow, overflow)
        kept = s._replace(done=jnp.array(True))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(optimal, a, b), kept, new)

    end = jax.lax.while_loop(lambda s: ~s.done & (s.it < max_iter), step, start)
    _, lam, uf, _, mu = gradient(end)
    lam_full = jnp.zeros(M, f64).at[end.idx].add(lam)
    support = jnp.zeros(M, bool).at[end.idx].max(end.used)
    return lam_full, support, mu, end.it, end.done & ~end.overflow, (end.idx, end.used, lam)


def _hessian_diag(H):
    return H if H.ndim == 1 else jnp.diagonal(H)


def _stage_coupling(H, N: int, nu: int = NU):
    """``(N, nu)`` rate weights read off a dense ``H``: minus its entries between an input
    at stage k-1 and the same input at stage k (zero at stage 0, whose weight is only a
    diagonal term), the way a rate cost couples the stages. Any other coupling is not
    read, and the check on the full QP refuses what it changes."""
    idx = nu * np.arange(N - 1)[:, None] + np.arange(nu)
    return jnp.concatenate([jnp.zeros((1, nu), H.dtype), -H[idx, idx + nu]])


def _inverse_rows(D_z, rate, N: int, nu: int = NU):
    """``X -> X H_z^{-1}`` for rows ``X (k, nz)`` on ``z = [u, eps]``, with ``H_z`` the
    diagonal ``D_z`` plus the input-rate cost ``E' diag(rate) E`` on u (``rate (N, nu)`` or
    None). The cost couples each input with its neighbours in time, so ``H_z`` is
    tridiagonal per input, not diagonal; with ``F = diag(sqrt(rate)) E`` (2N x 2N),
    ``(D + F'F)^{-1} = D^{-1} - D^{-1} F' (I + F D^{-1} F')^{-1} F D^{-1}`` (Woodbury), one
    Cholesky factor of 2N rows per QP. At zero weight ``F = 0`` and the correction is an
    exact zero: the rows are those of the diagonal solver, bit for bit."""
    if rate is None:
        return lambda X: X / D_z[None, :]
    nu_ = nu * N
    E = np.kron(np.eye(N) - np.eye(N, k=-1), np.eye(nu))  # u_k - u_{k-1}, u_{-1} fixed
    F = jnp.sqrt(jnp.maximum(rate, 0.0)).reshape(-1)[:, None] * E
    D_u = D_z[:nu_]
    FD = F / D_u[None, :]
    Mc = jnp.linalg.cholesky(jnp.eye(nu_, dtype=F.dtype) + FD @ F.T)
    MFD = jax.scipy.linalg.cho_solve((Mc, True), FD)

    def rows(X):
        XD = X / D_z[None, :]
        XD_u = XD[:, :nu_]
        return jnp.concatenate([XD_u - (XD_u @ F.T) @ MFD, XD[:, nu_:]], axis=1)

    return rows


def kkt_check(qp: CondensedQP, y, row_mult, mult_rows: tuple[slice, ...] | None = None):
    """KKT residuals of ``y`` and row multipliers ``row_mult`` on the FULL condensed QP.

    ``mult_rows`` (static): the row ranges outside which ``row_mult`` is zero by
    construction, so that ``A'nu`` reads those rows only (``A`` is the batch's largest
    array; the primal check still reads all of it).

    The bound multipliers are chosen to make stationarity exact, ``mu = -(Hy + f + A'nu)``;
    the dual residual is what no bound can absorb (a positive part where ``ub = inf``, a
    negative one where ``lb = -inf``, a row multiplier on a side that is absent), relative
    to the gradient's scale. The gap sums the complementarity products of every bound and
    row; for a feasible ``y`` with sign-correct multipliers it bounds ``J(y) - J*``.

    Returns ``(primal, dual, gap, mu, objective)``.
    """
    f, A, lo, hi, lb, ub = qp.f, qp.Aineq, qp.lo, qp.hi, qp.lb, qp.ub
    Hy = hessian_times(qp, y)
    Ay = A @ y
    objective = 0.5 * y @ Hy + f @ y + qp.c0
    ranges = (slice(None),) if mult_rows is None else mult_rows
    At_nu = sum(A[r].T @ row_mult[r] for r in ranges)
    mu = -(Hy + f + At_nu)

    def violation(v, low, high):
        return jnp.maximum(jnp.max(jnp.maximum(low - v, 0.0)), jnp.max(jnp.maximum(v - high, 0.0)))

    primal = jnp.maximum(violation(Ay, lo, hi), violation(y, lb, ub))
    up, down = jnp.maximum(mu, 0.0), jnp.maximum(-mu, 0.0)
    rup, rdown = jnp.maximum(row_mult, 0.0), jnp.maximum(-row_mult, 0.0)
    wrong = jnp.concatenate(
        [
            jnp.where(jnp.isinf(ub), up, 0.0),
            jnp.where(jnp.isinf(lb), down, 0.0),
            jnp.where(jnp.isinf(hi), rup, 0.0),
            jnp.where(jnp.isinf(lo), rdown, 0.0),
        ]
    )
    scale = 1.0 + jnp.max(jnp.abs(f)) + jnp.max(jnp.abs(Hy)) + jnp.max(jnp.abs(At_nu))
    dual = jnp.max(wrong) / scale

    def slack(a, b):  # distance to a side, zero where it is absent
        return jnp.where(jnp.isfinite(b), jnp.abs(b - a), 0.0)

    gap = (
        jnp.sum(up * slack(y, ub))
        + jnp.sum(down * slack(y, lb))
        + jnp.sum(rup * slack(Ay, hi))
        + jnp.sum(rdown * slack(Ay, lo))
    )
    return primal, dual, gap, mu, objective


class _Held(NamedTuple):
    """The outer active set over the steering-rate and track rows (in :data:`HELD_SLOTS`
    slots: row index, used, on the upper side), and the last inner solution."""

    it: jax.Array  # inner solves made
    held: tuple  # (idx, used, upper) of the last inner solve
    next: tuple  # the set the next inner solve holds
    done: jax.Array  # the last inner solution needs no change of the set
    full: jax.Array  # a row had to enter with every slot taken
    warm: tuple  # the simplex support, to start the next inner solve from
    lam: jax.Array
    support: jax.Array
    mu_s: jax.Array
    pi: jax.Array
    nu: jax.Array  # (3N,) multipliers of the rate and track rows (zero off the held ones)
    u: jax.Array  # z = [u, eps]
    inner_it: jax.Array  # simplex iterations, all inner solves together
    inner_ok: jax.Array  # every inner solve converged


def solve_one(
    qp: CondensedQP,
    N: int,
    M: int,
    max_iter: int = MAX_ITER,
    held_iter: int = HELD_ITER,
    skip=None,
    layout: tuple[int, int, int] = (NX, NU, NB),
) -> StructuredResult:
    """Solve one condensed BE-LMPC QP (no batch axis; ``H`` diagonal ``(m,)`` or dense) and
    check the solution on the full QP (module docstring). Pure JAX, static shapes.

    ``skip`` (bool, traced): make no inner solve (the result is not ``ok``). Under vmap a
    while loop runs until its last lane is done, so a lane whose data is not a QP to solve
    (an instance not under MPC this step) must not iterate; None: the graph without it.
    ``layout``: the model's ``(nx, nu, nb)`` (:attr:`Sizes.layout`)."""
    sz = Sizes(N, M, *layout)
    nx = sz.nx
    nu_, il, ie_n, it = sz.nu * N, sz.il, sz.il + M, sz.it
    f64 = qp.f.dtype
    Dg = _hessian_diag(qp.H)
    f, A = qp.f, qp.Aineq
    X = -A[it : it + nx, il:ie_n]  # safe-set states, one column per point
    g = -qp.lo[it : it + nx]
    q_e = Dg[ie_n:]
    fl = f[il:ie_n]
    # the rows that may be held: steering rate (on u) and track (on u and eps), rows 0..3N-1,
    # on z = [u, eps] (Hessian D_z, diagonal); the terminal rows have no eps part
    nz = nu_ + N
    R, r_lo, r_hi = A[:it, :nz], qp.lo[:it], qp.hi[:it]
    rate = qp.rate
    if qp.H.ndim == 2:  # a dense H (a full QP condensed): its stage coupling is a rate cost
        extra = _stage_coupling(qp.H, N, sz.nu)
        nxt = jnp.concatenate([extra[1:], jnp.zeros_like(extra[:1])])
        Dg = Dg.at[:nu_].add(-(extra + nxt).reshape(-1))
        rate = extra if rate is None else rate + extra
    D_z, f_z = Dg[:nz], f[:nz]
    hinv = _inverse_rows(D_z, rate, N, sz.nu)  # rows times H_z^{-1}
    G_z = A[it : it + nx, :nz]  # the terminal rows' input part (x_N = G u + g)
    GD = hinv(G_z)
    W0 = jnp.diag(1.0 / q_e) + GD @ G_z.T
    b0 = g - GD @ f_z
    eye_r = jnp.eye(HELD_SLOTS, dtype=f64)

    def inner(held, warm):
        """Rows ``held`` as equalities (at ``hi`` on the upper side, else ``lo``):
        ``z = -D_z^{-1} (f_z + G'pi + R_A' nu)``, so W and b take the reduced inverse
        ``D_z^{-1} - D_z^{-1} R_A' S^{-1} R_A D_z^{-1}`` (``S = R_A D_z^{-1} R_A'``, one row
        per slot, identity rows for empty slots)."""
        idx, used, upper = held
        a = used.astype(f64)
        R_A = R[idx] * a[:, None]
        RD = hinv(R_A)
        c_a = jnp.where(upper, r_hi[idx], r_lo[idx]) * a
        L = jnp.linalg.cholesky(RD @ R_A.T + eye_r * (1.0 - a)[None, :])
        tri_s = functools.partial(jax.scipy.linalg.solve_triangular, L, lower=True)
        Kt = tri_s(RD @ G_z.T)
        W = W0 - Kt.T @ Kt
        b = b0 + Kt.T @ tri_s(RD @ f_z + c_a)
        C = jnp.linalg.cholesky(W)
        tri = functools.partial(jax.scipy.linalg.solve_triangular, C, lower=True)
        V, bb = tri(X), tri(b)
        lam, F, mu_s, iters, conv, warm = _simplex(V, bb, fl, max_iter, warm)
        pi = jax.scipy.linalg.solve_triangular(C.T, bb - V @ lam, lower=False)
        g_z = f_z + G_z.T @ pi
        nu_a = -jax.scipy.linalg.cho_solve((L, True), RD @ g_z + c_a) * a
        z = -hinv((g_z + R_A.T @ nu_a)[None, :])[0]
        # a slack is positive where a held track row needs it, else zero (f_eps >= 0)
        z = jnp.concatenate([z[:nu_], jnp.maximum(z[nu_:], 0.0)])
        return lam, F, mu_s, iters, conv, warm, pi, nu_a, z

    def decide(held, nu_a, u, pi):
        """The next held set: drop the held row whose multiplier has the most wrong sign,
        or else add the most violated row (into the first empty slot; ``full`` if there
        is none); ``done`` when neither is left."""
        idx, used, upper = held
        v = R @ u  # u: the inputs and slacks
        over, under = v - r_hi, r_lo - v
        in_set = jnp.zeros(it, bool).at[idx].max(used)
        viol = jnp.where(in_set, -jnp.inf, jnp.maximum(over, under))
        wrong = jnp.where(used, jnp.where(upper, -nu_a, nu_a), -jnp.inf)
        scale = 1.0 + jnp.max(jnp.abs(f_z)) + jnp.max(jnp.abs(G_z.T @ pi))
        s_drop, j_add = jnp.argmax(wrong), jnp.argmax(viol)
        drop = wrong[s_drop] > HELD_DROP_TOL * scale
        add = ~drop & (viol[j_add] > HELD_ADD_TOL)
        free = jnp.argmin(used)
        full = add & jnp.all(used)
        new_used = jnp.where(drop, used.at[s_drop].set(False), used)
        enter = add & ~full
        new_idx = jnp.where(enter, idx.at[free].set(j_add.astype(jnp.int32)), idx)
        new_used = jnp.where(enter, new_used.at[free].set(True), new_used)
        new_upper = jnp.where(enter, upper.at[free].set(over[j_add] > under[j_add]), upper)
        return (new_idx, new_used, new_upper), ~(drop | add), full

    def outer(s: _Held) -> _Held:
        lam, F, mu_s, iters, conv, warm, pi, nu_a, u = inner(s.next, s.warm + (s.it > 0,))
        nxt, done, full = decide(s.next, nu_a, u, pi)
        nu = jnp.zeros(it, f64).at[s.next[0]].add(nu_a)
        return _Held(
            s.it + 1,
            s.next,
            nxt,
            done,
            full,
            warm,
            lam,
            F,
            mu_s,
            pi,
            nu,
            u,
            s.inner_it + iters,
            s.inner_ok & conv,
        )

    # the first pass, no row held, is the plain relaxed solve (the loop body is the
    # only inner solve in the graph: one copy of the simplex to compile)
    slots = (jnp.zeros(HELD_SLOTS, jnp.int32), jnp.zeros(HELD_SLOTS, bool),
             jnp.zeros(HELD_SLOTS, bool))  # fmt: skip
    warm0 = (jnp.zeros(sz.slots, jnp.int32), jnp.zeros(sz.slots, bool),
             jnp.zeros(sz.slots, f64))  # fmt: skip
    start = _Held(
        jnp.int32(0),
        slots,
        slots,
        jnp.array(False),
        jnp.array(False),
        warm0,
        jnp.zeros(M, f64),
        jnp.zeros(M, bool),
        jnp.zeros((), f64),
        jnp.zeros(nx, f64),
        jnp.zeros(it, f64),
        jnp.zeros(nz, f64),
        jnp.int32(0),
        jnp.array(True),
    )
    if skip is not None:
        start = start._replace(done=jnp.asarray(skip))
    end = jax.lax.while_loop(lambda s: ~s.done & ~s.full & (s.it < held_iter), outer, start)
    lam, F, mu_s, pi, nu, z = end.lam, end.support, end.mu_s, end.pi, end.nu, end.u
    converged = end.done & end.inner_ok
    r = G_z @ z + g - X @ lam
    y = jnp.concatenate([z, lam, jnp.abs(r)])
    # row multipliers: nu on the held rows, pi on the terminal side that binds, -mu on the
    # sum row, zero else
    row_mult = jnp.zeros(sz.rows, f64).at[:it].set(nu)
    row_mult = row_mult.at[it : it + nx].set(jnp.minimum(pi, 0.0))
    row_mult = row_mult.at[it + nx : it + 2 * nx].set(jnp.maximum(pi, 0.0))
    row_mult = row_mult.at[it + 2 * nx].set(-mu_s)
    primal, dual, gap, bound_mult, objective = kkt_check(
        qp, y, row_mult, (slice(0, it + 2 * nx + 1),)
    )
    finite = jnp.all(jnp.isfinite(y)) & jnp.isfinite(objective)
    ok = (
        finite
        & converged
        & (primal <= PRIMAL_TOL)
        & (dual <= DUAL_TOL)
        & (gap <= GAP_TOL * jnp.maximum(1.0, jnp.abs(objective)))
    )
    if skip is not None:
        ok = ok & ~jnp.asarray(skip)
    return StructuredResult(
        y,
        ok,
        end.inner_it,
        converged,
        primal,
        dual,
        gap,
        objective,
        row_mult,
        bound_mult,
        F,
        end.it,
        jnp.sum(end.held[1]),
    )


_SOLVERS: dict = {}


def batch_solver(
    N: int,
    M: int,
    max_iter: int = MAX_ITER,
    held_iter: int = HELD_ITER,
    layout: tuple[int, int, int] = (NX, NU, NB),
):
    """The jitted vmap of :func:`solve_one` for sizes ``(N, M)`` and the model's ``layout``
    (``(nx, nu, nb)``): one compiled function per
    static setting (module cache), recompiled by JAX only for a new batch shape. The
    backend calls it on groups of :data:`~jaxdrift.qp.lanes.LANE_WIDTH` instances only
    (:func:`solve_groups`), so that an instance's bits do not depend on the batch."""
    key = (int(N), int(M), int(max_iter), int(held_iter), tuple(int(v) for v in layout))
    if key not in _SOLVERS:
        one = functools.partial(
            solve_one, N=key[0], M=key[1], max_iter=key[2], held_iter=key[3], layout=key[4]
        )
        _SOLVERS[key] = jax.jit(jax.vmap(one), compiler_options=COMPILER_OPTIONS)
    return _SOLVERS[key]


def solve_groups(solver, groups) -> StructuredResult:
    """``solver`` (a :func:`batch_solver`) on each group of ``LANE_WIDTH`` instances, every
    group dispatched before the first result is read; the results as one host batch."""
    out = jax.device_get([solver(g) for g in groups])
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *out)


def _finite_lanes(qp: CondensedQP):
    """Per instance of a batch: no NaN and no infinity but an absent bound (as
    :func:`_finite` judges it on the host)."""
    k = qp.f.shape[0]
    every = lambda a: jnp.all(jnp.isfinite(a).reshape(k, -1), axis=1)  # noqa: E731
    return (
        every(qp.H)
        & every(qp.f)
        & every(qp.Aineq)
        & jnp.all(jnp.concatenate([qp.ub, qp.hi], 1) > -jnp.inf, axis=1)
        & jnp.all(jnp.concatenate([qp.lb, qp.lo], 1) < jnp.inf, axis=1)
    )


def _joined(parts, field: str):
    """One field of a batch handed over as groups (a tuple of :class:`CondensedQP`), the
    groups joined along the instance axis; ``c0`` is given one entry per instance."""
    arrays = [getattr(p, field) for p in parts]
    if arrays[0] is None:
        return None
    if field == "c0":
        arrays = [
            jnp.broadcast_to(jnp.asarray(a, p.f.dtype), p.f.shape[:1])
            for a, p in zip(arrays, parts, strict=True)
        ]
    return arrays[0] if len(arrays) == 1 else jnp.concatenate(arrays)


@jax.jit
def _gather_lanes(parts, rows):
    """``(finite, groups)``: instances ``rows (g, LANE_WIDTH)`` of a lean batch on the
    device (``parts``: its groups, a tuple of :class:`CondensedQP`), with their finiteness
    (:func:`_finite_lanes`), as ``g`` groups; a non-finite instance is replaced by the
    first finite one asked for (its result is not used), as on the host. A small compile
    per batch and row shape; the solver's (the large one) is :func:`batch_solver`'s, shared
    with the host path."""
    qp = CondensedQP(*(_joined(parts, f) for f in CondensedQP._fields))
    flat = rows.reshape(-1)
    finite = _finite_lanes(qp)[flat]
    src = jnp.where(finite, flat, flat[jnp.argmax(finite)]).reshape(rows.shape)
    groups = tuple(
        CondensedQP(*(None if a is None else a[src[g]] for a in qp)) for g in range(rows.shape[0])
    )
    return finite, groups


@jax.jit
def _pick_lanes(parts, rows):
    """Instances ``rows`` of a batch handed over as groups, every field with its values."""
    qp = CondensedQP(*(_joined(parts, f) for f in CondensedQP._fields))
    return CondensedQP(*(None if a is None else a[rows] for a in qp))


COUNT_NAMES = ("solves", "structured", "fallbacks", "flagged", "kkt_failures", "nonfinite")


class JitWarm(NamedTuple):
    """The fallback's warm starts as the fused step carries them (what
    :class:`~jaxdrift.qp.backends.daqp.WarmStarts` holds on the host): ``sense (S, n_con)``
    DAQP sense codes per lane, ``valid (S,)``."""

    sense: jax.Array
    valid: jax.Array


def _daqp_fallback(fallback: DaqpBackend, structure, qp: CondensedQP, back, fresh, sense, valid):
    """DAQP on the lanes ``back`` of the lean batch ``qp`` (numpy), warm-started from
    ``sense``/``valid`` as ``_finish`` does it with the slot's state; returns ``(y, status,
    sense, valid)`` for every lane (zero elsewhere)."""
    back = np.flatnonzero(np.asarray(back, bool))
    S, m = np.shape(qp.f)
    warm = WarmStarts(S, structure)
    warm.sense, warm.valid = np.array(sense, np.int32), np.array(valid, bool)
    sub = CondensedQP(*(None if a is None else np.asarray(a)[back] for a in qp))
    fb = fallback.solve_condensed_batch(sub, back, warm, np.asarray(fresh, bool)[back])
    y, status = np.zeros((S, m)), np.zeros(S, np.int32)
    y[back], status[back] = fb.z, fb.status
    return y, status, warm.sense.astype(np.int32), warm.valid.copy()


def solve_lanes_traced(
    qp: CondensedQP,
    active,
    fresh,
    warm: JitWarm,
    max_iter: int = MAX_ITER,
    held_iter: int = HELD_ITER,
    structure: StageStructure | None = None,
):
    """:meth:`StructuredBackend.solve_condensed_lanes` as a traceable function, for a step
    that is jitted whole (``runs_on = "jit"``), without its fallback.

    ``qp`` is the lean batch of all ``S`` lanes (``H (S, m)``, no ``Gx``), ``active (S,)``
    the lanes to solve, ``fresh (S,)`` those whose warm start no longer applies. Every lane
    is solved in place (no gather: the inactive ones are skipped, see :func:`solve_one`).
    The lanes not certified, ``back``, are left to the host's DAQP
    (:meth:`StructuredBackend.jit_fallback`, ``_finish``'s rules: the same warm starts,
    statuses and counters): a host callback inside the jitted step would keep its
    executable out of the persistent compilation cache, so the step is compiled anew in
    every process.

    Returns ``(y (S, m), status (S,) int32 (-1 where not active or in back), warm, counts
    (6,), back (S,))``, ``counts`` in the order of :data:`COUNT_NAMES` (the fallbacks
    counted as such).
    """
    S, m = qp.f.shape
    sizes = Sizes.of(m, qp.Aineq.shape[1], structure)
    qp = qp._replace(c0=jnp.broadcast_to(jnp.asarray(qp.c0, qp.f.dtype), (S,)))
    finite = _finite_lanes(qp)
    go = active & finite
    one = functools.partial(
        solve_one, N=sizes.N, M=sizes.M, max_iter=max_iter, held_iter=held_iter, layout=sizes.layout
    )
    res = jax.vmap(one)(qp._replace(is_eq=None, Gx=None, gx=None), skip=~go)
    ok = res.ok & go
    # the structured active set is the lane's DAQP working set (as in _finish)
    il = sizes.il
    mult = jnp.concatenate([jnp.zeros((S, m), res.row_mult.dtype), res.row_mult], 1)
    mult = mult.at[:, il : il + sizes.M].set(jnp.where(res.support, 0.0, -1.0))
    sense = jnp.where(mult > 0, 1, jnp.where(mult < 0, 3, 0)).astype(jnp.int32)
    warm = JitWarm(jnp.where(ok[:, None], sense, warm.sense), warm.valid | ok)
    back = active & ~ok
    y = jnp.where(ok[:, None], res.y, 0.0)
    status = jnp.where(ok, int(QPStatus.SOLVED), -1).astype(jnp.int32)
    flagged = back & finite & (res.primal > PRIMAL_TOL)
    counts = jnp.stack(
        [
            jnp.sum(c, dtype=jnp.int32)
            for c in (active, ok, back, flagged, back & finite & ~flagged, active & ~finite)
        ]
    )
    return y, status, warm, counts, back


# Why an instance went to the fallback (StructuredWarmStarts.reason).
STRUCTURED, FLAGGED, KKT_FAILED, NONFINITE = 0, 1, 2, 3


class StructuredWarmStarts:
    """Per-batch state held by the caller: the fallback's :class:`WarmStarts` (``daqp``)
    and what the structured solver did.

    ``counts``: cumulative ``solves`` (instances handed over), ``structured`` (accepted
    from the structured solve), ``fallbacks`` (solved by DAQP instead), and of those
    ``flagged`` (a relaxed envelope row or an input bound binds, or more rows than the
    held set takes: the
    structured solution violates it), ``kkt_failures`` (feasible but not certified: dual
    or complementarity residual above tolerance, or the simplex active set hit its cap)
    and ``nonfinite`` (NaN or inf in the data). ``reason (n_slots,)``: the last outcome of
    each slot (``STRUCTURED``, ``FLAGGED``, ``KKT_FAILED``, ``NONFINITE``).

    The DAQP working set of a slot the structured solver solved is its active set (lambda
    bounds off the support, the held rows, the binding terminal side), so that a
    fallback at the next step starts from the working set the QP last had.
    """

    def __init__(self, n_slots: int, structure: StageStructure | None = None) -> None:
        self.n_slots = int(n_slots)
        self.daqp = WarmStarts(n_slots, structure)
        self.counts = dict.fromkeys(
            ("solves", "structured", "fallbacks", "flagged", "kkt_failures", "nonfinite"), 0
        )
        self.reason = np.zeros(self.n_slots, np.int8)

    def invalidate(self, slots) -> None:
        self.daqp.invalidate(slots)


def _rate_or_none(rate):
    """A rate field as float64 numpy, or None (also for ``np.asarray(None)`` of a copy)."""
    if rate is None or np.asarray(rate).dtype == object:
        return None
    return np.asarray(rate, np.float64)


def _finite(H, f, A, bu, bl) -> np.ndarray:
    """Instances without NaN and without an infinity that is not an absent bound (as
    :meth:`DaqpBackend.solve_condensed_batch` judges them)."""
    k = f.shape[0]
    return (
        np.isfinite(H).reshape(k, -1).all(axis=1)
        & np.isfinite(f).all(axis=1)
        & np.isfinite(A).all(axis=(1, 2))
        & (bu > -np.inf).all(axis=1)
        & (bl < np.inf).all(axis=1)
    )


def _take(qp: CondensedQP, rows) -> CondensedQP:
    """Instances ``rows`` of a batch; ``is_eq`` and ``c0`` may come without a batch axis."""
    single = {"is_eq": 1, "c0": 0}  # their ndim without a batch axis
    return CondensedQP(
        **{
            k: a if a is None or np.ndim(a) <= single.get(k, -1) else np.asarray(a)[rows]
            for k, a in qp._asdict().items()
        }
    )


class StructuredBackend:
    """Solve the condensed BE-LMPC QP with the structured JAX solver, certified by its
    KKT residuals on the full QP; DAQP solves what is not certified (module docstring).

    Args:
        max_iter: simplex active-set iterations before an instance is given up (and
            solved by DAQP); static, part of the compiled function's key.
        held_iter: inner solves of the outer active set over the steering-rate and track
            rows (:data:`HELD_ITER`); likewise static.
        structure: as :class:`DaqpBackend`'s, for :meth:`solve` of a full QP.
        fused: declare ``runs_on = "jit"``: the driver then fuses prepare, this solve
            (:meth:`jit_solve`) and advance into one jitted step and runs many steps per
            call; a step whose QPs need the DAQP fallback ends that call, DAQP solves them
            on the host (:meth:`jit_fallback`) and the driver finishes the step. False: the host
            loop (the solver is JAX, but called between the driver's jitted phases).
        **daqp_options: settings of the fallback :class:`DaqpBackend` (warm starts,
            tolerances, threads).

    Picklable and safe to share between threads; the per-batch state is the caller's
    :class:`StructuredWarmStarts`.
    """

    name = "structured"
    form = "condensed"  # the QP it is handed (see registry.QPBackend)
    runs_on = "host"  # the solver is JAX, but called between two jitted phases
    solves = "batch"
    # (registry.Capabilities)
    takes_structure = True
    lanes_on_device = True
    count_names = COUNT_NAMES

    def __init__(
        self,
        max_iter: int = MAX_ITER,
        structure=None,
        held_iter: int = HELD_ITER,
        fused: bool = False,
        **daqp_options,
    ) -> None:
        for name, v in (("max_iter", max_iter), ("held_iter", held_iter)):
            if int(v) < 1:
                raise ValueError(f"StructuredBackend {name} = {v!r}; allowed: integer >= 1")
        if not isinstance(fused, bool):
            raise ValueError(f"StructuredBackend fused = {fused!r}; allowed: True, False")
        self.max_iter, self.held_iter = int(max_iter), int(held_iter)
        self.fallback = DaqpBackend(structure=structure, **daqp_options)
        if fused:
            self.runs_on = "jit"

    @property
    def fused(self) -> bool:
        return self.runs_on == "jit"

    def __repr__(self) -> str:
        return (
            f"StructuredBackend(max_iter={self.max_iter}, held_iter={self.held_iter}, "
            f"fused={self.fused}, fallback={self.fallback!r})"
        )

    def jit_warm_starts(
        self, n_slots: int, N: int, M: int, structure: StageStructure | None = None
    ) -> JitWarm:
        """The fused step's initial warm starts for ``n_slots`` lanes of QPs of horizon
        ``N`` and ``M`` safe-set points, laid out as ``structure`` (None: the single-track
        model's layout); none valid, as a fresh :class:`WarmStarts`."""
        sizes = (
            Sizes(N, M) if structure is None else Sizes.of(structure.m, structure.n_rows, structure)
        )
        return JitWarm(
            jnp.zeros((n_slots, sizes.m + sizes.rows), jnp.int32), jnp.zeros(n_slots, bool)
        )

    def jit_solve(self, qp: CondensedQP, active, fresh, warm: JitWarm, structure=None):
        """Traceable solve of a lean batch inside the driver's fused step
        (:func:`solve_lanes_traced`); the lanes it returns as ``back`` go to
        :meth:`jit_fallback` on the host."""
        return solve_lanes_traced(qp, active, fresh, warm, self.max_iter, self.held_iter, structure)

    def jit_fallback(self, qp: CondensedQP, y, status, warm: JitWarm, back, fresh, structure=None):
        """The host half of :meth:`jit_solve`: DAQP on the lanes ``back`` of the lean batch
        ``qp`` (host or device arrays), warm-started from ``warm`` as the host path does;
        returns ``(y, status, warm)`` with those lanes filled in, as numpy arrays
        (``structure``: that of the warm starts)."""
        y, status, back = np.array(y), np.array(status), np.asarray(back, bool)
        if back.any():
            data = CondensedQP(
                *(None if a is None else np.asarray(a) for a in qp._replace(Gx=None, gx=None))
            )
            fy, fs, sense, valid = _daqp_fallback(
                self.fallback, structure, data, back, fresh, warm.sense, warm.valid
            )
            y[back], status[back] = fy[back], fs[back]
            warm = JitWarm(
                np.where(back[:, None], sense, np.asarray(warm.sense)),
                np.where(back, valid, np.asarray(warm.valid)),
            )
        else:
            warm = JitWarm(np.asarray(warm.sense), np.asarray(warm.valid))
        return y, status, warm

    def _structure(self, warm) -> StageStructure | None:
        """The QP's layout: the backend's structure, or else that of the warm starts."""
        if self.structure is not None:
            return self.structure
        return getattr(getattr(warm, "daqp", None), "structure", None)

    @property
    def structure(self):
        return self.fallback.structure

    @structure.setter
    def structure(self, value) -> None:
        self.fallback.structure = value

    def warm_starts(
        self, n_slots: int, structure: StageStructure | None = None
    ) -> StructuredWarmStarts:
        """The per-batch state for ``n_slots`` instances (see :class:`StructuredWarmStarts`)."""
        return StructuredWarmStarts(n_slots, structure)

    def solve(self, data: QPData) -> QPSolution:
        """Solve one full :class:`QPData` (condensed by the fallback's JAX condensing)."""
        start = time.perf_counter()
        n = int(np.shape(data.q)[0])
        try:
            if nonfinite_input(data):
                return failed_solution(n, QPStatus.NONFINITE)
            cqp = self.fallback.condense(data)
        except Exception:  # noqa: BLE001  failure is a value (no structure, bad shapes)
            return self.fallback.solve(data)
        return self.solve_condensed(cqp, data, start=start)

    def solve_condensed(
        self, cqp: CondensedQP, data: QPData | None = None, start: float | None = None
    ) -> QPSolution:
        """Solve one condensed instance (no batch axis) and return the FULL ``z`` (``y``
        when ``cqp`` has no ``Gx``), as :meth:`DaqpBackend.solve_condensed`; never raises.
        ``data``: the full QP, on which the objective is then evaluated."""
        start = time.perf_counter() if start is None else start
        one = CondensedQP(*(None if a is None else np.asarray(a)[None] for a in cqp))
        sol = self.solve_condensed_batch(one)
        status, z = QPStatus(int(sol.status[0])), sol.z[0]
        elapsed = time.perf_counter() - start
        if data is not None:
            return finish_solution(data, z, status, int(sol.iterations[0]), elapsed)
        if status != QPStatus.SOLVED or not np.isfinite(z).all():
            bad = status if status != QPStatus.SOLVED else QPStatus.NONFINITE
            return failed_solution(z.shape[0], bad, int(sol.iterations[0]), elapsed)
        y = z[-one.f.shape[1] :]
        host = cqp._replace(H=np.asarray(cqp.H, np.float64), rate=_rate_or_none(cqp.rate))
        Hy = hessian_times(host, y)
        objective = float(0.5 * y @ Hy + np.asarray(cqp.f) @ y + np.asarray(cqp.c0))
        return QPSolution(z, int(status), objective, int(sol.iterations[0]), elapsed)

    def _run(self, qp: CondensedQP, sizes: Sizes, take=None) -> StructuredResult:
        """The compiled batch solver on instances ``take`` of ``qp`` (all: None), in groups
        of ``LANE_WIDTH`` (the last one padded); returns their results (host arrays)."""
        k = qp.f.shape[0] if take is None else len(take)
        take = np.arange(k) if take is None else np.asarray(take, np.intp)
        c0 = np.broadcast_to(np.asarray(qp.c0, np.float64), (qp.f.shape[0],))
        fields = (qp.H, qp.f, qp.Aineq, qp.lo, qp.hi, qp.lb, qp.ub, c0)
        host = [np.asarray(a, np.float64) for a in fields]
        rate = _rate_or_none(qp.rate)
        groups = []
        for rows in group_rows(take):
            H, f, A, lo, hi, lb, ub, c = (a[rows] for a in host)
            groups.append(
                CondensedQP(
                    H=H,
                    f=f,
                    Aineq=A,
                    lo=lo,
                    hi=hi,
                    is_eq=None,
                    lb=lb,
                    ub=ub,
                    Gx=None,
                    gx=None,
                    c0=c,
                    rate=None if rate is None else rate[rows],
                )
            )
        res = solve_groups(
            batch_solver(sizes.N, sizes.M, self.max_iter, self.held_iter, sizes.layout), groups
        )
        return jax.tree_util.tree_map(lambda a: a[:k], res)

    def solve_condensed_batch(
        self, cqp: CondensedQP, slots=None, warm: StructuredWarmStarts | None = None, fresh=None
    ) -> BatchSolution:
        """Solve ``k`` condensed instances; the contract of
        :meth:`DaqpBackend.solve_condensed_batch` (lean batch: ``H (k, m)``, ``Gx = gx =
        None``; ``z`` is then ``y``); never raises.

        Each instance is solved by the structured solver; those it does not certify go to
        DAQP (warm-started per slot from ``warm.daqp``). In the result, ``tries`` is 1 for
        an accepted structured solution and ``1 +`` DAQP's tries for a fallback,
        ``iterations`` adds the simplex iterations and DAQP's, ``warm`` is DAQP's (false
        for a structured solution) and ``solve_time_s`` shares the batch call's wall
        time among the instances and adds the fallback's. ``warm.counts`` accumulates the
        outcomes (:class:`StructuredWarmStarts`).
        """
        start = time.perf_counter()
        f = np.asarray(cqp.f, np.float64)
        k, m = f.shape
        A = np.asarray(cqp.Aineq, np.float64)
        H = np.asarray(cqp.H, np.float64)
        bu = np.concatenate([np.asarray(cqp.ub, np.float64), np.asarray(cqp.hi, np.float64)], 1)
        bl = np.concatenate([np.asarray(cqp.lb, np.float64), np.asarray(cqp.lo, np.float64)], 1)
        finite = _finite(H, f, A, bu, bl)
        try:
            sizes = Sizes.of(m, A.shape[1], self._structure(warm))
        except ValueError:
            sizes = None
        res = None
        if sizes is not None and finite.any():
            # non-finite instances are replaced by a finite one for the JAX call
            src = np.where(finite, np.arange(k), np.flatnonzero(finite)[0])
            res = self._run(cqp, sizes, src)
        expand = None if cqp.Gx is None else (cqp.Gx, cqp.gx)
        return self._finish(
            res,
            finite,
            sizes,
            m,
            A.shape[1],
            lambda rows: _take(cqp, rows),
            slots,
            warm,
            fresh,
            expand,
            start,
        )

    def solve_condensed_lanes(
        self, qp, lanes, warm: StructuredWarmStarts | None = None, fresh=None
    ) -> BatchSolution:
        """:meth:`solve_condensed_batch` for a batch that stays on the JAX side.

        ``qp`` is the lean batch of every lane as JAX arrays (what the driver's prepare
        phase returns, ``H (S, m)``, no ``Gx``), or that batch as its groups of lanes (a
        list of such batches, joined in order), and ``lanes (k,)`` the lanes to solve,
        which are also their slots in ``warm``. The instances are gathered, checked for
        non-finite data and solved on the device in groups of ``LANE_WIDTH`` (the last one
        padded with the first lane asked for); only the solution (``y``, multipliers,
        flags: ~2.4 KB per instance) comes to the host, and the QP itself (``Aineq`` alone
        is 147 KB per instance) only for the instances sent to the DAQP fallback. The
        compiled solver is the host path's, and the result is that of
        :meth:`solve_condensed_batch` on ``qp[lanes]`` bit for bit.
        """
        start = time.perf_counter()
        lanes = np.asarray(lanes, np.intp)
        parts = (qp,) if isinstance(qp, CondensedQP) else tuple(qp)
        m, n_rows = int(parts[0].f.shape[1]), int(parts[0].Aineq.shape[1])
        lean = tuple(p._replace(is_eq=None, Gx=None, gx=None) for p in parts)
        try:
            sizes = Sizes.of(m, n_rows, self._structure(warm))
        except ValueError:  # no BE-LMPC QP: the host path (DAQP alone) decides
            host = CondensedQP(
                *(
                    None if a is None else np.asarray(a)
                    for a in jax.device_get(_pick_lanes(parts, jnp.asarray(lanes)))
                )
            )
            return self.solve_condensed_batch(host, lanes, warm, fresh)
        k = len(lanes)
        finite, picked = _gather_lanes(lean, jnp.asarray(group_rows(lanes)))
        solver = batch_solver(sizes.N, sizes.M, self.max_iter, self.held_iter, sizes.layout)
        res = solve_groups(solver, picked)
        finite = np.asarray(jax.device_get(finite)[:k], bool)
        res = jax.tree_util.tree_map(lambda a: a[:k], res)

        def fetch(back):
            return CondensedQP(
                *(
                    None if a is None else np.asarray(a)
                    for a in jax.device_get(_pick_lanes(parts, jnp.asarray(lanes[back])))
                )
            )

        return self._finish(
            res if finite.any() else None,
            finite,
            sizes,
            m,
            n_rows,
            fetch,
            lanes,
            warm,
            fresh,
            None,
            start,
        )

    def _finish(
        self,
        res,
        finite,
        sizes,
        m: int,
        n_rows: int,
        fetch,
        slots,
        warm,
        fresh,
        expand,
        start: float,
    ) -> BatchSolution:
        """The batch's answer from the structured results ``res`` (host arrays; None: no
        structured solve was made): accepted solutions, DAQP on the others (``fetch(rows)``
        gives their QPs as numpy), warm starts and counters; ``expand = (Gx, gx)`` turns
        ``y`` into the full ``z`` (None: ``z`` is ``y``)."""
        k = len(finite)
        n_con = m + n_rows
        ok = np.zeros(k, bool)
        reason = np.where(finite, KKT_FAILED, NONFINITE).astype(np.int8)
        Y = np.zeros((k, m))
        iterations = np.zeros(k, np.int64)
        if res is not None:
            ok = np.asarray(res.ok, bool) & finite
            Y[ok] = np.asarray(res.y)[ok]
            iterations[:] = np.where(finite, np.asarray(res.iterations), 0)
            flagged = np.asarray(res.primal) > PRIMAL_TOL
            reason = np.where(
                ok, STRUCTURED, np.where(~finite, NONFINITE, np.where(flagged, FLAGGED, KKT_FAILED))
            ).astype(np.int8)
        status = np.where(ok, int(QPStatus.SOLVED), int(QPStatus.OTHER)).astype(np.int32)
        tried = finite & (sizes is not None)  # a structured solve was made
        tries = tried.astype(np.int32)
        warm_flag = np.zeros(k, bool)
        times = np.zeros(k)
        use_warm = warm is not None and slots is not None
        if use_warm:
            slots = np.asarray(slots, dtype=np.intp)
            dw = warm.daqp
            if dw.sense is None or dw.sense.shape[1] != n_con:
                dw.sense = np.zeros((dw.n_slots, n_con), np.int32)
                dw.valid[:] = False
            if ok.any():  # the structured active set is the slot's DAQP working set
                mult = np.concatenate([np.zeros((k, m)), np.asarray(res.row_mult)], 1)
                il = sizes.il
                mult[:, il : il + sizes.M] = np.where(np.asarray(res.support), 0.0, -1.0)
                sense = np.where(mult > 0, 1, np.where(mult < 0, 3, 0)).astype(np.int32)
                dw.sense[slots[ok]] = sense[ok]
                dw.valid[slots[ok]] = True
        times += (time.perf_counter() - start) / max(k, 1)
        back = np.flatnonzero(~ok)
        if back.size:
            sub = fetch(back)
            fb = self.fallback.solve_condensed_batch(
                sub,
                None if not use_warm else slots[back],
                warm.daqp if use_warm else None,
                None if fresh is None else np.asarray(fresh, bool)[back],
            )
            status[back] = fb.status
            iterations[back] += fb.iterations
            tries[back] += fb.tries
            warm_flag[back] = fb.warm
            times[back] += fb.solve_time_s
            fz = fb.z[:, -m:] if sub.Gx is not None else fb.z
            Y[back] = fz
        if expand is None:
            z = Y
        else:
            Gx, gx = np.asarray(expand[0], np.float64), np.asarray(expand[1], np.float64)
            z = np.concatenate([np.einsum("kij,kj->ki", Gx, Y[:, : Gx.shape[-1]]) + gx, Y], 1)
            z[status != int(QPStatus.SOLVED)] = 0.0
        if use_warm:
            warm.reason[slots] = reason
            c = warm.counts
            c["solves"] += k
            c["structured"] += int(ok.sum())
            c["fallbacks"] += int(back.size)
            c["flagged"] += int(np.sum(reason == FLAGGED))
            c["kkt_failures"] += int(np.sum(reason == KKT_FAILED))
            c["nonfinite"] += int(np.sum(reason == NONFINITE))
        return BatchSolution(z, status, iterations, tries, warm_flag, times)
