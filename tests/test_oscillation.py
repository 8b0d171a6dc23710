"""The plan readings of jaxdrift.analysis.oscillation: hand-built plan sequences for a
zigzagging plan and for a receding-horizon conflict, and the reading of a real QP."""

import jax.numpy as jnp
import numpy as np

import jaxdrift
from jaxdrift.analysis.oscillation import (
    PlanRecorder,
    PlanTrace,
    lap_summary,
    plan_measures,
    read_plan,
    speed_error,
)
from jaxdrift.control.layout import layout
from jaxdrift.qp import QPData, QPStatus, get_backend
from jaxdrift.sim import kernels

RATE = 0.05  # rad per step
K_QP = 400  # the follower step of the recorded QP


def _trace(U, delta_prev, lap=None):
    T, N = U.shape[:2]
    z = np.zeros((T, N))
    return PlanTrace(
        X=np.zeros((T, N + 1, 6)),
        U=U,
        delta_prev=np.asarray(delta_prev),
        rate=np.full(T, RATE),
        dv_dbeta=z,
        dv_ddelta=z,
        status=np.zeros(T, int),
        sample=np.arange(T),
        lap=np.zeros(T, int) if lap is None else lap,
    )


def test_a_plan_that_zigzags_at_the_limit_is_read_as_such():
    """Each plan: first move +rate, second -rate, and the next plan does what it said."""
    T, N = 6, 5
    applied = 0.025 * (-1.0) ** np.arange(T + 1)  # the loop's steering, reversing each step
    U = np.zeros((T, N, 2))
    for t in range(T):
        # from applied[t], move to applied[t+1] now, back next step, and so on
        U[t, :, 1] = applied[t + 1] * (-1.0) ** np.arange(N)
    m = plan_measures(_trace(U, applied[:T]))
    assert m["zigzag"].all()
    assert not m["overturned"].any()  # each next plan follows the plan before
    np.testing.assert_allclose(m["plan_reversals"], 1.0)


def test_smooth_plans_overturned_by_the_next_one_are_a_conflict_not_a_zigzag():
    """Each plan: one move at the limit, then hold the opposite course slowly; the next
    plan reverses the intended second move (first move against it)."""
    T, N = 6, 5
    applied = 0.025 * (-1.0) ** np.arange(T + 1)
    U = np.zeros((T, N, 2))
    for t in range(T):
        step = applied[t + 1] - applied[t]
        # after the first move, keep moving the same way, slowly
        U[t, :, 1] = applied[t + 1] + 0.2 * step * np.arange(N)
    m = plan_measures(_trace(U, applied[:T]))
    assert not m["zigzag"].any()
    assert m["overturned"][:-1].all() and not m["overturned"][-1]
    s = lap_summary(_trace(U, applied[:T]), m)
    assert s["overturned"][0] == 1.0 and s["zigzag"][0] == 0.0


def _qp(kinematics):
    vp = jaxdrift.VehicleParams.of(mu=0.6, kinematics=kinematics)
    cp, track = jaxdrift.ControllerParams(), jaxdrift.paper80()
    X, S, U = kernels.follower_trajectory(
        jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0]), vp, cp, track, 420
    )
    # step 400 is in paper80's first curve (on the straight before it, sideslip, steering
    # and lateral force are zero, and so are the speed's sensitivities to them)
    qp = kernels.follower_mpc_problem(
        K_QP, X, S, U, kernels.follower_safe_set(X, S, 440), vp, cp, track
    )[0]
    return QPData(*(np.asarray(a) for a in qp)), U, cp


def test_read_plan_takes_the_plan_and_the_linearisation_off_a_real_qp():
    data, U, cp = _qp("exact")
    rec = PlanRecorder(get_backend("clarabel"))
    sol = rec.solve(data)
    assert sol.status == QPStatus.SOLVED and len(rec.steps) == 1
    Xp, Up, d_prev, rate, dv_db, dv_dd, status = read_plan(data, sol)
    lay = layout(cp)
    np.testing.assert_array_equal(Up.ravel(), sol.x[lay.iu : lay.ie])
    np.testing.assert_array_equal(Xp.ravel(), sol.x[: lay.iu])
    assert np.isclose(d_prev, float(U[K_QP - 5, 1]), rtol=0, atol=1e-15)  # (lo + hi) / 2
    assert np.isclose(rate, cp.ddelta_max * cp.Ts)
    tr = rec.trace()
    assert tr.U.shape == (1, cp.N, 2) and tr.lap[0] == -1 and status == 0
    # the exact speed equation ties the next speed to sideslip and steering; the paper's
    # v_dot = a_x to neither
    assert np.all(np.abs(dv_db) > 1e-3) and np.all(np.abs(dv_dd) > 1e-4)
    paper, _, _ = _qp("paper")
    _, _, _, _, db_paper, dd_paper, _ = read_plan(paper, get_backend("clarabel").solve(paper))
    assert np.abs(db_paper).max() < 1e-12 and np.abs(dd_paper).max() < 1e-12


def test_plans_that_follow_a_flipping_speed_gain_are_read_as_such():
    """The first move always has the sign of the first stage's dv/ddelta, which changes
    sign with every reversal: along_gain, gain_flip and flip_when_reversing are 1; a gain
    of one sign throughout flips never, and a plan against it is not along it."""
    T, N = 8, 5
    applied = 0.025 * (-1.0) ** np.arange(T + 1)
    U = np.zeros((T, N, 2))
    U[:, :, 1] = applied[1:, None]
    gain = np.sign(applied[1:] - applied[:-1])[:, None] * np.full((T, N), 0.03)
    tr = _trace(U, applied[:T])._replace(dv_ddelta=gain)
    s = lap_summary(tr)
    for name in ("along_gain", "gain_flip", "reverses", "flip_when_reversing"):
        assert s[name][0] == 1.0, name
    steady = tr._replace(dv_ddelta=np.full((T, N), 0.03))
    s = lap_summary(steady)
    assert s["gain_flip"][0] == 0.0 and s["flip_when_reversing"][0] == 0.0
    assert s["along_gain"][0] == 0.5  # half the moves go up, half down


def test_speed_error_reads_a_plan_that_promises_speed_its_inputs_do_not_give():
    vp = jaxdrift.VehicleParams.of(mu=0.6, kinematics="exact")
    cp = jaxdrift.ControllerParams(N=5)
    T, N = 2, 5
    U = np.zeros((T, N, 2))
    U[:, :, 0], U[:, :, 1] = 0.5, 0.05
    X = np.zeros((T, N + 1, 6))
    X[:, 0, 3] = 5.0
    for k in range(N):  # the model's own rollout: nothing promised
        X[:, k + 1] = np.asarray(
            vp.model.step(jnp.asarray(X[0, k]), jnp.asarray(U[0, k]), vp, cp.Ts, cp.n_substeps)
        )
    X[1, -1, 3] += 0.5  # the second plan predicts 0.5 m/s more at the end
    tr = _trace(U, np.zeros(T))._replace(X=X)
    np.testing.assert_allclose(speed_error(tr, vp, cp, signed=True), [0.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(speed_error(tr, vp, cp), [0.0, 0.5], atol=1e-9)
