"""The structured backend (jaxdrift.qp.backends.structured) on recorded BE-LMPC QPs.

The QPs are recorded once per module from a path-follower run on paper80 (the set-up of
studies/benchmarks/bench_qp.py, every 12th step), condensed in JAX and handed over lean,
as the driver sends them. Each is compared with Clarabel (tight tolerances, on the
condensed QP itself) and with DAQP; QPs made to violate a relaxed row must either be
certified exactly or come back through the DAQP fallback, and the KKT check must refuse
solutions that are not optimal. Two compiled shapes are shared by all tests (a batch of
32 and a batch of one). Binding steering-rate and track rows are the solver's own
constraints: they must be certified by the structured solve itself. A short closed loop
(stadium, 4 laps, two instances) is driven with the structured backend and with DAQP,
and with the fused step (``structured_jit``), which must give the host loop's run bit for
bit (its fallbacks too: a slow test forces them).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("daqp")

import jaxdrift  # noqa: E402
from jaxdrift.control.layout import layout, stage_structure  # noqa: E402
from jaxdrift.qp import QPData, QPStatus, get_backend  # noqa: E402
from jaxdrift.qp.backends import structured as st  # noqa: E402
from jaxdrift.qp.backends.registry import BACKENDS, declaration  # noqa: E402
from jaxdrift.qp.condense import CondensedQP, condense_batch  # noqa: E402
from jaxdrift.sim import kernels  # noqa: E402
from jaxdrift.sim.driver import run_batch  # noqa: E402
from jaxdrift.sim.results import batch_dataset  # noqa: E402
from jaxdrift.sim.timings import Timings
from jaxdrift.track import stadium  # noqa: E402

STEPS = range(6, 390, 12)  # 32 control steps of a 400-step follower run
REL_OBJ, ABS_U = 1e-8, 1e-6  # agreement with Clarabel and DAQP (issue 25)


@pytest.fixture(scope="module")
def recorded():
    """``(lean batch, (N, M))``: the condensed QPs with ``H`` as its diagonal, no Gx."""
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    X, S, U = kernels.follower_trajectory(
        jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0]), vp, cp, track, 400
    )
    safe_set = kernels.follower_safe_set(X, S, 420)
    qp_at = jax.jit(lambda k: kernels.follower_mpc_problem(k, X, S, U, safe_set, vp, cp, track)[0])
    qps = [qp_at(k) for k in STEPS]
    batch = QPData(*(jnp.stack(a) for a in zip(*qps, strict=True)))
    lay = layout(cp)
    cqp = jax.device_get(condense_batch(batch, stage_structure(lay.N, lay.M)))
    cqp = CondensedQP(*(np.asarray(a) for a in cqp))
    lean = cqp._replace(H=np.diagonal(cqp.H, axis1=1, axis2=2).copy(), Gx=None, gx=None)
    return lean, (lay.N, lay.M)


def one(qp: CondensedQP, j: int) -> CondensedQP:
    return CondensedQP(*(None if a is None else np.asarray(a)[j] for a in qp))


def clarabel(c: CondensedQP):
    """Clarabel on one condensed QP (a QP in y): ``(objective + c0, y)``."""
    eq = np.asarray(c.is_eq, bool)
    data = QPData(
        P=np.diag(c.H),
        q=c.f,
        A=c.Aineq[eq],
        b=c.lo[eq],
        C=c.Aineq[~eq],
        l=c.lo[~eq],
        u=c.hi[~eq],
        lb=c.lb,
        ub=c.ub,
    )
    sol = get_backend("clarabel").solve(QPData(*(np.asarray(a, np.float64) for a in data)))
    assert sol.status == QPStatus.SOLVED
    return float(sol.objective + c.c0), sol.x


def objective(c: CondensedQP, y) -> float:
    return float(0.5 * y @ (c.H * y) + c.f @ y + c.c0)


def assert_matches(c: CondensedQP, y, ref, what):
    J, y_ref = ref
    err = abs(objective(c, y) - J) / max(1.0, abs(J))
    assert err <= REL_OBJ, f"{what}: objective off by {err:.1e} (relative)"
    nu = 2 * st.Sizes.of(c.f.shape[0], c.Aineq.shape[0]).N
    np.testing.assert_allclose(y[:nu], y_ref[:nu], rtol=0, atol=ABS_U, err_msg=what)


@pytest.fixture(scope="module")
def references(recorded):
    lean, _ = recorded
    return [clarabel(one(lean, j)) for j in range(lean.f.shape[0])]


@pytest.fixture(scope="module")
def raw(recorded):
    """The structured solver's own results on the batch (no fallback)."""
    lean, (N, M) = recorded
    return jax.device_get(st.batch_solver(N, M)(lean._replace(is_eq=None)))


@pytest.fixture(scope="module")
def backend():
    return get_backend("structured")


def test_the_backend_is_registered_and_declares_a_condensed_batch_solver(backend):
    assert BACKENDS["structured"] is st.StructuredBackend
    assert declaration(backend) == ("condensed", "host", "batch")
    warm = backend.warm_starts(3, stage_structure(25, 32))
    assert warm.n_slots == 3 and warm.counts["solves"] == 0


def test_structured_solutions_match_clarabel_and_daqp(recorded, references, raw, backend):
    lean, _ = recorded
    k = lean.f.shape[0]
    daqp = get_backend("daqp", warm_start=False)
    ref_daqp = daqp.solve_condensed_batch(lean, np.arange(k), daqp.warm_starts(k))
    warm = backend.warm_starts(k)
    sol = backend.solve_condensed_batch(lean, np.arange(k), warm, np.ones(k, bool))
    assert np.all(sol.status == QPStatus.SOLVED)
    certified = np.asarray(raw.ok)
    assert certified.mean() >= 0.8, f"only {certified.sum()} of {k} certified"
    # what the structured solver did not certify, it flagged (a relaxed row binds)
    assert warm.counts["kkt_failures"] == 0 and warm.counts["fallbacks"] == k - certified.sum()
    np.testing.assert_array_equal(sol.tries, np.where(certified, 1, 2))
    for j in range(k):
        c = one(lean, j)
        assert_matches(c, sol.z[j], references[j], f"QP {j} (certified: {certified[j]})")
        assert_matches(c, sol.z[j], (objective(c, ref_daqp.z[j]), ref_daqp.z[j]), f"QP {j} DAQP")
        if certified[j]:  # the certified solution is the batch's answer, bit for bit
            np.testing.assert_array_equal(sol.z[j], raw.y[j])
            assert raw.gap[j] <= st.GAP_TOL * max(1.0, abs(raw.objective[j]))


def test_a_lambda_optimum_that_mixes_points_is_found_exactly(recorded, backend):
    """Without a cost-to-go, lambda projects the terminal state onto the safe set's hull:
    an optimum on an edge, two points or more with weights well inside (0, 1)."""
    lean, (N, M) = recorded
    il = 3 * N
    c = one(lean, 20)
    c = c._replace(f=c.f.copy())
    c.f[il : il + M] = 0.0
    res = backend.solve_condensed(c)
    assert res.status == QPStatus.SOLVED
    lam = res.x[il : il + M]
    assert np.sum(lam > 1e-3) >= 2 and lam.max() < 1 - 1e-3, lam
    assert_matches(c, res.x, clarabel(c), "mixed lambda")
    raw1 = jax.device_get(
        st.batch_solver(N, M)(
            CondensedQP(
                *(None if a is None else np.asarray(a)[None] for a in c._replace(is_eq=None))
            )
        )
    )
    assert raw1.ok[0] and np.sum(raw1.support[0]) >= 2


def tightened(c: CondensedQP, y, family: str, N: int) -> CondensedQP:
    """``c`` with one relaxed constraint moved past the structured optimum ``y``."""
    c = CondensedQP(*(None if a is None else np.array(a) for a in c))
    Ay = c.Aineq @ y
    if family == "input":  # acceleration of stage 3 capped below its optimum
        c.ub[2 * 3] = y[2 * 3] - 0.05
    elif family == "track":  # the left edge of stage 10 moved inwards
        c.lo[N + 10] = Ay[N + 10] + 0.02
    elif family == "envelope":  # the speed bound of x_20 below the predicted speed
        r = 3 * N + 2 * st.NX + 1 + 3 * 19
        c.hi[r] = Ay[r] - 0.01
    return c


@pytest.mark.parametrize("family", ["input", "envelope"])
def test_a_binding_relaxed_row_is_flagged_and_solved_exactly_by_the_fallback(
    recorded, raw, backend, family
):
    lean, (N, M) = recorded
    j = int(np.flatnonzero(raw.ok)[0])
    c = tightened(one(lean, j), raw.y[j], family, N)
    check = jax.device_get(
        st.batch_solver(N, M)(
            CondensedQP(
                *(None if a is None else np.asarray(a)[None] for a in c._replace(is_eq=None))
            )
        )
    )
    assert not check.ok[0] and check.primal[0] > st.PRIMAL_TOL  # flagged, never accepted
    batch = CondensedQP(*(None if a is None else np.asarray(a)[None] for a in c))
    warm = backend.warm_starts(1)
    sol = backend.solve_condensed_batch(batch, np.arange(1), warm, np.ones(1, bool))
    assert sol.status[0] == QPStatus.SOLVED and sol.tries[0] >= 2
    assert warm.counts["flagged"] == 1 and warm.reason[0] == st.FLAGGED
    ref = clarabel(c)
    assert_matches(c, sol.z[0], ref, family)
    assert objective(c, sol.z[0]) > objective(one(lean, j), raw.y[j])  # the row does bind


def test_a_binding_track_row_is_held_by_the_structured_solver(recorded, raw):
    """A track edge moved past the relaxed optimum is a soft row: held, it is crossed by a
    slack ``|nu| / q_s``; the solution is certified on the full QP and matches Clarabel."""
    lean, (N, M) = recorded
    j = int(np.flatnonzero(raw.ok)[0])
    c = tightened(one(lean, j), raw.y[j], "track", N)
    res = jax.device_get(st.batch_solver(N, M)(single(c)))
    assert res.ok[0], (res.primal[0], res.dual[0], res.gap[0], res.converged[0])
    y, mult = res.y[0], res.row_mult[0]
    assert res.held_rows[0] >= 1 and mult[N + 10] < 0  # the lower side of stage 10's row
    assert y[2 * N + 10] > 0  # its slack
    assert_matches(c, y, clarabel(c), "track")
    assert objective(c, y) > float(raw.objective[j])


def test_the_kkt_check_refuses_a_solution_that_is_not_optimal(recorded, raw):
    """Certified solutions, moved along the simplex or given a wrong terminal multiplier,
    fail the check on the full QP: it is a test that can fail."""
    lean, (N, M) = recorded
    il = 3 * N
    j = int(np.flatnonzero(raw.ok & (np.asarray(raw.support).sum(1) >= 2))[0])
    c = one(lean, j)
    y, mult = np.array(raw.y[j]), np.array(raw.row_mult[j])
    check = jax.jit(st.kkt_check)
    p, d, gap, _, J = check(c, y, mult)
    assert p <= st.PRIMAL_TOL and d <= st.DUAL_TOL and gap <= st.GAP_TOL * max(1.0, abs(J))
    support = np.flatnonzero(raw.support[j])
    moved = y.copy()  # weight moved from one support point to another: still feasible
    moved[il + support[0]] -= 0.25 * y[il + support[0]]
    moved[il + support[1]] += 0.25 * y[il + support[0]]
    r = c.Aineq[3 * N : 3 * N + st.NX] @ moved - c.lo[3 * N : 3 * N + st.NX]  # e >= |r|
    moved[-st.NX :] = np.abs(r - moved[-st.NX :])
    p, d, gap, _, J = check(c, moved, mult)
    assert p <= st.PRIMAL_TOL and gap > st.GAP_TOL * max(1.0, abs(J))
    wrong = mult.copy()
    wrong[3 * N + 2 * st.NX] += 1.0  # the sum row's multiplier off by one
    p, d, gap, _, J = check(c, y, wrong)
    assert d > st.DUAL_TOL or gap > st.GAP_TOL * max(1.0, abs(J))


def test_vmap_over_the_batch_equals_per_instance_solves(recorded, raw, backend):
    lean, _ = recorded
    for j in (0, 7, 20, 31):
        single = backend.solve_condensed(one(lean, j))
        assert single.status == QPStatus.SOLVED
        if raw.ok[j]:
            np.testing.assert_allclose(single.x, raw.y[j], rtol=0, atol=1e-12)


def test_a_nonfinite_instance_is_reported_and_leaves_the_others_alone(recorded, raw, backend):
    lean, _ = recorded
    k = lean.f.shape[0]
    bad = lean._replace(f=lean.f.copy())
    bad.f[3, 0] = np.nan
    warm = backend.warm_starts(k)
    sol = backend.solve_condensed_batch(bad, np.arange(k), warm, np.ones(k, bool))
    assert sol.status[3] == QPStatus.NONFINITE and warm.counts["nonfinite"] == 1
    others = np.flatnonzero(np.asarray(raw.ok) & (np.arange(k) != 3))
    np.testing.assert_array_equal(sol.z[others], np.asarray(raw.y)[others])


def rate_tightened(c: CondensedQP, y, N: int, rows, factor: float) -> CondensedQP:
    """``c`` with the steering-rate rows ``rows`` (row 0 relative to the last applied
    steering) narrowed to ``factor`` times their value at ``y``, on the side it is on."""
    c = CondensedQP(*(None if a is None else np.array(a) for a in c))
    d = c.Aineq[:N] @ y
    for r in rows:
        centre = 0.5 * (c.lo[r] + c.hi[r])  # the last steering for row 0, zero else
        side = centre + factor * (d[r] - centre)
        if d[r] > centre:
            c.hi[r] = side
        else:
            c.lo[r] = side
    return c


def single(c: CondensedQP) -> CondensedQP:
    """A batch of one, as the batch solver takes it."""
    return CondensedQP(
        *(None if a is None else np.asarray(a)[None] for a in c._replace(is_eq=None))
    )


@pytest.mark.parametrize("case", ["largest", "first and largest", "two largest"])
def test_binding_steering_rate_rows_are_solved_by_the_structured_solver(recorded, raw, case):
    """Rate rows moved past the relaxed optimum bind; the outer active set holds them as
    equalities, with multipliers of the right sign, and the solution is certified on the
    full QP and matches Clarabel (no fallback)."""
    lean, (N, M) = recorded
    rates = np.abs(np.einsum("kij,kj->ki", lean.Aineq[:, 1:N], raw.y))  # rows 1..N-1
    free = np.flatnonzero(raw.ok & (raw.held_rows == 0))  # no rate or track row binds
    j = int(free[np.argmax(rates[free].max(axis=1))])  # the QP that steers most
    c0 = one(lean, j)
    order = 1 + np.argsort(rates[j])[::-1]
    assert rates[j, order[1] - 1] > 1e-3  # the rows moved are far from zero
    rows = {"largest": order[:1], "first and largest": [0, order[0]], "two largest": order[:2]}[
        case
    ]
    c = rate_tightened(c0, raw.y[j], N, rows, 0.5)
    res = jax.device_get(st.batch_solver(N, M)(single(c)))
    assert res.ok[0], (res.primal[0], res.dual[0], res.gap[0], res.converged[0])
    assert res.held_rows[0] >= 1 and res.held_solves[0] >= 2
    y, mult = res.y[0], res.row_mult[0]
    Ay = c.Aineq[:N] @ y
    held = np.flatnonzero(mult[:N])
    assert set(rows) <= set(held)
    up = np.isclose(Ay[held], c.hi[held], rtol=0, atol=1e-9)
    assert np.all(up | np.isclose(Ay[held], c.lo[held], rtol=0, atol=1e-9))
    assert np.all(np.where(up, mult[held] > 0, mult[held] < 0))  # DAQP's sign convention
    assert_matches(c, y, clarabel(c), case)
    assert objective(c, y) > float(raw.objective[j])  # the rows do bind
    # a wrong sign on a held rate row is refused by the check on the full QP
    wrong = mult.copy()
    wrong[held[0]] = -wrong[held[0]]
    p, dual, gap, _, J = jax.jit(st.kkt_check)(c, y, wrong)
    assert dual > st.DUAL_TOL or gap > st.GAP_TOL * max(1.0, abs(J))


def test_the_device_path_equals_the_host_path_bit_for_bit(recorded, backend):
    """solve_condensed_lanes (the batch stays in JAX, lanes picked there) gives the bits
    and counters of solve_condensed_batch on the same instances copied to the host; a NaN
    instance is reported NONFINITE on both."""
    lean, _ = recorded
    k = lean.f.shape[0]
    bad = lean._replace(f=lean.f.copy())
    bad.f[5, 0] = np.nan
    lanes = np.arange(k)[::-1]  # all of them (the shared compiled shape), reordered
    on_device = CondensedQP(*(None if a is None else jnp.asarray(a) for a in bad))
    w_dev, w_host = backend.warm_starts(k), backend.warm_starts(k)
    fresh = np.ones(len(lanes), bool)
    dev = backend.solve_condensed_lanes(on_device, lanes, w_dev, fresh)
    host = backend.solve_condensed_batch(st._take(bad, lanes), lanes, w_host, fresh)
    for field in ("z", "status", "iterations", "tries", "warm"):
        np.testing.assert_array_equal(getattr(dev, field), getattr(host, field), err_msg=field)
    assert dev.status[lanes == 5] == QPStatus.NONFINITE and w_dev.counts == w_host.counts
    np.testing.assert_array_equal(w_dev.daqp.sense, w_host.daqp.sense)


@pytest.fixture(scope="module")
def closed_loops():
    """Stadium, 4 laps (two follower laps, two MPC laps), mu 0.6 BE-LMPC and mu 1.0 fixed
    envelope, with DAQP and with the structured backend. It is the batch of
    tests/test_loop.py (shapes, n_laps, lean phases), so in one session the driver's phases
    compile once for it and for both runs here; the structured solver's bucket of two is
    the one compile of its own."""
    vp, cp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0])), jaxdrift.ControllerParams()
    track, methods = stadium(), ["be_lmpc", "fixed"]
    out = {}
    for name in ("daqp", "structured"):
        timings = Timings()
        run = run_batch(vp, cp, track, methods=methods, n_laps=4, backend=name, timings=timings)
        out[name] = (run, batch_dataset(run, vp, cp, track, methods), timings.as_dict())
    return out


def test_a_closed_loop_with_the_structured_backend_matches_daqp(closed_loops):
    (a, da, _), (b, db, tb) = closed_loops["daqp"], closed_loops["structured"]
    assert da.event.values.tolist() == db.event.values.tolist()
    np.testing.assert_array_equal(a.book.accepted, b.book.accepted)
    np.testing.assert_array_equal(a.book.failed, b.book.failed)
    assert np.all(b.book.failed == 0) and b.book.accepted.all()
    np.testing.assert_allclose(b.book.lap_time, a.book.lap_time, rtol=0, atol=5e-3)
    # the run reports the backend's counters: every MPC solve, none refused by the check
    assert tb["qp_solves"] == tb["steps"] > 100
    assert tb["qp_structured"] + tb["qp_fallbacks"] == tb["qp_solves"]
    assert tb["qp_kkt_failures"] == 0 and tb["qp_nonfinite"] == 0
    assert "qp_solves" not in closed_loops["daqp"][2]  # other backends' timings unchanged


@pytest.mark.slow  # 60-100 s; the fused closed loop below covers the same path end to end
def test_the_traced_lanes_solve_is_the_host_path_fallbacks_and_warm_starts_included(
    recorded, raw, backend
):
    """solve_lanes_traced (the fused step's solve: every lane in place, the inactive ones
    skipped) with jit_fallback (DAQP on the host for the lanes it hands back) gives the
    bits, statuses, counters and DAQP warm starts of solve_condensed_lanes on the active
    lanes, over two calls (the second warm-started), with flagged and non-finite instances
    among them."""
    lean, (N, M) = recorded
    k = lean.f.shape[0]
    ok = np.flatnonzero(raw.ok)
    batch = CondensedQP(*(None if a is None else np.array(a) for a in lean))
    for j, family in zip(ok[:3], ("input", "envelope", "input"), strict=True):
        t = tightened(one(lean, j), raw.y[j], family, N)
        for name in ("lo", "hi", "lb", "ub"):
            getattr(batch, name)[j] = getattr(t, name)
    batch.f[ok[3], 0] = np.nan
    active = np.ones(k, bool)
    active[[ok[5], ok[6]]] = False  # lanes not under MPC this step
    lanes = np.flatnonzero(active)
    on_device = CondensedQP(*(None if a is None else jnp.asarray(a) for a in batch))
    sizes = st.Sizes(N, M)
    structure = stage_structure(N, M)
    traced = jax.jit(lambda qp, a, f, w: backend.jit_solve(qp, a, f, w, structure))
    warm_j = backend.jit_warm_starts(k, N, M)
    warm_h = backend.warm_starts(k, structure)
    for call, fresh in enumerate((np.ones(k, bool), np.arange(k) % 3 == 0)):
        y, status, warm_j, counts, back = jax.device_get(traced(on_device, active, fresh, warm_j))
        assert back.sum() == 4 and np.all(status[back] == -1)
        y, status, warm_j = backend.jit_fallback(
            on_device, y, status, warm_j, back, fresh, structure
        )
        host = backend.solve_condensed_lanes(on_device, lanes, warm_h, fresh[lanes])
        np.testing.assert_array_equal(y[lanes], host.z, err_msg=f"call {call}")
        np.testing.assert_array_equal(status[lanes], host.status)
        assert np.all(status[~active] == -1) and not y[~active].any()
        np.testing.assert_array_equal(warm_j.sense[lanes], warm_h.daqp.sense[lanes])
        np.testing.assert_array_equal(warm_j.valid[lanes], warm_h.daqp.valid[lanes])
        totals = dict(zip(st.COUNT_NAMES, counts.tolist(), strict=True))
        assert totals["flagged"] == 3 and totals["nonfinite"] == 1, totals
        assert totals["fallbacks"] == 4 and totals["solves"] == len(lanes)
        assert warm_j.sense.shape == (k, sizes.m + sizes.rows)
    assert warm_h.counts == {n: 2 * v for n, v in totals.items()}
    assert status[ok[3]] == QPStatus.NONFINITE and np.all(status[ok[:3]] == QPStatus.SOLVED)


@pytest.fixture(scope="module")
def fused_loop():
    """The batch of ``closed_loops`` with the fused step (``structured_jit``)."""
    vp, cp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0])), jaxdrift.ControllerParams()
    timings = Timings()
    run = run_batch(
        vp,
        cp,
        stadium(),
        methods=["be_lmpc", "fixed"],
        n_laps=4,
        backend="structured_jit",
        timings=timings,
    )
    return run, timings.as_dict()


def test_the_fused_step_drives_the_host_loops_closed_loop_bit_for_bit(closed_loops, fused_loop):
    """Prepare, solve and advance in one jitted while loop (runs_on = "jit") give the host
    loop's run with the same solver: every sample, lap and counter, bit for bit."""
    (host, _, th), (fused, tf) = closed_loops["structured"], fused_loop
    assert declaration(get_backend("structured_jit")) == ("condensed", "jit", "batch")
    np.testing.assert_array_equal(fused.n_samples, host.n_samples)
    for part in ("book", "rec"):
        for name, a in getattr(host, part)._asdict().items():
            np.testing.assert_array_equal(getattr(getattr(fused, part), name), a, err_msg=name)
    names = ["steps", "loop_steps", "slot_steps", "busy_slot_steps"]
    for name in names + [f"qp_{n}" for n in st.COUNT_NAMES]:
        assert tf[name] == th[name], name
    assert tf["fused"] > 0 and tf["prepare"] == tf["solve"] == 0  # one fused phase


def test_the_persistent_cache_keeps_the_fused_step(fused_loop, xla_cache):
    """The fused step's DAQP fallback was a host callback inside the jitted chunk, and JAX
    keeps no executable with a callback on disk: every process compiled the chunk again
    (12.6 s of a 14.9 s stadium run with a warm cache). The fallback now ends the chunk
    and runs on the host, so the session's cache holds the chunk once it has run."""
    if xla_cache is None:
        pytest.skip("the suite runs with the compilation cache off")
    from pathlib import Path

    names = [p.name for p in Path(xla_cache).iterdir()]
    assert any(n.startswith("jit_chunk") for n in names), sorted(names)[:20]


def test_the_fused_step_runs_without_timings_as_a_sweep_calls_it(fused_loop):
    """A sweep's worker passes no ``timings``: the fused run must not need them (it raised
    AttributeError on None), and gives the same samples (same compiled chunk)."""
    vp, cp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0])), jaxdrift.ControllerParams()
    run = run_batch(
        vp,
        cp,
        stadium(),
        methods=["be_lmpc", "fixed"],
        n_laps=4,
        backend="structured_jit",
        max_steps=650,
    )
    full, _ = fused_loop
    np.testing.assert_array_equal(run.rec.X[:, :600], full.rec.X[:, :600])


@pytest.mark.slow
def test_the_fused_steps_fallbacks_are_the_host_loops_bit_for_bit():
    """With ``held_iter = 1`` no steering-rate or track row is held, so every QP where one
    binds is flagged and solved by DAQP (measured: 135 of 754 here): the fused step reaches
    it through its host callback, with the host loop's warm starts, and drives the same
    run bit for bit. Two compiles of their own (slow)."""
    vp, cp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0])), jaxdrift.ControllerParams()
    runs = {}
    for name in ("structured", "structured_jit"):
        timings = Timings()
        run = run_batch(
            vp,
            cp,
            stadium(),
            methods=["be_lmpc", "fixed"],
            n_laps=4,
            backend=get_backend(name, held_iter=1),
            timings=timings,
        )
        runs[name] = (run, timings.as_dict())
    (host, th), (fused, tf) = runs["structured"], runs["structured_jit"]
    assert th["qp_fallbacks"] > 50 and th["qp_flagged"] == th["qp_fallbacks"]
    for part in ("book", "rec"):
        for name, a in getattr(host, part)._asdict().items():
            np.testing.assert_array_equal(getattr(getattr(fused, part), name), a, err_msg=name)
    for name in ["steps", "loop_steps"] + [f"qp_{n}" for n in st.COUNT_NAMES]:
        assert tf[name] == th[name], name
