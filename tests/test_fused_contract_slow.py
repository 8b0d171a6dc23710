"""Issue 25's contract for the fused step (``structured_jit``), opt-in (``pytest -m slow -k
fused_contract``; two 8-instance 12-lap batches on paper80, 3.5 min on 2 cores).

The cases the issue names, in one batch per backend: the main case (mu 0.6, BE-LMPC), mu
1.2, the grip-constrained and fixed-envelope variants at mu 0.6, and the mismatch study's
spinning cells (the road at mu 0.5, a model that believes 0.6, 0.7, 0.8 or 1.0: the car
slides past 160 deg of sideslip on the last laps and the follower takes over). The fused
step must give the same events, acceptance and first drift lap as DAQP (the default
backend) on the same batch, and the accepted laps' times within 5e-3 relative, as the DAQP
path is held to against Clarabel; the main case also against the recorded Clarabel
reference. Every QP is counted (solved by the structured solver or by its DAQP fallback).
"""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.results import batch_dataset
from jaxdrift.sim.timings import Timings

pytestmark = pytest.mark.slow
REFERENCE = json.loads((Path(__file__).parent / "data" / "main_case_reference.json").read_text())
# (road mu, model mu, method)
CASES = [(0.6, 0.6, "be_lmpc"), (1.2, 1.2, "be_lmpc"), (0.6, 0.6, "grip"), (0.6, 0.6, "fixed"),
         (0.5, 0.6, "be_lmpc"), (0.5, 0.7, "be_lmpc"), (0.5, 0.8, "be_lmpc"),
         (0.5, 1.0, "be_lmpc")]  # fmt: skip


@pytest.fixture(scope="module")
def batches():
    plant = jaxdrift.VehicleParams(mu=jnp.array([c[0] for c in CASES]))
    model = jaxdrift.VehicleParams(mu=jnp.array([c[1] for c in CASES]))
    methods = [c[2] for c in CASES]
    cp, track = jaxdrift.ControllerParams(), jaxdrift.paper80()
    out = {}
    for name in ("daqp", "structured_jit"):
        timings = Timings()
        run = run_batch(
            plant, cp, track, methods=methods, n_laps=12, backend=name, model=model, timings=timings
        )
        out[name] = (batch_dataset(run, plant, cp, track, methods, model=model), timings)
    return out


def _case(ds, i):
    d = ds.isel(instance=i)
    return (
        list(map(str, d.event.values)),
        list(map(bool, d.accepted.values)),
        int(d.first_drift_lap),
        np.asarray(d.lap_time.values, float),
    )


@pytest.mark.parametrize("i", range(len(CASES)), ids=[f"{a}-{b}-{m}" for a, b, m in CASES])
def test_the_fused_step_keeps_what_daqp_gives(batches, i):
    (ref_ds, _), (ds, _) = batches["daqp"], batches["structured_jit"]
    ev, acc, first, laps = _case(ds, i)
    ev_r, acc_r, first_r, laps_r = _case(ref_ds, i)
    print(
        f"\n{CASES[i]}: fused {ev} first drift {first}\n{' ' * len(str(CASES[i]))}  daqp  "
        f"{ev_r} first drift {first_r}\nlap time rel diff "
        f"{np.array2string(np.abs(laps - laps_r) / laps_r, precision=1)}"
    )
    assert ev == ev_r
    assert acc == acc_r
    assert first == first_r
    np.testing.assert_array_equal(np.isfinite(laps), np.isfinite(laps_r))
    # Rejected laps are left out: on the spinning cells' last lap (sideslip past 160 deg) the
    # car either recovers (32-40 s) or runs into the step limit (150 s), and which of the two
    # is set by differences of 1e-7: Clarabel, DAQP in a batch of 2 and DAQP in this batch of
    # 8 split both ways on (0.5, 0.6) and (0.5, 0.7) (measured; README, the fused step).
    ok = np.isfinite(laps) & np.asarray(acc)
    np.testing.assert_allclose(laps[ok], laps_r[ok], rtol=5e-3)


def test_the_fused_main_case_keeps_the_clarabel_reference(batches):
    ds, timings = batches["structured_jit"]
    ev, acc, first, laps = _case(ds, 0)
    ref = REFERENCE["cases"]["clarabel"]
    assert ev == ref["event"] and acc == ref["accepted"]
    assert first == ref["first_drift_lap"]
    np.testing.assert_allclose(laps, ref["lap_time"], rtol=5e-3)
    # every QP is accounted for: solved by the structured solver or by DAQP
    assert timings.qp["structured"] + timings.qp["fallbacks"] == timings.qp["solves"]
    assert timings.qp["solves"] == timings.steps
