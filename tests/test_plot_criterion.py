"""The criterion plane plots what the detector tests: a marker in the hatched quadrant is
a drift lap, one outside it is not.

Per-lap peaks fail this (a lap whose |beta| and rho_r peaks pass their thresholds at
different moments, or together for fewer than T_d, is still grip); these tests plant
exactly such laps next to real drift laps and check the plane against the detector.
"""

import math

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
import xarray as xr

from jaxdrift.sim.detector import DetectorParams, detect_laps, sustained_criterion

matplotlib.use("Agg")

DT = 0.05
NOMINAL = DetectorParams()


def _laps():
    """Laps of 80 samples (the last 5 of lap 6 padding); every ratio below 1 except where
    planted. In D means |beta| 0.3 rad, |r| 0.9 rad/s, rho_r 0.9 (all above nominal)."""
    n_laps, T = 6, 80
    beta = np.full((n_laps, T), 0.02)
    r = np.full((n_laps, T), 0.1)
    rho = np.full((n_laps, T), 0.3)
    valid = np.ones((n_laps, T), bool)

    def member(lap, lo, hi):
        beta[lap, lo:hi], r[lap, lo:hi], rho[lap, lo:hi] = 0.3, 0.9, 0.9

    member(0, 10, 16)  # lap 1: 6 samples = T_d: drift
    member(1, 10, 15)  # lap 2: 5 samples, one short: grip
    beta[2, 20:40], r[2, 20:40] = 0.3, 0.9  # lap 3: peaks pass apart, never together: grip
    rho[2, 50:70] = 0.95
    member(3, 30, 60)  # lap 4: long drift
    member(4, 10, 13)  # lap 5: two short runs split by one sample: grip
    member(4, 14, 17)
    member(5, 72, 80)  # lap 6: the run continues into padding: 3 valid samples, grip
    valid[5, 75:] = False
    return beta, r, rho, valid


def run_dataset():
    beta, r, rho, valid = _laps()
    laps = np.arange(1, beta.shape[0] + 1)
    dims = ("lap", "step")
    return xr.Dataset(
        {
            "beta": (dims, beta),
            "r": (dims, r),
            "rho_r": (dims, rho),
            "valid": (dims, valid),
            "max_abs_beta_deg": ("lap", np.degrees(np.abs(beta)).max(axis=1)),
            "max_rho_r": ("lap", rho.max(axis=1)),
        },
        coords={"lap": laps, "step": np.arange(beta.shape[1])},
        attrs={
            "Ts": DT,
            "beta_th_rad": math.radians(8.0),
            "r_th": 0.45,
            "rho_th": 0.82,
            "t_d": 0.3,
        },
    )


def test_joint_margin_is_the_detector_label_on_planted_laps():
    beta, r, rho, valid = _laps()
    det = detect_laps(beta, r, rho, valid, NOMINAL, DT)
    held = sustained_criterion(beta, r, rho, valid, NOMINAL, DT)
    assert np.asarray(det["is_drift_lap"]).tolist() == [True, False, False, True, False, False]
    np.testing.assert_array_equal(np.asarray(held["joint"]) >= 1.0, det["is_drift_lap"])
    # lap 3's peaks both pass: a per-lap-peak plane would put it in the region
    peaks = np.degrees(beta.max(axis=1)) / 8.0, rho.max(axis=1) / 0.82
    assert peaks[0][2] > 1 and peaks[1][2] > 1
    assert np.asarray(held["state"])[2] >= 1 > np.asarray(held["rho"])[2]
    assert int(held["start"][3]) in range(30, 55)


@pytest.mark.parametrize("seed", range(4))
def test_joint_margin_is_the_detector_label_on_random_laps(seed):
    rng = np.random.default_rng(seed)
    shape = (60, 40)
    # Piecewise-constant levels straddling the thresholds, plus noise: runs in the drift
    # set of every length occur, and they start and end on different criteria.
    blocks = np.cumsum(rng.integers(1, 9, shape), axis=1)
    block = np.searchsorted(blocks[0], np.arange(shape[1]))[None] + 0 * blocks[:, :1]

    def level(lo, hi, noise):
        levels = rng.uniform(lo, hi, shape)
        return np.take_along_axis(levels, block, axis=1) + rng.normal(0, noise, shape)

    beta = level(0.0, 0.3, 0.02) * rng.choice([-1, 1], shape)
    r = level(0.0, 1.0, 0.05)
    rho = level(0.5, 1.1, 0.03)
    valid = np.arange(shape[1]) < rng.integers(5, shape[1], shape[0])[:, None]
    for b_th, r_th, rho_th, t_d in (
        (8.0, 0.45, 0.82, 0.3),
        (6.0, 0.5, 0.9, 0.05),
        (5.0, 0.0, 0.75, 0.5),
        (0.0, 0.3, 0.6, 0.15),
    ):
        p = DetectorParams(beta_th_rad=math.radians(b_th), r_th=r_th, rho_th=rho_th, t_d=t_d)
        det = np.asarray(detect_laps(beta, r, rho, valid, p, DT)["is_drift_lap"])
        held = sustained_criterion(beta, r, rho, valid, p, DT)
        joint = np.asarray(held["joint"])
        assert 0 < det.sum() < det.size, "a setting that separates nothing tests nothing"
        np.testing.assert_array_equal(joint >= 1.0, det)
        state, rho_w = np.asarray(held["state"]), np.asarray(held["rho"])
        np.testing.assert_array_equal((state >= 1) & (rho_w >= 1), det)


class _Traces:
    """Counts JAX traces (every compile starts with one) while active."""

    def __init__(self):
        self.active, self.count = False, 0
        jax.monitoring.register_event_duration_secs_listener(self)

    def __call__(self, event, duration, **kwargs):
        if self.active and event == "/jax/core/compile/jaxpr_trace_duration":
            self.count += 1


def test_new_thresholds_reuse_the_compiled_criterion():
    beta, r, rho, valid = (jnp.asarray(a) for a in _laps())
    sustained_criterion(beta, r, rho, valid, NOMINAL, DT)
    traces = _Traces()
    traces.active = True
    for t_d in (0.1, 0.45, 0.3):
        sustained_criterion(beta, r, rho, valid, DetectorParams(rho_th=0.7, t_d=t_d), DT)
    traces.active = False
    assert traces.count == 0, "a new threshold recompiled"


def _inside(art):
    """Which plotted markers sit in the hatched region (read back from the artists)."""
    region = art["region"]
    x0, y0 = region.get_x(), region.get_y()
    pts = np.concatenate([p.get_offsets() for p in art["points"]])
    return (pts[:, 0] >= x0) & (pts[:, 1] >= y0)


def test_markers_inside_the_region_are_the_detector_drift_laps():
    from jaxdrift.plotting.events import lap_criterion, plot_lap_criterion

    ds = run_dataset()
    det = detect_laps(ds.beta.values, ds.r.values, ds.rho_r.values, ds.valid.values, NOMINAL, DT)
    fig, _, art = plot_lap_criterion(ds)
    assert len(art["points"]) == ds.sizes["lap"]
    np.testing.assert_array_equal(_inside(art), det["is_drift_lap"])
    # at looser thresholds lap 2 (5 samples) becomes drift, and the plane follows
    loose = {"beta_th_deg": 8.0, "r_th": 0.45, "rho_th": 0.82, "t_d": 0.25}
    c = lap_criterion(ds, loose)
    det = detect_laps(
        ds.beta.values, ds.r.values, ds.rho_r.values, ds.valid.values, DetectorParams(t_d=0.25), DT
    )
    assert bool(det["is_drift_lap"][1])
    np.testing.assert_array_equal((c["state"] >= 1) & (c["rho"] >= 1), det["is_drift_lap"])
    matplotlib.pyplot.close(fig)


def test_study_plane_and_explorer_agree_with_the_detector():
    from jaxdrift.analysis.explorer import NOMINAL as NOM
    from jaxdrift.analysis.explorer import SweepExplorer
    from jaxdrift.plotting.events import plot_criterion_plane

    runs = []
    for lap in range(6):  # instance k ends on lap k + 1 of the planted laps
        one = run_dataset()
        one["accepted"] = ("lap", one.lap.values <= lap + 1)
        one["eta"] = ("lap", np.ones(6))
        one["X"] = one["Y"] = xr.zeros_like(one["beta"])
        runs.append(one)
    ds = xr.concat(runs, dim="mu").assign_coords(mu=np.linspace(0.5, 1.0, 6))
    ex = SweepExplorer(ds)
    labels = ex.labels(**NOM)
    c = ex.criterion(labels)
    final_drift = labels.is_drift[np.arange(6), np.arange(6)]
    assert final_drift.tolist() == [True, False, False, True, False, False]
    assert np.array_equal(c["events"] == "D", final_drift)
    _, _, art = plot_criterion_plane(
        c["state"], c["rho"], c["labels"], events=c["events"], joint=c["joint"]
    )
    np.testing.assert_array_equal(_inside(art), final_drift)
    # the peaks put lap 3's instance inside: the plane this replaces misread it
    assert c["beta_ratio"][2] > 1 and c["rho_ratio"][2] > 1 and not final_drift[2]
    matplotlib.pyplot.close("all")


def test_labels_placed_on_any_canvas_apart_from_each_other():
    # Jupyter's inline backend gives figures a plain FigureCanvasBase (no get_renderer).
    from matplotlib.backend_bases import FigureCanvasBase
    from matplotlib.figure import Figure

    from jaxdrift.plotting.events import plot_criterion_plane

    fig = Figure(figsize=(4.6, 4.0))
    FigureCanvasBase(fig)
    ax = fig.add_subplot()
    # two points close enough that labels on the same side would overlap
    _, _, art = plot_criterion_plane(
        [1.2, 1.28, 0.5], [1.1, 1.12, 0.6], ["mu = 0.3", "mu = 0.4", "mu = 0.6"], ax=ax
    )
    boxes = [t.get_window_extent() for t in art["labels"]]
    assert len(boxes) == 3
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
