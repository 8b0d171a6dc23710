"""Per-lap steering measures (jaxdrift.analysis.steering) against hand-built laps."""

import numpy as np
import pytest

from jaxdrift.analysis.steering import steering_activity


def test_a_step_to_step_oscillation_at_the_rate_limit_is_counted_as_such():
    n = 41
    zigzag = 0.025 * (-1.0) ** np.arange(n)  # moves 0.05 rad = 1 rad/s x 0.05 s every step
    smooth = 0.1 * np.sin(np.linspace(0.0, np.pi, n))  # one slow swing
    delta = np.stack([zigzag, smooth])
    out = steering_activity(delta, np.ones_like(delta, bool), ddelta_max=1.0, Ts=0.05)
    np.testing.assert_allclose(out["total_variation"], [0.05 * (n - 1), 0.2], rtol=1e-9)
    np.testing.assert_allclose(out["reversal_fraction"], [1.0, 1 / (n - 2)])  # its peak
    np.testing.assert_allclose(out["at_rate_fraction"], [1.0, 0.0])
    # a slower limit would not call the zigzag "at the limit"
    assert steering_activity(zigzag, np.ones(n, bool), ddelta_max=2.0)["at_rate_fraction"] == 0


def test_padding_never_counts():
    delta = np.array([0.0, 0.05, 0.0, np.nan, np.nan])  # padding holds NaN in results
    valid = np.array([True, True, True, False, False])
    out = steering_activity(delta, valid, ddelta_max=1.0, Ts=0.05)
    assert out["total_variation"] == pytest.approx(0.1)
    assert out["reversal_fraction"] == 1.0 and out["at_rate_fraction"] == 1.0
    empty = steering_activity(delta, np.zeros(5, bool), ddelta_max=1.0)
    assert all(np.isnan(v) for v in empty.values())
