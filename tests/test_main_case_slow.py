"""Full 12-lap runs of the paper's cases (opt-in: ``pytest -m slow``; ~6 min on 2 cores).

They check the behaviour the study is about: at mu = 0.6 BE-LMPC keeps every lap
recoverable, cuts lap time by at least 40 % from lap 3 to lap 12 and drifts; at mu = 1.2
it never drifts; the grip-constrained and fixed-envelope variants are slower on lap 12 and
never drift. The main case must also reproduce, through the closed-loop driver, what the
former single-instance loop recorded (``data/main_case_reference.json``: lap times within
1e-6 relative, identical events, acceptance and first drift lap), with Clarabel and DAQP,
and DAQP warm-started across steps (the default) and cold must both keep the reference's
events and its lap times within 0.5 %, and so must the structured backend (a run of its
own, ~3 min: ``-m slow -k structured``).
"""

import json
from pathlib import Path

import numpy as np
import pytest

import jaxdrift
from jaxdrift.qp import get_backend
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.metrics import lap_table, run_to_dataset
from jaxdrift.sim.timings import Timings

pytestmark = pytest.mark.slow
REFERENCE = json.loads((Path(__file__).parent / "data" / "main_case_reference.json").read_text())


def _run(mu, method, backend="clarabel"):
    vp, cp, track = jaxdrift.VehicleParams(mu=mu), jaxdrift.ControllerParams(), jaxdrift.paper80()
    # "daqp-full": DAQP handed the full QP, condensed on the host per solve, as the former
    # loop did (the reference); "daqp": the fast path, condensed QP assembled in JAX, warm
    # started across steps; "daqp-cold": the same, every solve from an empty working set.
    daqp = {"daqp-full": {"form": "full"}, "daqp": {"warm_start": True},
            "daqp-cold": {"warm_start": False}}  # fmt: skip
    solver = get_backend("daqp", **daqp[backend]) if backend in daqp else backend
    run = run_batch(vp, cp, track, methods=method, n_laps=12, backend=solver)
    ds = run_to_dataset(run, vp, cp, track, method=method)
    print(f"\nmu = {mu}, {method}, {backend}\n{lap_table(ds)}")  # shown with pytest -s
    return ds


@pytest.fixture(scope="module")
def runs():
    cases = [(0.6, "be_lmpc", "clarabel"), (0.6, "be_lmpc", "daqp-full"),
             (0.6, "be_lmpc", "daqp"), (0.6, "be_lmpc", "daqp-cold"), (1.2, "be_lmpc", "daqp"),
             (0.6, "grip", "daqp"), (0.6, "fixed", "daqp")]  # fmt: skip
    return {key: _run(*key) for key in cases}


@pytest.mark.parametrize("backend", ["clarabel", "daqp-full"])
def test_main_case_reproduces_the_recorded_reference(runs, backend):
    ref = REFERENCE["cases"][backend.removesuffix("-full")]
    ds = runs[(0.6, "be_lmpc", backend)]
    assert list(ds.event.values) == ref["event"]
    assert [bool(a) for a in ds.accepted.values] == ref["accepted"]
    assert int(ds.first_drift_lap) == ref["first_drift_lap"]
    assert str(ds.attrs["failed"]) == ref["failed"]
    if backend == "clarabel":
        np.testing.assert_allclose(ds.lap_time.values, ref["lap_time"], rtol=1e-6)
        np.testing.assert_allclose(ds.max_abs_beta_deg.values, ref["max_abs_beta_deg"], rtol=1e-5)
        np.testing.assert_allclose(ds.max_rho_r.values, ref["max_rho_r"], rtol=1e-5)
    else:
        # DAQP's active-set solutions are accurate to ~1e-7 in x (its proximal tolerance),
        # and the linearisation rounds differently from the one the reference was recorded
        # with at ~4e-15 (vmapped assembly; Paterson-Stockmeyer expm). The closed loop
        # amplifies that once the car drifts (lap 8): measured laps 1-7 within 8e-9,
        # lap 8-9 within 1.6e-5, laps 10-12 within 1.1e-3. Events, acceptance and the
        # first drift lap agree.
        np.testing.assert_allclose(ds.lap_time.values[:7], ref["lap_time"][:7], rtol=1e-6)
        np.testing.assert_allclose(ds.lap_time.values, ref["lap_time"], rtol=5e-3)


def test_low_friction_learns_and_drifts(runs):
    ds = runs[(0.6, "be_lmpc", "clarabel")]
    assert ds.attrs["failed"] == "" and bool(ds.accepted.all())
    t = ds.lap_time.values
    assert t[11] <= 0.6 * t[2]  # >= 40 % faster from lap 3 to lap 12
    assert np.all(np.diff(t[2:]) < 0)  # every learning lap improves
    assert int(ds.first_drift_lap) > 2
    assert "D" in list(ds.event.values)


def test_high_friction_never_drifts(runs):
    ds = runs[(1.2, "be_lmpc", "daqp")]
    assert ds.attrs["failed"] == "" and bool(ds.accepted.all())
    assert int(ds.first_drift_lap) == -1
    assert float(ds.max_rho_r.max()) < float(runs[(0.6, "be_lmpc", "daqp")].max_rho_r.max())


@pytest.mark.parametrize("method", ["grip", "fixed"])
def test_constrained_variants_are_slower_and_do_not_drift(runs, method):
    ds, ref = runs[(0.6, method, "daqp")], runs[(0.6, "be_lmpc", "daqp")]
    assert bool(ds.accepted.all())
    assert float(ds.lap_time[11]) > float(ref.lap_time[11])
    assert int(ds.first_drift_lap) == -1


def test_fast_backend_agrees_with_the_reference_solver(runs):
    """The condensed DAQP path rounds differently from the full QP; over 12 closed-loop laps
    that grows to ~1e-3 in lap time, well inside the solvers' own agreement."""
    fast, ref = runs[(0.6, "be_lmpc", "daqp")], runs[(0.6, "be_lmpc", "clarabel")]
    assert list(fast.event.values) == list(ref.event.values)
    np.testing.assert_array_equal(fast.accepted, ref.accepted)
    np.testing.assert_allclose(fast.lap_time, ref.lap_time, rtol=5e-3)


def test_structured_backend_keeps_the_reference():
    """The structured backend (its own run, so that ``-k structured`` makes only this one):
    the recorded Clarabel run's events, acceptance and first drift lap; its lap times within
    5e-3 s up to lap 10 and within 0.5 % on every lap, as DAQP's. Measured: laps 1-9 within
    1e-5 s, lap 10 1.3e-3 s, laps 11-12 -0.011 s and +0.039 s (1.6e-3 relative), the same
    with 15 % of the solves sent to DAQP as with 1.7 %: the exact solutions differ from
    Clarabel's by up to ~5e-6 in u on drift-lap QPs, and the drifting car amplifies it (DAQP:
    1.1e-3 relative on laps 10-12). The counters reach the timings; no QP is lost."""
    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    timings = Timings()
    run = run_batch(
        vp, cp, track, methods="be_lmpc", n_laps=12, backend="structured", timings=timings
    )
    ds = run_to_dataset(run, vp, cp, track, method="be_lmpc")
    counts = timings.qp
    print(f"\nmu = 0.6, be_lmpc, structured {counts}\n{lap_table(ds)}")  # shown with pytest -s
    ref = REFERENCE["cases"]["clarabel"]
    assert list(ds.event.values) == ref["event"]
    assert [bool(a) for a in ds.accepted.values] == ref["accepted"]
    assert int(ds.first_drift_lap) == ref["first_drift_lap"]
    assert str(ds.attrs["failed"]) == ref["failed"]
    np.testing.assert_allclose(ds.lap_time.values[:10], ref["lap_time"][:10], rtol=0, atol=5e-3)
    np.testing.assert_allclose(ds.lap_time.values, ref["lap_time"], rtol=5e-3)
    assert timings.qp["solves"] == timings.steps
    assert timings.qp["structured"] + timings.qp["fallbacks"] == timings.qp["solves"]


@pytest.mark.parametrize("backend", ["daqp", "daqp-cold"])
def test_warm_and_cold_daqp_keep_the_clarabel_reference(runs, backend):
    """Warm starts change only where DAQP stops inside its tolerances: the main case keeps
    the recorded Clarabel run's events, acceptance, first drift lap and lap times (0.5 %)."""
    ref, ds = REFERENCE["cases"]["clarabel"], runs[(0.6, "be_lmpc", backend)]
    assert list(ds.event.values) == ref["event"]
    assert [bool(a) for a in ds.accepted.values] == ref["accepted"]
    assert int(ds.first_drift_lap) == ref["first_drift_lap"]
    assert str(ds.attrs["failed"]) == ref["failed"]
    np.testing.assert_allclose(ds.lap_time.values, ref["lap_time"], rtol=5e-3)
