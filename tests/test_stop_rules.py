"""Stop rules inside the lap rules, and batches that never idle (continuous batching).

Every run here is a batch of two lanes on the stadium (one compile of the driver's phases
for the module): the budget run is the reference the rules are checked against.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.results import batch_dataset
from jaxdrift.sim.stop import SETTLE_LAPS, StopReason, make_rule, parse_rules
from jaxdrift.track import stadium

CP = jaxdrift.ControllerParams()
LAPS = 8
MUS = (0.5, 0.9)  # drifts on lap 6 on the stadium / never within 8 laps


@pytest.fixture(scope="module")
def track():
    return stadium()


def _run(track, mus, **kw):
    plant = jaxdrift.VehicleParams(mu=jnp.array(mus))
    return run_batch(plant, CP, track, n_laps=LAPS, backend="daqp", **kw), plant


@pytest.fixture(scope="module")
def budget(track):
    run, plant = _run(track, MUS)
    return run, batch_dataset(run, plant, CP, track, "be_lmpc")


@pytest.fixture(scope="module")
def first_drift(track):
    return _run(track, MUS, stop=make_rule("first_drift"))[0]


def test_first_drift_stops_on_the_detectors_first_drift_lap(budget, first_drift):
    full, ds = budget
    first = ds.first_drift_lap.values
    assert first[0] > 2 and first[1] == -1  # the case has one drifting instance
    np.testing.assert_array_equal(first_drift.book.lap, [first[0], LAPS])
    np.testing.assert_array_equal(first_drift.book.stop, [StopReason.FIRST_DRIFT,
                                                          StopReason.BUDGET])  # fmt: skip
    # Up to its stop the run is the budget run's, bit for bit; the other instance is unchanged.
    n = int(first_drift.n_samples[0])
    np.testing.assert_array_equal(first_drift.rec.X[0, : n - 1], full.rec.X[0, : n - 1])
    np.testing.assert_array_equal(first_drift.book.lap_time[0, : first[0]],
                                  full.book.lap_time[0, : first[0]])  # fmt: skip
    m = int(full.n_samples[1])
    np.testing.assert_array_equal(first_drift.rec.X[1, :m], full.rec.X[1, :m])


def test_in_loop_drift_labels_match_the_offline_detector(track, budget):
    """The persistence count kept while driving labels the laps as the offline detector does:
    a rule at thresholds that make every learning lap of the mu = 0.9 run drift (and the
    offline detector at the same thresholds) stops at the same lap."""
    from jaxdrift.sim.detector import DetectorParams

    full, ds = budget
    det = DetectorParams(beta_th_rad=np.radians(2.0), r_th=0.3, rho_th=0.4, t_d=0.3)
    offline = batch_dataset(full, jaxdrift.VehicleParams(mu=jnp.array(MUS)), CP, track,
                            "be_lmpc", detector=det).first_drift_lap.values  # fmt: skip
    assert np.all(offline > 0)
    run, _ = _run(track, MUS, stop=make_rule("first_drift", detector=det))
    np.testing.assert_array_equal(run.book.lap, offline)


def test_settled_stops_after_three_small_changes(track, budget):
    full, _ = budget
    t, acc = full.book.lap_time, full.book.accepted
    # A tolerance just above instance 0's changes over laps 4-7 (zero-based 3-6), so the
    # rule fires on lap 7 or earlier for it; the closed form below decides every instance.
    rel = np.abs(np.diff(t[0])) / t[0, :-1]
    tol = 1.0001 * float(rel[3:6].max())
    assert tol < 0.5
    run, _ = _run(track, MUS, stop=make_rule("settled", settle_tol=tol))
    for i in range(2):  # the closed form on the budget run's lap times
        want, fired = LAPS, False
        for lap in range(2 + SETTLE_LAPS, LAPS):
            js = range(lap - SETTLE_LAPS + 1, lap + 1)  # SETTLE_LAPS changes, ending at lap
            small = all(abs(t[i, j] - t[i, j - 1]) < tol * t[i, j - 1] for j in js)
            if small and all(acc[i, j] for j in range(lap - SETTLE_LAPS, lap + 1)):
                want, fired = lap + 1, True
                break
        assert int(run.book.lap[i]) == want
        assert int(run.book.stop[i]) == (StopReason.SETTLED if fired else 0)
    assert int(run.book.stop[0]) == StopReason.SETTLED and int(run.book.lap[0]) < LAPS


def test_refilled_lane_equals_the_same_lane_from_the_start(track, first_drift):
    """Three instances in two lanes: mu = 0.6 takes lane 0 when mu = 0.5 stops at its first
    drift. It must give the bits it gives in lane 0 of a two-lane batch from the start, and
    nothing of the lane's first occupant may reach it."""
    rule = make_rule("first_drift")
    seen = []
    run, _ = _run(track, MUS + (0.6,), stop=rule, slots=2, on_finish=lambda i, r: seen.append(i))
    alone, _ = _run(track, (0.6, MUS[1]), stop=rule)
    assert sorted(seen) == [0, 1, 2] and seen[0] == 0  # handed over as they finish
    for got, ref in ((2, 0), (1, 1)):
        n = int(alone.n_samples[ref])
        assert int(run.n_samples[got]) == n
        np.testing.assert_array_equal(run.rec.X[got, :n], alone.rec.X[ref, :n])
        np.testing.assert_array_equal(run.rec.status[got, :n], alone.rec.status[ref, :n])
        for a, b in zip(run.book, alone.book, strict=True):
            np.testing.assert_array_equal(np.asarray(a)[got], np.asarray(b)[ref])
    # The first occupant is the first-drift run of its own (lane 0 from the start).
    n0 = int(first_drift.n_samples[0])
    np.testing.assert_array_equal(run.rec.X[0, :n0], first_drift.rec.X[0, :n0])
    occupancy = run.timings["busy_slot_steps"] / run.timings["slot_steps"]
    assert 0.5 < occupancy <= 1.0


def test_bad_rules_are_refused_naming_the_key():
    for bad in ("first", ["budget", "settled"], [], 3):
        with pytest.raises(ValueError, match="stop"):
            parse_rules(bad)
    for tol in (0.0, -1e-3, 0.7, float("nan")):
        with pytest.raises(ValueError, match="settle_tol"):
            make_rule("settled", settle_tol=tol)
    assert parse_rules(["settled", "first_drift"]) == ("first_drift", "settled")
    assert parse_rules("budget") == ()
