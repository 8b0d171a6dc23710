"""Stop rules inside the lap rules, and batches that never idle (continuous batching).

Every run here is on the stadium with one compile of the driver's phases for the module.
An instance's bits do not depend on its lane or on the batch around it
(tests/test_layout_independence.py), and a rule is a per-instance leaf: the budget run
(the reference the rules are checked against), the first-drift runs and the in-loop
labelling are instances of one batch, driven once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.detector import DetectorParams
from jaxdrift.sim.driver import BatchRun, run_batch
from jaxdrift.sim.results import batch_dataset
from jaxdrift.sim.stop import SETTLE_LAPS, StopReason, StopRule, make_rule, parse_rules
from jaxdrift.track import stadium

CP = jaxdrift.ControllerParams()
LAPS = 8
MUS = (0.5, 0.9)  # drifts on lap 6 on the stadium / never within 8 laps
# Thresholds at which every learning lap of the mu = 0.9 run drifts.
LOOSE = DetectorParams(beta_th_rad=np.radians(2.0), r_th=0.3, rho_th=0.4, t_d=0.3)
# The instances of the shared batch: (name, friction values, rule).
SIDE_BY_SIDE = (
    ("budget", MUS, StopRule()),
    ("first_drift", MUS + (0.6,), make_rule("first_drift")),
    ("loose", MUS, make_rule("first_drift", detector=LOOSE)),
)


@pytest.fixture(scope="module")
def track():
    return stadium()


def _run(track, mus, **kw):
    plant = jaxdrift.VehicleParams(mu=jnp.array(mus))
    return run_batch(plant, CP, track, n_laps=LAPS, backend="daqp", **kw), plant


def _take(run: BatchRun, rows) -> BatchRun:
    """Instances ``rows`` of a batch run, as the run of those instances alone."""
    pick = lambda tree: jax.tree.map(lambda a: np.asarray(a)[rows], tree)  # noqa: E731
    return run._replace(
        book=pick(run.book),
        rec=pick(run.rec),
        n_samples=run.n_samples[rows],
        method=run.method[rows],
    )


@pytest.fixture(scope="module")
def side_by_side(track):
    """Each case of :data:`SIDE_BY_SIDE` as its own run, all cut from one batch."""
    mus = [mu for _, ms, _ in SIDE_BY_SIDE for mu in ms]
    rules = [rule for _, ms, rule in SIDE_BY_SIDE for _ in ms]
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *rules)
    run, _ = _run(track, mus, stop=stacked)
    out, start = {}, 0
    for name, ms, _ in SIDE_BY_SIDE:
        out[name] = _take(run, np.arange(start, start + len(ms)))
        start += len(ms)
    return out


@pytest.fixture(scope="module")
def budget(track, side_by_side):
    run = side_by_side["budget"]
    plant = jaxdrift.VehicleParams(mu=jnp.array(MUS))
    return run, batch_dataset(run, plant, CP, track, "be_lmpc")


@pytest.fixture(scope="module")
def first_drift(side_by_side):
    """mu 0.5 and 0.9 under the first-drift rule (and mu 0.6, for the refill test)."""
    return side_by_side["first_drift"]


def test_first_drift_stops_on_the_detectors_first_drift_lap(budget, first_drift):
    full, ds = budget
    first = ds.first_drift_lap.values
    assert first[0] > 2 and first[1] == -1  # the case has one drifting instance
    np.testing.assert_array_equal(first_drift.book.lap[:2], [first[0], LAPS])
    np.testing.assert_array_equal(
        first_drift.book.stop[:2], [StopReason.FIRST_DRIFT, StopReason.BUDGET]
    )
    # Up to its stop the run is the budget run's, bit for bit; the other instance is unchanged.
    n = int(first_drift.n_samples[0])
    np.testing.assert_array_equal(first_drift.rec.X[0, : n - 1], full.rec.X[0, : n - 1])
    np.testing.assert_array_equal(
        first_drift.book.lap_time[0, : first[0]], full.book.lap_time[0, : first[0]]
    )
    m = int(full.n_samples[1])
    np.testing.assert_array_equal(first_drift.rec.X[1, :m], full.rec.X[1, :m])


def test_in_loop_drift_labels_match_the_offline_detector(track, budget, side_by_side):
    """The persistence count kept while driving labels the laps as the offline detector does:
    a rule at thresholds that make every learning lap of the mu = 0.9 run drift (and the
    offline detector at the same thresholds) stops at the same lap."""
    full, ds = budget
    offline = batch_dataset(
        full, jaxdrift.VehicleParams(mu=jnp.array(MUS)), CP, track, "be_lmpc", detector=LOOSE
    ).first_drift_lap.values
    assert np.all(offline > 0)
    np.testing.assert_array_equal(side_by_side["loose"].book.lap, offline)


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
    drift. It must give the bits it gives in a batch that runs it from the start, and
    nothing of the lane's first occupant may reach it."""
    rule = make_rule("first_drift")
    seen = []
    run, _ = _run(track, MUS + (0.6,), stop=rule, slots=2, on_finish=lambda i, r: seen.append(i))
    alone = first_drift  # mu 0.5, 0.9 and 0.6, each in a lane of its own from the start
    assert sorted(seen) == [0, 1, 2] and seen[0] == 0  # handed over as they finish
    for got in (2, 1):
        n = int(alone.n_samples[got])
        assert int(run.n_samples[got]) == n
        np.testing.assert_array_equal(run.rec.X[got, :n], alone.rec.X[got, :n])
        np.testing.assert_array_equal(run.rec.status[got, :n], alone.rec.status[got, :n])
        for a, b in zip(run.book, alone.book, strict=True):
            np.testing.assert_array_equal(np.asarray(a)[got], np.asarray(b)[got])
    # The first occupant is the first-drift run of its own (lane 0 from the start).
    n0 = int(first_drift.n_samples[0])
    np.testing.assert_array_equal(run.rec.X[0, :n0], first_drift.rec.X[0, :n0])
    occupancy = run.timings.busy_slot_steps / run.timings.slot_steps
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


def test_the_stop_rule_reads_the_detectors_thresholds_and_its_drift_set_test():
    """The first-drift rule kept its own copy of the nominal thresholds and of eq. 14's
    test; both are now the detector's (one definition each), checked here by value on
    samples at, above and below every threshold, NaN included, and in the source."""
    import ast
    import math
    from pathlib import Path

    from jaxdrift.sim import stop
    from jaxdrift.sim.detector import in_drift_set, persistence_samples

    rule, det = StopRule(), DetectorParams()
    for name in ("beta_th_rad", "r_th", "rho_th"):
        assert float(getattr(rule, name)) == float(getattr(det, name)), name
    assert int(rule.n_persist) == int(persistence_samples(det.t_d))
    b, r, rho = float(det.beta_th_rad), float(det.r_th), float(det.rho_th)
    grid = np.array(np.meshgrid(*[[0.0, v * (1 - 1e-12), v, 2 * v, np.nan] for v in (b, r, rho)]))
    beta, yaw, util = (a.ravel() for a in grid)
    x = np.zeros((beta.size, 6))
    x[:, 5], x[:, 4] = -beta, yaw  # |beta|: the sign does not matter
    got = np.array(
        [
            bool(stop.member(jnp.asarray(xi), jnp.asarray(u), rule))
            for xi, u in zip(x, util, strict=True)
        ]
    )
    np.testing.assert_array_equal(got, np.asarray(in_drift_set(beta, yaw, util, det)))
    assert got.any() and not got.all()
    nominal = {round(v, 12) for v in (b, math.degrees(b), r, rho, float(det.t_d))}
    literals = [
        n.value
        for n in ast.walk(ast.parse(Path(stop.__file__).read_text()))
        if isinstance(n, ast.Constant) and isinstance(n.value, float)
    ]
    assert not [v for v in literals if round(v, 12) in nominal], literals
