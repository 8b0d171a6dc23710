"""The minimum-time bound: its CasADi model against the plant, a replay of its optimal
inputs through ``plant_step``, mesh convergence, the cache, the CLI, and SPEC section 7."""

import math
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import jaxdrift
from jaxdrift.track import paper80, stadium
from jaxdrift.vehicle.model import registered_models

ca = pytest.importorskip("casadi", reason='the bound extra: pip install -e ".[bound]"')

from jaxdrift.bound import min_time_lap  # noqa: E402
from jaxdrift.bound import model as M  # noqa: E402
from jaxdrift.bound.cache import case_key  # noqa: E402
from jaxdrift.bound.ocp import arc_length_mesh  # noqa: E402

FORCE_KEYS = ("Fx", "a_x", "Fyf", "Fyr", "Fzf", "Fzr", "alpha_f", "alpha_r", "rho_f", "rho_r")


def _random_cases(n, seed=0):
    """States and inputs over the whole range the plant is defined on: the low-speed blend,
    sliding tyres, commands beyond every limit, a range of friction."""
    rng = np.random.default_rng(seed)
    X = np.stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-4, 4, n),
            rng.uniform(0.0, 8.0, n),
            rng.uniform(-6, 6, n),
            rng.uniform(-1.0, 1.0, n),
        ],
        axis=1,
    )
    U = np.stack([rng.uniform(-8, 8, n), rng.uniform(-0.5, 0.5, n)], axis=1)
    mu = rng.uniform(0.3, 1.3, n)
    return X, U, mu


def _casadi_functions(vp):
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    mu = ca.SX.sym("mu")
    c = M.vehicle_constants(vp)
    f = ca.Function("f", [x, u, mu], [ca.vertcat(*vp.model.casadi_dynamics(ca, x, u, c, mu))])
    Fx = M.longitudinal_force(ca, u[0], x[3], c, mu)
    F = M.axle_forces_fx(ca, x, u[1], Fx, c, mu, vp.model)
    forces = ca.Function("F", [x, u, mu], [ca.vertcat(*[F[k] for k in FORCE_KEYS])])
    return f, forces


def _jax_eval(fun, X, U, mu, vp):
    one = lambda x, u, m: fun(x, u, eqx.tree_at(lambda p: p.mu, vp, m))  # noqa: E731
    return jax.vmap(one)(jnp.asarray(X), jnp.asarray(U), jnp.asarray(mu))


MODELS = registered_models()


@pytest.mark.parametrize("model", MODELS, ids=[m.name for m in MODELS])
def test_casadi_model_matches_plant_dynamics_at_random_states(model):
    # Every registered model: its CasADi form (the bound's) against its JAX form.
    X, U, mu = _random_cases(400)
    Xs, Us, mus = _random_cases(100, seed=1)
    Xs[:, 5] = np.random.default_rng(2).uniform(-3.0, 3.0, 100)  # spinning: |beta| to 172 deg
    X, U, mu = np.concatenate([X, Xs]), np.concatenate([U, Us]), np.concatenate([mu, mus])
    vp = jaxdrift.VehicleParams(mf_sliding=0.8, mf_E=-0.5, model=model)
    f, forces = _casadi_functions(vp)
    got = np.asarray(f.map(len(mu))(X.T, U.T, mu[None, :])).T
    want = np.asarray(_jax_eval(jaxdrift.dynamics, X, U, mu, vp))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    got_F = np.asarray(forces.map(len(mu))(X.T, U.T, mu[None, :])).T
    F = _jax_eval(jaxdrift.axle_forces, X, U, mu, vp)
    want_F = np.stack([np.asarray(F[k]) for k in FORCE_KEYS], axis=1)
    np.testing.assert_allclose(got_F, want_F, rtol=1e-10, atol=1e-10)
    # The sample must reach the branches the mirror has to get right.
    assert np.any(X[:, 3] < 0.5) and np.any(np.abs(want_F[:, -1]) > 1.0)
    # ... slip angles past 90 deg included (the spinning states below)
    alphas = np.abs(np.stack([np.asarray(F["alpha_f"]), np.asarray(F["alpha_r"])]))
    assert np.any(alphas > np.pi / 2)


def test_mesh_has_every_segment_joint_as_a_node():
    track = paper80()
    s, kappa = arc_length_mesh(track, 400)
    joints = np.concatenate([np.asarray(track.seg_s0), [float(track.length)]])
    assert all(np.min(np.abs(s - j)) < 1e-12 for j in joints)
    assert np.all(np.diff(s) > 0) and len(kappa) == len(s) - 1 >= 400
    mid = 0.5 * (s[:-1] + s[1:])
    np.testing.assert_array_equal(kappa, np.asarray(track.curvature(jnp.asarray(mid))))


def test_missing_casadi_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match=r"pip install -e \"\.\[bound\]\""):
        M.import_casadi()


COARSE, FINE = 60, 120


@pytest.fixture(scope="module")
def bound_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("bound_cache")


@pytest.fixture(scope="module")
def stadium_coarse(bound_cache):
    return min_time_lap(
        stadium(), jaxdrift.VehicleParams(mu=0.8), n_mesh=COARSE, cache_dir=bound_cache
    )


def test_stadium_solution_replays_through_the_plant(stadium_coarse):
    ds = stadium_coarse
    a = ds.attrs
    print(
        f"stadium mu=0.8 N={a['n_intervals']}: lap {a['lap_time_s']:.4f} s, solve "
        f"{a['solve_time_s']:.2f} s, replay error {a['replay_lap_time_error']:+.2e}"
    )
    assert a["success"] == 1
    # Each interval run through plant_step from the optimal state lands on the next one...
    assert abs(a["replay_lap_time_error"]) < 0.01
    assert a["replay_max_position_gap_m"] < 0.01
    # ... within the track (a centimetre of slack for the interval ends' projection).
    assert a["replay_max_abs_e_y_m"] <= 0.75 + 0.01
    assert np.max(np.abs(ds["e_y"].values)) <= 0.75 + 1e-6
    # The limits hold: steering and its rate, the drive/brake force, the power.
    vp, cp = jaxdrift.VehicleParams(), jaxdrift.ControllerParams()
    delta, dt = ds["delta"].values, ds["dt"].values
    assert np.max(np.abs(delta)) <= float(cp.delta_max) + 1e-6
    rate = np.abs(np.roll(delta, -1) - delta) / (0.5 * (dt + np.roll(dt, -1)))
    assert np.max(rate) <= float(cp.ddelta_max) * (1 + 1e-5)
    v_node = ds["v"].values
    assert np.max(ds["Fx"].values * v_node[:-1]) <= float(vp.P_max) + 1e-5
    # The periodic lap closes and it actually moves at racing speed.
    for k in ("e_y", "e_psi", "v", "r", "beta"):
        assert abs(ds[k].values[-1] - ds[k].values[0]) < 1e-6
    assert 2.0 < float(stadium().length) / a["lap_time_s"] < 8.0
    # Open loop, no feedback: the inputs alone drive the plant round the lap, within the
    # acceptance rule's 2 cm margin, in the optimal time.
    assert a["open_loop_on_track_m"] == pytest.approx(float(stadium().length))
    assert abs(a["open_loop_lap_time_s"] / a["lap_time_s"] - 1) < 0.01


def test_envelope_option_bounds_sideslip_and_costs_time(stadium_coarse, bound_cache):
    cp = jaxdrift.ControllerParams()
    env = min_time_lap(
        stadium(),
        jaxdrift.VehicleParams(mu=0.8),
        n_mesh=COARSE,
        envelope=True,
        cache_dir=bound_cache,
    )
    assert env.attrs["success"] == 1
    assert np.max(np.abs(env["beta"].values)) <= float(cp.beta_max) + 1e-6
    assert np.max(np.abs(env["r"].values)) <= float(cp.r_max) + 1e-6
    # The free optimum slides further than the controller's envelope allows.
    assert np.max(np.abs(stadium_coarse["beta"].values)) > float(cp.beta_max) + 0.1
    assert env.attrs["lap_time_s"] > stadium_coarse.attrs["lap_time_s"]


def test_exact_kinematics_bound_replays_and_makes_sliding_cost_time(stadium_coarse, bound_cache):
    exact = min_time_lap(
        stadium(),
        jaxdrift.VehicleParams.of(mu=0.8, kinematics="exact"),
        n_mesh=COARSE,
        cache_dir=bound_cache,
    )
    a = exact.attrs
    assert a["success"] == 1 and a["exact_kinematics"] == 1
    # The replay runs the plant with exact_kinematics too.
    assert abs(a["replay_lap_time_error"]) < 0.01 and a["replay_max_position_gap_m"] < 0.01
    assert a["lap_time_s"] > stadium_coarse.attrs["lap_time_s"]
    assert a["max_abs_beta_rad"] < stadium_coarse.attrs["max_abs_beta_rad"]


def test_coarse_and_fine_mesh_agree(stadium_coarse, bound_cache):
    # No replay here: it is checked on the coarse mesh, and would compile for a new shape.
    fine = min_time_lap(
        stadium(),
        jaxdrift.VehicleParams(mu=0.8),
        n_mesh=FINE,
        cache_dir=bound_cache,
        init=stadium_coarse,
        check_replay=False,
    )
    t_c, t_f = stadium_coarse.attrs["lap_time_s"], fine.attrs["lap_time_s"]
    print(
        f"stadium mu=0.8: N={COARSE} {t_c:.4f} s, N={FINE} {t_f:.4f} s "
        f"(solve {fine.attrs['solve_time_s']:.2f} s)"
    )
    assert fine.attrs["success"] == 1
    assert abs(t_c / t_f - 1) < 0.005


def test_result_is_cached_by_content(stadium_coarse, bound_cache):
    again = min_time_lap(
        stadium(), jaxdrift.VehicleParams(mu=0.8), n_mesh=COARSE, cache_dir=bound_cache
    )
    assert again.attrs["from_cache"] == 1
    assert again.attrs["lap_time_s"] == stadium_coarse.attrs["lap_time_s"]
    c = M.vehicle_constants(jaxdrift.VehicleParams(mu=0.8))
    cp = jaxdrift.ControllerParams()
    opts = {"n_mesh": COARSE}
    key = case_key(stadium(), c, cp, opts)
    assert key == case_key(stadium(), dict(c), cp, dict(opts))
    assert key != case_key(stadium(), {**c, "mu": 0.8000001}, cp, opts)
    assert key != case_key(paper80(), c, cp, opts)
    assert key != case_key(stadium(), c, jaxdrift.ControllerParams(ddelta_max=2.0), opts)
    assert key != case_key(stadium(), c, cp, {"n_mesh": COARSE + 1})


def test_a_width_profile_bounds_each_side_at_every_node(stadium_coarse, bound_cache):
    """The outer (right) side of the stadium's left-hand corners narrowed to 0.3 m: the
    optimum keeps -right(s) <= e_y <= left(s) at every node, uses the narrowed side to its
    limit, and is slower than with 0.75 m on both sides; the cache tells the two apart."""
    narrow = stadium().with_width([0.0], [0.75], [0.3])
    ds = min_time_lap(narrow, jaxdrift.VehicleParams(mu=0.8), n_mesh=COARSE, cache_dir=bound_cache)
    assert ds.attrs["success"] == 1 and ds.attrs["from_cache"] == 0
    e_y = ds["e_y"].values
    assert e_y.min() >= -0.3 - 1e-6 and e_y.max() <= 0.75 + 1e-6
    assert e_y.min() < -0.3 + 1e-3  # the narrowed side is where the optimum wants to be
    assert stadium_coarse["e_y"].values.min() < -0.3 - 0.1  # ... and went without it
    assert ds.attrs["lap_time_s"] > stadium_coarse.attrs["lap_time_s"] + 0.01
    assert ds.attrs["replay_lap_time_error"] == pytest.approx(0.0, abs=0.01)


def test_cli_bound_writes_table_and_profiles(
    stadium_coarse, bound_cache, tmp_path, monkeypatch, capsys
):
    from jaxdrift.cli import main
    from jaxdrift.storage.store import load_dataset

    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(bound_cache))
    rc = main(
        [
            "bound",
            "--mu",
            "0.8",
            "--track",
            "stadium",
            "--mesh",
            str(COARSE),
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert f"{stadium_coarse.attrs['lap_time_s']:.3f}" in out
    csv = (tmp_path / "bound.csv").read_text().splitlines()
    assert csv[0].startswith("mu,lap_time_s") and len(csv) == 2
    md = (tmp_path / "bound.md").read_text().splitlines()
    assert sum(line.startswith("| 0.8 | ") for line in md) == 1
    ds = load_dataset(tmp_path / "bound_mu0.8.nc")
    assert ds.attrs["lap_time_s"] == stadium_coarse.attrs["lap_time_s"]
    assert {"v", "beta", "rho_r", "a_cmd", "delta"} <= set(ds.data_vars)


def test_multistart_reports_the_best_start_and_no_start_beats_it(stadium_coarse, bound_cache):
    from jaxdrift.bound import gap
    from jaxdrift.bound.lap import resampled_guess
    from jaxdrift.bound.multistart import START_TOL_S, multistart_lap, sliding_guess
    from jaxdrift.bound.ocp import BoundOptions, solve_ocp

    trk, vp, cp = stadium(), jaxdrift.VehicleParams(mu=0.8), jaxdrift.ControllerParams()
    nb = min_time_lap(
        trk,
        jaxdrift.VehicleParams(mu=1.0),
        n_mesh=COARSE,
        cache_dir=bound_cache,
        check_replay=False,
    )
    ms = multistart_lap(trk, vp, n_mesh=COARSE, neighbours=[nb], cache_dir=bound_cache)
    a = ms.attrs
    assert a["starts"].split(";") == ["centreline", "kinematics", "neighbour mu=1", "sliding"]
    times, ok = np.asarray(a["start_lap_times_s"]), np.asarray(a["start_success"]) == 1
    assert ok.all() and a["success"] == 1
    assert a["lap_time_s"] == pytest.approx(times.min(), abs=0) and a["best_start"] in a["starts"]
    assert a["spread_s"] == pytest.approx(times.max() - times.min())
    # The centreline start is the single-start bound, so the best is never above it.
    assert a["lap_time_s"] <= stadium_coarse.attrs["lap_time_s"] + START_TOL_S
    # Each start solved again on its own, outside multistart_lap, lands no lower.
    opts = BoundOptions(n_mesh=COARSE)
    for init in (sliding_guess(trk, vp, opts), resampled_guess(nb, trk, opts)):
        sol = solve_ocp(trk, vp, cp, opts, init=init)
        assert sol["success"] and sol["lap_time"] >= a["lap_time_s"] - START_TOL_S
    # The sliding start slides through the corners, against the turn.
    Z, _ = sliding_guess(trk, vp, opts)
    _, kappa = arc_length_mesh(trk, COARSE)
    assert np.all(np.sign(Z[4][:-1][kappa != 0]) == -np.sign(kappa[kappa != 0]))
    assert abs(a["replay_lap_time_error"]) < 0.01
    again = multistart_lap(trk, vp, n_mesh=COARSE, neighbours=[nb], cache_dir=bound_cache)
    assert again.attrs["from_cache"] == 1 and again.attrs["lap_time_s"] == a["lap_time_s"]
    # A different start set is another cache entry.
    assert (
        multistart_lap(trk, vp, n_mesh=COARSE, starts=("centreline",), cache_dir=bound_cache).attrs[
            "from_cache"
        ]
        == 0
    )
    # A closed-loop lap below the multi-start bound still raises.
    laps = xr.Dataset(
        {"lap_time": ("lap", [2 * a["lap_time_s"], 0.97 * a["lap_time_s"]])}, coords={"lap": [1, 2]}
    )
    with pytest.raises(gap.BoundViolation, match="faster than the minimum-time bound"):
        gap.attach(laps, a["lap_time_s"], "")
    with pytest.raises(ValueError, match="allowed: a non-empty subset"):
        multistart_lap(trk, vp, n_mesh=COARSE, starts=("random",), cache_dir=bound_cache)


def test_cli_bound_rejects_a_bad_mu_list(capsys):
    from jaxdrift.cli import main

    assert main(["bound", "--mu", "0.6,abc"]) == 2
    assert "--mu" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--starts", "centreline,random"], "--starts 'centreline,random'; allowed: all, or"),
        (["--starts", ""], "allowed: all, or a comma list of centreline, kinematics"),
        (["--limit", "beta_max=0.3"], "NAME one of delta_max, ddelta_max"),
        (["--limit", "ddelta_max=fast"], "'fast' is not a number"),
        (["--limit", "ddelta_max=-1"], "ddelta_max = -1.0 is out of range"),
    ],
)
def test_cli_bound_refuses_bad_starts_and_limits_before_solving(flags, says, capsys):
    from jaxdrift.cli import main

    assert main(["bound", "--mu", "0.6", *flags]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1


# SPEC section 7 (an independent model): minimum-time laps on paper80.
SPEC_LAP_TIMES = {0.6: 13.13, 0.8: 12.31, 1.0: 11.70, 1.2: 11.27}


@pytest.mark.slow
def test_paper80_bound_agrees_with_spec_section_7(tmp_path):
    for mu, want in SPEC_LAP_TIMES.items():
        ds = min_time_lap(paper80(), jaxdrift.VehicleParams(mu=mu), cache_dir=tmp_path)
        a = ds.attrs
        print(
            f"paper80 mu={mu}: {a['lap_time_s']:.3f} s (SPEC {want}), N={a['n_intervals']}, "
            f"solve {a['solve_time_s']:.1f} s, replay error {a['replay_lap_time_error']:+.1e}, "
            f"open loop on track {a['open_loop_on_track_m']:.1f} m, "
            f"max beta {math.degrees(a['max_abs_beta_rad']):.0f} deg"
        )
        assert a["success"] == 1
        assert abs(a["replay_lap_time_error"]) < 0.01
        assert a["replay_max_abs_e_y_m"] <= 0.75 + 0.01
        # Open loop is reported, not asserted: over 80 m an optimal drift is unstable
        # enough that a 1e-8 mismatch can grow out of the track near the end of the lap.
        assert math.isclose(a["lap_time_s"], want, rel_tol=0.01)


# ---- issue 26 items 10 and 16: failures cached, caches private and checksummed -----------


def test_a_failed_bound_is_cached_with_its_reason_and_solved_again_on_request(
    stadium_coarse, tmp_path, monkeypatch, capsys
):
    from jaxdrift.bound import lap as lap_module
    from jaxdrift.bound import ocp
    from jaxdrift.bound.gap import failure_note
    from jaxdrift.cli import main

    cache = tmp_path / "cache"
    vp = jaxdrift.VehicleParams(mu=0.8)
    with monkeypatch.context() as m:
        m.setattr(ocp, "MAX_CPU_S", 0.05)  # IPOPT stops at once: a failure, quickly
        m.setattr(lap_module, "RESUME_BELOW_ITER", 0)  # and is not continued
        failed = min_time_lap(stadium(), vp, n_mesh=COARSE, cache_dir=cache)
    assert int(failed.attrs["success"]) == 0 and failed.attrs["from_cache"] == 0
    assert failed.attrs["cpu_limit_s"] == pytest.approx(0.05)  # the setting that failed
    with monkeypatch.context() as m:  # read back, never solved again
        m.setattr(lap_module, "solve_ocp", lambda *a, **k: pytest.fail("solved again"))
        again = min_time_lap(stadium(), vp, n_mesh=COARSE, cache_dir=cache)
    assert again.attrs["from_cache"] == 1 and int(again.attrs["success"]) == 0
    assert failure_note(again).startswith("failed: IPOPT did not converge (")
    assert "--retry-failed" in failure_note(again)
    # The command line says so where the lap time would stand, and retries on request.
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(cache))
    assert (
        main(
            [
                "bound",
                "--mu",
                "0.8",
                "--track",
                "stadium",
                "--mesh",
                str(COARSE),
                "--out",
                str(tmp_path / "b"),
            ]
        )
        == 1
    )
    out = capsys.readouterr().out
    assert "| 0.8 | failed: " in out and "--retry-failed" in out
    assert (
        main(
            [
                "bound",
                "--mu",
                "0.8",
                "--track",
                "stadium",
                "--mesh",
                str(COARSE),
                "--out",
                str(tmp_path / "b"),
                "--retry-failed",
            ]
        )
        == 0
    )
    solved = min_time_lap(stadium(), vp, n_mesh=COARSE, cache_dir=cache)
    assert solved.attrs["from_cache"] == 1 and int(solved.attrs["success"]) == 1
    assert solved.attrs["lap_time_s"] == pytest.approx(stadium_coarse.attrs["lap_time_s"])


def test_the_bound_cache_is_private_and_its_entries_checksummed(
    stadium_coarse, bound_cache, tmp_path
):
    import os

    from jaxdrift.bound import cache as bound_cache_module
    from jaxdrift.storage import store
    from jaxdrift.storage.cache import CacheDirError

    fresh = tmp_path / "new" / "bound"
    bound_cache_module.save("k", stadium_coarse, fresh)
    assert os.stat(fresh).st_mode & 0o777 == 0o700
    assert (
        bound_cache_module.load("k", fresh).attrs["lap_time_s"]
        == stadium_coarse.attrs["lap_time_s"]
    )
    # An entry whose data changed is not read back as a bound.
    path = fresh / "k.nc"
    ds = store.load_dataset(path)
    ds["v"] = ds["v"] * 1.5
    store.save_dataset(ds, path)  # the stored checksum is the old one
    assert bound_cache_module.load("k", fresh) is None
    # A folder other users can write is refused, as the compilation cache's rule says.
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    os.chmod(shared, 0o777)
    with pytest.raises(CacheDirError, match=r"bound cache .* is writable by other users"):
        bound_cache_module.load("k", shared)
    with pytest.raises(CacheDirError, match="JAXDRIFT_BOUND_CACHE"):
        min_time_lap(stadium(), jaxdrift.VehicleParams(mu=0.8), n_mesh=COARSE, cache_dir=shared)


# opt-in: where 0.3 s of CPU stops the first solve depends on the machine, and from some of
# those iterates the continuation ends in Restoration_Failed (seen once in a clean CI run);
# the budget rule it relies on is tested exactly below, in the default suite
@pytest.mark.slow
def test_a_solve_a_slow_machine_stopped_early_is_continued_to_the_same_optimum(
    stadium_coarse, tmp_path, monkeypatch
):
    """A time limit that stops IPOPT after a few iterations (as a loaded machine's CPU does:
    paper80 at mu = 0.7 failed after 158 iterations at load 6.5) is not a failed bound: the
    solve goes on from its last iterate to the optimum the unhurried solve finds. Only the
    first solve gets the short limit: with it on both, the continuation's own budget (sized
    by the first solve's rate, tested below) ran out too now and then in a loaded suite, on
    unchanged code (why is not pinned down)."""
    from jaxdrift.bound import lap as lap_module
    from jaxdrift.bound import ocp

    calls = []

    def first_one_short(*args, **kwargs):
        calls.append(kwargs.get("effort", 1.0))
        with monkeypatch.context() as m:
            if len(calls) == 1:
                m.setattr(ocp, "MAX_CPU_S", 0.3)
            return ocp.solve_ocp(*args, **kwargs)

    monkeypatch.setattr(lap_module, "solve_ocp", first_one_short)
    ds = min_time_lap(
        stadium(), jaxdrift.VehicleParams(mu=0.8), n_mesh=COARSE, cache_dir=tmp_path / "cache"
    )
    assert int(ds.attrs["resumed"]) == 1, "the short limit did not stop the first solve"
    assert len(calls) == 2 and calls[1] > 1.0  # continued, with a budget for the rest
    assert int(ds.attrs["success"]) == 1, ds.attrs["ipopt_status"]
    assert ds.attrs["lap_time_s"] == pytest.approx(stadium_coarse.attrs["lap_time_s"], rel=1e-6)


def test_a_continued_solve_gets_time_for_the_iterations_left_at_the_rate_measured():
    """The continuation's limits stand for the iterations left (RESUME_BELOW_ITER - k) at
    the rate the stopped solve managed, with a margin; it starts from the last iterate and
    its iterations and times add up. Solves that converged, failed otherwise or ran past
    RESUME_BELOW_ITER iterations stand as they are."""
    from jaxdrift.bound import lap as lap_module

    seen = {}

    def fake(track, vp, cp, opts, init=None, effort=1.0):
        seen.update(init=init, effort=effort)
        return {"success": True, "iterations": 40, "solve_time_s": 2.0, "status": "ok"}

    stopped = {"success": False, "status": "Maximum_CpuTime_Exceeded", "iterations": 20,
               "solve_time_s": 0.5, "Z": "Z", "U": "U"}  # fmt: skip
    with pytest.MonkeyPatch.context() as m:
        m.setattr(lap_module, "solve_ocp", fake)
        got = lap_module._resumed(dict(stopped), None, None, None, None)
        assert seen == {
            "init": ("Z", "U"),
            "effort": 1.5 * (lap_module.RESUME_BELOW_ITER - 20) / 20,
        }
        assert got["iterations"] == 60 and got["solve_time_s"] == 2.5 and got["resumed"] == 1
        for sol in (
            {**stopped, "success": True},
            {**stopped, "status": "Infeasible"},
            {**stopped, "iterations": lap_module.RESUME_BELOW_ITER},
        ):
            seen.clear()
            assert lap_module._resumed(sol, None, None, None, None) is sol and not seen
