"""Replicates as an axis: the seeded perturbation (common random numbers, replicate 0
untouched), the spec keys and their refusals, the answer over each cell's replicates (drift
probability with its Wilson interval) in the Dataset, relabel, the report's tables, CSVs
and maps, and one tiny replicated sweep end to end."""

import csv
import json
import math

import numpy as np
import pytest
import xarray as xr

from jaxdrift.analysis.replicates import (
    WILSON_Z,
    final_lap_time,
    summarise,
    wilson_interval,
    with_summary,
)
from jaxdrift.analysis.study_view import StudyView
from jaxdrift.sweep.run import Perturbation, replicate_rows, study_grid
from jaxdrift.sweep.spec import SpecError, parse_spec

GOOD = {"name": "t", "kind": "sweep", "sweep": {"mu": [0.6, 0.8]}, "replicates": 4}


def _spec(**over):
    return parse_spec({k: v for k, v in {**GOOD, **over}.items() if v is not None})


# ------------------------------------------------------------------ the Wilson interval
def test_wilson_matches_its_closed_form_and_known_values():
    z2 = WILSON_Z**2
    lo, hi = wilson_interval([0, 10, 5, 3], [10, 10, 10, 3])
    # all or none: one end at 0 (1), the other at n / (n + z^2) from it
    assert lo[0] == 0.0 and hi[0] == pytest.approx(z2 / (10 + z2), rel=1e-12)
    assert hi[1] == 1.0 and lo[1] == pytest.approx(10 / (10 + z2), rel=1e-12)
    # 5 of 10: the textbook 95 % Wilson interval 0.2366 - 0.7634
    assert (lo[2], hi[2]) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert (lo[3], hi[3]) == pytest.approx((3 / (3 + z2), 1.0), rel=1e-12)
    # the general formula at 7 of 20, written out
    p, n = 7 / 20, 20
    half = WILSON_Z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    assert wilson_interval(7, 20) == pytest.approx((centre - half, centre + half), rel=1e-12)
    # k successes and n - k failures are mirror images
    k = np.arange(0, 21)
    a, b = wilson_interval(k, 20), wilson_interval(20 - k, 20)
    assert np.allclose(a[0], 1 - b[1], atol=1e-15) and np.allclose(a[1], 1 - b[0], atol=1e-15)
    assert np.all(np.isnan(wilson_interval(0, 0)))  # no replicate answered: no interval


# ------------------------------------------------------------------ the perturbation
def test_perturbation_is_seeded_and_replicate_zero_is_untouched():
    p = Perturbation(size=1e-6, seed=7)
    z = p.z(6)
    assert z[0] == 0.0 and np.array_equal(z[1:], np.random.default_rng(7).standard_normal(5))
    assert np.array_equal(p.z(6), z)  # determinism
    assert np.array_equal(p.z(20)[:6], z)  # more replicates later keep the earlier ones
    assert not np.array_equal(Perturbation(seed=8).z(6), Perturbation(seed=7).z(6))
    f = p.factors(6)
    assert f[0] == 1.0 and np.array_equal(f[1:], 1.0 + 1e-6 * z[1:])


def test_common_random_numbers_pair_the_cells_and_replicate_zero_is_the_cell():
    pert = Perturbation("controller.v_follow", 1e-4, 3)
    cells = [(0.6,), (0.7,), (0.8,)]
    names, rows, values = replicate_rows(["mu"], cells, 5, pert, {}, {}, {"v_follow": 1.5})
    assert names == ["mu", "controller.v_follow"]
    v = values.reshape(3, 5)
    # the fixed override is the base, replicate 0 exactly it, and each replicate k carries
    # the same factor at every cell
    assert np.all(v[:, 0] == 1.5)
    assert np.array_equal(v, np.broadcast_to(1.5 * pert.factors(5), (3, 5)))
    assert [r[0] for r in rows] == [c[0] for c in cells for _ in range(5)]
    # a swept field: each cell's own value is perturbed by the same factors
    names, rows, values = replicate_rows(["mu"], cells, 4, Perturbation("mu", 1e-3, 1), {}, {}, {})
    assert names == ["mu"]
    v = values.reshape(3, 4)
    assert np.array_equal(v[:, 0], [0.6, 0.7, 0.8])
    assert np.allclose(v / v[:, :1], Perturbation("mu", 1e-3, 1).factors(4), rtol=1e-15)


def test_replicate_zero_hands_the_engine_the_unreplicated_values():
    from jaxdrift.sweep.axes import batch_params

    spec = _spec(
        sweep={"mu": [0.6, 0.8], "controller.beta_max": [0.5, 0.6]}, controller={"r_max": 5.0}
    )
    names, cells, eng_names, rows, _ = study_grid(spec)
    plain = batch_params(names, cells, spec.vehicle, spec.controller, spec.model)
    first = batch_params(
        eng_names, rows[:: spec.replicates], spec.vehicle, spec.controller, spec.model
    )
    for a, b in ((plain[0], first[0]), (plain[2], first[2])):  # plant, controller
        for leaf in type(a).__dataclass_fields__:
            x, y = getattr(a, leaf), getattr(b, leaf)
            if isinstance(x, int | str):
                assert x == y, leaf
                continue
            x, y = np.broadcast_to(np.asarray(x), (len(cells),)), np.asarray(y)
            assert np.array_equal(x, np.broadcast_to(y, x.shape)), leaf  # bit for bit
    assert plain[1] is None and first[1] is None and plain[3] == first[3]
    # and the others differ from it in the field alone
    later = batch_params(
        eng_names, rows[1 :: spec.replicates], spec.vehicle, spec.controller, spec.model
    )
    assert np.all(np.asarray(later[2].v_follow) != 1.2)
    assert np.array_equal(np.asarray(later[0].mu), np.asarray(first[0].mu))


# ------------------------------------------------------------------ spec keys
@pytest.mark.parametrize(
    "over,match",
    [
        (dict(replicates=0), r"replicates = 0; allowed: integer in \[1, 1000\]"),
        (dict(replicates=1001), r"replicates = 1001; allowed: integer in \[1, 1000\]"),
        (dict(replicates=2.0), r"replicates = 2.0; allowed"),
        (dict(replicates=True), r"replicates = True; allowed"),
        (
            dict(perturbation={"size": 0.02}),
            r"perturbation.size = 0.02; allowed: a number in \(0, ",
        ),
        (dict(perturbation={"size": 0}), r"perturbation.size = 0; allowed"),
        (dict(perturbation={"seed": -1}), r"perturbation.seed = -1; allowed: integer >= 0"),
        (
            dict(perturbation={"field": "controller.N"}),
            "perturbation.field = 'controller.N'; allowed",
        ),
        (dict(perturbation={"field": "detector.t_d"}), "perturbation.field = 'detector.t_d'"),
        (dict(perturbation={"field": "tire"}), "perturbation.field = 'tire'; allowed"),
        (dict(perturbation={"field": "plant.mu"}), "mu and plant.mu both set the plant's mu"),
        (dict(perturbation={"field": "controller.eta0"}), "is 0 in some cells"),
        (dict(perturbation={"colour": 1}), r"\[perturbation\] unknown key 'colour'"),
        (dict(perturbation=3), r"\[perturbation\] must be a table"),
        (dict(replicates=None, perturbation={"size": 1e-3}), "set replicates = K"),
    ],
)
def test_spec_refuses_bad_replicate_keys_in_one_line(over, match):
    with pytest.raises(SpecError, match=match) as err:
        _spec(**over)
    assert "\n" not in str(err.value)


def test_replicates_join_the_identity_only_where_set():
    plain = parse_spec({k: v for k, v in GOOD.items() if k != "replicates"})
    one = _spec(replicates=1)
    assert plain.simulation_dict() == one.simulation_dict()  # earlier studies keep theirs
    assert "replicates" not in plain.to_dict() and plain.n_instances == 2
    four = _spec()
    assert four.n_instances == 8
    sim = four.simulation_dict()
    assert sim["replicates"] == 4
    assert sim["perturbation"] == {"field": "controller.v_follow", "size": 1e-5, "seed": 0}
    assert _spec(perturbation={"seed": 1}).simulation_dict() != sim
    assert _spec(perturbation={"size": 1e-4}).simulation_dict() != sim


def test_the_command_line_refuses_a_bad_replicate_count_with_exit_2(capsys):
    from jaxdrift import cli

    assert cli.main(["sweep", "--mu", "0.6", "--replicates", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["jaxdrift sweep: argument --replicates: 0; allowed: integer in [1, 1000]"]


# ------------------------------------------------------------------ the summary
def test_summary_of_hand_made_replicates():
    # 2 cells x 4 replicates; cell 1's last replicate failed before an answer
    first = np.array([[3, -1, 4, -1], [3, 3, 4, -1]])
    failure = np.array([[0, 0, 0, 0], [0, 0, 0, 2]])
    time = np.array([[10.0, 10.1, 10.2, 10.3], [9.0, 9.5, np.nan, 9.25]])
    got = summarise(first, failure, time)
    assert got["replicates_answered"].tolist() == [4, 3]
    assert got["drift_count"].tolist() == [2, 3]
    assert got["drift_probability"].tolist() == [0.5, 1.0]
    lo, hi = wilson_interval([2, 3], [4, 3])
    assert np.array_equal(got["drift_probability_lower"], lo)
    assert np.array_equal(got["drift_probability_upper"], hi)
    # 3 of 3 is no decision either: its interval reaches down to 3 / (3 + z^2) = 0.44
    assert got["drift_undecided"].tolist() == [True, True]
    assert summarise([[3] * 5], [[0] * 5], [[1.0] * 5])["drift_undecided"].tolist() == [False]
    assert got["first_drift_lap_median"].tolist() == [3.5, 3.0]
    assert got["first_drift_lap_min"].tolist() == [3.0, 3.0]
    assert got["first_drift_lap_max"].tolist() == [4.0, 4.0]
    assert got["lap_time_mean"] == pytest.approx([10.15, 9.25])
    assert got["lap_time_std"] == pytest.approx(
        [np.std([10, 10.1, 10.2, 10.3], ddof=1), np.std([9.0, 9.5, 9.25], ddof=1)]
    )
    # along another axis, the same numbers
    again = summarise(first.T, failure.T, time.T, axis=0)
    assert all(np.array_equal(again[k], got[k], equal_nan=True) for k in got)
    # nothing answered, nothing drifted: NaN, not 0
    none = summarise(np.array([[-1, -1]]), np.array([[1, 1]]), np.array([[np.nan, np.nan]]))
    assert np.isnan(none["drift_probability"][0]) and none["replicates_answered"][0] == 0
    assert not none["drift_undecided"][0] and np.isnan(none["first_drift_lap_median"][0])
    assert final_lap_time([[1.0, 2.0, 3.0]], [[True, True, False]]).tolist() == [2.0]


def _hand_made(tmp_path):
    """A replicated study Dataset built by hand: mu = 0.6, 0.8 x 4 replicates x 4 laps of 20
    samples, a sustained drift run planted where the detector must find it."""
    K, L, T = 4, 4, 20
    drift_lap = {(0, 0): 3, (0, 2): 4, (1, 0): 3, (1, 1): 3, (1, 2): 4}  # (cell, replicate)
    shape = (2, K, L, T)
    beta, r, rho = np.zeros(shape), np.zeros(shape), np.full(shape, 0.3)
    for (c, k), lap in drift_lap.items():
        beta[c, k, lap - 1, 5:15], r[c, k, lap - 1, 5:15], rho[c, k, lap - 1, 5:15] = 0.5, 2.0, 1.0
    lap_time = 10.0 + 0.1 * np.arange(K)[None, :, None] + np.zeros((2, K, L))
    failure = np.zeros((2, K), np.int64)
    failure[1, 3] = 2  # stopped before an answer
    eta = np.where(np.arange(L) >= 2, 0.2, np.nan) + np.zeros((2, K, L))
    dims4, dims3 = ("mu", "replicate", "lap", "step"), ("mu", "replicate", "lap")
    ds = xr.Dataset(
        {
            "beta": (dims4, beta),
            "r": (dims4, r),
            "rho_r": (dims4, rho),
            "valid": (dims4, np.ones(shape, bool)),
            "accepted": (dims3, np.ones((2, K, L), bool)),
            "lap_time": (dims3, lap_time),
            "eta": (dims3, eta),
            "failure": (("mu", "replicate"), failure),
            "first_drift_lap": (("mu", "replicate"), np.full((2, K), -1)),
        },
        coords={
            "mu": [0.6, 0.8],
            "replicate": np.arange(K),
            "lap": np.arange(1, L + 1),
            "step": np.arange(T),
        },
        attrs={
            "Ts": 0.05,
            "swept": "mu",
            "track": "stadium",
            "perturbation_field": "controller.v_follow",
            "perturbation_size": 1e-6,
            "perturbation_seed": 0,
        },
    )
    spec = _spec(laps=4, output=str(tmp_path))
    return spec, ds


def test_the_dataset_and_relabel_carry_the_answer(tmp_path):
    from jaxdrift.analysis.dataset import relabel

    spec, ds = _hand_made(tmp_path)
    got = with_summary(ds, StudyView(ds, spec))
    assert got["drift_probability"].dims == ("mu",)
    assert got["drift_probability"].values.tolist() == [0.5, 1.0]
    assert got["replicates_answered"].values.tolist() == [4, 3]
    assert got["first_drift_lap_median"].values.tolist() == [3.5, 3.0]
    for name in ("drift_probability", "drift_probability_lower", "lap_time_std"):
        assert {"units", "long_name"} <= set(got[name].attrs)
    assert got["lap_time_std"].attrs["units"] == "s"
    lab = relabel(ds, beta_th=[8.0, 40.0])  # 0.5 rad = 28.6 deg: no drift at 40 deg
    assert lab["drift_probability"].dims == ("beta_th", "mu")
    assert lab["drift_probability"].values.tolist() == [[0.5, 1.0], [0.0, 0.0]]
    # 0 of 4 decides (upper 0.49), 0 of 3 does not (0.56)
    assert lab["drift_undecided"].values.tolist() == [[True, True], [False, True]]
    assert lab["replicates_answered"].sel(beta_th=40.0).values.tolist() == [4, 3]


def test_reports_show_the_probability_in_tables_csvs_and_maps(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.report import replicates, sweep, write_report
    from jaxdrift.report.sweep import summary_text

    def drop(fig, stem):  # the tables are what this reads: each figure drawn, closed unsaved
        plt.close(fig)
        return [stem.with_name(stem.name + ".png")]

    for module in (replicates, sweep):
        monkeypatch.setattr(module, "save_fig", drop)

    spec, ds = _hand_made(tmp_path)
    paths = write_report(spec, with_summary(ds, StudyView(ds, spec)))
    names = {p.name for p in paths}
    assert {
        "sweep_summary.md",
        "sweep_summary.csv",
        "fig_drift_probability.png",
        "sweep_laps_tidy.csv",
    } <= names
    rows = list(csv.DictReader(open(tmp_path / "sweep_summary.csv")))
    assert [float(r["drift_probability"]) for r in rows] == [0.5, 1.0]
    lo, hi = wilson_interval([2, 3], [4, 3])
    assert [float(r["drift_probability_lower"]) for r in rows] == pytest.approx(lo, abs=1e-6)
    assert [float(r["drift_probability_upper"]) for r in rows] == pytest.approx(hi, abs=1e-6)
    assert [r["interval holds 0.5"] for r in rows] == ["yes", "yes"]
    assert [r["first_drift_lap_min"] for r in rows] == ["3", "3"]
    assert "replicate" not in rows[0]  # one row per cell
    tidy = list(csv.DictReader(open(tmp_path / "sweep_laps_tidy.csv")))
    assert len(tidy) == 2 * 4 * 4 and {r["replicate"] for r in tidy} == {"0", "1", "2", "3"}
    assert "drift_probability" in summary_text(spec, ds)
    # another kind: its own report reads replicate 0, and the answer is written beside it
    from jaxdrift import report

    seen = []
    monkeypatch.setitem(report.KINDS, "learner_gates", lambda spec, d, out: seen.append(d) or [])
    other = parse_spec({**GOOD, "kind": "learner_gates", "laps": 4, "output": str(tmp_path)})
    names = {p.name for p in write_report(other, ds)}
    assert {"replicates_summary.csv", "fig_drift_probability.png"} <= names
    assert "replicate" not in seen[0].dims and int(seen[0]["replicate"]) == 0
    np.testing.assert_array_equal(seen[0]["beta"].values, ds["beta"].isel(replicate=0).values)


def test_the_map_marks_exactly_the_undecided_cells():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.plotting.heatmaps import plot_probability_map

    p = np.array([[0.0, 0.5], [1.0, 0.4]])
    lo = np.array([[0.0, 0.3], [0.7, 0.55]])
    hi = np.array([[0.2, 0.7], [1.0, 0.6]])
    fig, ax, art = plot_probability_map([0.6, 0.8], ["be_lmpc", "grip"], p, lo, hi)
    marked = sorted(
        (round(r.get_x() + r.get_width() / 2, 3), round(r.get_y() + 0.5, 3))
        for r in art["undecided"]
    )
    assert marked == [(0.6, 1.0)]  # only (0.6, grip): 0.55-0.6 at (0.8, grip) excludes 0.5
    assert art["mesh"].norm.vmin == 0.0 and art["mesh"].norm.vmax == 1.0
    assert [t.get_text() for t in ax.get_yticklabels()] == ["be_lmpc", "grip"]
    plt.close(fig)


# ------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def replicated(tmp_path_factory):
    """One tiny replicated sweep: stadium, 3 laps, 2 cells x 3 replicates, no bound."""
    import jaxdrift

    out = tmp_path_factory.mktemp("replicated")
    ds = jaxdrift.sweep(
        {"mu": [0.6, 0.8]},
        laps=3,
        track="stadium",
        replicates=3,
        bound=False,
        progress=False,
        out=str(out),
        scheduler="serial",  # in this process: worker processes would each load the loop
    )
    return out, ds


def test_a_replicated_sweep_end_to_end(replicated):
    import jaxdrift

    out, ds = replicated
    assert list(ds["lap_time"].dims) == ["mu", "replicate", "lap"]
    assert ds["replicate"].values.tolist() == [0, 1, 2]
    z = Perturbation().z(3)
    assert np.array_equal(ds["perturbation_z"].values, z)
    v = ds["perturbed_value"].transpose("mu", "replicate").values
    assert np.all(v[:, 0] == 1.2)  # replicate 0: the default, exactly
    assert np.array_equal(v, np.broadcast_to(1.2 * (1 + 1e-5 * z), v.shape))
    assert ds.attrs["perturbation_field"] == "controller.v_follow"
    assert ds["perturbed_value"].attrs["units"] == "m/s"
    # the replicates ran: their laps differ, but by far less than the cells do
    lt = ds["lap_time"].sel(lap=3).transpose("mu", "replicate").values
    assert np.all(lt[:, 1:] != lt[:, :1])
    assert np.max(np.abs(lt[:, 1:] - lt[:, :1])) < 1e-3 < abs(lt[0, 0] - lt[1, 0])
    stored = jaxdrift.open_dataset(out / "results.nc")
    for name in (
        "drift_probability",
        "drift_probability_lower",
        "drift_probability_upper",
        "lap_time_mean",
        "lap_time_std",
        "first_drift_lap_median",
    ):
        assert stored[name].dims == ("mu",), name
        np.testing.assert_array_equal(stored[name].values, ds[name].values)
    assert stored["replicates_answered"].values.tolist() == [3, 3]
    assert json.loads((out / "spec.json").read_text())["replicates"] == 3
    rows = list(csv.DictReader(open(out / "sweep_summary.csv")))
    assert [float(r["mu"]) for r in rows] == [0.6, 0.8] and "drift_probability" in rows[0]


# ------------------------------------------------------------------ the band (boundary)
def _band_run(budget=400, seed=0):
    """A BandSampler driven to its end on p(x) = 1 / (1 + exp((x - 0.8) / 0.01)), each
    replicate's outcome a seeded draw of (x, k)."""
    from jaxdrift.sweep.boundary import Axis, BandSampler

    s = BandSampler(Axis("mu", 0.6, 1.0, 0.005), budget=budget, batch=8, start=4, cap=32)
    asked = []
    while req := s.ask():
        asked.append(req)
        s.tell(
            req,
            [
                [
                    float(
                        np.random.default_rng([round(x * 1e6), k, seed]).random()
                        < 1 / (1 + np.exp((x - 0.8) / 0.01))
                    )
                    for k in range(k0, k1)
                ]
                for x, k0, k1 in req
            ],
        )
    return s, asked


def test_band_replicates_only_where_an_interval_straddles_a_level():
    s, asked = _band_run()
    assert asked[0] == [(float(x), 0, 4) for x in np.linspace(0.6, 1.0, 8)]
    # round 2 asks more replicates of exactly the points whose interval holds 0.05 or 0.95
    # and is wider than +-0.1, twice as many as they have
    from jaxdrift.sweep.boundary import Axis, BandSampler

    replay = BandSampler(Axis("mu", 0.6, 1.0, 0.005), budget=400, batch=8, start=4, cap=32)
    replay.ask()
    outcomes = [s.sites[x][:4] for x, _, _ in asked[0]]
    replay.tell(asked[0], outcomes)
    t = replay.table()
    holds = ((t["lower"] <= 0.05) & (t["upper"] >= 0.05)) | (
        (t["lower"] <= 0.95) & (t["upper"] >= 0.95)
    )
    want = [
        (x, 4, 8)
        for x, h, lo, hi in zip(t["x"], holds, t["lower"], t["upper"], strict=True)
        if h and (hi - lo) / 2 > 0.1
    ]
    assert replay.ask() == asked[1] == want
    # deterministic, within its budget, and no point past its cap
    again, asked_again = _band_run()
    assert asked_again == asked and s.used <= 400
    assert max(len(v) for v in s.sites.values()) <= 32


def test_band_edges_bracket_the_true_crossings():
    s, _ = _band_run()
    true = {0.95: 0.8 - 0.01 * np.log(19), 0.05: 0.8 + 0.01 * np.log(19)}
    edges = s.edges()
    assert [e["level"] for e in edges] == [0.95, 0.05]  # p falls with mu: 0.95 first
    for e in edges:
        assert abs(e["estimate"] - true[e["level"]]) < 0.01  # two resolutions
        a, b = e["bracket"]
        assert b - a <= 2 * 0.005 * (1 + 1e-9) and a <= e["estimate"] <= b
        lo = -np.inf if np.isnan(e["low"]) else e["low"]
        hi = np.inf if np.isnan(e["high"]) else e["high"]
        assert lo <= true[e["level"]] <= hi
    assert s.band_extent() == (edges[0]["estimate"], edges[-1]["estimate"])
    assert "the band spans" in s.describe()


def test_band_edges_of_hand_told_points():
    from jaxdrift.sweep.boundary import Axis, BandSampler

    s = BandSampler(Axis("x", 0.0, 3.0, 0.1), budget=1000, batch=4, start=4, cap=64)
    req = s.ask()
    assert [r[0] for r in req] == [0.0, 1.0, 2.0, 3.0]
    # 80 of 80 (lower 0.954) excludes 0.95, 0 of 80 (upper 0.046) excludes 0.05
    s.sites = {0.0: [1.0] * 80, 1.0: [1.0] * 8 + [0.0] * 8, 2.0: [1.0] + [0.0] * 15,
               3.0: [0.0] * 80}  # fmt: skip
    e = s.edges()
    assert [x["level"] for x in e] == [0.95, 0.05]
    # p: 1, 0.5, 1/16, 0; 0.95 between 0 and 1: 0 + (1 - 0.95) / (1 - 0.5)
    assert e[0]["estimate"] == pytest.approx(0.1) and e[0]["bracket"] == (0.0, 1.0)
    assert e[0]["low"] == 0.0 and e[0]["high"] == 1.0
    # 0.05 between 2 (1/16) and 3 (0): 2 + (1/16 - 0.05) / (1/16); the 0.05 range runs from
    # 1.0 (0.5's interval excludes 0.05) to 3.0 (0 of 80: upper 0.046)
    assert e[1]["estimate"] == pytest.approx(2.2) and (e[1]["low"], e[1]["high"]) == (1.0, 3.0)
    s.sites[3.0] = [0.0] * 16  # 0 of 16: the upper bound 0.19 holds 0.05: an open end
    assert np.isnan(s.edges()[1]["high"])


def test_band_rows_perturb_from_the_point_and_leave_replicate_zero():
    from jaxdrift.sweep.boundary_study import band_rows

    spec = parse_spec(
        {
            "name": "b",
            "kind": "boundary",
            "laps": 6,
            "replicates": 8,
            "sweep": {"mu": {"range": [0.5, 0.53]}},
            "perturbation": {"field": "mu", "size": 1e-3},
            "boundary": {
                "target": "drift_within",
                "budget": 48,
                "batch": 4,
                "resolution": {"mu": 0.005},
            },
        }
    )
    names, rows, values = band_rows(spec, ["method"], ("be_lmpc",), 0.51, 2, 5)
    f = Perturbation("mu", 1e-3, 0).factors(5)
    assert names == ["method", "mu"] and values == [0.51 * f[k] for k in (2, 3, 4)]
    assert band_rows(spec, ["method"], ("be_lmpc",), 0.51, 0, 1)[1] == [("be_lmpc", 0.51)]
    spec.perturbation = {"field": "controller.v_follow", "size": 1e-6, "seed": 0}
    names, rows, _ = band_rows(spec, ["method"], ("be_lmpc",), 0.51, 0, 3)
    assert names == ["method", "mu", "controller.v_follow"]
    assert [r[1] for r in rows] == [0.51] * 3 and rows[0][2] == 1.2


@pytest.mark.parametrize(
    "over,match",
    [
        (dict(bound=True), "a band study .* attaches no minimum-time bound"),
        (dict(replicates=1, boundary={"band": [0.1, 0.9]}), "boundary.band: belongs to a band"),
        (dict(boundary={"band": [0.9, 0.1]}), r"boundary.band = \[0.9, 0.1\]; allowed"),
        (dict(boundary={"half_width": 0.6}), r"boundary.half_width = 0.6; allowed: a number in"),
        (dict(boundary={"start": 9}), r"boundary.start = 9; allowed: integer in \[2, 8\]"),
        (dict(boundary={"budget": 8}), "below round one's 4 points x 4 replicates"),
        (dict(boundary={"target": "first_drift_lap", "level": 6.5}), "allowed: drift_within"),
    ],
)
def test_band_keys_are_refused_in_one_line(over, match):
    base = {"name": "b", "kind": "boundary", "laps": 6, "replicates": 8,
            "sweep": {"mu": {"range": [0.5, 0.53]}},
            "boundary": {"target": "drift_within", "budget": 48, "batch": 4,
                         "resolution": {"mu": 0.005}}}  # fmt: skip
    data = {**base, **{k: v for k, v in over.items() if k != "boundary"}}
    data["boundary"] = {**base["boundary"], **over.get("boundary", {})}
    with pytest.raises(SpecError, match=match):
        parse_spec(data)


def test_the_band_report_lists_points_and_edges_with_their_ranges(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.report import boundary as report
    from jaxdrift.sweep.boundary_study import band_record

    monkeypatch.setattr(report, "save_fig", lambda fig, stem: plt.close(fig) or [])
    s, _ = _band_run()
    spec = parse_spec(
        {
            "name": "b",
            "kind": "boundary",
            "laps": 6,
            "replicates": 32,
            "output": str(tmp_path),
            "sweep": {"mu": {"range": [0.6, 1.0]}},
            "boundary": {
                "target": "drift_within",
                "budget": 400,
                "batch": 8,
                "resolution": {"mu": 0.005},
            },
        }
    )
    n = s.used
    ds = xr.Dataset(
        {"laps_done": ("point", np.full(n, 6))},
        coords={"learner": ("point", np.zeros(n, int)), "round": ("point", np.ones(n, int))},
        attrs={"samplers": json.dumps([band_record(s)])},
    )
    names = {p.name for p in report.write(spec, ds, tmp_path)}
    assert {"band_points.csv", "band_edges.csv", "boundary_summary.csv"} <= names
    edges = list(csv.DictReader(open(tmp_path / "band_edges.csv")))
    assert [float(e["level"]) for e in edges] == [0.95, 0.05]
    for row, e in zip(edges, s.edges(), strict=True):
        assert float(row["mu (estimate)"]) == pytest.approx(e["estimate"], abs=1e-6)
        assert row["range low"] == ("" if np.isnan(e["low"]) else f"{round(e['low'], 6)}")
    pts = list(csv.DictReader(open(tmp_path / "band_points.csv")))
    assert len(pts) == len(s.sites)
    assert sum(int(p["replicates"]) for p in pts) == n
    (summary,) = list(csv.DictReader(open(tmp_path / "boundary_summary.csv")))
    assert float(summary["band from"]) == pytest.approx(s.band_extent()[0], abs=1e-6)
    assert float(summary["band to"]) == pytest.approx(s.band_extent()[1], abs=1e-6)


def _stand_in_chunk(task):
    """The engine's stand-in for a band study's chunk: replicate k at mu drifts on lap 6
    where (0.515 - mu) / 0.005 + z_k > 0 (z_k read back from its follower speed), so the
    probability is Phi((0.515 - mu) / 0.005) and the band 0.05-0.95 is 0.515 -+ 0.0082."""
    from stand_in import column, write_chunk

    mu = column(task, "mu")
    z = (column(task, "controller.v_follow") / 1.2 - 1) / 1e-3
    return write_chunk(task, np.where((0.515 - mu) / 0.005 + z > 0, 6, -1))


def test_a_band_study_runs_in_rounds_and_resumes(tmp_path, monkeypatch):
    from jaxdrift.sweep import boundary_study
    from jaxdrift.sweep.executors import make_executor
    from jaxdrift.sweep.study import run_study

    calls = []

    def chunk(task):
        calls.append(task.index)
        return _stand_in_chunk(task)

    monkeypatch.setattr(boundary_study, "run_chunk", chunk)
    spec = parse_spec(
        {
            "name": "band",
            "kind": "boundary",
            "laps": 6,
            "track": "stadium",
            "output": str(tmp_path),
            "replicates": 16,
            "bound": False,
            "perturbation": {"size": 1e-3},
            "chunk_size": 256,
            "sweep": {"mu": {"range": [0.48, 0.55]}},
            "boundary": {
                "target": "drift_within",
                "budget": 400,
                "batch": 8,
                "resolution": {"mu": 0.0025},
            },
        }
    )
    ds = run_study(spec, log=lambda *a: None, executor=make_executor("serial"))
    (rec,) = json.loads(ds.attrs["samplers"])
    assert rec["method"] == "band" and ds.sizes["point"] <= 400
    # every replicate 0 ran the follower speed itself; replicate k its factor, at every mu
    f = Perturbation(size=1e-3).factors(16)
    v, k = ds["perturbed_value"].values, ds["replicate"].values
    assert np.array_equal(v, 1.2 * f[k]) and np.all(v[k == 0] == 1.2)
    edges = {e["level"]: e for e in rec["edges"]}
    from scipy.stats import norm

    for q in (0.05, 0.95):  # within two resolutions of the truth
        assert abs(edges[q]["estimate"] - (0.515 - 0.005 * norm.ppf(q))) < 0.005, rec
    # the told targets are the stand-in's outcomes, instance by instance
    z = (1.2 * f[k] / 1.2 - 1) / 1e-3
    truth = ((0.515 - ds["mu"].values) / 0.005 + z > 0).astype(float)
    np.testing.assert_array_equal(ds["target"].values, truth)
    # asked again: every chunk is found on disk, the same study comes back
    n_calls = len(calls)
    again = run_study(spec, log=lambda *a: None, executor=make_executor("serial"))
    assert len(calls) == n_calls
    assert json.loads(again.attrs["samplers"]) == [rec]


def test_a_boolean_axis_of_a_replicated_study_reaches_its_tables(tmp_path, monkeypatch):
    """exact_kinematics = [true] beside mu: the replicate summary wrote its cells' boolean
    as text under a number format and the study's report stopped at it (the exact-learner
    study did, after 75 minutes of simulation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdrift.report import replicates, sweep, write_report

    def drop(fig, stem):
        plt.close(fig)
        return [stem.with_name(stem.name + ".png")]

    for module in (replicates, sweep):
        monkeypatch.setattr(module, "save_fig", drop)
    _, ds = _hand_made(tmp_path)
    ds = ds.expand_dims(exact_kinematics=[True], axis=1)
    ds.attrs["swept"] = "mu,exact_kinematics"
    spec = _spec(laps=4, output=str(tmp_path), sweep={"mu": [0.6, 0.8], "exact_kinematics": [True]})
    write_report(spec, with_summary(ds, StudyView(ds, spec)))
    rows = list(csv.DictReader(open(tmp_path / "sweep_summary.csv")))
    assert [float(r["drift_probability"]) for r in rows] == [0.5, 1.0]
    assert [float(r["exact_kinematics"]) for r in rows] == [1.0, 1.0]  # as other tables write it
