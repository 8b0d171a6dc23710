"""Tests of the QP layer: optimality (KKT), backend agreement, closed forms, failure as
a value, batching and the backend registry. All problems are generated from seeds."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from jaxdrift.qp import (
    QPData,
    QPStatus,
    get_backend,
    solve_qp,
    solve_qp_batch,
)
from jaxdrift.qp.problem import CscConverter, finish_solution

BACKENDS = ["clarabel", "piqp"]
SEEDS = range(8)


def random_qp(seed, n=30, me=5, mi=20):
    """A strictly convex QP built backwards from its optimality conditions.

    Pick the optimum ``z_star``, which rows and bounds bind there, and multipliers
    bounded away from zero (strict complementarity, so ``z_star`` is well defined to
    solver precision); then choose ``q`` so that stationarity holds. Returns the data
    and ``z_star``, the exact solution. Inactive rows and bounds keep a slack >= 0.1;
    some are one-sided (+-inf).
    """
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    P = M @ M.T / n + 0.1 * np.eye(n)
    z_star = rng.normal(size=n)
    A, C = rng.normal(size=(me, n)), rng.normal(size=(mi, n))
    Cz = C @ z_star
    l, u = Cz - rng.uniform(0.1, 1.0, mi), Cz + rng.uniform(0.1, 1.0, mi)
    lb, ub = z_star - rng.uniform(0.1, 2.0, n), z_star + rng.uniform(0.1, 2.0, n)
    l[rng.random(mi) < 0.25], u[rng.random(mi) < 0.25] = -np.inf, np.inf
    lb[rng.random(n) < 0.3], ub[rng.random(n) < 0.3] = -np.inf, np.inf
    row_side = rng.choice([-1, 0, 0, 1], size=mi)  # -1: l binds, +1: u binds
    var_side = rng.choice([-1, 0, 0, 0, 1], size=n)
    l[row_side < 0], u[row_side > 0] = Cz[row_side < 0], Cz[row_side > 0]
    lb[var_side < 0], ub[var_side > 0] = z_star[var_side < 0], z_star[var_side > 0]
    # outward normals times multipliers in [0.5, 2]; equality multipliers free
    mu_rows = row_side * rng.uniform(0.5, 2.0, mi)
    mu_vars = var_side * rng.uniform(0.5, 2.0, n)
    q = -(P @ z_star + A.T @ rng.normal(size=me) + C.T @ mu_rows + mu_vars)
    return QPData(P, q, A, A @ z_star, C, l, u, lb, ub), z_star


def infeasible_qp(seed, me=5):
    """``random_qp`` (same shapes) with its first row contradicting a new box."""
    P, q, A, b, C, l, u, lb, ub = random_qp(seed, me=me)[0]
    n = q.size
    C, l, u = C.copy(), l.copy(), u.copy()
    C[0], l[0], u[0] = 1.0, n + 1.0, np.inf  # sum(z) >= n + 1 ...
    lb, ub = np.full(n, -1.0), np.full(n, 1.0)  # ... but sum(z) <= n
    return QPData(P, q, A, b, C, l, u, lb, ub)


def kkt_residual(data, x, tol=1e-6):
    """Stationarity residual of ``x`` with the best sign-correct multipliers.

    Constraints active at ``x`` (within ``tol``) get a multiplier >= 0 on their
    outward normal, equalities a free one; the multipliers are fitted by bounded least
    squares. Independent of the solvers' own duals.
    """
    P, q, A, b, C, l, u, lb, ub = data
    n = q.size
    eye = np.eye(n)
    normals = [C[C @ x >= u - tol], -C[C @ x <= l + tol], eye[x >= ub - tol], -eye[x <= lb + tol]]
    N = np.vstack([A] + normals)
    lower = np.concatenate([np.full(A.shape[0], -np.inf), np.zeros(N.shape[0] - A.shape[0])])
    fit = lsq_linear(N.T, -(P @ x + q), bounds=(lower, np.inf), tol=1e-14)
    return np.abs(P @ x + q + N.T @ fit.x).max()


def primal_violation(data, x):
    P, q, A, b, C, l, u, lb, ub = data
    Cx = C @ x
    parts = [np.abs(A @ x - b), Cx - u, l - Cx, x - ub, lb - x, [0.0]]
    return max(np.max(p) for p in parts)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_random_qp_satisfies_kkt(backend, seed):
    data, z_star = random_qp(seed)
    sol = solve_qp(data, backend)
    assert sol.status == QPStatus.SOLVED
    assert primal_violation(data, sol.x) < 1e-7
    assert kkt_residual(data, sol.x) < 1e-6
    np.testing.assert_allclose(sol.x, z_star, atol=1e-6)
    assert np.isclose(sol.objective, 0.5 * sol.x @ data.P @ sol.x + data.q @ sol.x)


@pytest.mark.parametrize("seed", SEEDS)
def test_clarabel_and_piqp_agree(seed):
    data, _ = random_qp(seed)
    ref, other = solve_qp(data, "clarabel"), solve_qp(data, "piqp")
    assert ref.status == other.status == QPStatus.SOLVED
    np.testing.assert_allclose(other.x, ref.x, atol=1e-6, rtol=0)
    np.testing.assert_allclose(other.objective, ref.objective, rtol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_box_constrained_diagonal_qp_is_clipped_minimiser(backend):
    rng = np.random.default_rng(10)
    n = 40
    d, q = rng.uniform(0.5, 5.0, n), rng.normal(size=n) * 3
    lb, ub = rng.uniform(-1.0, -0.1, n), rng.uniform(0.1, 1.0, n)
    lb[:5], ub[5:10] = -np.inf, np.inf  # one-sided boxes, still a closed form
    empty = np.zeros((0, n))
    data = QPData(np.diag(d), q, empty, np.zeros(0), empty, np.zeros(0), np.zeros(0), lb, ub)
    sol = solve_qp(data, backend)
    assert sol.status == QPStatus.SOLVED
    np.testing.assert_allclose(sol.x, np.clip(-q / d, lb, ub), atol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_equality_constrained_least_norm(backend):
    rng = np.random.default_rng(11)
    n, me = 25, 8
    A, b = rng.normal(size=(me, n)), rng.normal(size=me)
    free, empty = np.full(n, np.inf), np.zeros((0, n))
    data = QPData(np.eye(n), np.zeros(n), A, b, empty, np.zeros(0), np.zeros(0), -free, free)
    sol = solve_qp(data, backend)
    assert sol.status == QPStatus.SOLVED
    np.testing.assert_allclose(sol.x, np.linalg.pinv(A) @ b, atol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_sided_row_is_halfspace_projection(backend):
    rng = np.random.default_rng(12)
    n = 20
    c, a = rng.normal(size=n), rng.normal(size=n)
    beta = a @ c - 1.0  # c violates a'z <= beta, so the row binds
    free = np.full(n, np.inf)
    data = QPData(
        np.eye(n), -c, np.zeros((0, n)), np.zeros(0), a[None], [-np.inf], [beta], -free, free
    )
    sol = solve_qp(QPData(*map(np.asarray, data)), backend)
    assert sol.status == QPStatus.SOLVED
    np.testing.assert_allclose(sol.x, c - (a @ c - beta) / (a @ a) * a, atol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_qp_is_a_status_not_an_exception(backend):
    sol = solve_qp(infeasible_qp(0), backend)
    assert sol.status == QPStatus.INFEASIBLE
    assert np.isnan(sol.x).all() and np.isnan(sol.objective)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "field, index, value",
    [("q", 3, np.nan), ("P", 0, np.nan), ("l", 2, np.inf), ("ub", 1, -np.inf)],
)
def test_nonfinite_input_is_reported(backend, field, index, value):
    data, _ = random_qp(1)
    bad = getattr(data, field).copy()
    bad.ravel()[index] = value
    sol = solve_qp(data._replace(**{field: bad}), backend)
    assert sol.status == QPStatus.NONFINITE
    assert np.isnan(sol.x).all()


def test_solved_status_with_nonfinite_iterate_is_not_trusted():
    data, _ = random_qp(2)
    x = np.ones(data.q.size)
    assert finish_solution(data, x, QPStatus.SOLVED, 5, 0.0).status == QPStatus.SOLVED
    x[4] = np.nan
    sol = finish_solution(data, x, QPStatus.SOLVED, 5, 0.0)
    assert sol.status == QPStatus.NONFINITE and np.isnan(sol.x).all()


def batch_with_one_infeasible(B=6, bad=3):
    instances = [infeasible_qp(i) if i == bad else random_qp(i)[0] for i in range(B)]
    return QPData(*(np.stack(fields) for fields in zip(*instances, strict=True))), instances


@pytest.mark.parametrize("backend", BACKENDS)
def test_batch_equals_loop_and_isolates_failure(backend):
    batch, instances = batch_with_one_infeasible()
    result = solve_qp_batch(batch, backend)
    assert result.x.shape == (6, 30) and result.status.shape == (6,)
    for i, data in enumerate(instances):
        single = solve_qp(data, backend)
        assert result.status[i] == single.status
        np.testing.assert_allclose(result.x[i], single.x, atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(result.objective[i], single.objective, rtol=1e-9, equal_nan=True)
    expected = [QPStatus.SOLVED] * 6
    expected[3] = QPStatus.INFEASIBLE
    assert list(result.status) == expected
    assert np.isfinite(np.delete(result.x, 3, axis=0)).all()


def test_batch_isolates_nonfinite_input():
    batch, _ = batch_with_one_infeasible()
    batch.P[1, 2, 2] = np.nan
    result = solve_qp_batch(batch, "clarabel")
    assert list(result.status[1:4]) == [QPStatus.NONFINITE, QPStatus.SOLVED, QPStatus.INFEASIBLE]
    assert np.isnan(result.x[1]).all() and np.isfinite(result.x[2]).all()


def test_jax_arrays_are_accepted():
    import jax.numpy as jnp

    data, z_star = random_qp(5)
    sol = solve_qp(QPData(*(jnp.asarray(field) for field in data)))
    assert sol.status == QPStatus.SOLVED
    np.testing.assert_allclose(sol.x, z_star, atol=1e-6)


def test_unknown_backend_lists_allowed_names():
    with pytest.raises(ValueError, match="allowed names: clarabel, daqp, piqp"):
        solve_qp(random_qp(0)[0], "gurobi")
    with pytest.raises(ValueError, match="clarabel"):
        get_backend("nope")


def test_backend_options_reach_the_solver():
    # an iteration limit of 1 cannot solve a constrained QP: the option is really used
    data, _ = random_qp(0)
    assert solve_qp(data, get_backend("clarabel", max_iter=1)).status == QPStatus.MAX_ITER
    assert solve_qp(data, get_backend("piqp", max_iter=1)).status == QPStatus.MAX_ITER


def test_inconsistent_shapes_raise():
    data, _ = random_qp(0)
    with pytest.raises(ValueError, match="QPData.C"):
        solve_qp(data._replace(C=data.C[:, :-1]))


def test_csc_converter_keeps_up_with_a_changing_pattern():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(12, 9)) * (rng.random((12, 9)) < 0.3)
    convert = CscConverter()
    np.testing.assert_array_equal(convert(M).toarray(), M)
    M2 = M.copy()
    M2[M == 0] = 0.0
    M2[0, M[0] == 0] = 7.0  # new nonzeros outside the cached pattern
    M2[M != 0] *= 0.5
    np.testing.assert_array_equal(convert(M2).toarray(), M2)
    np.testing.assert_array_equal(convert(np.zeros_like(M)).toarray(), 0.0)
    np.testing.assert_array_equal(convert(M).toarray(), M)
