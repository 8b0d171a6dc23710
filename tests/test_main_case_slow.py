"""Full 12-lap runs of the paper's cases (opt-in: ``pytest -m slow``; ~6 min on 2 cores).

They check the behaviour the study is about, against the lap loop's own outputs: at
mu = 0.6 BE-LMPC keeps every lap recoverable, cuts lap time by at least 40 % from lap 3
to lap 12 and drifts; at mu = 1.2 it never drifts; the grip-constrained and fixed-envelope
variants are slower on lap 12 and never drift.
"""

import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.laps import run_laps
from jaxdrift.sim.metrics import run_to_dataset

pytestmark = pytest.mark.slow


def _run(mu, method):
    from jaxdrift.sim.metrics import lap_table

    vp, cp, track = jaxdrift.VehicleParams(mu=mu), jaxdrift.ControllerParams(), jaxdrift.paper80()
    res = run_laps(vp, cp, track, method=method, n_laps=12)
    ds = run_to_dataset(res, vp, cp, track)
    print(f"\nmu = {mu}, {method}\n{lap_table(ds)}")  # shown with pytest -s
    return res, ds


@pytest.fixture(scope="module")
def runs():
    return {key: _run(*key) for key in [(0.6, "be_lmpc"), (1.2, "be_lmpc"), (0.6, "grip"),
                                        (0.6, "fixed")]}  # fmt: skip


def test_low_friction_learns_and_drifts(runs):
    res, ds = runs[(0.6, "be_lmpc")]
    assert res.failed == "" and bool(ds.accepted.all())
    t = ds.lap_time.values
    assert t[11] <= 0.6 * t[2]  # >= 40 % faster from lap 3 to lap 12
    assert np.all(np.diff(t[2:]) < 0)  # every learning lap improves
    assert int(ds.first_drift_lap) > 2
    assert "D" in list(ds.event.values)


def test_high_friction_never_drifts(runs):
    res, ds = runs[(1.2, "be_lmpc")]
    assert res.failed == "" and bool(ds.accepted.all())
    assert int(ds.first_drift_lap) == -1
    assert float(ds.max_rho_r.max()) < float(runs[(0.6, "be_lmpc")][1].max_rho_r.max())


@pytest.mark.parametrize("method", ["grip", "fixed"])
def test_constrained_variants_are_slower_and_do_not_drift(runs, method):
    _, ds = runs[(0.6, method)]
    _, ref = runs[(0.6, "be_lmpc")]
    assert bool(ds.accepted.all())
    assert float(ds.lap_time[11]) > float(ref.lap_time[11])
    assert int(ds.first_drift_lap) == -1


def test_fast_backend_reproduces_the_reference_on_the_main_case(runs):
    """Batched engine with DAQP (condensed) vs the single-instance Clarabel run."""
    from jaxdrift.sim.batch import run_batch

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    (fast,) = run_batch(vp, cp, track, n_laps=12, backend="daqp")
    ref, ds = runs[(0.6, "be_lmpc")]
    fast_ds = run_to_dataset(fast, vp, cp, track)
    assert list(fast_ds.event.values) == list(ds.event.values)
    np.testing.assert_array_equal(fast.accepted, ref.accepted)
    np.testing.assert_allclose(fast.lap_time, ref.lap_time, rtol=5e-3)
