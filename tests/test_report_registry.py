"""The report registry, the package layering and the single definition of the nominal
thresholds; the main run's report from a hand-built run."""

import ast
import dataclasses
import importlib.util
import json
import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from jaxdrift import report  # noqa: E402
from jaxdrift.analysis.explorer import NOMINAL, SweepExplorer  # noqa: E402
from jaxdrift.analysis.relabel import THRESHOLDS, nominal_thresholds  # noqa: E402
from jaxdrift.analysis.study_view import StudyView  # noqa: E402
from jaxdrift.sim.detector import DetectorParams  # noqa: E402
from jaxdrift.storage import store  # noqa: E402
from jaxdrift.sweep import spec as spec_module  # noqa: E402

PACKAGE = Path(report.__file__).resolve().parents[1]


def test_spec_kinds_are_the_registry():
    assert set(spec_module.KINDS) == set(report.KINDS)
    for kind in report.KINDS:
        if kind == "boundary":  # asks for ranges and a [boundary] table (test_boundary_study)
            spec_module.parse_spec(
                {
                    "name": kind,
                    "kind": kind,
                    "sweep": {"mu": {"range": [0.4, 1.2]}},
                    "boundary": {
                        "target": "drift_within",
                        "budget": 16,
                        "resolution": {"mu": 0.01},
                    },
                }
            )
            continue
        if kind == "sensitivity":  # factors as ranges and a [sensitivity] table (its own tests)
            spec_module.parse_spec(
                {
                    "name": kind,
                    "kind": kind,
                    "sweep": {"mu": {"range": [0.4, 1.2]}},
                    "sensitivity": {
                        "method": "morris",
                        "samples": 2,
                        "outputs": ["first_drift_lap"],
                    },
                }
            )
            continue
        spec_module.parse_spec({"name": kind, "kind": kind, "sweep": {"mu": [0.6]}})


def test_unknown_kind_is_refused():
    class Spec:
        kind, output = "no_such_kind", "unused"

    with pytest.raises(ValueError, match="no_such_kind"):
        report.write_report(Spec(), None)


def _imports(path: Path) -> set[str]:
    """Every module a file imports, function-level imports included; ``from a import b``
    counts as both ``a`` and ``a.b`` (``b`` may be a module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{alias.name}" for alias in node.names}
    return out


def _violations(layer: str, forbidden: tuple[str, ...], exempt=()) -> list[str]:
    bad = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        if path.name in exempt:
            continue
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(PACKAGE)} imports {name}")
    return bad


def test_import_checker_sees_function_level_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from jaxdrift.storage import store\n    import jaxdrift.report\n")
    assert {"jaxdrift.storage.store", "jaxdrift.report"} <= _imports(f)


def test_lower_layers_do_not_import_higher_ones():
    upper = ("jaxdrift.plotting", "jaxdrift.report", "jaxdrift.notebook_data")
    bad = _violations("sim", upper + ("jaxdrift.storage.store", "jaxdrift.analysis"))
    bad += _violations("analysis", upper + ("jaxdrift.sweep.study", "jaxdrift.sweep.run"))
    bad += _violations("plotting", ("jaxdrift.report", "jaxdrift.notebook_data", "jaxdrift.sweep"))
    assert not bad, "\n".join(bad)


# The package's layers, lowest first: a module imports its own layer and lower ones only.
LAYERS = (
    ("storage", "validation"),
    ("vehicle", "track"),
    ("qp",),
    ("control", "params"),
    ("sim",),
    ("analysis",),
    ("sweep", "bound"),
    ("report", "plotting"),
    ("jobs", "commands"),
    ("api", "notebook_data"),
    ("cli", "__main__"),
)
# The imports that go up, each for the reason docs/explanation/architecture.md gives.
UPWARD = {
    ("sweep/__init__.py", "jaxdrift.api"),  # the package is callable: the API's sweep
    ("track/importer.py", "jaxdrift.params"),  # the default car's tightest corner
}


def test_no_module_imports_a_higher_layer_but_the_documented_ones():
    """Every import edge of the package (function-level ones included) against LAYERS;
    the package root (which gathers the API) and bare ``import jaxdrift`` (which any
    submodule import runs first) aside."""
    rank = {name: i for i, names in enumerate(LAYERS) for name in names}
    tops = {p.name.removesuffix(".py") for p in PACKAGE.iterdir()}
    tops = {n for n in tops if (PACKAGE / n).is_dir() and (PACKAGE / n / "__init__.py").exists()}
    tops |= {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert tops <= set(rank), f"modules without a layer: {sorted(tops - set(rank))}"
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        src = rel.parts[0].removesuffix(".py")
        if src == "__init__":
            continue
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] != "jaxdrift" or len(parts) < 2 or parts[1] not in rank:
                continue
            allowed = any(
                f == rel.as_posix() and (name == m or name.startswith(m + ".")) for f, m in UPWARD
            )
            if rank[parts[1]] > rank[src] and not allowed:
                bad.append(f"{rel} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_validation_floor_imports_nothing_of_jaxdrift():
    """The checked fields under VehicleParams (vehicle/) and ControllerParams (control/)."""
    names = _imports(PACKAGE / "validation.py")
    assert not [n for n in names if n == "jaxdrift" or n.startswith("jaxdrift.")], names


def _package_modules() -> list[str]:
    return sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists())


@pytest.mark.parametrize(
    ("layer", "never"),
    [
        # the storage floor imports nothing of jaxdrift but itself
        (
            "storage",
            tuple(f"jaxdrift.{m}" for m in _package_modules() if m != "storage")
            + ("jaxdrift.jobs", "jaxdrift.cli", "jaxdrift.params"),
        ),
        # the study runner and the bound know each other only through jobs.py
        ("sweep", ("jaxdrift.bound",)),
        ("bound", ("jaxdrift.sweep",)),
        # a report reads stored bounds; it never starts a solve
        ("report", ("jaxdrift.bound",)),
        # the equations reach sim, control and bound through the model, not by name
        ("sim", ("jaxdrift.vehicle.plant", "jaxdrift.vehicle.integrate")),
        ("control", ("jaxdrift.vehicle.plant", "jaxdrift.vehicle.integrate")),
        ("bound", ("jaxdrift.vehicle.plant", "jaxdrift.vehicle.integrate")),
        # the QP layer knows no controller and no vehicle: the structure comes as data
        (
            "qp",
            (
                "jaxdrift.vehicle",
                "jaxdrift.control",
                "jaxdrift.sim",
                "jaxdrift.sweep",
                "jaxdrift.bound",
                "jaxdrift.params",
            ),
        ),
        # the vehicle knows no layer above it
        (
            "vehicle",
            (
                "jaxdrift.sim",
                "jaxdrift.control",
                "jaxdrift.qp",
                "jaxdrift.sweep",
                "jaxdrift.bound",
                "jaxdrift.report",
                "jaxdrift.storage",
            ),
        ),
        # the loop knows backends by their declarations (registry), none by its module
        (
            "sim",
            tuple(f"jaxdrift.qp.backends.{m}" for m in ("clarabel", "daqp", "piqp", "structured")),
        ),
    ],
)
def test_never_rules(layer, never):
    bad = _violations(layer, never)
    assert not bad, "\n".join(bad)


# What names a state or input array in the code: a single vector (x, x_t, x_next, u, ...),
# whose int index is a state, and a trajectory (X, Xbar, X_w, U, plan_X, rec.X, ...), whose
# last index is one. An int on a trajectory's leading axis is a time and is allowed.
_VECTOR = re.compile(r"^(x|u|z)(n|k|t|0|_t|_next|_prev)?$")
_TRAJECTORY = re.compile(r"^(X|U|Z)(s|bar|p|_\w+)?$|^(plan|ss)_(X|U)$")
# The bound's curvilinear trajectories are state-major, (n_states, nodes): there the state
# is the first index and the last one is a mesh node.
_STATE_MAJOR = ("bound/",)
_SHAPERS = {"zeros", "ones", "full", "empty", "reshape", "broadcast_to"}
# The layout by position is owned by vehicle/. One other keeps a layout of its own: the
# fused QP solver assumes the single-track model's sizes for a QP handed over without its
# StageStructure (with one, they are its). The bound reads its curvilinear state and its
# inputs by name too (bound/model.py's spatial_state_names, SPATIAL_INPUT_NAMES).
_OWN_LAYOUT = ("vehicle/", "qp/backends/structured.py")


def _int(node) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is int


def literal_layout(source: str, state_major: bool = False) -> list[tuple[int, str]]:
    """Where ``source`` reads a state or input by position or writes a state count: ``x[5]``,
    ``X[:, 3]``, ``U[..., 1]``, ``rec.X[k, 0]``, ``Xs.at[:, 2]``, ``zeros((N, 6))``, ``NX = 6``;
    ``state_major`` (the bound's ``Zs``, ``Us``: states along the first axis): ``Zs[3, :]``,
    ``Zs[2]``, not ``Zs[:, 0]`` (node 0)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Subscript):
            v = (
                node.value.value
                if (isinstance(node.value, ast.Attribute) and node.value.attr == "at")
                else node.value
            )
            # a vector is a plain name (data.u is a QP's bound, not an input); a trajectory
            # may be a field (rec.X)
            name = v.id if isinstance(v, ast.Name) else getattr(v, "attr", None)
            sl = node.slice
            if state_major:  # the state is the first index, or the only one
                column = _int(sl.elts[0]) if isinstance(sl, ast.Tuple) and sl.elts else _int(sl)
            else:
                column = isinstance(sl, ast.Tuple) and bool(sl.elts) and _int(sl.elts[-1])
            vector = isinstance(v, ast.Name) and _VECTOR.match(name)
            if name and ((vector and (_int(sl) or column)) or (_TRAJECTORY.match(name) and column)):
                out.append((node.lineno, ast.unparse(node)))
        elif isinstance(node, ast.Call):
            f = node.func
            fname = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
            if fname in _SHAPERS and any(
                isinstance(a, ast.Tuple) and a.elts and _int(a.elts[-1]) and a.elts[-1].value == 6
                for a in node.args[:2]
            ):
                out.append((node.lineno, ast.unparse(node)))
        elif isinstance(node, ast.Assign) and _int(node.value):
            if any(
                isinstance(t, ast.Name) and t.id in ("NX", "NU", "nx", "nu") for t in node.targets
            ):
                out.append((node.lineno, ast.unparse(node)))
    return out


def test_the_layout_checker_finds_each_kind_of_literal():
    src = (
        "a = x[5]\nb = X[:, 3]\nc = rec.U[..., 1]\nd = Xs.at[:, 2].set(0)\n"
        "e = jnp.zeros((N, 6))\nNX = 6\n"
        # allowed: a time index, a named position, a count that is no state count
        "f = X_plan.at[0].set(x)\ng = x[vm.index('v')]\nh = np.zeros((0, 2))\n"
    )
    found = sorted(line for line, _ in literal_layout(src))
    assert found == [1, 2, 3, 4, 5, 6]
    # the bound's curvilinear state, read by position: a vector, and state-major trajectories
    bound = "a = z[4]\nb = Zs[3, :]\nc = Us[0]\nd = Zs[:i_t, 0]\ne = Zs[iz('v'), :]\n"
    assert sorted(line for line, _ in literal_layout(bound, state_major=True)) == [1, 2, 3]


def test_no_state_is_read_by_position_outside_the_vehicle():
    """The never-rule of the model's layout: outside vehicle/ a state or input is read by
    name (``model.index``, the accessors, ``state_names``), never by a literal position,
    and no state count is written down (see ``_OWN_LAYOUT`` for the one that waits)."""
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel.startswith(_OWN_LAYOUT):
            continue
        found = literal_layout(path.read_text(), state_major=rel.startswith(_STATE_MAJOR))
        bad += [f"{rel}:{line}: {text}" for line, text in found]
    assert not bad, "\n".join(bad)


def _circles() -> set[frozenset]:
    """The package's import circles: strongly connected sets of two or more modules of the
    graph with files as nodes and every import (function-level ones included) as an edge,
    but those under ``if TYPE_CHECKING:`` (annotations only, never run)."""
    import grimp
    import networkx as nx

    graph = grimp.build_graph(
        "jaxdrift", include_external_packages=False, exclude_type_checking_imports=True
    )
    edges = [(m, t) for m in graph.modules for t in graph.find_modules_directly_imported_by(m)]
    return {frozenset(c) for c in nx.strongly_connected_components(nx.DiGraph(edges)) if len(c) > 1}


def test_the_import_graph_has_no_circle():
    """Files as nodes, imports as edges: the study runners borrowed study.py's private
    names and study.py called them, the API read the command line's parser and the command
    line called the API, VehicleParams sat above the equations that import it."""
    assert not _circles(), [sorted(c) for c in _circles()]


def test_the_circle_finder_sees_a_function_level_circle(tmp_path, monkeypatch):
    pkg = tmp_path / "circ"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from circ import b\n")
    (pkg / "b.py").write_text("from circ.a import f\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import grimp

    graph = grimp.build_graph("circ")
    assert graph.find_modules_directly_imported_by("circ.a") == {"circ.b"}
    assert graph.find_modules_directly_imported_by("circ.b") == {"circ.a"}


def test_nominal_thresholds_are_the_detector_defaults():
    p = DetectorParams()
    expected = {"beta_th_deg": math.degrees(float(p.beta_th_rad)), "r_th": float(p.r_th),
                "rho_th": float(p.rho_th), "t_d": float(p.t_d)}  # fmt: skip
    assert nominal_thresholds() == expected == NOMINAL
    assert tuple(NOMINAL) == THRESHOLDS
    assert nominal_thresholds({"rho_th": 0.9}) == expected | {"rho_th": 0.9}
    assert nominal_thresholds() is not nominal_thresholds()  # callers may update their copy


def _threshold_literals(path: Path) -> list[int]:
    """Lines of dict literals that give a drift threshold a number."""
    lines = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values, strict=True):
                named = isinstance(k, ast.Constant) and k.value in THRESHOLDS
                if named and isinstance(v, ast.Constant) and isinstance(v.value, float):
                    lines.add(node.lineno)
    return sorted(lines)


def test_nominal_thresholds_are_written_down_once():
    # The DetectorParams field defaults are the only definition; a nominal table anywhere
    # else in the package (as report and explorer each had) would drift from them.
    assert dataclasses.fields(DetectorParams)[2].default == 0.82  # the checker's premise
    found = {str(p.relative_to(PACKAGE)): _threshold_literals(p) for p in PACKAGE.rglob("*.py")}
    assert not {p: n for p, n in found.items() if n}


def test_explorer_is_the_report_view(tmp_path):
    from test_report import make_run, spec_for, stack

    ds = stack(
        [make_run(drift={4: 6, 5: 8}), make_run(), make_run(drift={5: 3})], "mu", [0.6, 0.8, 1.0]
    )
    view = StudyView(ds, spec_for("friction_sweep", tmp_path, {"mu": [0.6, 0.8, 1.0]}))
    ex = SweepExplorer(ds)
    assert isinstance(ex, StudyView) and ex.dims == view.dims == ["mu"]
    np.testing.assert_array_equal(ex.relabel(**NOMINAL), view.first)
    np.testing.assert_array_equal(view.relabel(**NOMINAL), view.first)
    labels = ex.labels(**NOMINAL)
    np.testing.assert_array_equal(labels.events, view.events)
    c = ex.criterion(labels)
    np.testing.assert_allclose(c["beta_ratio"], view.final_beta / NOMINAL["beta_th_deg"])


@pytest.fixture
def run_ds():
    """``test_report``'s hand-built run with the per-sample controls and per-lap fields of a
    ``run_to_dataset`` run that the lap table and the run figures read."""
    from test_report import TRACK, make_run

    ds = make_run(drift={4: 6, 5: 8}, rejected=(2,))
    steps = np.arange(ds.sizes["step"]) * ds.attrs["Ts"]
    zeros = xr.zeros_like(ds["v"])
    ds = ds.assign(
        time=xr.where(ds["valid"], xr.DataArray(steps, dims="step"), np.nan),
        delta=zeros + 0.1,
        a_cmd=zeros + 0.5,
        a_x=zeros + 0.4,
        sustained_drift=ds["valid"] & (ds["beta"] > 0.2),
        reject_reason=("lap", np.where(ds["accepted"].values, "", "left the track")),
        first_drift_lap=((), np.int64(4)),
    )
    ds["event"] = ds["event"].where(ds["lap"] < 4, "D").where(ds["accepted"], "X")
    ds.attrs["delta_max"] = 0.4
    return ds, TRACK


def test_run_report_writes_the_lap_table_and_three_figures(run_ds, tmp_path, monkeypatch):
    from jaxdrift.sim.metrics import lap_table

    ds, track = run_ds
    save = store.save_figure
    monkeypatch.setattr(store, "save_figure", lambda fig, stem: save(fig, stem, dpi=40))
    ds.attrs.update(
        wall_time_s=12.34,
        failed="lap 3 exceeded 900 steps",
        timings=json.dumps({"prepare": 2.0, "solve": 3.0, "plant": 4.5, "steps": 1000.0}),
    )
    paths = report.write_run_report(ds, track, tmp_path / "main")
    assert sorted(p.name for p in paths) == sorted(
        ["laps.md", "laps.csv"]
        + [
            f"{n}.{e}"
            for e in ("png", "pdf")
            for n in ("fig5_overview", "fig6_state_control", "fig3b_phase_plane")
        ]
    )
    import csv

    with open(tmp_path / "main" / "laps.csv") as f:  # issue 24 item 7: the table as CSV
        rows = list(csv.DictReader(f))
    assert [int(r["lap"]) for r in rows] == [int(v) for v in ds["lap"].values]
    assert float(rows[0]["lap_time"]) == float(ds["lap_time"].values[0])
    text = (tmp_path / "main" / "laps.md").read_text()
    assert text == (
        lap_table(ds) + "\n\nwall 12.3 s; per MPC step: prepare (linearise + "
        "assemble) 2.00 ms, solve 3.00 ms; plant (all steps) 4.5 s\n\nrun "
        "stopped: lap 3 exceeded 900 steps\n"
    )
    del ds.attrs["failed"]
    # per step: the steady state's; the first calls (compiling or loading the phases) apart
    from jaxdrift.sim.timings import Timings

    t = Timings(prepare=2.0, solve=3.0, advance=4.5, warmup=21.0, steps=1007, timed_steps=1000)
    ds.attrs["timings"] = json.dumps(t.as_dict())
    assert report.main_case.run_summary(ds) == (
        lap_table(ds) + "\n\nwall 12.3 s; compiling or loading the step 21.0 s; per MPC step: "
        "prepare (linearise + assemble) 2.00 ms, solve 3.00 ms; plant (all steps) 4.5 s"
    )
    # a fused run (structured_jit) times one jitted loop, not prepare and solve (which it
    # records as 0 and were printed as 0.00 ms)
    ds.attrs["timings"] = json.dumps(
        {
            "fused": 18.0,
            "prepare": 0.0,
            "solve": 0.0,
            "plant": 0.0,
            "loop_steps": 9000,
            "qp_solves": 6400,
            "qp_fallbacks": 110,
        }
    )
    assert report.main_case.run_summary(ds) == (
        lap_table(ds) + "\n\nwall 12.3 s; fused step (prepare, solve and plant in one jitted "
        "loop) 2.00 ms per step; 110 of 6400 QPs went to DAQP"
    )
    del ds.attrs["wall_time_s"]
    assert report.main_case.run_summary(ds) == lap_table(ds)


# ---- issue 26 item 7: a report's grid needs are checked before any work ------------------


@pytest.mark.parametrize("kind", sorted(report.GRID_NEEDS))
def test_a_grid_the_report_cannot_use_is_refused_before_any_work(kind, tmp_path, capsys):
    from jaxdrift import cli, jobs
    from jaxdrift.sweep.spec import SpecError, parse_spec

    sweep = {"mu": [0.6]} if kind != "long_run" else {"controller.N": [25]}
    spec = parse_spec(
        {
            "name": "k",
            "kind": kind,
            "track": "stadium",
            "laps": 3,
            "output": str(tmp_path / "out"),
            "sweep": sweep,
        }
    )

    class NoWork:
        name, cache_dir = "none", None

        def map(self, *args, **kwargs):
            raise AssertionError("a chunk was computed")

    with pytest.raises(
        SpecError,
        match=rf"^kind = '{kind}' needs a grid that sweeps .+; "
        rf"this spec sweeps {next(iter(sweep))}$",
    ):
        jobs.run_study(spec, log=lambda *_: None, executor=NoWork())
    assert not (tmp_path / "out").exists()
    path = tmp_path / "spec.toml"
    ((axis, values),) = sweep.items()
    path.write_text(
        f'name = "k"\nkind = "{kind}"\ntrack = "stadium"\nlaps = 3\n'
        f'output = "out"\n[sweep]\n"{axis}" = [{values[0]}]\n'
    )
    assert cli.main(["study", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"kind = '{kind}' needs" in err[0], err


def test_every_shipped_study_meets_its_reports_grid_needs(tmp_path):
    from stand_in import load_shipped_spec

    specs = sorted((Path(__file__).parents[1] / "studies").glob("*.toml"))
    assert len(specs) > 10
    for path in specs:
        spec = load_shipped_spec(path, tmp_path)
        assert report.grid_problem(spec) is None, path.name


def _private_crossings(path: Path) -> list[str]:
    """Where a file uses another jaxdrift module's private name: ``from jaxdrift.m import
    _f`` or ``m._f`` with ``m`` a jaxdrift module it imported (a name's leading underscore
    says no other module relies on it)."""
    tree = ast.parse(path.read_text())
    modules, out = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if not node.module.startswith("jaxdrift"):
                continue
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    out.append(f"{node.lineno}: from {node.module} import {alias.name}")
                modules[alias.asname or alias.name] = full
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("jaxdrift"):
                    modules[alias.asname or alias.name.split(".")[0]] = alias.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and node.attr.startswith("_")
                and not node.attr.startswith("__")):  # fmt: skip
            if _is_module(modules[node.value.id]):
                out.append(f"{node.lineno}: {node.value.id}.{node.attr}")
    return out


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def test_no_module_uses_another_modules_private_names():
    """A private name stays in its module: what other modules use is public (renamed when
    it was needed elsewhere), so a change to a private helper never breaks another file."""
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        bad += [f"{path.relative_to(PACKAGE)}:{line}" for line in _private_crossings(path)]
    assert not bad, "\n".join(bad)
