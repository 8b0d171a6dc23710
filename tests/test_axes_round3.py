"""Issue 41: every axis value reaches the swept dims whatever its type (a boolean axis was
read by xarray as a mask and lost a value), boundary range axes are checked for clashes as
grid axes are, and a boundary batch too small for round one is refused at parse."""

import itertools

import numpy as np
import pytest
import xarray as xr

from jaxdrift.sweep.run import by_swept_dims
from jaxdrift.sweep.spec import SpecError, parse_spec


def _instances(grid: dict) -> xr.Dataset:
    """What a study combines before :func:`by_swept_dims`: an ``instance`` dim in grid (C)
    order, each axis a coordinate over it, and a variable per instance that says which
    instance it is (``which``, and ``lap_time`` over laps) so a cell can be traced back."""
    names = list(grid)
    rows = list(itertools.product(*grid.values()))
    n = len(rows)
    ds = xr.Dataset(
        {
            "which": ("instance", np.arange(n)),
            "lap_time": (("instance", "lap"), np.arange(n)[:, None] * 10.0 + np.arange(1, 4)),
        },
        coords={"instance": np.arange(n), "lap": np.arange(1, 4)},
    )
    return ds.assign_coords({k: ("instance", [r[j] for r in rows]) for j, k in enumerate(names)})


GRIDS = {
    "bool false,true x float": {"mu": [0.6, 0.8], "exact_kinematics": [False, True]},
    "bool true,false x float": {"mu": [0.6, 0.8], "exact_kinematics": [True, False]},
    "float x bool (exact_physics' order)": {"exact_kinematics": [False, True], "mu": [1.0, 0.6]},
    "one false": {"mu": [0.6, 0.8], "exact_kinematics": [False]},
    "one true": {"mu": [0.6, 0.8], "exact_kinematics": [True]},
    "int x bool x float": {"controller.N": [40, 25], "exact_kinematics": [False, True],
                           "mu": [0.8, 0.6]},
    "plant and model bools": {"plant.exact_kinematics": [True, False],
                              "model.exact_kinematics": [False, True]},
    "strings": {"plant.kinematics": ["paper", "exact"], "method": ["grip", "be_lmpc"]},
    "track x bool": {"track": ["stadium", "paper80"], "exact_kinematics": [False, True]},
    "model_friction x float": {"model_friction": ["scalar", "map"], "mu": [0.6]},
    "one float x one bool": {"mu": [0.6], "exact_kinematics": [False]},
}  # fmt: skip


@pytest.mark.parametrize("grid", GRIDS.values(), ids=GRIDS.keys())
def test_every_axis_value_reaches_the_swept_dims_by_label(grid):
    ds = by_swept_dims(_instances(grid), list(grid))
    want = {k: len(v) for k, v in grid.items() if not (k == "method" and len(v) == 1)}
    assert {k: ds.sizes[k] for k in want} == want
    for k, v in grid.items():
        assert ds[k].values.tolist() == list(v), k  # every value, in the grid's order
    # each cell holds the instance that ran with its values (C order over the grid)
    for i, row in enumerate(itertools.product(*grid.values())):
        cell = ds.isel({k: list(grid[k]).index(x) for k, x in zip(grid, row, strict=True)})
        assert int(cell["which"]) == i
        assert cell["lap_time"].values.tolist() == [i * 10.0 + lap for lap in (1, 2, 3)]
    assert list(ds["lap_time"].dims) == [*grid, "lap"]


def test_a_single_boolean_axis_keeps_its_values():
    grid = {"exact_kinematics": [True, False]}
    ds = by_swept_dims(_instances(grid), list(grid))
    assert ds["exact_kinematics"].values.tolist() == [True, False]
    assert ds["which"].values.tolist() == [0, 1]


# -- item 2: boundary range axes clash like grid axes ---------------------------------------

BOUNDARY = {
    "name": "b", "kind": "boundary", "track": "stadium", "laps": 3, "bound": False,
    "boundary": {"target": "drift_within", "budget": 8, "batch": 4},
}  # fmt: skip


def _boundary(sweep: dict, resolution: dict, **over):
    boundary = {**BOUNDARY["boundary"], "resolution": resolution}
    return parse_spec({**BOUNDARY, "sweep": sweep, "boundary": boundary, **over})


@pytest.mark.parametrize(
    "sweep,res,over,match",
    [
        (
            {"mu": {"range": [0.4, 1.2]}, "plant.mu": [0.6]},
            {"mu": 0.05},
            {},
            "plant.mu and mu both set the plant's mu",
        ),
        (
            {"model.mu": {"range": [0.4, 1.2]}, "mu": [0.6]},
            {"model.mu": 0.05},
            {},
            "mu and model.mu both set the model's mu",
        ),
        (
            {"mu": {"range": [0.4, 1.2]}},
            {"mu": 0.05},
            {"vehicle": {"mu": 0.8}},
            r"mu and \[vehicle\] mu both set the plant's mu",
        ),
        (
            {"model.mu": {"range": [0.4, 1.2]}},
            {"model.mu": 0.05},
            {"model": {"mu": 0.8}},
            r"model.mu and \[model\] mu both set the model's mu",
        ),
        (
            {"mu": {"range": [0.4, 1.2]}, "plant.mu": {"range": [0.5, 1.0]}},
            {"mu": 0.05, "plant.mu": 0.05},
            {},
            "mu and plant.mu both set the plant's mu",
        ),
        (
            {"controller.q_s": {"range": [1.0, 9.0]}},
            {"controller.q_s": 0.5},
            {"controller": {"q_s": 4.0}},
            r"controller.q_s and \[controller\] q_s both set",
        ),
    ],
)
def test_a_range_axis_that_clashes_is_refused(sweep, res, over, match):
    with pytest.raises(SpecError, match=match):
        _boundary(sweep, res, **over)


def test_a_resolved_spec_keeps_the_clash_check():
    """spec.json holds the ranges under [boundary]; read back, they clash just the same."""
    data = {**BOUNDARY, "sweep": {"plant.mu": [0.6]},
            "boundary": {**BOUNDARY["boundary"], "ranges": {"mu": [0.4, 1.2]},
                         "resolution": {"mu": 0.05}}}  # fmt: skip
    with pytest.raises(SpecError, match="both set the plant's mu"):
        parse_spec(data)


def test_ranges_on_different_sides_or_fields_still_parse():
    spec = _boundary(
        {"plant.mu": {"range": [0.4, 1.2]}, "model.mu": [0.6, 0.8]},
        {"plant.mu": 0.05},
        vehicle={"lambda_x": 0.4},
    )
    assert spec.boundary["ranges"] == {"plant.mu": [0.4, 1.2]}
    assert spec.sweep == {"model.mu": [0.6, 0.8]} and spec.vehicle == {"lambda_x": 0.4}


# -- item 5: a batch round one can hold ------------------------------------------------------


@pytest.mark.parametrize("ranges,batch", [(1, 1), (2, 3)])
def test_a_batch_below_two_to_the_axes_is_refused_at_parse(ranges, batch):
    names = ["mu", "lambda_x"][:ranges]
    sweep = {"mu": {"range": [0.4, 1.2]}, "lambda_x": {"range": [0.1, 0.9]}}
    with pytest.raises(SpecError) as err:
        parse_spec(
            {
                **BOUNDARY,
                "sweep": {k: sweep[k] for k in names},
                "boundary": {
                    **BOUNDARY["boundary"],
                    "batch": batch,
                    "resolution": {k: 0.05 for k in names},
                },
            }
        )
    msg = str(err.value)
    assert msg.count("\n") == 0
    assert f"boundary.batch = {batch}; allowed: integer in [{2**ranges}, 256]" in msg


@pytest.mark.parametrize("chunk_size", [1, 300, 16])
def test_chunk_size_neither_sets_nor_refuses_a_boundary_batch(chunk_size):
    # chunk_size splits rounds into chunks; the batch is boundary.batch or its default, so a
    # chunk_size of 1, one above 256 or one above the budget is no reason to refuse.
    data = {
        **BOUNDARY,
        "chunk_size": chunk_size,
        "sweep": {"mu": {"range": [0.4, 1.2]}},
        "boundary": {"target": "drift_within", "budget": 16, "resolution": {"mu": 0.05}},
    }
    spec = parse_spec(data)
    assert spec.boundary["batch"] == 16 and spec.chunk_size == chunk_size


def test_the_smallest_batch_builds_its_samplers():
    from jaxdrift.sweep.boundary_study import learners

    spec = _boundary(
        {"mu": {"range": [0.4, 1.2]}, "lambda_x": {"range": [0.1, 0.9]}},
        {"mu": 0.05, "lambda_x": 0.05},
    )
    assert spec.boundary["batch"] == 4
    _, _, samplers = learners(spec)
    assert len(samplers[0].ask()) == 4  # round one: the four corners


def test_an_adaptive_method_over_one_range_is_refused_at_parse():
    boundary = {**BOUNDARY["boundary"], "method": "adaptive", "resolution": {"mu": 0.05}}
    with pytest.raises(SpecError, match=r"^boundary.method = 'adaptive' needs two range axes"):
        parse_spec({**BOUNDARY, "sweep": {"mu": {"range": [0.4, 1.2]}}, "boundary": boundary})


# -- the two speed-equation reports index their cells by name, whatever the spec's order ----


@pytest.fixture
def no_figure_files(monkeypatch):
    """The tables are what these tests read: each figure is drawn, then closed unsaved."""
    import matplotlib.pyplot as plt

    from jaxdrift.report import exact_physics, speed_equation

    def drop(fig, path):
        plt.close(fig)
        return []

    for module in (speed_equation, exact_physics):
        monkeypatch.setattr(module, "save_fig", drop)


@pytest.fixture(scope="module")
def synthetic_batch():
    from test_metrics import _synthetic_run

    import jaxdrift

    return _synthetic_run(jaxdrift.paper80()).batch


def _report_study(batch, grid: dict):
    """A full-schema study over ``grid`` from one synthetic run (as test_dataset builds
    one), each instance's lap times ``100 + its index`` so a table row names its cell."""
    import jaxdrift
    from jaxdrift.sim.results import batch_dataset
    from jaxdrift.sweep.run import combine_chunks

    names, rows = list(grid), list(itertools.product(*grid.values()))
    parts = []
    for i, row in enumerate(rows):
        vp = jaxdrift.VehicleParams(mu=dict(zip(names, row, strict=True)).get("mu", 0.6))
        ds = batch_dataset(batch, vp, jaxdrift.ControllerParams(), jaxdrift.paper80(), "be_lmpc")
        ds["lap_time"] = ds["lap_time"] * 0.0 + 100.0 + i
        parts.append(ds.drop_vars("method").assign_coords(instance=[i]))
    ds = combine_chunks(parts, len(rows))
    ds = ds.assign_coords({n: ("instance", [r[j] for r in rows]) for j, n in enumerate(names)})
    ds.attrs["swept"] = ",".join(names)
    return by_swept_dims(ds, names), rows


def _table_rows(path) -> list[list[str]]:
    lines = [r for r in path.read_text().splitlines() if r.startswith("| ") and "---" not in r]
    return [[c.strip() for c in r.strip("|").split("|")] for r in lines[1:]]  # header left out


REPORT_GRIDS = {
    "shipped order": {"mu": [0.6, 0.8, 1.0], "exact_kinematics": [False, True]},
    "axes swapped": {"exact_kinematics": [False, True], "mu": [0.6, 0.8, 1.0]},
    "square, swapped": {"exact_kinematics": [True, False], "mu": [0.6, 0.8]},
}


@pytest.mark.parametrize("grid", REPORT_GRIDS.values(), ids=REPORT_GRIDS.keys())
def test_speed_equation_rows_name_their_own_cells(synthetic_batch, no_figure_files, tmp_path, grid):
    from jaxdrift.report import write_report

    ds, rows = _report_study(synthetic_batch, grid)
    spec = parse_spec(
        {
            "name": "se",
            "kind": "speed_equation",
            "laps": 3,
            "bound": False,
            "output": str(tmp_path),
            "sweep": grid,
        }
    )
    write_report(spec, ds)
    got = {(r[0], r[1]): r[2] for r in _table_rows(tmp_path / "speed_equation.md")}
    want = {}
    for i, row in enumerate(rows):
        v = dict(zip(grid, row, strict=True))
        eq = "exact" if v["exact_kinematics"] else "paper (v_dot = a_x)"
        want[(f"{v['mu']:g}", eq)] = f"{100.0 + i:.2f}"
    assert got == want


@pytest.mark.parametrize(
    "grid",
    [
        {"controller.N": [10, 15], "exact_kinematics": [False, True], "mu": [0.6, 0.8, 1.0]},
        {"mu": [0.6, 0.8, 1.0], "exact_kinematics": [False, True]},
        {"mu": [0.6, 0.8], "controller.N": [15, 10], "exact_kinematics": [True, False]},
    ],
    ids=["shipped order", "speed_equation's order", "square, shuffled"],
)
def test_exact_physics_rows_name_their_own_cells(synthetic_batch, no_figure_files, tmp_path, grid):
    from jaxdrift.report import write_report

    ds, rows = _report_study(synthetic_batch, grid)
    spec = parse_spec(
        {
            "name": "ep",
            "kind": "exact_physics",
            "laps": 3,
            "bound": False,
            "output": str(tmp_path),
            "sweep": grid,
        }
    )
    write_report(spec, ds)
    got = {(r[0], r[1], r[2]): r[4] for r in _table_rows(tmp_path / "exact_physics_runs.md")}
    want = {}
    for i, row in enumerate(rows):
        v = dict(zip(grid, row, strict=True))
        kin = "exact" if v["exact_kinematics"] else "paper"
        want[(str(v.get("controller.N", 25)), kin, f"{v['mu']:g}")] = f"{100.0 + i:.2f}"
    assert got == want


def test_a_third_axis_the_speed_equation_reports_do_not_show_is_refused(synthetic_batch, tmp_path):
    from jaxdrift.report import write_report

    grid = {"mu": [0.6], "exact_kinematics": [False, True], "lambda_x": [0.3, 0.5]}
    ds, _ = _report_study(synthetic_batch, grid)
    for kind in ("speed_equation", "exact_physics"):
        spec = parse_spec(
            {
                "name": kind,
                "kind": kind,
                "laps": 3,
                "bound": False,
                "output": str(tmp_path),
                "sweep": grid,
            }
        )
        with pytest.raises(ValueError, match=f"^{kind}: lambda_x is swept"):
            write_report(spec, ds)
