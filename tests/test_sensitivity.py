"""kind = "sensitivity": the SALib layer against closed forms, the refusals before any work,
and a tiny study (stadium, 3 laps, Morris over 2 factors) end to end with its resume."""

import json

import numpy as np
import pytest

from jaxdrift.sweep.sensitivity import Design, Factor, analyse
from jaxdrift.sweep.spec import SpecError, parse_spec

pytest.importorskip("SALib")


def _design(method, ranges, samples, **kw):
    return Design(method, tuple(Factor(*r) for r in ranges), samples, **kw)


def test_morris_of_a_linear_function_is_its_slopes_times_the_ranges():
    d = _design("morris", [("a", 0.0, 1.0), ("b", 0.0, 2.0), ("c", 10.0, 20.0)], 6)
    X, values = d.sample()
    assert X.shape == values.shape == (6 * 4, 3) and d.n_runs == 24
    Y = 3.0 * values[:, 0] - 5.0 * values[:, 1]
    res = analyse(d, X, Y, resamples=50)
    np.testing.assert_allclose(res["mu_star"], [3.0, 10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(res["mu_signed"], [3.0, -10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(res["sigma"], 0.0, atol=1e-12)
    assert res["groups_used"] == 6 and res["index_note"] == ""
    # the same seed draws the same design; another seed another one
    np.testing.assert_array_equal(d.sample()[0], X)
    assert not np.array_equal(
        _design("morris", [("a", 0, 1)] * 1, 6, seed=1).sample()[0],
        _design("morris", [("a", 0, 1)] * 1, 6).sample()[0],
    )


def test_a_log_factor_is_sampled_and_read_in_log10():
    d = _design("morris", [("w", 1.0, 100.0, "log"), ("x", 0.0, 1.0)], 4)
    X, values = d.sample()
    np.testing.assert_allclose(values[:, 0], 10.0 ** X[:, 0])
    assert values[:, 0].min() >= 1.0 and values[:, 0].max() <= 100.0
    res = analyse(d, X, np.log10(values[:, 0]) + 0.0 * values[:, 1], resamples=50)
    # log10(w) spans 2 over the range: the effect per whole range of log10(w)
    np.testing.assert_allclose(res["mu_star"], [2.0, 0.0], atol=1e-12)


def test_a_missing_output_takes_its_trajectory_out():
    d = _design("morris", [("a", 0.0, 1.0), ("b", 0.0, 1.0)], 5)
    X, values = d.sample()
    Y = 2.0 * values[:, 0] + values[:, 1]
    Y[4] = np.nan  # in trajectory 1 (points 3-5)
    res = analyse(d, X, Y, resamples=50)
    assert res["groups_used"] == 4
    np.testing.assert_allclose(res["mu_star"], [2.0, 1.0], atol=1e-12)
    Y[[0, 7, 10]] = np.nan  # trajectory 4 alone left: no spread to estimate
    res = analyse(d, X, Y, resamples=50)
    assert res["groups_used"] == 1 and "at least 2" in res["index_note"]
    assert np.isnan(res["mu_star"]).all()


def test_sobol_of_an_additive_function():
    # Y = x1 + 2 x2 (+ a dummy) on U[0, 1]: variances 1/12 and 4/12, so S1 = ST = 0.2, 0.8, 0
    d = _design("sobol", [("x1", 0, 1), ("x2", 0, 1), ("x3", 0, 1)], 1024)
    X, values = d.sample()
    assert X.shape == (1024 * 5, 3)
    res = analyse(d, X, values[:, 0] + 2.0 * values[:, 1], resamples=100)
    np.testing.assert_allclose(res["S1"], [0.2, 0.8, 0.0], atol=0.03)
    np.testing.assert_allclose(res["ST"], [0.2, 0.8, 0.0], atol=0.03)
    assert np.all(res["S1_conf"][:2] > 0) and np.all(res["S1_conf"] < 0.1)


def test_sobol_of_the_ishigami_function():
    # Ishigami (a = 7, b = 0.1) on [-pi, pi]^3: S1 = 0.3139, 0.4424, 0;
    # ST = 0.5576, 0.4424, 0.2437 (Saltelli et al., Global Sensitivity Analysis, 2008)
    pi = np.pi
    d = _design(
        "sobol", [("x1", -pi, pi), ("x2", -pi, pi), ("x3", -pi, pi)], 4096, second_order=True
    )
    X, v = d.sample()
    assert X.shape == (4096 * 8, 3)
    Y = np.sin(v[:, 0]) + 7.0 * np.sin(v[:, 1]) ** 2 + 0.1 * v[:, 2] ** 4 * np.sin(v[:, 0])
    res = analyse(d, X, Y, resamples=100)
    np.testing.assert_allclose(res["S1"], [0.3139, 0.4424, 0.0], atol=0.03)
    np.testing.assert_allclose(res["ST"], [0.5576, 0.4424, 0.2437], atol=0.03)
    # the only interaction is x1 with x3: S13 = ST1 - S1 = 0.2437
    assert res["S2"][0, 2] == pytest.approx(0.2437, abs=0.06)
    assert abs(res["S2"][0, 1]) < 0.06 and abs(res["S2"][1, 2]) < 0.06


def test_sobol_of_a_constant_output_says_why_it_has_no_indices():
    d = _design("sobol", [("x1", 0, 1), ("x2", 0, 1)], 8)
    X, _ = d.sample()
    res = analyse(d, X, np.ones(d.n_runs), resamples=20)
    assert np.isnan(res["S1"]).all() and "no variance" in res["index_note"]


# --- the spec ------------------------------------------------------------------------------

BASE = {
    "name": "s", "kind": "sensitivity", "track": "stadium", "laps": 3,
    "sweep": {"mu": {"range": [0.5, 1.0]},
              "controller.R_delta": {"range": [6.0, 54.0], "scale": "log"},
              "detector.beta_th_deg": {"range": [6.0, 10.0]}},
    "sensitivity": {"method": "morris", "samples": 4,
                    "outputs": ["max_abs_beta_deg", "share_above", "first_drift_lap"]},
}  # fmt: skip


def _with(**over):
    data = json.loads(json.dumps(BASE))
    for key, value in over.items():
        section, _, name = key.partition("__")
        if name:
            if value is None:
                data[section].pop(name)
            else:
                data[section][name] = value
        else:
            data[section] = value
    return data


def test_a_spec_resolves_its_design_and_keeps_it_when_stored():
    spec = parse_spec(BASE)
    assert spec.n_instances == 4 * 4 and spec.bound is False
    assert spec.sweep == {"method": ["be_lmpc"]}
    assert spec.sensitivity["ranges"]["controller.R_delta"] == {
        "range": [6.0, 54.0],
        "scale": "log",
    }
    again = parse_spec(json.loads(json.dumps(spec.to_dict())))
    assert again.sensitivity == spec.sensitivity and again.sweep == spec.sweep
    # what is read from the runs is no part of what runs
    other = parse_spec(_with(sensitivity__outputs=["lap_time"], sensitivity__lap=3))
    assert other.simulation_dict() == spec.simulation_dict()
    assert parse_spec(_with(sensitivity__seed=1)).simulation_dict() != spec.simulation_dict()
    sobol = parse_spec(
        _with(sensitivity__method="sobol", sensitivity__samples=8, sensitivity__second_order=True)
    )
    assert sobol.n_instances == 8 * (2 * 3 + 2)


@pytest.mark.parametrize(
    "over, words",
    [
        ({"sensitivity__method": "fast"}, "sensitivity.method = 'fast'; allowed: morris, sobol"),
        ({"sweep": {"mu": [0.5, 1.0]}}, "sweep.mu: 2 values"),
        ({"sweep": {"mu": {"linspace": [0.5, 1.0, 3]}}}, "sweep.mu: a factor is {range"),
        ({"sweep": {"mu": {"range": [1.0, 0.5]}}}, "sweep.mu.range = [1, 0.5]: needs a < b"),
        ({"sweep": {"mu": {"range": [0.5, 1.0], "scale": "ln"}}}, "sweep.mu.scale = 'ln'"),
        (
            {"sweep": {"lambda_x": {"range": [0.0, 1.0], "scale": "log"}}},
            "sweep.lambda_x.range = [0, 1]: a log factor needs a > 0",
        ),
        ({"sweep": {"method": ["be_lmpc"]}}, "give at least one [sweep] factor"),
        ({"sweep": {"controller.N": {"range": [10, 20]}}}, "a factor needs a continuous axis"),
        (
            {"sensitivity__outputs": ["max_beta"]},
            "sensitivity.outputs: 'max_beta' is unknown; "
            "allowed: lap_time, bound_ratio, max_abs_beta_deg, share_above, first_drift_lap",
        ),
        ({"sensitivity__samples": 1}, "sensitivity.samples = 1; allowed: integer in [2, 65536]"),
        ({"sensitivity__samples": None}, "sensitivity.samples: missing"),
        (
            {"sensitivity__method": "sobol", "sensitivity__samples": 12},
            "sensitivity.samples = 12; allowed: a power of 2",
        ),
        ({"sensitivity__levels": 5}, "sensitivity.levels = 5; allowed: an even integer"),
        ({"sensitivity__second_order": True}, "sensitivity.second_order: belongs to"),
        ({"sensitivity__outputs": ["bound_ratio"]}, "bound_ratio needs bound = true"),
        ({"sensitivity__lap": 2}, "sensitivity.lap = 2; allowed: integer in [3, 3]"),
        ({"sensitivity__budget": 4}, "[sensitivity] unknown key 'budget'"),
        (
            {"stop": ["first_drift"]},
            "stop = ['first_drift']: outputs max_abs_beta_deg, share_above read laps",
        ),
        ({"sensitivity": None}, 'kind = "sensitivity" needs a [sensitivity] table'),
        ({"sweep": {"mu": {"range": [0.5, 1.0]}, "plant.mu": {"range": [0.5, 1.0]}}}, "mu"),
    ],
)
def test_bad_specs_are_refused_in_one_line_naming_the_key(over, words):
    data = _with(**{k: v for k, v in over.items() if k != "sensitivity"})
    if "sensitivity" in over:
        data.pop("sensitivity")
    with pytest.raises(SpecError) as err:
        parse_spec(data)
    text = str(err.value)
    assert words in text and "\n" not in text


def test_a_sensitivity_table_in_another_kind_is_refused():
    with pytest.raises(SpecError, match=r'\[sensitivity\] belongs to kind = "sensitivity"'):
        parse_spec({**BASE, "kind": "sweep"})


# --- end to end ------------------------------------------------------------------------------

TINY = {
    "name": "tiny_sensitivity", "kind": "sensitivity", "track": "stadium", "laps": 3,
    "backend": "daqp", "scheduler": "serial", "chunk_size": 3,
    "detector": {"beta_th_deg": 1.5, "r_th": 0.3, "rho_th": 0.28},
    "sweep": {"mu": {"range": [0.3, 1.2]},
              "controller.R_delta": {"range": [6.0, 54.0], "scale": "log"}},
    "sensitivity": {"method": "morris", "samples": 2, "beta_level_deg": 2.0, "resamples": 50,
                    "outputs": ["max_abs_beta_deg", "share_above", "first_drift_lap",
                                "lap_time"]},
}  # fmt: skip


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from jaxdrift.report import write_report
    from jaxdrift.sweep.study import run_study

    out = tmp_path_factory.mktemp("sensitivity") / "out"
    spec = parse_spec({**TINY, "output": str(out)})
    logs = []
    ds = run_study(spec, log=logs.append)
    return spec, ds, out, logs, write_report(spec, ds)


# in the default suite: the only test that drives a sensitivity study end to end (its
# resume twin is opt-in); a stadium 3-lap chunk shares its compiled loop with other tests
def test_the_study_stores_samples_outputs_and_indices(study):
    from jaxdrift.storage.store import load_dataset

    spec, ds, out, logs, paths = study
    assert ds.sizes["sample"] == 6 and ds.sizes["factor"] == 2 and ds.sizes["output"] == 4
    # each point ran with the design's values
    np.testing.assert_array_equal(ds["mu"].values, ds["factor_value"].sel(factor="mu").values)
    assert set(np.round(ds["mu"].values, 12)) <= {0.3, 0.6, 0.9, 1.2}  # Morris's 4 levels
    np.testing.assert_allclose(
        ds["controller.R_delta"].values,
        10.0 ** ds["sample_x"].sel(factor="controller.R_delta").values,
    )
    # the outputs are those of the runs: the last lap's time, the learning laps' |beta|
    y = ds["output_value"]
    np.testing.assert_array_equal(y.sel(output="lap_time").values, ds["lap_time"].sel(lap=3).values)
    np.testing.assert_array_equal(
        y.sel(output="max_abs_beta_deg").values, ds["max_abs_beta_deg"].sel(lap=3).values
    )
    first = ds["first_drift_lap"].values
    np.testing.assert_array_equal(
        y.sel(output="first_drift_lap").values, np.where(first > 0, first, 4)
    )
    share = y.sel(output="share_above").values
    assert np.all((share >= 0) & (share <= 1))
    # the indices are the analysis layer's of those outputs
    from jaxdrift.sweep.sensitivity_spec import design_of

    redo = analyse(
        design_of(spec.sensitivity),
        ds["sample_x"].values,
        y.sel(output="lap_time").values,
        resamples=50,
    )
    np.testing.assert_array_equal(ds["mu_star"].sel(output="lap_time").values, redo["mu_star"])
    assert np.isfinite(ds["mu_star_conf"].values).all()
    assert (ds["groups_used"].values == 2).all()
    assert ds.attrs["instance_laps"] == 18
    stored = load_dataset(out / "results.nc")
    np.testing.assert_array_equal(stored["mu_star"].values, ds["mu_star"].values)
    names = {p.name for p in paths}
    assert {
        "sensitivity.csv",
        "sensitivity.md",
        "sensitivity_samples.csv",
        "sensitivity.nc",
        "sensitivity.png",
        "sensitivity.pdf",
        "instances.csv",
    } <= names
    csv = (out / "sensitivity.csv").read_text().splitlines()
    assert csv[0].startswith("output,factor,rank,mu*,mu* +-") and len(csv) == 1 + 4 * 2
    side = load_dataset(out / "sensitivity.nc")
    assert "step" not in side.dims and side.sizes["sample"] == 6 and "mu_star_conf" in side
    samples = (out / "sensitivity_samples.csv").read_text().splitlines()
    assert (
        samples[0]
        == (
            "sample,group,mu,controller.R_delta,max_abs_beta_deg,share_above,"
            "first_drift_lap,lap_time"
        )
        and len(samples) == 7
    )


@pytest.mark.slow
def test_the_study_resumes_and_rereads_other_outputs_without_running(study):
    from jaxdrift.sweep.study import run_study

    spec, ds, out, _, _ = study
    chunks = sorted((out / "chunks").glob("chunk_*.nc"))
    assert len(chunks) == 2
    chunks[1].unlink()  # an interrupted study: one chunk stored
    logs = []
    again = run_study(spec, log=logs.append)
    assert any("resuming: 1 of 2 chunks already stored" in line for line in logs)
    np.testing.assert_array_equal(again["output_value"].values, ds["output_value"].values)
    np.testing.assert_array_equal(again["mu_star"].values, ds["mu_star"].values)
    # another output is read from the stored runs: nothing runs again
    other = parse_spec(
        {
            **TINY,
            "output": str(out),
            "sensitivity": {**TINY["sensitivity"], "outputs": ["lap_time"]},
        }
    )
    logs = []
    third = run_study(other, log=logs.append)
    assert any("resuming: 2 of 2 chunks already stored" in line for line in logs)
    assert third["output"].values.tolist() == ["lap_time"]
    np.testing.assert_array_equal(
        third["mu_star"].sel(output="lap_time").values, ds["mu_star"].sel(output="lap_time").values
    )
