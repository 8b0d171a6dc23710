"""studies/exact_learner.py's per-cell measures, on a hand-made result whose answers are
known: lap ratios over the bound, the sideslip shares and peak, the hairpin slide, the
steering at its rate limit, and the replicates pooled."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

xr = pytest.importorskip("xarray")
ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("exact_learner", ROOT / "studies/exact_learner.py")
EL = importlib.util.module_from_spec(spec)
spec.loader.exec_module(EL)

AXES = ("controller.R_ddelta", "controller.delta_trust", "controller.speed_sensitivity",
        "controller.N", "mu", "replicate")  # fmt: skip


def made_up(n_laps=12, steps=100):
    """Two replicates of one cell on an 80 m lap, Ts 0.05 s, a rate limit of 0.8 rad/s:
    replicate 0 slides 30 deg at s = 60 m for 20 % of each of its laps 3-12 (35 deg on lap
    1, before the last ten), replicate 1 drove 10 laps and never exceeds 5 deg; both laps'
    last 10 samples are padding (not valid) holding 80 deg."""
    limit = 0.8
    ddelta = limit * 0.05
    shape = (1, 1, 1, 1, 1, 2, n_laps, steps)
    beta = np.full(shape, np.radians(5.0))
    s = np.broadcast_to(np.linspace(0.0, 79.9, steps), shape).copy()
    beta[..., 0, 2:, 50:70] = np.radians(30.0)  # replicate 0, s = 40.4-55.7 m ...
    s[..., 0, :, 60] = 60.0  # ... and one sample of it at the hairpin (s = 60 m)
    beta[..., 0, 0, 50] = np.radians(35.0)
    valid = np.ones(shape, bool)
    valid[..., -10:] = False
    beta[..., -10:] = np.radians(80.0)
    delta = np.zeros(shape)
    delta[..., 0, :, :] = np.cumsum(np.where(np.arange(steps) % 2, ddelta, -ddelta) * 1.0, -1)
    delta[..., 1, :, :] = np.linspace(0.0, 0.01, steps)
    lap_time = np.broadcast_to(np.linspace(30.0, 20.0, n_laps), shape[:-1]).copy()
    dims = AXES + ("lap", "step")
    coords = {a: [v] for a, v in zip(AXES[:-1], (10.0, 1.0, 0.0, 40, 0.6), strict=True)}
    coords["replicate"] = [0, 1]
    events = np.full(shape[:-1], "G", dtype="<U1")
    events[..., 0, 4:] = "D"
    return xr.Dataset(
        {
            "beta": (dims, beta),
            "s": (dims, s),
            "delta": (dims, delta),
            "valid": (dims, valid),
            "lap_time": (dims[:-1], lap_time),
            "event": (dims[:-1], events),
            "accepted": (dims[:-1], np.ones(shape[:-1], bool)),
            "first_drift_lap": (AXES, np.array([5, -1]).reshape(shape[:6])),
            "laps_done": (AXES, np.array([n_laps, 10]).reshape(shape[:6])),
            "lap_time_bound": (AXES, np.full(shape[:6], 14.0)),
        },
        coords=coords,
        attrs={
            "track_length": 80.0,
            "Ts": 0.05,
            "config": json.dumps({"controller": {"ddelta_max": limit}}),
        },
    )


def s_of(k, steps=100):
    return float(np.linspace(0.0, 79.9, steps)[k])


def test_the_report_measures_what_the_laps_hold():
    rows = EL.instance_rows(made_up())
    slide, grip = rows
    assert slide["remedy"] == "rate cost 10 + speed gain x0"
    assert slide["lap12_ratio"] == pytest.approx(20.0 / 14.0)
    assert np.isnan(slide["lap30_ratio"])  # not driven that far
    assert slide["first_drift_lap"] == 5 and slide["drift_laps"] == 8
    assert grip["first_drift_lap"] == "" and grip["drift_laps"] == 0
    assert slide["peak_beta_deg"] == pytest.approx(30.0)
    assert slide["peak_beta_s_m"] == pytest.approx(s_of(50)) and slide["peak_beta_lap"] == 3
    # 20 of a lap's 90 valid samples, padding left out
    assert slide["share10"] == pytest.approx(20 / 90) and slide["share20"] == pytest.approx(20 / 90)
    assert grip["share10"] == 0.0 and grip["peak_beta_deg"] == pytest.approx(5.0)
    assert grip["laps_done"] == 10 and np.isnan(grip["lap12_ratio"])
    assert slide["hairpin_slide"] == 1 and grip["hairpin_slide"] == 0
    assert slide["first_hairpin_slide_lap"] == 3
    # replicate 0 steers at its rate limit on every step, reversing each time
    assert slide["at_rate"] == pytest.approx(1.0) and slide["reversals"] == pytest.approx(1.0)
    assert grip["at_rate"] == 0.0 and grip["reversals"] == 0.0
    (cell,) = EL.pooled(rows)
    assert cell["replicates"] == 2 and cell["drifted"] == 1 and cell["hairpin_slide"] == 1
    assert (cell["peak_beta_deg_min"], cell["peak_beta_deg_max"]) == pytest.approx((5.0, 30.0))
    assert cell["at_rate"] == pytest.approx(0.5)
    assert cell["lap12_ratio"] == pytest.approx(20.0 / 14.0)  # the replicate that got there
