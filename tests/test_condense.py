"""Condensing of the BE-LMPC QP and the DAQP backend: the condensed QP is the full one
(same objective and constraints on the expanded point), DAQP agrees with Clarabel, the
batched condensing equals a loop, and an infeasible QP is a status, not an exception."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("daqp")

import jaxdrift  # noqa: E402
from jaxdrift.control.layout import (  # noqa: E402
    layout,
    stage_structure,
    structural_state_idx,
    structure_from_sizes,
)
from jaxdrift.qp import QPData, QPStatus, get_backend, solve_qp  # noqa: E402
from jaxdrift.qp.condense import (  # noqa: E402
    CondensedQP,
    condense_batch,
    condense_qp_arrays,
    expand,
)
from jaxdrift.sim import kernels  # noqa: E402

STEPS = (30, 120, 200, 300, 330, 390)  # straights, corners, the lap's far side


@pytest.fixture(scope="module")
def qps():
    """Realistic QPs along a path-follower run on paper80 (as in test_lmpc), plus a few
    perturbed copies (shifted measured state, random cost-to-go on the safe set)."""
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()

    x0 = jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0])
    X, S, U = kernels.follower_trajectory(x0, vp, cp, track, 400)
    K = 420
    safe_set = kernels.follower_safe_set(X, S, K)

    @jax.jit
    def qp_at(k, dx, dQ):
        return kernels.follower_mpc_problem(k, X, S, U, safe_set, vp, cp, track, dx, dQ)[0]

    rng = np.random.default_rng(0)
    zero_dx, zero_dQ = jnp.zeros(6), jnp.zeros((2, K))
    out = [qp_at(k, zero_dx, zero_dQ) for k in STEPS]
    for k in STEPS[1::2]:
        dx = jnp.asarray(rng.normal(0.0, [0.02, 0.02, 0.01, 0.05, 0.02, 0.01]))
        out.append(qp_at(k, dx, jnp.asarray(rng.uniform(0.0, 5.0, (2, K)))))
    lay = layout(cp)
    return [QPData(*(np.asarray(a) for a in qp)) for qp in out], lay.N, lay.M


@pytest.fixture(scope="module")
def solved(qps):
    datas, N, M = qps
    daqp = get_backend("daqp", structure=structure_from_sizes)
    return [(d, solve_qp(d, "clarabel"), daqp.solve(d)) for d in datas]


def _max_violation(d: QPData, z):
    Cz = d.C @ z
    return max(
        np.abs(d.A @ z - d.b).max(),
        np.maximum(d.l - Cz, 0).max(),
        np.maximum(Cz - d.u, 0).max(),
        np.maximum(d.lb - z, 0).max(),
        np.maximum(z - d.ub, 0).max(),
    )


def test_condensed_qp_is_the_full_qp(qps):
    """At any y: the expanded z meets the dynamics, and the condensed objective and rows
    equal the full ones (so only the structurally bounded states are dropped)."""
    datas, N, M = qps
    d = datas[0]
    c = CondensedQP(*(np.asarray(a) for a in condense_qp_arrays(d, stage_structure(N, M))))
    m, nx = c.f.shape[0], 6 * (N + 1)
    assert c.H.shape == (m, m) == (3 * N + M + 6,) * 2 and c.Aineq.shape == (3 * N + 13 + 3 * N, m)
    y = np.random.default_rng(1).normal(size=m)
    z = expand(y, c)
    np.testing.assert_allclose(d.A[:nx] @ z, d.b[:nx], atol=1e-10)
    full = 0.5 * z @ d.P @ z + d.q @ z
    assert abs(0.5 * y @ c.H @ y + c.f @ y + c.c0 - full) <= 1e-9 * max(1.0, abs(full))
    idx = list(structural_state_idx(N))
    rows = np.concatenate([d.C @ z, d.A[nx:] @ z, z[idx]])
    lo = np.concatenate([d.l, d.b[nx:], d.lb[idx]])
    hi = np.concatenate([d.u, d.b[nx:], d.ub[idx]])
    Ay = c.Aineq @ y
    assert np.array_equal(np.isfinite(c.lo), np.isfinite(lo))
    assert np.array_equal(np.isfinite(c.hi), np.isfinite(hi))
    fl, fh = np.isfinite(lo), np.isfinite(hi)
    np.testing.assert_allclose((Ay - c.lo)[fl], (rows - lo)[fl], atol=1e-9)
    np.testing.assert_allclose((c.hi - Ay)[fh], (hi - rows)[fh], atol=1e-9)
    assert c.is_eq.sum() == 1 and np.all(c.lo[c.is_eq] == c.hi[c.is_eq])
    # every finite state bound of build_qp is one of the structural rows
    bounded = np.isfinite(d.lb[:nx]) | np.isfinite(d.ub[:nx])
    assert np.flatnonzero(bounded).tolist() == list(structural_state_idx(N))
    # the diagonal-cost shortcut equals the dense formula
    dense = condense_qp_arrays(d, stage_structure(N, M), dense_cost=True)
    np.testing.assert_allclose(np.asarray(dense.H), c.H, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(dense.f), c.f, rtol=1e-12, atol=1e-12)


def test_daqp_agrees_with_clarabel(solved):
    for d, ref, sol in solved:
        assert ref.status == QPStatus.SOLVED and sol.status == QPStatus.SOLVED
        assert _max_violation(d, sol.x) <= 1e-6
        assert abs(sol.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))
        nx = 6 * (d.b.shape[0] // 6)
        np.testing.assert_allclose(sol.x[:nx], ref.x[:nx], atol=1e-5)


def test_batched_condensing_equals_loop_and_solves(qps, solved):
    datas, N, M = qps
    batch = QPData(*(jnp.stack(a) for a in zip(*datas, strict=True)))
    cb = jax.tree.map(np.asarray, condense_batch(batch, stage_structure(N, M)))
    daqp = get_backend("daqp", structure=structure_from_sizes)
    for i, (d, _ref, sol) in enumerate(solved):
        one = condense_qp_arrays(d, stage_structure(N, M))
        ci = CondensedQP(*(a[i] for a in cb))
        for a, b in zip(ci, one, strict=True):
            np.testing.assert_allclose(a, np.asarray(b), rtol=1e-12, atol=1e-12)
        # the engine path: condensed in JAX, only the small matrices go to DAQP
        fast = daqp.solve_condensed(ci)
        assert fast.status == QPStatus.SOLVED and fast.x.shape == d.q.shape
        np.testing.assert_allclose(fast.x, sol.x, atol=1e-9)
        assert abs(fast.objective - sol.objective) <= 1e-9 * max(1.0, abs(sol.objective))


def test_infeasible_nonfinite_and_foreign_qps_are_statuses(qps):
    datas, N, M = qps
    d = datas[0]
    lb = d.lb.copy()
    lb[6 * 1 + 3] = 50.0  # v_1 >= 50 m/s: unreachable in one step with bounded acceleration
    ub = d.ub.copy()
    ub[6 * 1 + 3] = 60.0
    bad = d._replace(lb=lb, ub=ub)
    daqp = get_backend("daqp", structure=structure_from_sizes)
    assert solve_qp(bad, "clarabel").status == QPStatus.INFEASIBLE
    sol = daqp.solve(bad)
    assert sol.status == QPStatus.INFEASIBLE and np.isnan(sol.x).all()
    q = d.q.copy()
    q[-1] = np.nan
    assert daqp.solve(d._replace(q=q)).status == QPStatus.NONFINITE
    A = d.A.copy()
    A[10, 200] = 1.0  # an equality coupling outside the dynamics pattern: not condensable
    assert daqp.solve(d._replace(A=A)).status == QPStatus.OTHER


def test_fused_condensed_assembly_solves_the_same_qp():
    """build_condensed_qp (no dense matrices) gives the same solution as build_qp."""
    import jaxdrift
    from jaxdrift.control.condensed import build_condensed_qp
    from jaxdrift.control.lmpc import build_qp
    from jaxdrift.qp import QPData, get_backend, solve_qp

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    rng = np.random.default_rng(5)
    N = cp.N
    x = jnp.array([18.0, 0.2, 0.3, 2.0, 0.5, -0.05])
    U = jnp.tile(jnp.array([0.2, 0.15]), (N, 1))
    X = [x]
    for k in range(N):
        X.append(jaxdrift.plant_step(X[-1], U[k], vp))
    X = jnp.stack(X)
    Xs = X[-1][None, :] + jnp.asarray(
        rng.normal(scale=[0.05, 0.05, 0.02, 0.05, 0.05, 0.01], size=(32, 6))
    )
    Qt = jnp.tile(jnp.arange(15.0, -1.0, -1.0), 2)
    args = (x, 0.15, X, U, 18.0, 0.3, 3.0, Xs, Qt, vp, cp, track)
    full = QPData(*(np.asarray(a) for a in build_qp(*args)))
    cqp = build_condensed_qp(*args)
    ref = solve_qp(full, "clarabel")
    sol = get_backend("daqp").solve_condensed(cqp, full)
    assert ref.status == 0 and sol.status == 0
    assert abs(sol.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)
    # what the driver sends a batch solver: H as its diagonal, no Gx (expanded on the
    # JAX side); the same solution, and the expansion is the rollout
    from jaxdrift.sim.driver import _expand, _lean

    lean, (Gx, gx) = _lean(build_condensed_qp(*args, hessian="diagonal"))
    np.testing.assert_array_equal(np.diag(np.asarray(lean.H)), np.asarray(cqp.H))
    batch = type(lean)(*(None if a is None else np.asarray(a)[None] for a in lean))
    y = get_backend("daqp").solve_condensed_batch(batch).z
    z = np.asarray(_expand(jnp.asarray(Gx)[None], jnp.asarray(gx)[None], jnp.asarray(y)))[0]
    np.testing.assert_allclose(z, sol.x, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="hessian"):
        build_condensed_qp(*args, hessian="sparse")
