"""A sweep without a bound (``--no-bound``) draws no empty time / bound panel: its first
figure and ``overview()`` show the lap time and the events, and the lap-time panel's title
says no bound was computed. A bound, or a failed one to name, keeps the panel. The sweeps
are ``test_report``'s and ``test_bound_status``'s hand-built runs."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from test_bound_status import tyre_sweep  # noqa: E402, F401
from test_report import make_run, spec_for, stack  # noqa: E402

from jaxdrift.analysis.study_view import StudyView  # noqa: E402
from jaxdrift.report import sweep as sweep_report  # noqa: E402
from jaxdrift.report.overview import overview  # noqa: E402


def _titles(fig):
    return [t for a in fig.axes if (t := a.get_title(loc="left") or a.get_title())]


def test_without_a_bound_the_panel_is_left_out_and_said(tmp_path):
    ds = stack([make_run(), make_run(lap_time0=41.0)], "mu", [0.6, 0.8])
    spec = spec_for("sweep", tmp_path, {"mu": [0.6, 0.8]})
    for fig in (
        sweep_report._figure(spec, StudyView(ds, spec), {}),
        overview(ds, spec=spec)["study_overview"],
    ):
        titles = _titles(fig)
        assert len(titles) == 2 and "time / bound" not in " ".join(titles), titles
        assert len(fig.axes) == 2  # no panel turned off to hold a note
        assert titles[0 if "lap time" in titles[0] else 1].endswith(
            "; no minimum-time bound computed"
        )
        plt.close(fig)


def test_a_bound_or_a_failed_one_keeps_the_panel(tyre_sweep):  # noqa: F811
    spec, ds = tyre_sweep
    fig = sweep_report._figure(spec, StudyView(ds, spec), {})
    assert len(_titles(fig)) == 3 and "(b) time / bound" in _titles(fig)
    plt.close(fig)
    failed = ds.assign(lap_time_bound=ds.lap_time_bound * float("nan"))
    failed["bound_status"] = ds.bound_status.where(False, "failed: IPOPT Infeasible")
    assert sweep_report.bound_panel_wanted(StudyView(failed, spec))
