"""Batched engine: every instance of a batch equals the single-instance reference run."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.batch import run_batch
from jaxdrift.sim.laps import run_laps
from jaxdrift.track import track_from_segments


@pytest.fixture(scope="module")
def stadium():
    r = 1.5
    return track_from_segments([4.0, math.pi * r, 4.0, math.pi * r], [0.0, 1 / r, 0.0, 1 / r],
                               name="stadium")  # fmt: skip


def test_batch_instances_equal_single_runs(stadium):
    cp = jaxdrift.ControllerParams()
    mus = (0.6, 1.0)
    methods = ("be_lmpc", "fixed")
    batch = run_batch(jaxdrift.VehicleParams(mu=jnp.array(mus)), cp, stadium, methods=methods,
                      n_laps=4)  # fmt: skip
    for mu, method, rb in zip(mus, methods, batch, strict=True):
        rs = run_laps(jaxdrift.VehicleParams(mu=mu), cp, stadium, method=method, n_laps=4)
        assert rb.failed == rs.failed == ""
        np.testing.assert_array_equal(rb.accepted, rs.accepted)
        np.testing.assert_allclose(rb.lap_time, rs.lap_time, rtol=1e-6)
        np.testing.assert_array_equal(rb.lap_end, rs.lap_end)
        np.testing.assert_array_equal(rb.mode, rs.mode)
        np.testing.assert_allclose(rb.X, rs.X, atol=1e-6)
        np.testing.assert_allclose(rb.eta, rs.eta, equal_nan=True)


def test_batch_rejects_bad_arguments(stadium):
    cp = jaxdrift.ControllerParams()
    vp = jaxdrift.VehicleParams(mu=jnp.array([0.6, 0.8]))
    with pytest.raises(ValueError, match="method"):
        run_batch(vp, cp, stadium, methods="drifty", n_laps=4)
    with pytest.raises(ValueError, match="2 instances"):
        run_batch(vp, cp, stadium, methods=["be_lmpc"], n_laps=4)
    with pytest.raises(ValueError, match="n_laps"):
        run_batch(vp, cp, stadium, n_laps=2)


def test_a_failing_instance_is_marked_and_the_rest_finish(stadium):
    """mu = 0.05 cannot hold the follower's 1 m/s^2 on the 1.5 m arcs: it slides off, its
    initial laps are rejected and it stops with a reason; its neighbour is unaffected."""
    cp = jaxdrift.ControllerParams()
    good, bad = run_batch(jaxdrift.VehicleParams(mu=jnp.array([0.6, 0.05])), cp, stadium,
                          n_laps=3, backend="daqp")  # fmt: skip
    assert good.failed == "" and good.accepted.all() and len(good.lap_time) == 3
    assert bad.failed != "" and not bad.accepted.all()
    assert "track margin" in " ".join(bad.reject_reason)
