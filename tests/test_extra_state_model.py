"""A model with another state count drives the closed loop: the single-track model with one
more state, a first-order lag of the acceleration command that feeds back into nothing.
Everything outside ``vehicle/`` reads the layout from the model (the never-rule in
test_report_registry), so the loop, the QP, its condensing, DAQP and the results take the
seventh state without a change, the fused solver included; the minimum-time bound lays out
its curvilinear state from the model's names and takes the model's CasADi form."""

import json
import math
import pickle
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.kernels import follower_trajectory
from jaxdrift.sim.results import batch_dataset
from jaxdrift.track import stadium
from jaxdrift.vehicle.model import VehicleModel, model_class_of, model_entry

# The model is read from its file as a study reads it ([vehicle] model = "FILE:CLASS"), so
# this module and the study below share one class, hence one compiled closed loop.
MODEL_FILE = Path(__file__).parent / "data" / "lag_model.py"
LagModel = model_class_of(model_entry(MODEL_FILE.name, "LagModel", MODEL_FILE.read_text()))
TAU = sys.modules[LagModel.__module__].TAU  # s, the lag's time constant
LAPS = 3  # two follower laps and one learning lap
MUS = (0.6, 1.0)


@pytest.fixture(scope="module")
def track():
    return stadium()


@pytest.fixture(scope="module")
def run(track):
    plant = jaxdrift.VehicleParams(mu=jnp.asarray(MUS), model=LagModel())
    cp = jaxdrift.ControllerParams()
    return plant, cp, run_batch(plant, cp, track, n_laps=LAPS, backend="daqp")


def test_the_layout_is_the_models():
    m = LagModel()
    assert (m.nx, m.nu) == (7, 2) and m.index("a_lag") == 6 and m.index("beta") == 5
    assert m.bounded_index() == VehicleModel.bounded_index()
    x0 = np.asarray(m.initial_state(1.5))
    assert x0.shape == (7,) and x0[m.index("v")] == 1.5 and np.count_nonzero(x0) == 1


def test_every_lap_closes_with_seven_states(run):
    plant, cp, r = run
    assert np.asarray(r.rec.X).shape[-1] == 7 and np.asarray(r.rec.U).shape[-1] == 2
    assert np.all(np.asarray(r.book.failed) == 0) and np.all(np.asarray(r.book.lap) == LAPS)
    t = np.asarray(r.book.lap_time)
    assert np.all(np.isfinite(t)) and np.all(t > 0)
    # the learning lap beats the follower's laps at both frictions
    assert np.all(t[:, 2] < t[:, 1])


def test_the_six_shared_states_follow_the_paper_models_follower(run, track):
    """The extra state feeds into nothing, so over the follower's laps the six shared states
    are the paper model's own follower run (a separate compiled graph: to 1e-9, not bits)."""
    plant, cp, r = run
    X = np.asarray(r.rec.X)
    n = int(np.asarray(r.book.lap_end)[0, 1])  # the second follower lap's end
    x0 = VehicleModel.initial_state(cp.v_follow)
    for i, mu in enumerate(MUS):
        ref, _, _ = follower_trajectory(x0, jaxdrift.VehicleParams(mu=mu), cp, track, n)
        np.testing.assert_allclose(X[i, :n, :6], np.asarray(ref), rtol=0, atol=1e-9)


def test_the_extra_state_obeys_its_own_equation(run):
    """Under a zero-order hold the lag has a closed form per period:
    ``w+ = w e^{-Ts/tau} + a (1 - e^{-Ts/tau})``; RK4 with 10 substeps matches it to 1e-9."""
    plant, cp, r = run
    X, U = np.asarray(r.rec.X), np.asarray(r.rec.U)
    k = int(np.asarray(r.book.lap_end)[:, -1].min()) - 1  # every step of every lap
    decay = math.exp(-cp.Ts / TAU)
    w, a = X[:, :k, 6], U[:, :k, 0]
    np.testing.assert_allclose(X[:, 1 : k + 1, 6], w * decay + a * (1 - decay), atol=1e-9)
    assert np.ptp(w) > 0.2  # the command moved, so the check is not of a constant


def test_the_results_name_the_extra_state(run, track):
    plant, cp, r = run
    ds = batch_dataset(r, plant, cp, track, ["be_lmpc"] * len(MUS))
    assert "a_lag" in ds and "beta" in ds
    lag = ds["a_lag"].values
    assert np.isfinite(lag).any() and np.nanmax(np.abs(lag)) > 0.1


@pytest.fixture(scope="module")
def bound_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("bound_cache")


def test_the_bound_transcribes_the_seventh_state(track, bound_cache):
    """The minimum-time bound of the seven-state model (its CasADi form is the override
    above): the lag feeds into nothing, so its lap is the paper model's (IPOPT to its
    tolerance: 1e-6 relative), and the lag obeys its own equation along the lap, closes
    periodically and replays through the JAX plant."""
    pytest.importorskip("casadi", reason='the bound extra: pip install -e ".[bound]"')
    from jaxdrift.bound import min_time_lap, replay_solution
    from jaxdrift.bound.model import spatial_state_names

    coarse = dict(n_mesh=60, cache_dir=bound_cache)  # test_bound's coarse stadium mesh
    paper = min_time_lap(track, jaxdrift.VehicleParams(mu=0.8), **coarse)
    vp = jaxdrift.VehicleParams(mu=0.8, model=LagModel())
    names = spatial_state_names(vp.model)
    assert names == ("e_y", "e_psi", "v", "r", "beta", "a_lag", "t")
    lag = min_time_lap(track, vp, **coarse)
    a = lag.attrs
    assert a["success"] == 1 and a["model"] == "fiala/paper+a_lag"
    assert a["cache_key"] != paper.attrs["cache_key"]  # another model, another entry
    assert a["lap_time_s"] == pytest.approx(paper.attrs["lap_time_s"], rel=1e-6)
    for k in ("v", "beta", "e_y", "delta"):
        np.testing.assert_allclose(lag[k].values, paper[k].values, rtol=0, atol=1e-4)
    # The lag along the lap: under the held a_cmd = Fx / m over each interval's own duration,
    # w+ = w e^{-dt/tau} + a (1 - e^{-dt/tau}) (the NLP's RK4 in s: to 1e-4); periodic.
    w, dt, a_cmd = lag["a_lag"].values, lag["dt"].values, lag["a_cmd"].values
    decay = np.exp(-dt / TAU)
    np.testing.assert_allclose(w[1:], w[:-1] * decay + a_cmd * (1 - decay), rtol=0, atol=1e-4)
    assert np.ptp(w) > 1.0 and abs(w[-1] - w[0]) < 1e-6
    # The replay: each interval through the seven-state plant lands on the next node.
    assert abs(a["replay_lap_time_error"]) < 1e-4 and a["replay_max_position_gap_m"] < 1e-3
    Z = np.stack([lag[k].values for k in names])
    U = np.stack([lag["Fx"].values, lag["delta"].values])
    rep = replay_solution(track, vp, lag["s"].values, Z, U, lag["mu"].values)
    assert rep["max_state_gap"].shape == (7,)
    assert rep["max_state_gap"][vp.model.index("a_lag")] < 1e-4
    assert rep["open_loop_on_track_m"] == pytest.approx(float(track.length))


@pytest.mark.slow  # a fused compile of its own (~35 s): opt-in
def test_the_fused_solver_reads_the_layout_from_the_structure(run, track):
    """structured_jit takes its sizes from the QP's StageStructure: every one of the seven-
    state QPs is solved by the structured solver itself (no DAQP fallback), and the run
    follows DAQP's (different solvers to their tolerances, amplified by the loop)."""
    plant, cp, r = run
    fused = run_batch(plant, cp, track, n_laps=LAPS, backend="structured_jit")
    t = fused.timings
    assert t.qp["solves"] > 400 and t.qp["structured"] == t.qp["solves"]
    assert t.qp["fallbacks"] == 0
    np.testing.assert_allclose(np.asarray(fused.rec.X), np.asarray(r.rec.X), rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(fused.book.lap_time), np.asarray(r.book.lap_time), rtol=1e-7
    )


def test_plant_and_controller_model_must_share_a_layout(track):
    plant = jaxdrift.VehicleParams(mu=0.6, model=LagModel())
    with pytest.raises(ValueError, match="lay out their states or inputs differently"):
        run_batch(
            plant,
            jaxdrift.ControllerParams(),
            track,
            n_laps=LAPS,
            backend="daqp",
            model=jaxdrift.VehicleParams(mu=0.6),
        )


def test_jax_sees_one_static_model():
    # the model rides as a static field: two equal models are one compiled shape group
    a = jaxdrift.VehicleParams(mu=0.6, model=LagModel())
    b = jaxdrift.VehicleParams(mu=0.7, model=LagModel())
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)


# ------------------------------------------------------------------ a model in a study file
STUDY = """
name = "lag"
kind = "sweep"
track = "stadium"
laps = 3
backend = "daqp"
chunk_size = 2
scheduler = "serial"
bound = false
output = "out"
[vehicle]
model = "lag_model.py:LagModel"
[sweep]
mu = [0.6, 1.0]
"""


def _study_folder(tmp_path, study=STUDY, model=None):
    (tmp_path / "lag_model.py").write_text(MODEL_FILE.read_text() if model is None else model)
    (tmp_path / "lag.toml").write_text(study)
    return tmp_path / "lag.toml"


def test_a_study_file_names_its_model_and_drives_it(run, tmp_path):
    """``[vehicle] model = "FILE.py:CLASS"``: the study drives the file's model, bit for bit
    the run above (one class, one compiled loop), and names the file in its identity: an
    edited model file is refused on resume, naming it."""
    from jaxdrift.sweep.spec import load_spec
    from jaxdrift.sweep.study import StudyError, run_study

    plant, cp, r = run
    spec = load_spec(_study_folder(tmp_path))
    entry = spec.vehicle["model"]
    assert (entry["file"], entry["class"]) == ("lag_model.py", "LagModel")
    ds = run_study(spec, log=lambda *_: None)
    assert "a_lag" in ds and list(ds.mu.values) == list(MUS)
    ref = batch_dataset(r, plant, cp, stadium(), ["be_lmpc"] * len(MUS))
    for name in (*LagModel.state_names, "lap_time", "delta", "a_cmd"):
        np.testing.assert_array_equal(ds[name].values, ref[name].values, err_msg=name)
    assert json.loads((tmp_path / "out" / "spec.json").read_text())["vehicle"]["model"] == entry

    # The same text elsewhere is the same study; an edited text is another one.
    again = run_study(load_spec(tmp_path / "lag.toml"), log=lambda *_: None)
    np.testing.assert_array_equal(again.lap_time.values, ds.lap_time.values)
    edited = MODEL_FILE.read_text().replace("TAU = 0.2", "TAU = 0.3")
    (tmp_path / "lag_model.py").write_text(edited)
    with pytest.raises(StudyError, match=r"vehicle\.model\.sha256"):
        run_study(load_spec(tmp_path / "lag.toml"), log=lambda *_: None)


def test_a_worker_builds_the_model_from_the_text_it_is_handed(tmp_path):
    """A study's workers get the model's text, not its path: a fresh process that has
    never seen the file builds the seven-state plant from a pickled task's values."""
    from jaxdrift.sweep.spec import load_spec

    spec = load_spec(_study_folder(tmp_path))
    (tmp_path / "vehicle.pkl").write_bytes(pickle.dumps(spec.vehicle))
    (tmp_path / "lag_model.py").unlink()  # gone from disk: only the text can build it
    code = (
        "import pickle, sys; from jaxdrift.sweep.axes import batch_params; "
        "v = pickle.load(open(sys.argv[1], 'rb')); "
        "p, m, c, _ = batch_params(('mu',), [(0.6,), (1.0,)], v, {}); "
        "print(type(p.model).__name__, p.model.nx, p.model.name, m is None)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "vehicle.pkl")],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["LagModel", "7", "fiala/paper+a_lag", "True"]


@pytest.mark.parametrize(
    ("key", "model", "match"),
    [
        ('model = "missing.py:LagModel"', None, r"vehicle\.model: cannot read .*missing\.py"),
        ('model = "lag_model.py:Nope"', None, "no VehicleModel subclass 'Nope'; it defines LagM"),
        ('model = "lag_model"', None, r'allowed: "FILE\.py:CLASS"'),
        ('model = "lag_model.py:LagModel"', "raise RuntimeError('boom')", "does not run .*boom"),
        ('model = "lag_model.py:Other"', "class Other:\n    pass\n", "'Other'; it defines none"),
    ],
)
def test_a_bad_model_key_is_refused_naming_it(tmp_path, key, model, match):
    from jaxdrift.sweep.spec import SpecError, load_spec

    study = STUDY.replace('model = "lag_model.py:LagModel"', key)
    with pytest.raises(SpecError, match=match):
        load_spec(_study_folder(tmp_path, study, model))


def test_the_controllers_model_cannot_name_another_class(tmp_path):
    from jaxdrift.sweep.spec import SpecError, load_spec

    study = STUDY + '[model]\nmodel = "lag_model.py:LagModel"\n'
    with pytest.raises(SpecError, match=r"model\.model: .*\[vehicle\] model"):
        load_spec(_study_folder(tmp_path, study))


def test_the_bound_hands_its_force_to_the_plant_through_the_model():
    """The bound's inputs are the force and the steering; the model says which plant inputs
    apply them (inputs_of_force), in its own input order, and a model whose inputs it does
    not name is refused naming them."""
    from jaxdrift.bound.replay import plant_inputs

    U = np.array([[10.0, -4.0], [0.1, 0.2]])  # [Fx, delta] over two intervals
    np.testing.assert_array_equal(plant_inputs(U, 2.0), [[5.0, 0.1], [-2.0, 0.2]])

    @dataclass(frozen=True)
    class Torque(VehicleModel):
        input_names = ("delta", "torque")
        wheel_radius = 0.05

        def inputs_of_force(self, Fx, delta, m):
            return {"delta": delta, "torque": Fx * self.wheel_radius}

    np.testing.assert_allclose(plant_inputs(U, 2.0, Torque()), [[0.1, 0.5], [0.2, -0.2]])

    @dataclass(frozen=True)
    class Unmapped(VehicleModel):
        input_names = ("torque", "delta")

    with pytest.raises(ValueError, match="the model's inputs torque are missing"):
        plant_inputs(U, 2.0, Unmapped())
