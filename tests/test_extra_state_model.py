"""A model with another state count drives the closed loop: the single-track model with one
more state, a first-order lag of the acceleration command that feeds back into nothing.
Everything outside ``vehicle/`` reads the layout from the model (the never-rule in
test_report_registry), so the loop, the QP, its condensing, DAQP and the results take the
seventh state without a change, the fused solver included; the minimum-time bound lays out
its curvilinear state from the model's names and takes the model's CasADi form."""

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdrift
from jaxdrift.sim.driver import run_batch
from jaxdrift.sim.kernels import follower_trajectory
from jaxdrift.sim.results import batch_dataset
from jaxdrift.track import stadium
from jaxdrift.vehicle.model import VehicleModel

TAU = 0.2  # s, the lag's time constant
LAPS = 3  # two follower laps and one learning lap
MUS = (0.6, 1.0)


@dataclass(frozen=True)
class LagModel(VehicleModel):
    """The paper's model and ``a_lag``: ``d a_lag / dt = (a_cmd - a_lag) / tau``."""

    state_names = (*VehicleModel.state_names, "a_lag")

    @property
    def name(self) -> str:
        return super().name + "+a_lag"

    def _split(self, x):
        n = len(VehicleModel.state_names)
        return x[:n], x[n]

    def dynamics(self, x, u, p):
        body, lag = self._split(x)
        a_cmd = u[self.input_index("a_cmd")]
        return jnp.concatenate([super().dynamics(body, u, p), ((a_cmd - lag) / TAU)[None]])

    def diagnostics(self, x, u, p):
        return super().diagnostics(self._split(x)[0], u, p)

    def casadi_dynamics_fx(self, ca, x, delta, Fx, c, mu):
        # The bound's form: the input is the applied force, and the plant's a_cmd is Fx / m.
        body, lag = self._split(x)
        rows = super().casadi_dynamics_fx(ca, body, delta, Fx, c, mu)
        return [*rows, (Fx / c["m"] - lag) / TAU]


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
