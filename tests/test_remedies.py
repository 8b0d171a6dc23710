"""The oscillation remedies as controller values (issue 37): an input-rate cost tied to the
last applied input (``R_da``, ``R_ddelta``) and a trust region on the linearisation's
steering (``delta_trust``).

QPs are assembled from a path-follower run on paper80 (as tests/test_structured_qp.py
records them) with a rate cost and a previous input that are not zero, in the full form
(Clarabel's) and the lean condensed form (what the batch solvers are sent), and every
backend's answer is compared with Clarabel's on the full QP. At zero weight and an infinite
trust region the QPs and the structured solver's results are the rate-free ones bit for
bit.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("daqp")

import jaxdrift  # noqa: E402
from jaxdrift.analysis.steering import steering_activity  # noqa: E402
from jaxdrift.control.condensed import build_condensed_qp  # noqa: E402
from jaxdrift.control.layout import layout, stage_structure  # noqa: E402
from jaxdrift.control.lmpc import build_qp, linearize_plan  # noqa: E402
from jaxdrift.qp import QPData, QPStatus, get_backend  # noqa: E402
from jaxdrift.qp.backends import structured as st  # noqa: E402
from jaxdrift.qp.condense import CondensedQP, hessian_times, rate_hessian  # noqa: E402
from jaxdrift.sim import kernels  # noqa: E402
from jaxdrift.sim.driver import has_rate_cost, run_batch  # noqa: E402
from jaxdrift.track import stadium  # noqa: E402

N_RUN = 440  # follower steps: paper80 from s = 0, into its first curve
STEPS = (330, 360, 390, 420)  # four control steps in the curve (the straight has no steering)
REL_OBJ, ABS_U = 1e-8, 1e-6  # agreement with Clarabel (as tests/test_structured_qp.py)
RATE = dict(R_ddelta=40.0, R_da=3.0)


def _cond(*args, **kwargs):
    """The lean condensed QP the batch solvers are sent."""
    return build_condensed_qp(*args, hessian="diagonal", **kwargs)


def _cond_no_rate(*args, **kwargs):
    """As the driver builds it where no instance has a rate cost: no ``rate`` field."""
    return build_condensed_qp(*args, hessian="diagonal", rate_cost=False, **kwargs)


@functools.partial(jax.jit, static_argnames="builder")
def _qp_at(k, cp, vp, track, X, S, U, safe_set, builder):
    """The QP at follower step ``k`` (its plan as warm start, its last input as the previous
    one) and the warm start's inputs. One compile per builder: the parameters are arguments,
    so the tests' controllers (a rate cost, a trust region, the defaults) share it."""
    ss_X, ss_sigma, ss_Q, ss_count = safe_set
    plan = kernels.follower_rollout(
        X[k - 5], S[k - 5] % track.length, U[k - 6, 1], cp.v_follow, vp, cp, track
    )
    Xw, Uw = kernels.warm_start(plan[0], plan[1], False, X[k - 4], vp, cp)

    def select(sig, psi):
        from jaxdrift.control.safe_set import select_local

        return select_local(ss_X, ss_sigma, ss_Q, ss_count, sig, psi, cp.n_ss)

    qp, *_ = kernels.qp_from_warm(
        X[k - 4],
        U[k - 5, 1],
        Xw,
        Uw,
        S[k - 4],
        S[k - 4],
        0.0,
        0,
        select,
        vp,
        cp,
        track,
        builder,
        a_prev=U[k - 5, 0],
    )
    return qp, Uw


def _qps(cp, vp, track, X, S, U, safe_set, builder, warm=False):
    """The QP of each of ``STEPS``, stacked; ``builder`` is build_qp, _cond or _cond_no_rate.
    ``warm``: also the warm starts' inputs ``(steps, N, 2)``, where the model is
    linearised."""
    out = [_qp_at(k, cp, vp, track, X, S, U, safe_set, builder) for k in STEPS]
    qps = [o[0] for o in out]
    stacked = type(qps[0])(
        *(
            None if a[0] is None else np.stack([np.asarray(x) for x in a])
            for a in zip(*qps, strict=True)
        )
    )
    return (stacked, np.stack([np.asarray(o[1]) for o in out])) if warm else stacked


@pytest.fixture(scope="module")
def follower():
    vp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.paper80()
    cp = jaxdrift.ControllerParams()
    X, S, U = kernels.follower_trajectory(
        jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0]), vp, cp, track, N_RUN
    )
    return vp, track, X, S, U, kernels.follower_safe_set(X, S, N_RUN + 20)


def _lean(cqp):
    return cqp._replace(Gx=None, gx=None)


@pytest.fixture(scope="module")
def rate_qps(follower):
    """``(full, lean)`` QPs with the rate cost, and Clarabel's solution of each full QP."""
    vp, track, X, S, U, ss = follower
    cp = jaxdrift.ControllerParams(**RATE)
    full = _qps(cp, vp, track, X, S, U, ss, build_qp)
    cond = _qps(cp, vp, track, X, S, U, ss, _cond)
    clar = get_backend("clarabel")
    refs = [clar.solve(QPData(*(a[j] for a in full))) for j in range(len(STEPS))]
    assert all(r.status == QPStatus.SOLVED for r in refs)
    return full, cond, refs


def _instance(qp, j):
    return type(qp)(*(None if a is None else np.asarray(a)[j] for a in qp))


def _agree(z, ref, full_j, what):
    """``z`` (full decision vector) has Clarabel's objective and inputs on the full QP."""
    lay = layout(jaxdrift.ControllerParams())
    J = float(0.5 * z @ (full_j.P @ z) + full_j.q @ z)
    err = abs(J - ref.objective) / max(1.0, abs(ref.objective))
    assert err <= REL_OBJ, f"{what}: objective off by {err:.1e}"
    np.testing.assert_allclose(
        z[lay.iu : lay.ie], ref.x[lay.iu : lay.ie], rtol=0, atol=ABS_U, err_msg=what
    )


def test_the_rate_cost_is_the_same_in_the_full_and_the_condensed_qp(rate_qps):
    """The full P carries it as a band on u; the condensed form keeps it apart (``rate``)
    and adds the first change's linear part, -R u_prev, to f."""
    full, cond, _ = rate_qps
    lay = layout(jaxdrift.ControllerParams())
    P_u = full.P[0, lay.iu : lay.ie, lay.iu : lay.ie]
    R = np.asarray(cond.rate[0])
    np.testing.assert_allclose(R, np.broadcast_to([RATE["R_da"], RATE["R_ddelta"]], R.shape))
    np.testing.assert_allclose(P_u, np.diag(cond.H[0, : 2 * lay.N]) + rate_hessian(R), rtol=1e-15)
    assert P_u[1, 3] == -RATE["R_ddelta"] and P_u[0, 2] == -RATE["R_da"]
    np.testing.assert_allclose(cond.f[:, :2], full.q[:, lay.iu : lay.iu + 2])
    assert np.all(cond.f[:, 1] != 0.0)  # the previous steering is not zero on these steps


def test_every_backend_agrees_with_clarabel_on_qps_with_a_rate_cost(rate_qps):
    full, cond, refs = rate_qps
    k = len(STEPS)
    N, M = layout(jaxdrift.ControllerParams()).N, layout(jaxdrift.ControllerParams()).M
    structure = stage_structure(N, M)
    lean = _lean(cond)
    daqp = get_backend("daqp", warm_start=False)
    by_daqp = daqp.solve_condensed_batch(lean, np.arange(k), daqp.warm_starts(k))
    sb = get_backend("structured")
    warm = sb.warm_starts(k)
    by_st = sb.solve_condensed_batch(lean, np.arange(k), warm, np.ones(k, bool))
    raw = jax.device_get(st.batch_solver(N, M)(lean._replace(is_eq=None)))
    # the structured solver solves them itself (the rate cost is its own, not a fallback's)
    assert np.asarray(raw.ok).all(), (raw.primal, raw.dual, raw.gap)
    assert warm.counts["fallbacks"] == 0
    full_daqp = get_backend("daqp", structure=structure)
    full_st = get_backend("structured", structure=structure)
    for j in range(k):
        fj, cj = _instance(full, j), _instance(cond, j)

        def expand(y, c=cj):
            return np.concatenate([np.asarray(c.Gx) @ y[: 2 * N] + np.asarray(c.gx), y])

        _agree(expand(by_daqp.z[j]), refs[j], fj, f"daqp batch, QP {j}")
        _agree(expand(by_st.z[j]), refs[j], fj, f"structured batch, QP {j}")
        np.testing.assert_array_equal(by_st.z[j], raw.y[j])
        # one-off solves of the full QP: condensed with its band (a dense H, no rate field)
        for name, be in (
            ("daqp full", full_daqp),
            ("structured full", full_st),
            ("piqp", get_backend("piqp")),
        ):
            sol = be.solve(QPData(*fj))
            assert sol.status == QPStatus.SOLVED, name
            _agree(sol.x, refs[j], fj, f"{name}, QP {j}")
        dense = cj._replace(H=np.diag(cj.H))  # the dense condensed form, rate kept apart
        sol = get_backend("daqp").solve_condensed(dense)
        _agree(sol.x, refs[j], fj, f"daqp condensed, QP {j}")
    # the structured solver reads a dense H's stage coupling as a rate cost and certifies it
    dense_st = jax.device_get(st.batch_solver(N, M)(_dense_batch(full_st, full)))
    assert np.asarray(dense_st.ok).all()


def _dense_batch(backend, full):
    """The full QPs condensed with their band in a dense H (what solve(QPData) makes)."""
    parts = [backend.fallback.condense(QPData(*_instance(full, j))) for j in range(len(STEPS))]
    return CondensedQP(
        *(None if f[0] is None else np.stack(f) for f in zip(*parts, strict=True))
    )._replace(is_eq=None, Gx=None, gx=None)


def test_zero_weights_and_no_trust_region_leave_the_qp_and_its_solution_bit_for_bit(follower):
    """Default values: the same QP data as a QP without the fields, and the structured
    solver's Woodbury path at zero weight gives the diagonal path's bits."""
    vp, track, X, S, U, ss = follower
    cp = jaxdrift.ControllerParams()
    cond = _lean(_qps(cp, vp, track, X, S, U, ss, _cond))
    assert not np.asarray(cond.rate).any()
    wide = jaxdrift.ControllerParams(delta_trust=2.0 * float(cp.delta_max) + 0.01)
    same = _lean(_qps(wide, vp, track, X, S, U, ss, _cond))
    for a, b in zip(cond, same, strict=True):
        if a is not None:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # what the driver builds where no instance has a rate cost: no rate field, the same data
    gated = _lean(_qps(cp, vp, track, X, S, U, ss, _cond_no_rate))
    assert gated.rate is None and not has_rate_cost(cp)
    assert has_rate_cost(jaxdrift.ControllerParams(R_da=jnp.array([0.0, 1e-3])))
    for a, b in zip(cond._replace(rate=None), gated, strict=True):
        if a is not None:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    N, M = cp.N, cp.n_ss * cp.n_ss_laps
    with_rate = jax.device_get(st.batch_solver(N, M)(cond._replace(is_eq=None)))
    without = jax.device_get(st.batch_solver(N, M)(cond._replace(is_eq=None, rate=None)))
    for name in ("y", "ok", "iterations", "objective", "row_mult", "support"):
        np.testing.assert_array_equal(
            getattr(with_rate, name), getattr(without, name), err_msg=name
        )


def test_the_trust_region_bounds_the_steering_around_the_linearisation_point(follower):
    vp, track, X, S, U, ss = follower
    trust = 0.01
    cp = jaxdrift.ControllerParams(delta_trust=trust)
    full, Uw = _qps(cp, vp, track, X, S, U, ss, build_qp, warm=True)
    cond = _lean(_qps(cp, vp, track, X, S, U, ss, _cond))
    free = _qps(jaxdrift.ControllerParams(), vp, track, X, S, U, ss, build_qp)
    lay = layout(cp)
    k = len(STEPS)
    sb = get_backend("structured")
    warm = sb.warm_starts(k)
    by_st = sb.solve_condensed_batch(cond, np.arange(k), warm, np.ones(k, bool))
    clar = get_backend("clarabel")
    bound = False
    for j in range(k):
        fj = _instance(full, j)
        centre = Uw[j, :, 1]  # the warm start's steering, where the model is linearised
        ref = clar.solve(QPData(*fj))
        d = ref.x[lay.iu + 1 : lay.ie : 2]
        assert np.all(np.abs(d - centre) <= trust + 1e-9)
        d_st = by_st.z[j][1 : 2 * lay.N : 2]
        assert np.all(np.abs(d_st - centre) <= trust + 1e-9)
        np.testing.assert_allclose(d_st, d, atol=ABS_U)
        unbounded = clar.solve(QPData(*_instance(free, j))).x[lay.iu + 1 : lay.ie : 2]
        bound |= bool(np.max(np.abs(unbounded - centre)) > trust + 1e-6)
    assert bound  # without the region, some plan steers farther: it is a constraint here
    # where the region binds, the structured solver hands the QP to its fallback (it
    # relaxes input bounds), which solves it exactly
    assert warm.counts["flagged"] >= 1


def test_the_speed_sensitivity_scales_the_speed_rows_lateral_entries(follower):
    """1 (the default) is the linearisation as it was, bit for bit; 0 the paper's speed row
    (no yaw-rate, sideslip or steering entry) on the exact model's other rows; every scale
    predicts the same next state at the linearisation point."""
    _, track, X, S, U, _ = follower
    vp = jaxdrift.VehicleParams.of(mu=0.6, kinematics="exact")
    Xb, Ub = jnp.asarray(X[330:356]), jnp.asarray(U[330:355])
    ref = linearize_plan(Xb, Ub, vp, 0.05)
    assert np.abs(np.asarray(ref[1][:, 3, 1])).min() > 1e-4  # exact: steering moves speed
    one = linearize_plan(Xb, Ub, vp, 0.05, speed_sensitivity=jnp.asarray(1.0))
    for a, b in zip(ref, one, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    pred = lambda A, B, c: np.einsum("nij,nj->ni", A, Xb[:-1]) + np.einsum("nij,nj->ni", B, Ub) + c  # noqa: E731
    for k in (0.0, 0.5):
        A, B, c = (np.asarray(a) for a in linearize_plan(Xb, Ub, vp, 0.05, speed_sensitivity=k))
        np.testing.assert_allclose(A[:, 3, 4:], k * np.asarray(ref[0][:, 3, 4:]), rtol=1e-15)
        np.testing.assert_allclose(B[:, 3, 1], k * np.asarray(ref[1][:, 3, 1]), rtol=1e-15)
        np.testing.assert_array_equal(A[:, :3], np.asarray(ref[0][:, :3]))  # other rows kept
        np.testing.assert_allclose(pred(A, B, c), pred(*ref), atol=1e-12)
    cp = jaxdrift.ControllerParams(speed_sensitivity=0.0)
    qp = jax.jit(build_qp)(
        Xb[0],
        Ub[0, 1],
        Xb,
        Ub,
        S[330],
        0.3,
        3.0,
        jnp.tile(Xb[-1], (32, 1)),
        jnp.zeros(32),
        vp,
        cp,
        track,
    )
    lay = layout(cp)
    v_rows = 6 * (np.arange(cp.N) + 1) + 3  # dynamics rows of v_1..v_N
    B_cols = lay.iu + 2 * np.arange(cp.N) + 1
    assert not np.asarray(qp.A)[v_rows, B_cols].any()  # the QP gets the scaled models


def test_hessian_times_adds_the_rate_cost():
    rng = np.random.default_rng(0)
    rate = rng.random((5, 2))
    H = rng.random(13)
    y = rng.standard_normal(13)
    qp = CondensedQP(
        H=H,
        f=None,
        Aineq=None,
        lo=None,
        hi=None,
        is_eq=None,
        lb=None,
        ub=None,
        Gx=None,
        gx=None,
        c0=None,
        rate=rate,
    )
    full = np.diag(H)
    full[:10, :10] += rate_hessian(rate)
    np.testing.assert_allclose(hessian_times(qp, y), full @ y, rtol=1e-14)
    on_jax = qp._replace(H=jnp.asarray(H), rate=jnp.asarray(rate))
    np.testing.assert_allclose(
        np.asarray(hessian_times(on_jax, jnp.asarray(y))), full @ y, rtol=1e-14
    )


@pytest.mark.parametrize(
    "field, bad",
    [
        ("R_ddelta", -1.0),
        ("R_da", float("inf")),
        ("delta_trust", 0.0),
        ("delta_trust", float("nan")),
        ("speed_sensitivity", 1.5),
        ("speed_sensitivity", -0.1),
    ],
)
def test_the_fields_are_range_checked(field, bad):
    with pytest.raises(ValueError, match=f"ControllerParams.{field} = .* allowed"):
        jaxdrift.ControllerParams(**{field: bad})
    jaxdrift.ControllerParams(delta_trust=float("inf"), R_ddelta=0.0)  # the defaults


def test_the_fields_are_sweep_axes():
    from jaxdrift.sweep.axes import AxisError, batch_params, check_values

    assert check_values("controller.R_ddelta", [0, 1]) == [0.0, 1.0]
    assert check_values("controller.delta_trust", [0.02, 0.05]) == [0.02, 0.05]
    with pytest.raises(AxisError, match="R_da"):
        check_values("controller.R_da", [-1.0])
    _, _, cp, _ = batch_params(["controller.R_ddelta"], [[0.0], [5.0]], {}, {})
    np.testing.assert_array_equal(cp.R_ddelta, [0.0, 5.0])


@pytest.mark.slow  # ~1 min: a short closed loop, two MPC laps of two instances
def test_the_rate_cost_calms_the_steering_of_a_short_closed_loop():
    """Stadium, 4 laps (two learning laps), the same instance without and with a steering
    rate cost: the applied steering reverses less often and travels less. The stadium does
    not oscillate (3.2 % reversals, 2.28 rad without the cost; measured 2.6 %, 2.19 rad
    with it), so this checks that the closed loop applies the cost, not what it is worth
    (that is studies/oscillation_mechanism.py's)."""
    cp = jaxdrift.ControllerParams(R_ddelta=jnp.array([0.0, 200.0]))
    run = run_batch(jaxdrift.VehicleParams(mu=0.6), cp, stadium(), n_laps=4, backend="daqp")
    assert run.book.accepted.all()
    act = []
    for i in range(2):
        s, e = int(run.book.lap_start[i, 2]), int(run.book.lap_end[i, 3])
        d = run.rec.U[i, s:e, 1]
        act.append(steering_activity(d, np.ones_like(d, bool), float(cp.ddelta_max)))
    assert act[1]["reversal_fraction"] < act[0]["reversal_fraction"], act
    assert act[1]["total_variation"] < act[0]["total_variation"], act


def test_the_exact_learner_study_loads_from_its_spec():
    """studies/exact_learner.toml: the remedies crossed, N, mu, exact kinematics, 60 laps."""
    from pathlib import Path

    from jaxdrift.sweep.spec import load_spec

    spec = load_spec(Path(__file__).parents[1] / "studies" / "exact_learner.toml")
    assert spec.laps == 60 and spec.replicates == 2 and spec.n_instances == 96
    assert spec.sweep["controller.speed_sensitivity"] == [1.0, 0.0]
    # 1 rad of trust region is none: it leaves the steering limits as they are
    assert 1.0 > 2 * float(jaxdrift.ControllerParams().delta_max)
