"""BE-LMPC pieces: QP assembly vs its own constraints and an independent solver, safe set
across the finish line, heading alignment, envelope and acceptance rules, and a short
closed loop on a small track."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.control.lmpc import envelope, layout, unpack
from jaxdrift.control.safe_set import align_heading, select_lap
from jaxdrift.qp import QPData, QPStatus, solve_qp
from jaxdrift.sim import kernels
from jaxdrift.sim.laps import _SafeSet, lap_acceptance, next_eta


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
    """Overhang continues the lap: arc length, heading and cost-to-go carry on smoothly,
    so the selected terminal window and its cost never jump as the query crosses L."""
    vp, cp, track, X, S, U = setup
    L = 6.0  # pretend lap length so the 400-sample run holds a lap end + overhang
    end = int(np.searchsorted(S, L))
    lap_start, lap_end = [0, end], [end]
    ss = _SafeSet(cp, 420)
    ssX, sig, Q, count = (np.asarray(a) for a in ss.build([0], X, S, lap_start, lap_end, L, 400))
    n = int(count[0])
    assert n == end + cp.N + cp.n_ss
    assert np.all(np.diff(sig[0, :n]) > 0) and np.all(np.diff(Q[0, :n]) == -1)
    assert Q[0, end - 1] == 0 and Q[0, end] == -1
    prev = None
    for q in np.linspace(L - 0.5, L + 0.5, 41):
        Xs, Qt, start = select_lap(ssX[0], sig[0], Q[0], n, q, 0.0, cp.n_ss)
        assert np.array_equal(np.asarray(Qt), np.arange(cp.n_ss - 1, -1, -1.0))
        if prev is not None:
            assert 0 <= int(start) - prev <= 1  # window slides by at most a sample
        prev = int(start)


def test_heading_alignment():
    for k in range(-3, 4):
        psi = 0.3 + 2 * math.pi * k
        assert abs(float(align_heading(psi, 0.3 + 4 * math.pi + 0.2)) - (0.3 + 4 * math.pi)) < 1e-12
    # nearest turn even when the query is almost half a turn away
    assert abs(float(align_heading(0.0, 2 * math.pi + 3.0)) - 2 * math.pi) < 1e-12


def test_envelope_and_eta_rules():
    cp = jaxdrift.ControllerParams()
    b0, bm, r0, rm = (float(v) for v in (cp.beta0, cp.beta_max, cp.r0, cp.r_max))
    for eta in (0.0, 0.4, 1.0):
        b, r = envelope(eta, 0, cp)
        assert np.isclose(b, b0 + eta * (bm - b0)) and np.isclose(r, r0 + eta * (rm - r0))
        b, r = envelope(eta, 1, cp)  # grip: beta held, r adaptive
        assert np.isclose(b, b0) and np.isclose(r, r0 + eta * (rm - r0))
        b, r = envelope(eta, 2, cp)  # fixed envelope
        assert np.isclose(b, b0) and np.isclose(r, r0)
    eta, seq = 0.0, []
    for ok in (True,) * 6 + (False, True):
        eta = next_eta(eta, ok, cp)
        seq.append(round(eta, 10))
    assert seq == [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 0.9, 1.0]
    assert next_eta(0.05, False, cp) == 0.0


def test_acceptance_rules():
    cp = jaxdrift.ControllerParams()
    X = np.zeros((10, 6))
    ok = dict(e_y=np.full(10, 0.5), fail_fraction=0.0, rho_peak=0.9, X=X, half_width=0.75, cp=cp)
    assert lap_acceptance(**ok) == (True, "")
    assert lap_acceptance(**{**ok, "e_y": np.full(10, 0.7699)})[0]  # margin -0.0199 passes
    bad = {
        "track margin": {"e_y": np.full(10, 0.78)},
        "solver failures": {"fail_fraction": 0.16},
        "utilisation": {"rho_peak": 1.09},
        "non-finite": {"X": np.full((10, 6), np.nan)},
    }
    for word, change in bad.items():
        accepted, reason = lap_acceptance(**{**ok, **change})
        assert not accepted and word in reason


def test_short_closed_loop_learns_on_a_small_track():
    """Initial laps plus two learning laps on a 17 m stadium: accepted and faster."""
    from jaxdrift.sim.laps import run_laps
    from jaxdrift.track import track_from_segments

    r = 1.5
    track = track_from_segments([4.0, math.pi * r, 4.0, math.pi * r], [0.0, 1 / r, 0.0, 1 / r],
                                name="stadium")  # fmt: skip
    res = run_laps(jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), track, n_laps=4)
    assert res.failed == ""
    assert res.accepted.all(), res.reject_reason
    assert res.lap_time[2] < 0.9 * res.lap_time[1]  # learning lap beats the follower
    assert res.lap_time[3] < res.lap_time[2]
    mpc = res.mode == 1
    assert mpc.sum() > 100 and np.all(res.qp_status[mpc] == QPStatus.SOLVED)
    # consecutive laps: each starts where the last one crossed the line
    assert np.array_equal(res.lap_start[1:], res.lap_end[:-1])
    assert np.isclose(res.lap_time.sum(), (res.s_unwrapped.shape[0] - 1) * 0.05, atol=0.05)
