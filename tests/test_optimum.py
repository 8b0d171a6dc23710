"""The minimum-time lap read by the drift detector (jaxdrift.analysis.optimum) against
closed forms on a hand-built lap (``lap``, also the stored optima of the exact_physics
report's test in test_new_studies.py)."""

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from jaxdrift.analysis.optimum import in_time, optimum_drift, segment_of  # noqa: E402
from jaxdrift.sim.detector import DetectorParams  # noqa: E402
from jaxdrift.track import stadium  # noqa: E402

V = 4.0  # m/s, constant


def lap(
    slide_s: float,
    beta_deg: float = 20.0,
    length: float = 40.0,
    start: float = 10.0,
    mu: float = 0.6,
    exact: int = 0,
) -> xr.Dataset:
    """A lap at constant speed on a mesh of 0.05 m, sliding at ``beta_deg`` (yaw rate 1
    rad/s, rear utilisation 0.95) for ``slide_s`` seconds from arc length ``start``."""
    s = np.linspace(0.0, length, 801)
    t = s / V
    on = (s >= start) & (s < start + slide_s * V)
    beta = np.where(on, math.radians(beta_deg), 0.01)
    node = {"t": t, "v": np.full_like(s, V), "beta": beta, "r": np.where(on, 1.0, 0.1),
            "rho_r": np.where(on, 0.95, 0.3), "rho_f": np.full_like(s, 0.5),
            "e_y": np.zeros_like(s)}  # fmt: skip
    mid = 0.5 * (s[1:] + s[:-1])
    interval = {"kappa": np.where((mid > 8.0) & (mid < 20.0), 0.5, 0.0),
                "delta": 0.1 * np.sin(mid), "dt": np.diff(t), "Fx": np.zeros_like(mid)}  # fmt: skip
    data = {k: ("s", v) for k, v in node.items()}
    data.update({k: ("s_interval", v) for k, v in interval.items()})
    return xr.Dataset(
        data,
        coords={"s": s, "s_interval": mid},
        attrs={"lap_time_s": float(t[-1]), "mu_base": mu, "success": 1, "exact_kinematics": exact},
    )


def test_a_slide_longer_than_the_persistence_time_is_a_drift_of_its_length():
    o = optimum_drift(lap(1.0))
    assert o["drift_lap"] == 1
    # 1 s of membership at 0.05 s sampling: 20 samples (an end sample may fall either side)
    assert abs(o["drift_time_s"] - 1.0) <= 0.05 + 1e-9
    assert o["drift_length_m"] == pytest.approx(V * o["drift_time_s"])
    assert o["member_time_s"] == pytest.approx(o["drift_time_s"])
    assert o["max_abs_beta_deg"] == pytest.approx(20.0)
    assert 10.0 <= o["s_max_beta"] < 14.0
    assert o["lap_time_s"] == pytest.approx(10.0)
    assert o["v_min"] == o["v_max"] == pytest.approx(V)


def test_a_slide_shorter_than_the_persistence_time_is_not_a_drift():
    o = optimum_drift(lap(0.2))  # 4 samples < round(0.30 / 0.05) = 6
    assert o["drift_lap"] == 0 and o["drift_time_s"] == 0.0
    assert o["member_time_s"] == pytest.approx(0.2, abs=0.05 + 1e-9)
    # below the sideslip threshold the long slide is no drift either
    assert optimum_drift(lap(2.0, beta_deg=6.0))["drift_lap"] == 0
    # ... and with a lower threshold it is
    assert (
        optimum_drift(lap(2.0, beta_deg=6.0), params=DetectorParams(beta_th_rad=math.radians(5.0)))[
            "drift_lap"
        ]
        == 1
    )


def test_time_sampling_is_uniform_and_reads_the_interval_curvature():
    x = in_time(lap(1.0), dt=0.05)
    np.testing.assert_allclose(np.diff(x["t"]), 0.05)
    np.testing.assert_allclose(x["s"], V * x["t"], atol=1e-9)
    # a sample on a node belongs to the interval that node starts
    np.testing.assert_array_equal(x["kappa"] != 0, (x["s"] >= 8.0 - 1e-9) & (x["s"] < 20.0 - 1e-9))


def test_segment_lookup_follows_the_track():
    trk = stadium()
    ends = np.cumsum(np.asarray(trk.seg_length))
    assert segment_of(trk, 0.0) == 0
    assert segment_of(trk, ends[0] + 1e-6) == 1
    assert segment_of(trk, ends[-1] - 1e-6) == len(ends) - 1
