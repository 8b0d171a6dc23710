"""The run figures (paper Figs. 5, 6 and 3(b)) on a hand-built run: what each panel shows
and that nothing in it can be misread (the laps it picks, its labels, its scales).

The run is ``test_metrics``'s: lap 1 rejected (with a sustained run), lap 2 the first drift
lap (a run of exactly T_d), lap 3 grip (a run one sample short).
"""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr

import jaxdrift
from jaxdrift.plotting import laps as lap_plots
from jaxdrift.sim.detector import DetectorParams, detect_laps
from jaxdrift.sim.metrics import run_to_dataset

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def run():
    from test_metrics import _synthetic_run

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    ds = run_to_dataset(_synthetic_run(track).batch, vp, cp, track, config={"study": "unit"})
    return ds, track


def _texts(fig):
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_lap_overview(run):
    ds, track = run
    fig, axes, art = lap_plots.plot_lap_overview(ds, track)
    assert len(art["bars"]) == 2  # the laps with an envelope level
    assert art["bars"][0].get_hatch() is None and len(art["drift"]) >= 1
    assert axes[0].get_ylabel() == "lap time (s)"
    # (b): one map per lap of the pair, one sideslip scale for both
    assert [ax.get_title(loc="left")[:9] for ax in axes[1:3]] == ["(b1) lap ", "(b2) lap "]
    assert art["laps"][0].norm.vmax == art["laps"][1].norm.vmax
    # (c): one y axis (no twin), no letters that read as the reachability ratio
    plain = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_ylabel()]
    assert len(plain) == 4  # a, b1, b2, c
    assert "R" not in _texts(fig) and "X" not in _texts(fig)
    fig.canvas.draw()
    plt.close(fig)

    fig, axes, art = lap_plots.plot_lap_overview(ds, track, laps=[1, 2, 3])
    assert art["bars"][0].get_hatch() == "///"
    assert len(art["rejected"]) == 1  # lap 1
    joint = art["joint"][0].get_ydata()
    det = detect_laps(
        ds.beta.values,
        ds.r.values,
        ds.rho_r.values,
        ds.valid.values,
        DetectorParams(),
        float(ds.attrs["Ts"]),
    )
    # lap 1 drifts but is rejected; the joint line says what the detector says
    np.testing.assert_array_equal(joint >= 1.0, det["is_drift_lap"])
    assert list(art["joint"][1].get_xdata()) == [1, 2]
    plt.close(fig)


def test_state_control_against_arc_length_and_time(run):
    ds, track = run
    fig, axes, art = lap_plots.plot_state_control(ds, track=track)
    assert len(axes) == 5 and len(art["shade"]) == 5  # one drift interval, every panel
    assert len(art["lines"]) == 2 * 6
    assert "arc length" in axes[4].get_xlabel() and "(m)" in axes[4].get_xlabel()
    # the steering limits are two lines and a label naming them
    assert len(art["limits"]) == 3 and r"\delta_{\max}" in art["limits"][2].get_text()
    assert art["corners"] and len(art["corners"]) % 5 == 0
    span = art["shade"][0]
    lap2 = ds.sel(lap=2)
    s_sus = lap2.s.values[lap2.sustained_drift.values.astype(bool)]
    assert span.get_x() == pytest.approx(s_sus.min())
    assert span.get_x() + span.get_width() > s_sus.max()
    labels = [t.get_text() for t in axes[4].get_legend().get_texts()]
    assert any("rolling resistance" in t for t in labels)
    fig.canvas.draw()
    plt.close(fig)

    fig, axes, art = lap_plots.plot_state_control(ds, x="time")
    assert "(s)" in axes[4].get_xlabel() and not art["corners"]
    plt.close(fig)
    with pytest.raises(ValueError, match="x = "):
        lap_plots.plot_state_control(ds, x="lap")


def _run_with_events(events, first):
    laps = np.arange(1, len(events) + 1)
    eta = np.where(laps >= 3, 1.0, np.nan)
    return xr.Dataset(
        {"event": ("lap", list(events)), "eta": ("lap", eta), "first_drift_lap": ((), first)},
        coords={"lap": laps},
    )


def test_phase_plane_laps_come_from_the_run():
    # the first drift lap here is 8 (the paper's is 11): it and its neighbours
    ds = _run_with_events("G" * 7 + "D" * 5, 8)
    assert lap_plots._phase_laps(ds) == [5, 6, 7, 8, 9, 10, 11]
    assert 8 in lap_plots._phase_laps(_run_with_events("G" * 7 + "D" * 2, 8))
    assert lap_plots._phase_laps(_run_with_events("G" * 4 + "D" * 8, 5))[0] == 3
    assert lap_plots._phase_laps(_run_with_events("G" * 12, -1)) == list(range(6, 13))


def test_phase_plane(run):
    ds, track = run
    fig, ax, art = lap_plots.plot_phase_plane(ds, track)
    assert len(art["curves"]) == 2  # the learning laps 2 and 3 (lap 1 has no eta)
    colours = [tuple(c.get_color()) for c in art["curves"]]
    assert len(set(colours)) == len(colours)
    # drift lap solid, grip lap dashed
    assert [c.get_linestyle() for c in art["curves"]] == ["-", "--"]
    assert len(art["thresholds"]) == 4 and len(art["threshold_labels"]) == 2
    assert "beta_{\\rm th}" in art["threshold_labels"][0].get_text()
    assert [t.get_text() for t in art["colorbar"][0].ax.get_yticklabels()] == ["2 (D)", "3 (G)"]
    fig.canvas.draw()
    plt.close(fig)

    fig, ax, art = lap_plots.plot_phase_plane(ds, track, laps=[1, 2, 3])
    assert len(art["curves"]) == 3
    assert len(art["marks"][0].get_xdata()) == 3  # one mid-corner circle per lap
    assert "deg" in ax.get_xlabel() and "rad/s" in ax.get_ylabel()
    plt.close(fig)


def test_the_run_draws_and_prints_its_minimum_time_lap(run):
    """Fig. 5(a) draws the bound the run carries as a line at its value, the run's summary
    states it against the best lap, and a failed bound is named where the number would
    stand (before: only a `time / bound` column, no value, and nothing in the figure)."""
    from jaxdrift.bound.gap import attach
    from jaxdrift.report.main_case import run_summary

    ds, track = run
    laps = ds["lap_time"].values
    bound = 0.8 * float(np.nanmin(laps))
    with_bound = attach(ds, bound, [""])
    fig, axes, art = lap_plots.plot_lap_overview(with_bound, track)
    (line,) = art["bound"]
    assert line.get_ydata()[0] == pytest.approx(bound)
    assert f"{bound:.2f} s" in line.get_label()
    assert line in axes[0].get_legend().legend_handles or any(
        t.get_text() == line.get_label() for t in axes[0].get_legend().get_texts()
    )
    plt.close(fig)
    text = run_summary(with_bound)
    assert f"minimum-time lap: {bound:.2f} s" in text and "x the bound" in text
    failed = attach(ds, np.nan, ["failed: IPOPT did not converge (Maximum_CpuTime_Exceeded)"])
    fig, _, art = lap_plots.plot_lap_overview(failed, track)
    assert art["bound"] == []
    plt.close(fig)
    assert (
        "minimum-time lap: failed: IPOPT did not converge (Maximum_CpuTime_Exceeded)"
        in run_summary(failed)
    )


def test_fig6_panel_letters_stay_off_the_steering_limit(run):
    """The "(d)" of the steering panel sat on its +delta_max line."""
    ds, track = run
    fig, axes, _ = lap_plots.plot_state_control(ds, track=track)
    fig.canvas.draw()
    ax = axes[3]
    (letter,) = [t for t in ax.texts if t.get_text() == "(d)"]
    box = letter.get_window_extent()
    dmax = np.degrees(float(ds.attrs["delta_max"]))
    y_line = ax.transData.transform((0.0, dmax))[1]
    assert box.y0 > y_line, (box.y0, y_line)
    plt.close(fig)


def test_fig5_colour_scale_reaches_the_drift_threshold(run):
    """A grip-only run's sideslip map was scaled to its own peak (2 deg read as a drift's
    colours); the scale now reaches beta_th at least, marked on the colour bar."""
    ds, track = run
    grip = ds.assign(beta=ds.beta * 0.05)  # every lap far below the threshold
    fig, _, art = lap_plots.plot_lap_overview(grip, track)
    beta_th = np.degrees(float(ds.attrs["beta_th_rad"]))
    assert art["laps"][0].norm.vmax >= beta_th
    assert art["beta_th"].get_ydata()[0] == pytest.approx(beta_th)
    plt.close(fig)
