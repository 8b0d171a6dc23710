"""Named sweep axes: parsing and validation, chunks grouped by shape, plant x model and
controller sweeps from a spec and from the command line, offline detector axes."""

import json
import re

import numpy as np
import pytest

from jaxdrift.sweep import axes
from jaxdrift.sweep.run import chunk_layout, expand_grid
from jaxdrift.sweep.spec import SpecError, parse_spec
from jaxdrift.sweep.study import run_study
from jaxdrift.vehicle.model import VehicleModel


def test_axis_names_resolve_to_their_targets():
    cases = {"mu": ("vehicle", "mu"), "plant.mu": ("plant", "mu"), "model.lf": ("model", "lf"),
             "controller.beta_max": ("controller", "beta_max"),
             "controller.N": ("controller", "N"), "detector.rho_th": ("detector", "rho_th"),
             "method": ("method", "method")}  # fmt: skip
    for name, (target, field) in cases.items():
        ax = axes.parse_axis(name)
        assert (ax.target, ax.field) == (target, field)
    assert axes.parse_axis("controller.N").static and not axes.parse_axis("controller.q_s").static
    assert not axes.parse_axis("detector.t_d").simulated
    for bad, word in (
        ("plant.mux", "VehicleParams"),
        ("controller.Nx", "ControllerParams"),
        ("detector.mu", "detector fields"),
        ("grip", "unknown"),
    ):
        with pytest.raises(axes.AxisError, match=word):
            axes.parse_axis(bad)


def test_axis_values_are_checked_before_any_work():
    with pytest.raises(axes.AxisError, match="more than once"):
        axes.check_values("mu", [0.6, 0.6])
    with pytest.raises(axes.AxisError, match=r"VehicleParams\.mu"):
        axes.check_values("plant.mu", [0.6, -1.0])
    with pytest.raises(axes.AxisError, match=r"integer in \[2, 200\]"):
        axes.check_values("controller.N", [25, 1])
    with pytest.raises(axes.AxisError, match=r"\[0, 2\]"):
        axes.check_values("detector.rho_th", [2.5])
    with pytest.raises(axes.AxisError, match="beta0 must not exceed"):
        axes.check_values("controller.beta_max", [0.01])
    assert axes.check_values("controller.N", [15, 25]) == [15, 25]
    with pytest.raises(SpecError, match="listed more than once"):
        parse_spec({"name": "d", "kind": "sweep", "sweep": {"mu": [0.6, 0.6]}})
    with pytest.raises(SpecError, match="output"):
        parse_spec({"name": "d", "kind": "sweep", "sweep": {"mu": [0.6]}, "output": ""})
    with pytest.raises(SpecError, match="vehicle.m = .*one number"):
        parse_spec(
            {"name": "d", "kind": "sweep", "sweep": {"mu": [0.6]}, "vehicle": {"m": [3.2, 4.0]}}
        )


def test_chunks_never_mix_shapes():
    names, inst = expand_grid({"controller.N": [15, 25], "mu": [0.6, 0.8, 1.0]})
    chunks = chunk_layout(names, inst, 2)
    assert sorted(i for c in chunks for i in c) == list(range(6))
    for c in chunks:
        assert len({inst[i][0] for i in c}) == 1 and len(c) <= 2
    assert chunk_layout(names, inst, 2) == chunks  # the grid alone decides


def test_batch_params_route_each_axis():
    names = ("plant.mu", "model.mu", "controller.beta_max", "lambda_x")
    rows = [(0.6, 0.8, 0.5, 0.3), (0.7, 0.9, 0.6, 0.4)]
    plant, model, cp, methods = axes.batch_params(names, rows, {"m": 3.0}, {"q_s": 100.0})
    np.testing.assert_array_equal(plant.mu, [0.6, 0.7])
    np.testing.assert_array_equal(model.mu, [0.8, 0.9])
    np.testing.assert_array_equal(plant.lambda_x, model.lambda_x)
    np.testing.assert_array_equal(cp.beta_max, [0.5, 0.6])
    assert float(cp.q_s) == 100.0 and float(plant.m) == float(model.m) == 3.0
    assert methods == "be_lmpc"
    _, matched, _, _ = axes.batch_params(("mu",), [(0.6,), (0.8,)], {}, {})
    assert matched is None  # no model of its own: the driver uses the plant


def _spec(tmp_path, name, sweep, **kw):
    data = {"name": name, "kind": "sweep", "track": "stadium", "laps": 3, "chunk_size": 1,
            "output": str(tmp_path / name), "scheduler": "serial", "sweep": sweep}  # fmt: skip
    data.update(kw)
    return parse_spec(data)


@pytest.fixture(scope="module")
def mismatch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("axes")
    grid = run_study(
        _spec(tmp, "mm", {"plant.mu": [0.6, 0.8], "model.mu": [0.6, 0.8]}), log=lambda *_: None
    )
    matched = run_study(_spec(tmp, "matched", {"mu": [0.6, 0.8]}), log=lambda *_: None)
    return grid, matched


def test_plant_by_model_grid_has_named_dims_and_a_matched_diagonal(mismatch):
    grid, matched = mismatch
    assert grid.lap_time.dims[:2] == ("plant.mu", "model.mu")
    np.testing.assert_array_equal(grid["plant_mu"].sel({"model.mu": 0.8}), [0.6, 0.8])
    np.testing.assert_array_equal(grid["model_mu"].sel({"plant.mu": 0.6}), [0.6, 0.8])
    for mu in (0.6, 0.8):
        cell = grid.sel({"plant.mu": mu, "model.mu": mu})
        ref = matched.sel(mu=mu)
        for name in ("X", "beta", "lap_time", "qp_status", "event", "rho_r", "mu_road"):
            np.testing.assert_array_equal(cell[name].values, ref[name].values, err_msg=name)
    off = grid.sel({"plant.mu": 0.6, "model.mu": 0.8}).lap_time.values
    diag = grid.sel({"plant.mu": 0.6, "model.mu": 0.6}).lap_time.values
    assert not np.array_equal(off, diag)
    cfg = json.loads(grid.attrs["config"])
    assert cfg["swept"] == ["plant.mu", "model.mu"] and "mu" not in cfg["vehicle"]


def test_controller_axis_from_the_command_line(tmp_path, capsys):
    from jaxdrift.cli import main

    out = tmp_path / "cli"
    code = main(
        [
            "sweep",
            "--mu",
            "0.6",
            "--set",
            "controller.beta_max=0.3,0.66",
            "--laps",
            "4",
            "--track",
            "stadium",
            "--out",
            str(out),
            "--scheduler",
            "serial",
        ]
    )
    assert code == 0, capsys.readouterr().err
    from jaxdrift.storage.store import load_dataset

    ds = load_dataset(out / "results.nc")
    assert ds.lap_time.dims[:2] == ("mu", "controller.beta_max")
    lo, hi = (ds.sel({"controller.beta_max": b}).squeeze() for b in (0.3, 0.66))
    # laps 1-3 run at eta = 0, where the bound is beta0 for both (that beta_max reaches the
    # QP bounds of a batch is test_loop.py::test_batched_controller_fields_reach_the_qp)
    np.testing.assert_array_equal(lo.lap_time.values[:3], hi.lap_time.values[:3])
    assert bool(lo.accepted.all()) and bool(hi.accepted.all())
    assert "controller.beta_max" in json.loads(ds.attrs["spec"])["sweep"]
    # one report file per value of the split axis (a dotted name must not eat the suffix)
    for v in ("0p3", "0p66"):
        assert (out / f"sweep_laps_controller_beta_max{v}.md").is_file()
    code = main(["sweep", "--mu", "0.6", "--set", "controller.nope=1", "--out", str(out)])
    assert code == 2 and "controller.nope" in capsys.readouterr().err


def test_detector_axis_relabels_without_driving_again(tmp_path):
    from jaxdrift.sweep.chunk import simulate_chunk
    from jaxdrift.track import stadium

    names = ("mu", "detector.beta_th_deg", "detector.r_th", "detector.rho_th")
    rows = [(0.6, 0.1, 0.01, 0.01), (0.6, 8.0, 0.45, 0.82)]  # very loose, then nominal
    ds, steps = simulate_chunk(names, rows, [0, 1], stadium(), 3, "daqp", {}, {})
    loose, nominal = ds.isel(instance=0), ds.isel(instance=1)
    assert steps == int(loose.valid.sum()) + 1  # one drive (plus its final sample)
    np.testing.assert_array_equal(loose.X.values, nominal.X.values)
    assert int(loose.in_drift_set.sum()) > int(nominal.in_drift_set.sum())
    assert float(ds.attrs["rho_th"]) == 0.82  # attrs name the largest threshold in use


def test_static_vehicle_fields_are_axes_for_plant_and_model_apart():
    assert axes.parse_axis("plant.exact_kinematics").static
    assert axes.check_values("model.exact_kinematics", [False, True]) == [False, True]
    with pytest.raises(axes.AxisError, match="true, false"):
        axes.check_values("plant.exact_kinematics", [0, 1])
    names, inst = expand_grid({"plant.exact_kinematics": [False, True], "mu": [0.6, 0.8]})
    for c in chunk_layout(names, inst, 4):
        assert len({inst[i][0] for i in c}) == 1
    plant, model, _, _ = axes.batch_params(
        ("plant.exact_kinematics", "mu"), [(True, 0.6), (True, 0.8)], {}, {}
    )
    assert plant.model.exact and not model.model.exact
    spec = parse_spec(
        {
            "name": "x",
            "kind": "sweep",
            "sweep": {"mu": [0.6]},
            "vehicle": {"exact_kinematics": True},
        }
    )
    assert spec.vehicle == {"exact_kinematics": True}
    with pytest.raises(SpecError, match="exact_kinematics"):
        parse_spec(
            {
                "name": "x",
                "kind": "sweep",
                "sweep": {"mu": [0.6]},
                "vehicle": {"exact_kinematics": 1},
            }
        )


def test_model_choices_are_axes_for_plant_and_model_apart():
    for name in (
        "tire",
        "plant.tire",
        "model.tire",
        "kinematics",
        "plant.kinematics",
        "model.kinematics",
    ):
        assert axes.parse_axis(name).static
    with pytest.raises(axes.AxisError, match="fiala, magic_formula"):
        axes.check_values("plant.tire", ["pacejka"])
    with pytest.raises(axes.AxisError, match="paper, exact"):
        axes.check_values("kinematics", [True])
    names, inst = expand_grid({"tire": ["fiala", "magic_formula"], "mu": [0.6, 0.8]})
    for c in chunk_layout(names, inst, 4):
        assert len({inst[i][0] for i in c}) == 1
    plant, model, _, _ = axes.batch_params(
        ("plant.tire", "model.tire", "mu"), [("magic_formula", "fiala", 0.6)], {}, {}
    )
    assert plant.model == VehicleModel("magic_formula") and model.model == VehicleModel()
    plant, model, _, _ = axes.batch_params(("kinematics",), [("exact",)], {"mf_sliding": 0.9}, {})
    assert model is None and plant.model.exact and float(plant.mf_sliding) == 0.9
    spec = parse_spec(
        {
            "name": "x",
            "kind": "sweep",
            "sweep": {"mu": [0.6]},
            "model": {"tire": "fiala"},
            "vehicle": {"tire": "magic_formula"},
        }
    )
    assert spec.vehicle == {"tire": "magic_formula"} and spec.model == {"tire": "fiala"}
    with pytest.raises(SpecError, match="vehicle.tire.*allowed: fiala, magic_formula"):
        parse_spec(
            {"name": "x", "kind": "sweep", "sweep": {"mu": [0.6]}, "vehicle": {"tire": "brush"}}
        )
    with pytest.raises(ValueError, match="contradict"):
        axes.batch_params(("kinematics", "exact_kinematics"), [("paper", True)], {}, {})
    # ... and a spec that names it twice is refused before any work
    with pytest.raises(SpecError, match="plant's speed equation is given twice"):
        parse_spec(
            {
                "name": "x",
                "kind": "sweep",
                "sweep": {"kinematics": ["paper"], "plant.exact_kinematics": [True]},
            }
        )
    with pytest.raises(SpecError, match="model's speed equation is given twice"):
        parse_spec(
            {
                "name": "x",
                "kind": "sweep",
                "sweep": {"mu": [0.6]},
                "vehicle": {"exact_kinematics": True},
                "model": {"kinematics": "exact"},
            }
        )
    parse_spec(
        {
            "name": "x",
            "kind": "sweep",
            "sweep": {"plant.kinematics": ["exact"], "model.exact_kinematics": [False]},
        }
    )


def test_a_law_constant_the_laws_do_not_read_is_driven_once():
    names = ("plant.tire", "model.tire", "mf_sliding", "plant.mf_E")
    key = lambda row, **kw: axes.sim_key(names, row, **kw)  # noqa: E731
    assert key(("fiala", "fiala", 0.9, 0.1)) == key(("fiala", "fiala", 0.75, 0.2))
    assert key(("magic_formula", "fiala", 0.9, 0.1)) != key(("magic_formula", "fiala", 0.75, 0.1))
    assert key(("fiala", "magic_formula", 0.9, 0.1)) != key(("fiala", "magic_formula", 0.75, 0.1))
    # plant.mf_E matters to a magic-formula plant only
    assert key(("fiala", "magic_formula", 0.9, 0.1)) == key(("fiala", "magic_formula", 0.9, 0.3))
    assert key(("magic_formula", "fiala", 0.9, 0.1)) != key(("magic_formula", "fiala", 0.9, 0.3))
    # a fixed override names the tyre when no axis does
    one = lambda v, **kw: axes.sim_key(("mf_sliding",), (v,), **kw)  # noqa: E731
    assert one(0.9) == one(0.8)
    assert one(0.9, vehicle={"tire": "magic_formula"}) != one(
        0.8, vehicle={"tire": "magic_formula"}
    )
    assert one(0.9, model={"tire": "magic_formula"}) != one(0.8, model={"tire": "magic_formula"})


@pytest.mark.parametrize(
    ("sweep", "fixed", "says"),
    [
        ({"mu": [0.6], "plant.mu": [1.0]}, {}, "mu and plant.mu both set the plant's mu"),
        ({"mu": [0.6], "model.mu": [0.5, 0.7]}, {}, "mu and model.mu both set the model's mu"),
        ({"model.mu": [0.5]}, {"vehicle": {"mu": 1.0}}, "model.mu and [vehicle] mu both set"),
        (
            {"controller.q_N": [800.0]},
            {"controller": {"q_N": 200.0}},
            "controller.q_N and [controller] q_N",
        ),
        (
            {"mu": [0.6], "plant.tire": ["fiala"]},
            {"vehicle": {"tire": "magic_formula"}},
            "plant.tire and [vehicle] tire both set the plant's tire",
        ),
    ],
)
def test_axes_that_set_the_same_field_are_refused_before_any_work(sweep, fixed, says):
    with pytest.raises(SpecError, match=re.escape(says)):
        parse_spec({"name": "x", "kind": "sweep", "sweep": sweep, **fixed})


def test_axes_on_different_sides_or_layered_overrides_are_not_a_clash():
    parse_spec({"name": "x", "kind": "sweep", "sweep": {"plant.mu": [0.6], "model.mu": [0.7]}})
    parse_spec(
        {
            "name": "x",
            "kind": "sweep",
            "sweep": {"mu": [0.6]},
            "vehicle": {"mf_sliding": 0.9},
            "model": {"mf_sliding": 1.0},
        }
    )
    parse_spec({"name": "x", "kind": "sweep", "sweep": {"plant.mu": [0.6]}, "model": {"mu": 0.7}})
