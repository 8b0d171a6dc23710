"""The closed loop and its driver: batches equal single runs, plant and model apart,
friction maps, failure as a value, and the lap rules.

One driver compile serves every run of a shape, so the runs are made once per session.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.control.layout import layout
from jaxdrift.control.lmpc import unpack
from jaxdrift.sim import kernels, loop, rules
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.results import batch_dataset
from jaxdrift.track import stadium

CP = jaxdrift.ControllerParams()


@pytest.fixture(scope="module")
def track():
    return stadium()


@pytest.fixture(scope="module")
def runs(track):
    """B = 2 (mu 0.6 BE-LMPC, mu 1.0 fixed envelope) and each as a batch of one."""
    mus, methods = (0.6, 1.0), ("be_lmpc", "fixed")
    batch = run_batch(
        jaxdrift.VehicleParams(mu=jnp.array(mus)),
        CP,
        track,
        methods=methods,
        n_laps=4,
        backend="daqp",
    )
    singles = [
        run_batch(jaxdrift.VehicleParams(mu=mu), CP, track, methods=m, n_laps=4, backend="daqp")
        for mu, m in zip(mus, methods, strict=True)
    ]
    return batch, singles


def test_batch_instances_equal_single_runs(runs):
    batch, singles = runs
    for i, one in enumerate(singles):
        n = int(one.n_samples[0])
        assert int(batch.n_samples[i]) == n
        assert int(batch.book.failed[i]) == int(one.book.failed[0]) == rules.Failure.OK
        np.testing.assert_array_equal(batch.book.accepted[i], one.book.accepted[0])
        np.testing.assert_array_equal(batch.book.lap_end[i], one.book.lap_end[0])
        np.testing.assert_allclose(batch.book.lap_time[i], one.book.lap_time[0], rtol=1e-6)
        np.testing.assert_array_equal(batch.rec.mode[i, :n], one.rec.mode[0, :n])
        np.testing.assert_allclose(batch.rec.X[i, :n], one.rec.X[0, :n], atol=1e-6)
        np.testing.assert_allclose(batch.book.eta_lap[i], one.book.eta_lap[0], equal_nan=True)


def test_short_closed_loop_learns_on_a_small_track(runs):
    """Initial laps plus two learning laps on a 17 m stadium: accepted and faster."""
    one = runs[1][0]
    b, r = one.book, one.rec
    t = b.lap_time[0]
    assert b.accepted[0].all() and int(b.failed[0]) == 0
    assert t[2] < 0.9 * t[1] and t[3] < t[2]  # learning laps beat the follower, then improve
    n = int(one.n_samples[0])
    mpc = r.mode[0, :n] == rules.MODE_MPC
    assert mpc.sum() > 100 and np.all(r.status[0, :n][mpc] == 0)
    # consecutive laps: each starts where the last one crossed the line
    assert np.array_equal(b.lap_start[0, 1:4], b.lap_end[0, :3])
    assert np.isclose(t.sum(), (n - 1) * 0.05, atol=0.05)
    np.testing.assert_allclose(b.eta_lap[0], [np.nan, np.nan, 0.0, 0.2], equal_nan=True)


def test_explicit_matched_model_is_bit_identical(track, runs):
    vp = jaxdrift.VehicleParams(mu=0.6)
    same = run_batch(vp, CP, track, n_laps=4, backend="daqp", model=jaxdrift.VehicleParams(mu=0.6))
    ref = runs[1][0]
    for a, b in zip(same.rec + same.book, ref.rec + ref.book, strict=True):
        np.testing.assert_array_equal(a, b)


def test_mismatched_model_changes_the_run(track, runs):
    run = run_batch(
        jaxdrift.VehicleParams(mu=0.6),
        CP,
        track,
        n_laps=4,
        backend="daqp",
        model=jaxdrift.VehicleParams(mu=0.9),
    )
    ref = runs[1][0]
    n = int(ref.n_samples[0])
    # laps 1-2 are the follower's, which never uses mu: identical; learning laps differ
    end2 = int(ref.book.lap_end[0, 1])
    np.testing.assert_array_equal(run.rec.X[0, :end2], ref.rec.X[0, :end2])
    assert not np.array_equal(run.rec.X[0, :n], ref.rec.X[0, :n])
    np.testing.assert_array_equal(run.rec.mu[0, :n], 0.6)  # the road stays the plant's


@pytest.fixture(scope="module")
def mpc_state(track):
    """A state at lap 3 with a fresh follower plan and a two-lap safe set from a follower run."""
    x0 = jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0])
    vp = jaxdrift.VehicleParams(mu=0.6)
    X, S, U = kernels.follower_trajectory(x0, vp, CP, track, 400)
    st = loop.init_state(track, CP, 4, 1200)
    rec = st.rec._replace(
        X=st.rec.X.at[:400].set(X), S=st.rec.S.at[:400].set(S), U=st.rec.U.at[:400].set(U)
    )
    end = int(np.searchsorted(np.asarray(S), float(track.length)))
    k = 300
    plan_X, plan_U = kernels.follower_rollout(
        X[k], S[k] % track.length, U[k - 1, 1], CP.v_follow, vp, CP, track
    )
    book = st.book._replace(
        lap=jnp.array(2, jnp.int32),
        acc=jnp.array([0, 0], jnp.int32),
        lap_start=st.book.lap_start.at[1].set(end),
        lap_end=st.book.lap_end.at[0].set(end),
    )
    plant = st.plant._replace(x=X[k], k=jnp.array(k, jnp.int32), s_unw=S[k] + 2 * track.length)
    ctrl = st.ctrl._replace(
        plan_X=plan_X, plan_U=plan_U, need_plan=jnp.array(False), delta_prev=U[k - 1, 1]
    )
    return st._replace(plant=plant, ctrl=ctrl, book=book, rec=rec)


def test_model_reaches_the_prediction_and_plant_the_world(track, mpc_state):
    """model.mu changes the linearisation and the warm-start shift, not the plant step;
    plant.mu changes the plant step, not the prediction."""
    st, m = mpc_state, jnp.array(0, jnp.int32)
    lo, hi = jaxdrift.VehicleParams(mu=0.6), jaxdrift.VehicleParams(mu=0.9)
    qp_lo, Xw_lo, _ = loop.prepare(st, m, lo, CP, track)
    qp_hi, Xw_hi, _ = loop.prepare(st, m, hi, CP, track)
    lay = layout(CP)
    dyn = slice(6, lay.n_states)
    assert not np.allclose(qp_lo.A[dyn], qp_hi.A[dyn])  # A_k, B_k from the model
    assert not np.allclose(Xw_lo[-1], Xw_hi[-1])  # terminal state propagated by the model
    np.testing.assert_array_equal(Xw_lo[:-1], Xw_hi[:-1])  # the rest is the shifted plan
    # a solved step: the input comes from z, so only the plant decides the next state
    z = jnp.zeros(lay.n).at[lay.iu : lay.ie].set(jnp.tile(jnp.array([0.5, 0.1]), CP.N))
    ok = jnp.array(0, jnp.int32)

    def step(plant, model):
        return loop.advance(
            st, z, ok, Xw_lo, Xw_lo[1:, :2], m, 4, 3000, plant, model, CP, track
        ).plant.x

    np.testing.assert_array_equal(step(lo, lo), step(lo, hi))
    assert not np.allclose(step(lo, lo), step(hi, lo))
    assert np.allclose(unpack(z, CP)[1][0], [0.5, 0.1])


def test_batched_controller_fields_reach_the_qp(track, mpc_state):
    """A controller sweep axis is a batched leaf: each instance's QP gets its own bounds."""
    import jax

    from jaxdrift.params import in_axes_of

    cp = jaxdrift.ControllerParams(beta_max=jnp.array([0.3, 0.66]), r_max=jnp.array([3.0, 6.0]))
    st = mpc_state._replace(ctrl=mpc_state.ctrl._replace(eta=jnp.asarray(0.5)))
    sts = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), st)
    model = jaxdrift.VehicleParams(mu=0.6)
    # jitted: op by op, the vmapped prepare takes tens of seconds to run once
    prep = jax.jit(
        jax.vmap(
            lambda s, c: loop.prepare(s, jnp.array(0, jnp.int32), model, c, track),
            in_axes=(0, in_axes_of(cp)),
        )
    )
    qp, _, _ = prep(sts, cp)
    lay = layout(CP)
    ub_x = qp.ub[:, 6 : lay.iu].reshape(2, CP.N, 6)  # bounds of x_1..x_N
    b0, r0 = float(CP.beta0), float(CP.r0)
    np.testing.assert_allclose(
        ub_x[:, :, 5], [[b0 + 0.5 * (0.3 - b0)] * CP.N, [b0 + 0.5 * (0.66 - b0)] * CP.N]
    )
    np.testing.assert_allclose(
        ub_x[:, :, 4], [[r0 + 0.5 * (3.0 - r0)] * CP.N, [r0 + 0.5 * (6.0 - r0)] * CP.N]
    )


def test_batched_start_fields_start_each_instance(track):
    """eta0 and v_follow set the loop's first state: batched, each lane starts from its own
    instance's values (instances 0, 1), a refilled lane too (instance 2 takes a freed lane);
    a batched eta0 used to fail to build the state."""
    cp = jaxdrift.ControllerParams(
        eta0=jnp.array([0.0, 1.0, 0.5]), v_follow=jnp.array([1.0, 1.3, 1.1])
    )
    run = run_batch(jaxdrift.VehicleParams(mu=0.6), cp, track, n_laps=3, backend="daqp", slots=2)
    np.testing.assert_array_equal(run.book.eta_lap[:, 2], [0.0, 1.0, 0.5])  # first learning lap
    np.testing.assert_array_equal(run.rec.X[:, 0, 3], [1.0, 1.3, 1.1])


def test_constant_friction_map_equals_scalar_mu_bit_for_bit(track, runs):
    """A whole-track patch of 0.6 over a vehicle of mu 1.0 drives bit for bit as a scalar
    0.6 (issue 26 item 1): for the plant alone (the model told 0.6), and for a model that
    knows the map (``model_friction="map"``), whose warm start and follower rollouts must
    predict with the map as its QP does, not with its scalar 1.0. (A patch equal to the
    vehicle's own mu could not tell the two apart.)"""
    L = float(track.length)
    mapped = track.with_friction(patches=[(0.0, L, 0.6)])
    ref = runs[1][0]  # mu = 0.6 on the plain track
    plant_only = run_batch(
        jaxdrift.VehicleParams(mu=1.0),
        CP,
        mapped,
        n_laps=4,
        backend="daqp",
        model=jaxdrift.VehicleParams(mu=0.6),
    )
    told = run_batch(
        jaxdrift.VehicleParams(mu=1.0), CP, mapped, n_laps=4, backend="daqp", model_friction="map"
    )
    assert float(ref.book.lap_time[0, 3]) > 0  # MPC laps ran
    for run in (plant_only, told):
        for name, a, b in zip(
            run.rec._fields + run.book._fields, run.rec + run.book, ref.rec + ref.book, strict=True
        ):
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_friction_patch_is_felt_where_the_car_is(track):
    L = float(track.length)
    patched = track.with_friction(patches=[(0.25 * L, 0.5 * L, 0.3)])
    run = run_batch(jaxdrift.VehicleParams(mu=0.6), CP, patched, n_laps=4, backend="daqp")
    n = int(run.n_samples[0])
    s = np.mod(run.rec.S[0, :n], L)
    mu = run.rec.mu[0, :n]
    inside = (s >= 0.25 * L) & (s < 0.5 * L)
    assert inside.any() and np.all(mu[inside] == 0.3) and np.all(mu[~inside] == 0.6)
    ds = batch_dataset(run, jaxdrift.VehicleParams(mu=0.6), CP, patched, "be_lmpc")
    valid = ds.valid.values
    assert set(np.unique(ds.mu_road.values[valid])) == {0.3, 0.6}
    # utilisation uses the friction in force: rho = |F| / (mu Fz) at each sample's mu
    rho = np.hypot(ds.Fxr, ds.Fyr) / (ds.mu_road * ds.Fzr)
    np.testing.assert_allclose(rho.values[valid], ds.rho_r.values[valid], rtol=1e-12)


def test_a_failing_instance_is_marked_and_the_rest_finish(track):
    """mu = 0.05 cannot hold the follower's 1 m/s^2 on the 1.5 m arcs: it slides off, its
    initial laps are rejected and it stops with a reason; its neighbour is unaffected."""
    vp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 0.05]))
    run = run_batch(vp, CP, track, methods=["be_lmpc", "be_lmpc"], n_laps=4, backend="daqp")
    ds = batch_dataset(run, vp, CP, track, "be_lmpc")
    good, bad = ds.isel(instance=0), ds.isel(instance=1)
    assert int(good.failure) == 0 and bool(good.accepted.all()) and int(good.laps_done) == 4
    assert int(bad.failure) == rules.Failure.INITIAL
    assert str(bad.failure_reason.values) == "initial laps were not accepted"
    assert "track margin" in " ".join(bad.reject_reason.values.tolist())
    # the lap it never drove follows the schema's padding
    assert int(bad.laps_done) == 2
    assert list(bad.event.values[2:]) == ["", ""] and list(bad.n_steps.values[2:]) == [-1, -1]
    assert not bool(bad.accepted[2:].any()) and np.isnan(bad.lap_time.values[2:]).all()


def test_lap_step_limit_is_each_instances_own(track):
    """3000 steps on a short track; on a long one twice the follower lap at the instance's own
    v_follow and Ts (a 200 m loop at 1.2 m/s and 0.05 s: 6667), one per instance, so a lap
    times out at the same step whatever batch it runs in."""
    from jaxdrift.track import track_from_segments

    assert float(loop.lap_step_limit(track, CP)) == loop.LAP_STEPS_MIN
    ring = track_from_segments([200.0], [2.0 * math.pi / 200.0], name="ring")
    assert float(loop.lap_step_limit(ring, CP)) == math.ceil(2 * 200.0 / (1.2 * 0.05))
    both = jaxdrift.ControllerParams(v_follow=jnp.array([1.2, 2.4, 9.0]))
    limits = np.asarray(loop.lap_step_limit(ring, both))
    assert limits.tolist() == [6667.0, 3334.0, 3000.0]


def test_driver_rejects_bad_arguments(track):
    vp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 0.8]))
    with pytest.raises(ValueError, match="method"):
        run_batch(vp, CP, track, methods="drifty", n_laps=4)
    with pytest.raises(ValueError, match="2 instances"):
        run_batch(vp, CP, track, methods=["be_lmpc"], n_laps=4)
    with pytest.raises(ValueError, match="n_laps"):
        run_batch(vp, CP, track, n_laps=2)
    with pytest.raises(ValueError, match="model_friction"):
        run_batch(vp, CP, track, n_laps=4, model_friction="psychic")
    with pytest.raises(ValueError, match="disagree"):
        run_batch(vp, CP, track, n_laps=4, model=jaxdrift.VehicleParams(mu=jnp.ones(3)))


def test_acceptance_bits_and_eta_rules():
    cp = CP
    ok = dict(finite=True, margin=-0.0199, fail_fraction=0.15, rho_peak=1.08, aborted=False)
    assert int(rules.reject_bits(**ok, cp=cp)) == 0  # every limit is inclusive
    cases = {"track margin": {"margin": -0.0201}, "solver failures": {"fail_fraction": 0.16},
             "utilisation": {"rho_peak": 1.09}, "non-finite": {"finite": False},
             "run aborted": {"aborted": True}}  # fmt: skip
    for word, change in cases.items():
        bits = int(rules.reject_bits(**{**ok, **change}, cp=cp))
        assert bits != 0 and word in rules.reject_text(bits)
    assert int(rules.reject_bits(**{**ok, "rho_peak": math.nan}, cp=cp)) == rules.R_RHO
    eta, seq = 0.0, []
    for accepted in (True,) * 6 + (False, True):
        eta = float(rules.next_eta(eta, accepted, rules.Method.BE_LMPC, cp))
        seq.append(round(eta, 10))
    assert seq == [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 0.9, 1.0]
    assert float(rules.next_eta(0.05, False, rules.Method.BE_LMPC, cp)) == 0.0
    assert float(rules.next_eta(0.4, True, rules.Method.FIXED, cp)) == 0.0
    b0, bm, r0, rm = (float(v) for v in (cp.beta0, cp.beta_max, cp.r0, cp.r_max))
    for eta in (0.0, 0.4, 1.0):
        b, r = rules.envelope(eta, rules.Method.BE_LMPC, cp)
        assert np.isclose(b, b0 + eta * (bm - b0)) and np.isclose(r, r0 + eta * (rm - r0))
        b, r = rules.envelope(eta, rules.Method.GRIP, cp)  # beta held, r adaptive
        assert np.isclose(b, b0) and np.isclose(r, r0 + eta * (rm - r0))
        b, r = rules.envelope(eta, rules.Method.FIXED, cp)
        assert np.isclose(b, b0) and np.isclose(r, r0)
    assert rules.METHODS == {"be_lmpc": 0, "grip": 1, "fixed": 2}


def test_recorded_plans_change_nothing_and_hold_what_the_controller_read(track, runs, tmp_path):
    """``record_plans``: the rest of the run stays the same bits; each MPC step's plan starts
    at the measured state and ends where its safe set was read; the run file gives back the
    safe set the loop selected (its own selection, on the run's own record)."""
    from types import SimpleNamespace

    from jaxdrift.analysis import plans
    from jaxdrift.sim.metrics import run_to_dataset
    from jaxdrift.storage import store

    vp = jaxdrift.VehicleParams(mu=0.6)
    got = run_batch(vp, CP, track, n_laps=4, backend="daqp", record_plans=True)
    ref = runs[1][0]
    for name in ref.rec._fields + ref.book._fields:
        part = "rec" if name in ref.rec._fields else "book"
        want = getattr(getattr(ref, part), name)
        if want is not None:
            np.testing.assert_array_equal(getattr(getattr(got, part), name), want, err_msg=name)
    n = int(got.n_samples[0])
    mpc = got.rec.mode[0, :n] == rules.MODE_MPC
    plan, sigma = got.rec.plan[0, :n], got.rec.sigma_N[0, :n]
    assert mpc.sum() > 100 and np.isnan(plan[~mpc]).all() and np.isnan(sigma[~mpc]).all()
    np.testing.assert_array_equal(plan[mpc, 0], got.rec.X[0, :n][mpc])  # x_0 = x_t
    # the safe set's query is the one the loop's kernels make from the previous step's plan
    # shifted to this step (the warm start), at every step that follows an MPC step
    lap = np.searchsorted(got.book.lap_start[0], np.arange(n), side="right") - 1
    S, L = got.rec.S[0, :n], float(track.length)
    k = np.flatnonzero(mpc[1:] & mpc[:-1]) + 1
    assert k.size > 100

    def query(X_prev, U_prev, x, s_unw, lap_k):
        X_w, _ = kernels.warm_start(X_prev, U_prev, False, x, vp, CP)
        return kernels.terminal_query(
            X_w, jnp.mod(s_unw, L), s_unw - lap_k * L, CP, track, vp.model
        )

    again = jax.jit(jax.vmap(query))(
        plan[k - 1], got.rec.plan_U[0, k - 1], got.rec.X[0, k], S[k], lap[k].astype(float)
    )
    np.testing.assert_allclose(sigma[k], again, rtol=1e-12, atol=1e-12)
    # the input applied is the plan's first
    np.testing.assert_array_equal(got.rec.plan_U[0, :n][mpc, 0], got.rec.U[0, :n][mpc])

    store.save_dataset(run_to_dataset(got, vp, CP, track), tmp_path / "run.nc")
    ds = jaxdrift.open_dataset(tmp_path / "run.nc")
    assert plans.has_plans(ds)
    # the safe set the lap rules held at the end, from the accepted laps alone
    np.testing.assert_array_equal(
        plans.stored_laps_before(ds["accepted"].values, int(got.book.lap[0]), CP.n_ss_laps),
        np.where(got.book.acc[0] >= 0, got.book.acc[0], got.book.acc[0][0]),
    )
    rec = SimpleNamespace(S=jnp.asarray(got.rec.S[0]), X=jnp.asarray(got.rec.X[0]))
    book = SimpleNamespace(
        lap_start=jnp.asarray(got.book.lap_start[0]), lap_end=jnp.asarray(got.book.lap_end[0])
    )
    for k in (3, 4):
        sx, sy = plans.safe_set_points(ds, k)
        a = int(got.book.lap_start[0, k - 1])
        stored = plans.stored_laps_before(ds["accepted"].values, k - 1, CP.n_ss_laps)
        steps = np.flatnonzero(np.isfinite(ds["sigma_N"].sel(lap=k).values))
        for j in steps[:: max(len(steps) // 12, 1)]:
            st = SimpleNamespace(
                rec=rec,
                book=book,
                plant=SimpleNamespace(k=jnp.int32(a + j)),
                ctrl=SimpleNamespace(plan_U=jnp.zeros((CP.N, 2))),
            )
            pts = np.concatenate(
                [
                    np.asarray(
                        loop.record_window(
                            st,
                            jnp.int32(s),
                            sigma[a + j],
                            0.0,
                            CP.n_ss,
                            track.length,
                            vp.model.index("psi"),
                        )[0]
                    )
                    for s in stored
                ]
            )
            np.testing.assert_array_equal(np.column_stack([sx[j], sy[j]]), pts[:, :2])
        px, _ = plans.plan_positions(ds, k)
        np.testing.assert_array_equal(px[steps], plan[a + steps, :, 0])


def test_timings_keep_the_first_calls_apart(runs):
    """The phases' first calls (tracing, compiling or loading them) are warmup: the timed
    counts leave out the first loop step (advance) and the first MPC step (prepare, solve),
    so a per-step figure is the steady state's; the value stores and reads back whole."""
    from jaxdrift.sim.timings import Timings

    t = runs[1][0].timings  # a batch of one
    assert t.warmup > 0 and t.loop_steps > 500 and t.steps > 100
    assert t.timed_loop_steps == t.loop_steps - 1 and t.timed_steps == t.steps - 1
    assert t.advance > 0 and t.prepare > 0 and t.solve > 0
    assert Timings.from_dict(t.as_dict()) == t
