"""The size estimate learns this machine's step cost from the chunks that ran here."""

import json

import pytest

from jaxdrift import jobs
from jaxdrift.sweep import calibration


def test_record_keeps_each_case_and_the_estimate_reads_it(tmp_path):
    path = tmp_path / "step_cost.json"
    runs = {"0": {"steps": 1000, "seconds": 2.0}, "1": {"steps": 500, "seconds": 1.5},
            "2": {"steps": 0, "seconds": 1.0}}  # fmt: skip
    calibration.record(runs, "daqp", {"0": (25, 8), "1": (25, 8), "2": (25, 8)}, path)
    data = json.loads(path.read_text())
    assert data == {"daqp|N=25|B=8": [2e-3, 3e-3]}  # a chunk that drove nothing says nothing
    cost, source = calibration.step_cost("daqp", 25, 8, 1.0, data)
    assert cost == 3e-3 and "measured here (2 chunks)" in source  # the median (upper)
    for _ in range(40):  # only the newest are kept
        calibration.record({"0": {"steps": 10, "seconds": 1.0}}, "daqp", {"0": (25, 8)}, path)
    assert len(json.loads(path.read_text())["daqp|N=25|B=8"]) == calibration.KEEP


def test_another_case_is_scaled_from_the_nearest_measured_one():
    data = {"daqp|N=25|B=8": [1e-3], "daqp|N=40|B=64": [9e-3], "clarabel|N=25|B=1": [7e-3]}
    cost, source = calibration.step_cost("daqp", 50, 8, 1.0, data)
    assert cost == pytest.approx(2e-3) and "N = 25, B = 8" in source  # linear in N
    cost, _ = calibration.step_cost("daqp", 25, 1, 1.0, data)
    w = calibration._width_factor
    assert cost == pytest.approx(1e-3 * w(1) / w(8)) and cost > 1e-3  # narrow batches cost more
    cost, source = calibration.step_cost("piqp", 25, 8, 4e-3, data)
    assert "docs/benchmarks.md" in source


def test_the_study_estimate_uses_the_calibration():
    from jaxdrift.params import ControllerParams

    plain = jobs.estimate_study(8, 5, 80.0, "daqp", 2, 4, cp=ControllerParams())
    data = {"daqp|N=25|B=2": [2 * jobs.STEP_COST_S["daqp"]]}
    measured = jobs.estimate_study(
        8, 5, 80.0, "daqp", 2, 4, cp=ControllerParams(), lanes=2, calibration=data
    )
    assert measured.sim_s == pytest.approx(2 * plain.sim_s)
    assert measured.wall_s - measured.sim_s == pytest.approx(plain.wall_s - plain.sim_s)
    assert "measured here" in measured.source and "docs/benchmarks.md" in plain.source


def test_calibration_can_be_switched_off_or_moved(monkeypatch, tmp_path):
    monkeypatch.setenv(calibration.ENV, "off")
    assert calibration.calibration_file() is None
    calibration.record({"0": {"steps": 1, "seconds": 1.0}}, "daqp", {"0": (25, 1)})  # no-op
    monkeypatch.setenv(calibration.ENV, str(tmp_path / "c.json"))
    calibration.record({"0": {"steps": 1, "seconds": 1.0}}, "daqp", {"0": (25, 1)})
    assert calibration.load() == {"daqp|N=25|B=1": [1.0]}
