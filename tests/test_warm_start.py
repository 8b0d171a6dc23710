"""Warm-started DAQP (DaqpBackend.solve_condensed_batch) on QPs recorded from the closed loop.

The QPs are recorded as the driver hands them over (stadium track, two instances, the
first MPC steps after the follower laps), with the slots and fresh flags the driver gave.
Every warm, cold and deliberately mis-started solution is compared with Clarabel on the
same condensed QP; the warm-start bookkeeping (shift, slots, invalidation) is checked
against the layout and against cold solves.
"""

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("daqp")

import jaxdrift  # noqa: E402
from jaxdrift.control.layout import layout, stage_structure  # noqa: E402
from jaxdrift.qp import QPData, QPStatus, get_backend  # noqa: E402
from jaxdrift.qp.backends import daqp as daqp_module  # noqa: E402
from jaxdrift.qp.backends.daqp import WarmStarts  # noqa: E402
from jaxdrift.qp.backends.registry import declaration  # noqa: E402
from jaxdrift.qp.condense import CondensedQP  # noqa: E402
from jaxdrift.sim.driver import run_batch  # noqa: E402
from jaxdrift.track import stadium  # noqa: E402

CP = jaxdrift.ControllerParams()
STRUCTURE = stage_structure(CP.N, layout(CP).M)  # what the driver hands DAQP's warm starts
MPC_STEPS = 40  # recorded steps with a QP per instance
REL_OBJ = 1e-8  # relative objective agreement with Clarabel (issue 15)


class Recorder:
    """The warm DAQP backend, recording each step's batch, slots, fresh flags and result."""

    def __init__(self, inner):
        self.inner, self.steps = inner, []
        self.name, self.form, self.runs_on, self.solves = "daqp", "condensed", "host", "batch"
        self.solve_condensed, self.warm_starts = inner.solve_condensed, inner.warm_starts

    def solve(self, data):
        return self.inner.solve(data)

    def solve_condensed_batch(self, cqp, slots, warm, fresh):
        sol = self.inner.solve_condensed_batch(cqp, slots, warm, fresh)
        qp = CondensedQP(*(None if a is None else np.array(a) for a in cqp))
        self.steps.append((qp, np.array(slots), np.array(fresh), sol))
        return sol


@pytest.fixture(scope="module")
def recorded():
    """Closed-loop steps: [(CondensedQP batch, slots, fresh, BatchSolution), ...]."""
    vp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 1.0]))
    rec = Recorder(get_backend("daqp"))
    # the follower laps take ~580 steps on the stadium; stop soon after MPC_STEPS MPC steps
    run_batch(vp, CP, stadium(), n_laps=4, backend=rec, max_steps=640)
    steps = [s for s in rec.steps if s[1].size == 2]
    assert len(steps) >= MPC_STEPS, f"only {len(steps)} MPC steps recorded"
    return steps[:MPC_STEPS]


def one(qp: CondensedQP, j: int) -> CondensedQP:
    return CondensedQP(*(None if a is None else a[j] for a in qp))


def dense(H):
    # the driver sends a diagonal Hessian as its diagonal
    return np.diag(H) if np.ndim(H) == 1 else H


def clarabel_objective(c: CondensedQP) -> float:
    """Clarabel on the condensed QP itself (a QP in y): its objective plus c0."""
    eq = np.asarray(c.is_eq, bool)
    m = c.f.shape[0]
    data = QPData(
        P=dense(c.H),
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
    assert sol.status == QPStatus.SOLVED and sol.x.shape == (m,)
    return float(sol.objective + c.c0)


def objective(c: CondensedQP, z) -> float:
    y = z[-c.f.shape[0] :]  # z is y itself when the batch came without Gx
    return float(0.5 * y @ dense(c.H) @ y + c.f @ y + c.c0)


@pytest.fixture(scope="module")
def reference(recorded):
    return [[clarabel_objective(one(qp, j)) for j in range(qp.f.shape[0])] for qp, *_ in recorded]


def assert_agree(qp, sol, ref, what):
    assert np.all(sol.status == QPStatus.SOLVED), what
    for j, r in enumerate(ref):
        c = one(qp, j)
        err = abs(objective(c, sol.z[j]) - r) / max(1.0, abs(r))
        assert err <= REL_OBJ, f"{what}: instance {j} objective off by {err:.1e} (relative)"
        if c.Gx is not None:  # the expansion is the rollout of the solved inputs
            nx, nu = c.Gx.shape
            np.testing.assert_allclose(sol.z[j][:nx], c.Gx @ sol.z[j][nx : nx + nu] + c.gx)


def test_closed_loop_warm_solutions_agree_with_clarabel(recorded, reference):
    for (qp, _slots, _fresh, sol), ref in zip(recorded, reference, strict=True):
        assert_agree(qp, sol, ref, "warm")


def test_cold_solutions_agree_with_clarabel(recorded, reference):
    cold = get_backend("daqp", warm_start=False)
    for (qp, slots, fresh, _sol), ref in zip(recorded, reference, strict=True):
        sol = cold.solve_condensed_batch(qp, slots, cold.warm_starts(2), fresh)
        assert not sol.warm.any() and np.all(sol.tries == 1)
        assert_agree(qp, sol, ref, "cold")


def test_the_driver_marks_fresh_starts_and_warm_starts_pay(recorded):
    """The first MPC step of each instance starts afresh, later ones start warm, and the
    warm starts need far fewer active-set iterations than cold solves of the same QPs."""
    _, slots0, fresh0, sol0 = recorded[0]
    assert list(slots0) == [0, 1] and fresh0.all() and not sol0.warm.any()
    warm_flags = np.concatenate([s.warm for *_, s in recorded[1:]])
    assert warm_flags.mean() > 0.9
    cold = get_backend("daqp", warm_start=False)
    it_cold = [cold.solve_condensed_batch(qp, slots).iterations for qp, slots, *_ in recorded[1:]]
    it_warm = [s.iterations for *_, s in recorded[1:]]
    assert np.mean(np.concatenate(it_warm)) < 0.5 * np.mean(np.concatenate(it_cold))


def test_wrong_warm_sets_still_give_the_right_answer(recorded, reference):
    """Random and all-active working sets and the other instance's set: the answer is still
    Clarabel's (DAQP drops what does not belong, or the retries take over)."""
    backend = get_backend("daqp")
    rng = np.random.default_rng(0)
    for (qp, slots, _fresh, _sol), ref in list(zip(recorded, reference, strict=True))[::8]:
        n_con = qp.f.shape[1] + qp.lo.shape[1]
        for codes in (
            rng.choice([0, 1, 3], size=(2, n_con)),
            np.full((2, n_con), 3),
            np.full((2, n_con), 1),
        ):
            warm = WarmStarts(2, STRUCTURE)
            warm.sense, warm.valid[:] = codes.astype(np.int32), True
            sol = backend.solve_condensed_batch(qp, slots, warm, np.zeros(2, bool))
            assert sol.warm.all()
            assert_agree(qp, sol, ref, "wrong warm set")
            # the state now holds the accepted working set, not the wrong one
            assert warm.valid.all() and not np.array_equal(warm.sense, codes)
        swapped = WarmStarts(2, STRUCTURE)
        backend.solve_condensed_batch(qp, slots, swapped)
        swapped.sense = swapped.sense[::-1].copy()
        assert_agree(qp, backend.solve_condensed_batch(qp, slots, swapped), ref, "swapped")


def test_a_rejected_warm_solution_is_retried_then_solved_cold(recorded):
    """With an acceptance test no solution passes, every warm solve takes its three tries
    and ends with exactly the cold solution."""
    qp, slots, *_ = recorded[10]
    strict, warm = get_backend("daqp", warm_tol=-1.0), WarmStarts(2, STRUCTURE)
    strict.solve_condensed_batch(qp, slots, warm)
    sol = strict.solve_condensed_batch(qp, slots, warm)
    assert sol.warm.all() and list(sol.tries) == [3, 3]
    cold = get_backend("daqp", warm_start=False).solve_condensed_batch(qp, slots)
    np.testing.assert_array_equal(sol.z, cold.z)
    assert np.all(sol.iterations > cold.iterations)


def test_invalidated_slots_solve_cold(recorded):
    qp, slots, *_ = recorded[5]
    backend, warm = get_backend("daqp"), WarmStarts(2, STRUCTURE)
    backend.solve_condensed_batch(qp, slots, warm)
    assert warm.valid.all()
    again = backend.solve_condensed_batch(qp, slots, warm, fresh=np.array([True, False]))
    assert list(again.warm) == [False, True]
    cold = get_backend("daqp", warm_start=False).solve_condensed_batch(qp, slots)
    assert again.iterations[0] == cold.iterations[0]
    np.testing.assert_array_equal(again.z[0], cold.z[0])


def test_shift_moves_stage_rows_and_keeps_the_safe_set():
    lay = layout(CP)
    N, M = lay.N, lay.M
    m, n_rows = lay.m, 6 * N + 13
    src = stage_structure(N, M).shift_source(n_rows, True)
    assert src.shape == (m + n_rows,)
    k = np.arange(N - 1)
    np.testing.assert_array_equal(src[2 * k], 2 * (k + 1))  # a_k <- a_{k+1}
    np.testing.assert_array_equal(src[2 * k + 1], 2 * (k + 1) + 1)  # delta_k <- delta_{k+1}
    assert src[2 * (N - 1)] == 2 * (N - 1)  # the last stage keeps its own
    safe = np.r_[3 * N : m, m + 3 * N : m + 3 * N + 13]  # lambda, e_N, terminal and sum rows
    np.testing.assert_array_equal(src[safe], safe)
    env = m + 3 * N + 13
    assert src[env + 3 * 4 + 2] == env + 3 * 5 + 2  # beta of x_5 <- beta of x_6
    assert src[m + N + 3] == m + N + 4  # track lower side, stage 3 <- 4
    np.testing.assert_array_equal(
        stage_structure(N, M).shift_source(n_rows, False), np.arange(m + n_rows)
    )
    # another row layout (e.g. every bounded state as a row): nothing is shifted
    np.testing.assert_array_equal(
        stage_structure(N, M).shift_source(n_rows + 6, True), np.arange(m + n_rows + 6)
    )


def test_threads_and_a_nonfinite_instance(recorded):
    qp, slots, *_ = recorded[3]
    one_thread = get_backend("daqp").solve_condensed_batch(qp, slots, WarmStarts(2, STRUCTURE))
    two = get_backend("daqp", threads=2).solve_condensed_batch(qp, slots, WarmStarts(2, STRUCTURE))
    np.testing.assert_array_equal(one_thread.z, two.z)
    bad = qp._replace(f=qp.f.copy())
    bad.f[1, 0] = np.nan
    sol = get_backend("daqp").solve_condensed_batch(bad, slots, WarmStarts(2, STRUCTURE))
    assert list(sol.status) == [QPStatus.SOLVED, QPStatus.NONFINITE]
    assert np.all(sol.z[1] == 0.0)
    np.testing.assert_array_equal(sol.z[0], one_thread.z[0])


def test_declarations_and_switches(monkeypatch):
    assert declaration(get_backend("daqp")) == ("condensed", "host", "batch")
    assert declaration(get_backend("clarabel")) == ("full", "host", "each")
    assert declaration(get_backend("daqp", form="full")) == ("full", "host", "each")

    class Half:
        name, form, runs_on, solves = "half", "condensed", "host", "batch"

        def solve(self, d): ...

        def solve_condensed(self, c): ...

    with pytest.raises(ValueError, match="solve_condensed_batch"):
        declaration(Half())
    Half.solves = "sometimes"
    with pytest.raises(ValueError, match="solves"):
        declaration(Half())
    monkeypatch.setenv(daqp_module.WARM_START_ENV, "0")
    assert not get_backend("daqp").warm_start
    assert get_backend("daqp", warm_start=True).warm_start
    monkeypatch.delenv(daqp_module.WARM_START_ENV)
    assert get_backend("daqp").warm_start
    with pytest.raises(ValueError, match="threads"):
        get_backend("daqp", threads=0)


def test_capabilities_are_declared_and_checked():
    """What the driver uses beyond a backend's declaration is a declared attribute, checked
    against the method it needs (no getattr probes in the driver)."""
    from jaxdrift.qp.backends.registry import Capabilities, capabilities

    assert capabilities(get_backend("clarabel")) == Capabilities(False, False, ())
    assert capabilities(get_backend("daqp")) == Capabilities(True, False, ())
    s = capabilities(get_backend("structured_jit"))
    assert s.takes_structure and s.lanes_on_device and "fallbacks" in s.count_names

    class Claims:
        name, form, runs_on = "claims", "full", "host"
        lanes_on_device = True

        def solve(self, data):
            raise AssertionError

    with pytest.raises(ValueError, match="lanes_on_device but has no solve_condensed_lanes"):
        capabilities(Claims())

    class Fuses(Claims):
        runs_on, lanes_on_device = "jit", False

    with pytest.raises(ValueError, match="runs_on='jit', which needs"):
        declaration(Fuses())
