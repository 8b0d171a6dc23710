"""BE-LMPC pieces: QP assembly vs its own constraints and an independent solver, the safe
set read from the record across the finish line, heading alignment. (The lap rules and
closed-loop runs are in test_loop.py.)"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.control.layout import layout
from jaxdrift.control.lmpc import unpack
from jaxdrift.control.safe_set import align_heading
from jaxdrift.qp import QPData, QPStatus, solve_qp
from jaxdrift.sim import kernels, loop


@pytest.fixture(scope="module")
def setup():
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()

    x0 = jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0])
    X, S, U = kernels.follower_trajectory(x0, vp, cp, track, 400)
    return vp, cp, track, np.asarray(X), np.asarray(S), np.asarray(U)


def _qp_at(setup, k=300):
    vp, cp, track, X, S, U = setup
    X, S, U = jnp.asarray(X), jnp.asarray(S), jnp.asarray(U)
    safe_set = kernels.follower_safe_set(X, S, 420)
    qp, Xw, Uw, sigma_N = kernels.follower_mpc_problem(k, X, S, U, safe_set, vp, cp, track)
    return QPData(*(np.asarray(a) for a in qp)), sigma_N


def test_qp_solution_satisfies_constraints_and_matches_piqp(setup):
    vp, cp, track, X, S, U = setup
    data, _ = _qp_at(setup)
    sol = solve_qp(data, "clarabel")
    ref = solve_qp(data, "piqp")
    assert sol.status == QPStatus.SOLVED and ref.status == QPStatus.SOLVED
    z = sol.x
    tol = 1e-6
    assert np.max(np.abs(data.A @ z - data.b)) < tol
    Cz = data.C @ z
    assert np.all(Cz >= data.l - tol) and np.all(Cz <= data.u + tol)
    assert np.all(z >= data.lb - tol) and np.all(z <= data.ub + tol)
    Xp, Up, eps, lam, eN = unpack(z, cp)
    # linearised dynamics, input, steering-rate and terminal constraints, read back directly
    assert np.isclose(lam.sum(), 1.0) and np.all(lam >= -tol) and np.all(eps >= -tol)
    assert np.all(np.abs(Up[:, 1]) <= float(cp.delta_max) + tol)
    assert np.all(np.abs(np.diff(Up[:, 1])) <= float(cp.ddelta_max * cp.Ts) + tol)
    Xs = -data.C[3 * cp.N : 3 * cp.N + 6, layout(cp).il : layout(cp).ieN].T
    assert np.all(np.abs(Xp[-1] - lam @ Xs) <= eN + tol)
    assert abs(sol.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))
    np.testing.assert_allclose(sol.x[: layout(cp).ie], ref.x[: layout(cp).ie], atol=1e-4)


def test_qp_track_rows_follow_the_corner(setup):
    vp, cp, track, X, S, U = setup
    data, _ = _qp_at(setup, k=330)  # horizon inside the first left-hand corner
    Xp, *_ = unpack(solve_qp(data).x, cp)
    _, e_y = track.project(Xp[1:, 0], Xp[1:, 1])
    assert np.all(np.abs(np.asarray(e_y)) <= float(track.half_width) + 0.05)


def test_stored_lap_is_continuous_across_the_finish_line(setup):
    """The overhang continues a stored lap: as the query crosses L the window read from the
    record slides by at most a sample and its cost-to-go keeps its shape, never jumps."""
    vp, cp, track, X, S, U = setup
    L = 6.0  # pretend lap length so the 400-sample run holds a lap end + overhang
    end = int(np.searchsorted(S, L))
    st = loop.init_state(track, cp, 3, 420)
    rec = st.rec._replace(X=st.rec.X.at[:400].set(X), S=st.rec.S.at[:400].set(S))
    book = st.book._replace(
        lap_start=st.book.lap_start.at[1].set(end), lap_end=st.book.lap_end.at[0].set(end)
    )
    st = st._replace(rec=rec, book=book, plant=st.plant._replace(k=jnp.array(400, jnp.int32)))
    lap0 = jnp.array(0, jnp.int32)
    prev = None
    for q in np.linspace(L - 0.5, L + 0.5, 41):
        Xs, Qt = (
            np.asarray(a)
            for a in loop.record_window(st, lap0, q, 0.0, cp.n_ss, L, vp.model.index("psi"))
        )
        start = int(np.flatnonzero(np.all(X[:, :2] == Xs[0, :2], axis=1))[0])
        assert np.array_equal(Qt, np.arange(cp.n_ss - 1, -1, -1.0))
        assert np.array_equal(Xs[:, :2], X[start : start + cp.n_ss, :2])
        assert start + cp.n_ss <= end + cp.N + cp.n_ss  # never past the overhang
        if prev is not None:
            assert 0 <= start - prev <= 1  # window slides by at most a sample
        prev = start
    assert prev > end - cp.n_ss // 2  # the window did cross into the overhang


def test_heading_alignment():
    for k in range(-3, 4):
        psi = 0.3 + 2 * math.pi * k
        assert abs(float(align_heading(psi, 0.3 + 4 * math.pi + 0.2)) - (0.3 + 4 * math.pi)) < 1e-12
    # nearest turn even when the query is almost half a turn away
    assert abs(float(align_heading(0.0, 2 * math.pi + 3.0)) - 2 * math.pi) < 1e-12
