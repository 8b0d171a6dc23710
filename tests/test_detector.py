"""Tests for the offline drift detector (paper eq. 14, persistence T_d).

All signals are synthetic and built in the test; expected values follow from the
definition, not from stored numbers.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdrift.sim import detector
from jaxdrift.sim.detector import (
    DetectorParams,
    detect_lap,
    detect_laps,
    first_drift_lap,
    in_drift_set,
    persistence_samples,
    relabel_grid,
    run_lengths,
)

jax.config.update("jax_enable_x64", True)  # before any array below is built

DT = 0.05
NOMINAL = DetectorParams()
BETA_TH = math.radians(8.0)


@pytest.fixture(autouse=True)
def _strict_promotion():
    # The package must run under the strict settings the project's tests use.
    with jax.numpy_dtype_promotion("strict"), jax.numpy_rank_promotion("raise"):
        yield


def _lap(runs, T=40, n_valid=None, beta=0.2, r=0.8, rho=0.9):
    """Lap of T samples, below thresholds except on the given (start, length) runs."""
    b = np.full(T, 0.01)
    rr = np.full(T, 0.1)
    rh = np.full(T, 0.3)
    for start, length in runs:
        b[start : start + length] = beta
        rr[start : start + length] = r
        rh[start : start + length] = rho
    valid = np.arange(T) < (T if n_valid is None else n_valid)
    return jnp.asarray(b), jnp.asarray(rr), jnp.asarray(rh), jnp.asarray(valid)


def test_persistence_six_samples_is_drift_five_is_not():
    assert bool(detect_lap(*_lap([(10, 6)]), NOMINAL, DT)["is_drift_lap"])
    assert not bool(detect_lap(*_lap([(10, 5)]), NOMINAL, DT)["is_drift_lap"])
    # Two runs of 5 with one sample out of D between them: 10 member samples, no run of 6.
    out = detect_lap(*_lap([(10, 5), (16, 5)]), NOMINAL, DT)
    assert int(jnp.sum(out["member"])) == 10
    assert not bool(out["is_drift_lap"])
    assert float(out["drift_duration_s"]) == 0.0


def test_run_lengths_counts_current_run_and_respects_valid():
    member = jnp.array([1, 1, 0, 1, 1, 1, 0, 0, 1], dtype=bool)
    np.testing.assert_array_equal(run_lengths(member), [1, 2, 0, 1, 2, 3, 0, 0, 1])
    valid = jnp.array([1, 1, 1, 1, 0, 1, 1, 1, 1], dtype=bool)
    np.testing.assert_array_equal(run_lengths(member, valid), [1, 2, 0, 1, 0, 1, 0, 0, 1])


@pytest.mark.parametrize("field", ["beta", "r", "rho"])
def test_thresholds_are_inclusive(field):
    at = {"beta": BETA_TH, "r": 0.45, "rho": 0.82}[field]
    lap_at = _lap([(5, 6)], **{field: at})
    assert bool(detect_lap(*lap_at, NOMINAL, DT)["is_drift_lap"])
    lap_below = _lap([(5, 6)], **{field: np.nextafter(at, 0.0)})
    assert not bool(detect_lap(*lap_below, NOMINAL, DT)["is_drift_lap"])


def test_sign_symmetry_of_beta_and_r():
    b, r, rho, valid = _lap([(3, 6)])
    for sb, sr in [(-1, 1), (1, -1), (-1, -1)]:
        np.testing.assert_array_equal(
            in_drift_set(sb * b, sr * r, rho, NOMINAL), in_drift_set(b, r, rho, NOMINAL)
        )
        assert bool(detect_lap(sb * b, sr * r, rho, valid, NOMINAL, DT)["is_drift_lap"])
    # rho_r is a utilisation, not a signed quantity: a negative value is not in D.
    assert not bool(jnp.any(in_drift_set(b, r, -rho, NOMINAL)))


def test_sustained_marks_whole_run_and_duration():
    T, n_valid = 40, 30
    out = detect_lap(*_lap([(7, 6), (20, 3)], T=T, n_valid=n_valid), NOMINAL, DT)
    expected = np.zeros(T, dtype=bool)
    expected[7:13] = True  # all six, including the first n-1 samples; the run of 3 is not
    np.testing.assert_array_equal(out["sustained"], expected)
    assert float(out["drift_duration_s"]) == pytest.approx(6 * DT, abs=1e-12)
    assert float(out["drift_fraction"]) == pytest.approx(6 / n_valid, abs=1e-12)
    assert float(out["longest_run_s"]) == pytest.approx(6 * DT, abs=1e-12)
    assert int(out["n_persist"]) == 6


def test_padding_never_counts():
    T = 30
    # Samples 24..29 exceed every threshold but are padding.
    b, r, rho, valid = _lap([(24, 6)], T=T, n_valid=24)
    out = detect_lap(b, r, rho, valid, NOMINAL, DT)
    assert not bool(jnp.any(out["member"]))
    assert not bool(out["is_drift_lap"])
    # A run of 8 whose last 4 samples are padding leaves 4 real samples: not sustained.
    b, r, rho, valid = _lap([(20, 8)], T=T, n_valid=24)
    out = detect_lap(b, r, rho, valid, NOMINAL, DT)
    assert int(jnp.sum(out["member"])) == 4
    assert not bool(out["is_drift_lap"])


def test_nan_samples_are_not_members():
    b, r, rho, valid = _lap([(5, 6)])
    b = b.at[7].set(jnp.nan)
    assert not bool(detect_lap(b, r, rho, valid, NOMINAL, DT)["is_drift_lap"])


def test_persistence_rounding():
    np.testing.assert_array_equal(
        persistence_samples(jnp.array([0.20, 0.30, 0.50]), DT), [4, 6, 10]
    )
    # Float error in t_d/dt must not drop a sample anywhere on a fine grid of multiples.
    k = np.arange(1, 200)
    np.testing.assert_array_equal(persistence_samples(jnp.asarray(k * DT), DT), k)
    assert int(persistence_samples(0.0, DT)) == 1
    # Documented tie rule: half-sample persistence times round up, whatever the float error.
    np.testing.assert_array_equal(persistence_samples(jnp.asarray((k + 0.5) * DT), DT), k + 1)


def _random_laps(key, lead=(2,), n_laps=5, T=60):
    """Smooth random signals that wander across the thresholds, with ragged padding."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    shape = (*lead, n_laps, T)
    kernel = jnp.ones(5) / 5.0

    def smooth(k, scale, offset):
        x = jax.random.normal(k, shape)
        x = jnp.apply_along_axis(lambda v: jnp.convolve(v, kernel, mode="same"), -1, x)
        return offset + scale * x

    beta = smooth(k1, 0.35, 0.0)
    r = smooth(k2, 1.2, 0.0)
    rho = smooth(k3, 0.35, 0.8)
    lengths = np.asarray(jax.random.randint(k4, (*lead, n_laps, 1), T // 2, T + 1))
    valid = jnp.asarray(np.arange(T) < lengths)
    return beta, r, rho, valid


def test_relabel_grid_matches_python_loop():
    beta, r, rho, valid = _random_laps(jax.random.PRNGKey(0))
    beta_th = jnp.radians(jnp.array([4.0, 8.0, 12.0]))
    r_th = jnp.array([0.3, 0.45])
    rho_th = jnp.array([0.7, 0.82, 0.9])
    t_d = jnp.array([0.20, 0.30, 0.50])
    lap_numbers = jnp.arange(1, 6)
    lap_mask = jnp.array([True, False, True, True, True])
    out = relabel_grid(beta, r, rho, valid, beta_th, r_th, rho_th, t_d, DT, lap_numbers, lap_mask)
    assert out["is_drift_lap"].shape == (3, 2, 3, 3, 2, 5)
    assert out["drift_duration_s"].shape == (3, 2, 3, 3, 2, 5)
    assert out["first_drift_lap"].shape == (3, 2, 3, 3, 2)

    per_run = jax.jit(jax.vmap(detect_laps, in_axes=(0, 0, 0, 0, None, None)))
    for i, j, k, m in itertools.product(range(3), range(2), range(3), range(3)):
        p = DetectorParams(beta_th[i], r_th[j], rho_th[k], t_d[m])
        ref = per_run(beta, r, rho, valid, p, DT)
        got = {key: val[i, j, k, m] for key, val in out.items()}
        np.testing.assert_array_equal(got["is_drift_lap"], ref["is_drift_lap"])
        np.testing.assert_allclose(got["drift_duration_s"], ref["drift_duration_s"], atol=1e-12)
        for run in range(2):
            drift = np.asarray(ref["is_drift_lap"][run]) & np.asarray(lap_mask)
            expected = int(np.asarray(lap_numbers)[drift].min()) if drift.any() else -1
            assert int(got["first_drift_lap"][run]) == expected
    # The grid must actually separate cases, or the comparison above proves little.
    flags = np.asarray(out["is_drift_lap"])
    assert flags.any() and not flags.all()
    # Longer persistence can only remove drift labels.
    assert np.all(flags[..., 2, :, :] <= flags[..., 0, :, :])


def test_relabel_grid_matches_vmapped_batched_params():
    beta, r, rho, valid = _random_laps(jax.random.PRNGKey(1), lead=())
    t_d = jnp.array([0.20, 0.30, 0.50])
    params = DetectorParams(t_d=t_d)  # batched leaf t_d, others scalar
    axes = jax.tree_util.tree_map(lambda leaf: 0 if leaf.ndim else None, params)
    sweep = jax.vmap(detect_laps, in_axes=(None, None, None, None, axes, None))
    ref = sweep(beta, r, rho, valid, params, DT)
    nominal = [jnp.array([x]) for x in (BETA_TH, 0.45, 0.82)]
    out = relabel_grid(beta, r, rho, valid, *nominal, t_d, DT)
    np.testing.assert_array_equal(out["is_drift_lap"][0, 0, 0], ref["is_drift_lap"])


def test_first_drift_lap():
    laps = jnp.arange(1, 13)
    none = jnp.zeros(12, dtype=bool)
    assert int(first_drift_lap(none, laps)) == -1
    flags = none.at[10].set(True).at[11].set(True)
    assert int(first_drift_lap(flags, laps)) == 11
    flags = flags.at[8].set(True)
    assert int(first_drift_lap(flags, laps)) == 9
    rejected = jnp.ones(12, dtype=bool).at[8].set(False)
    assert int(first_drift_lap(flags, laps, rejected)) == 11
    assert int(first_drift_lap(flags, laps, jnp.zeros(12, dtype=bool))) == -1


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"beta_th_rad": -0.1}, "beta_th_rad"),
        ({"beta_th_rad": 8.0}, "beta_th_rad"),  # degrees passed by mistake
        ({"r_th": float("nan")}, "r_th"),
        ({"r_th": -1.0}, "r_th"),
        ({"rho_th": 0.0}, "rho_th"),
        ({"rho_th": 2.5}, "rho_th"),
        ({"t_d": -0.05}, "t_d"),
        ({"t_d": jnp.array([0.2, float("inf")])}, "t_d"),
    ],
)
def test_validation_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DetectorParams(**kwargs)


def test_validation_accepts_edges_and_skips_tracers():
    DetectorParams(beta_th_rad=0.0, r_th=0.0, rho_th=2.0, t_d=0.0)
    # Inside jit the values are unknown: construction must not raise or concretise.
    built = jax.jit(lambda t: DetectorParams(t_d=t).t_d)(jnp.asarray(-1.0))
    assert float(built) == -1.0
    with pytest.raises(ValueError, match="t_d"):
        relabel_grid(
            *(x[None] for x in _lap([(0, 6)])), *(jnp.array([v]) for v in (0.1, 0.4, 0.8, -0.3))
        )


def test_threshold_changes_do_not_recompile():
    traces = []

    def counted(beta, r, rho, valid, params):
        traces.append(1)  # Python side effect: runs once per trace
        return detect_laps(beta, r, rho, valid, params, DT)["is_drift_lap"]

    jitted = jax.jit(counted)
    b, r, rho, valid = (jnp.stack([x, x]) for x in _lap([(3, 8)]))
    results = [
        jitted(b, r, rho, valid, DetectorParams(t_d=t_d, rho_th=rho_th, r_th=0.3 + t_d))
        for t_d, rho_th in [(0.30, 0.82), (0.50, 0.82), (0.20, 0.95), (0.0, 1.0)]
    ]
    assert len(traces) == 1
    # The values did reach the compiled function: a run of 8 passes 6 and 4, fails 10.
    assert [bool(x[0]) for x in results] == [True, False, False, False]

    grid_args = _random_laps(jax.random.PRNGKey(2))
    before = detector._relabel_grid_core._cache_size()
    for scale in (1.0, 1.5, 2.0):
        relabel_grid(
            *grid_args,
            scale * jnp.array([0.1, 0.2]),
            jnp.array([0.4]),
            jnp.array([0.8]) / scale,
            scale * jnp.array([0.2, 0.3]),
            DT,
        )
    assert detector._relabel_grid_core._cache_size() - before <= 1
