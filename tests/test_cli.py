"""The command line: a user's mistake is one line on stderr with exit status 2 before any
work, huge studies are estimated and need --yes, Ctrl-C in `run` keeps the laps driven."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxdrift import cli, commands, jobs
from jaxdrift.qp.backends import registry


@pytest.fixture
def no_work(monkeypatch):
    """Any simulation started by a test that expects a refusal fails the test."""

    def started(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", started)
    monkeypatch.setattr("jaxdrift.sweep.study.run_study", started)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.delenv("JAXDRIFT_WORKERS", raising=False)


def refused(capsys, argv, *expected):
    """Run the command; assert exit 2 and one stderr line holding every ``expected``."""
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    return err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--mu", "0"], ["mu", "allowed: (0, 3]"]),
        (["--mu", "-1"], ["mu", "allowed"]),
        (["--mu", "nan"], ["mu", "finite"]),
        (["--mu", "abc"], ["--mu", "invalid float"]),
        (["--laps", "0"], ["--laps", "integer in [3, 100]"]),
        (["--laps", "-3"], ["--laps", "integer in [3, 100]"]),
        (["--lambda-x", "2"], ["lambda_x", "allowed"]),
        (["--model-mu", "0"], ["mu", "allowed"]),
        (["--backend", "bogus"], ["--backend", "clarabel", "daqp", "piqp"]),
        (["--method", "drift"], ["--method", "be_lmpc"]),
        (["--track", "nonexistent"], ["'nonexistent' is neither a known track name", "file"]),
        (["--out", ""], ["--out", "empty"]),
    ],
)
def test_run_refuses_bad_values_in_one_line(capsys, no_work, argv, expected):
    refused(capsys, ["run", *argv], "jaxdrift run:", *expected)


def test_a_malformed_track_file_is_named_with_its_line(capsys, no_work, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[segments]]\nlength = \n')
    refused(capsys, ["run", "--track", str(bad)], str(bad), "line 3")
    refused(
        capsys,
        ["sweep", "--mu", "0.6", "--track", str(bad), "--out", str(tmp_path / "o")],
        str(bad),
        "line 3",
    )


@pytest.mark.parametrize("cmd", ["run", "sweep", "study"])
def test_an_unwritable_output_is_refused_before_any_work(capsys, no_work, tmp_path, cmd):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'name = "s"\nkind = "sweep"\ntrack = "stadium"\nlaps = 3\n[sweep]\nmu = [0.6]\n'
    )
    argv = {
        "run": ["run", "--track", "stadium", "--laps", "3"],
        "sweep": ["sweep", "--mu", "0.6", "--track", "stadium", "--laps", "3"],
        "study": ["study", str(spec)],
    }[cmd]
    a_file = tmp_path / "taken"
    a_file.write_text("not a folder")
    refused(capsys, [*argv, "--out", str(a_file)], "--out", str(a_file), "is a file")
    refused(capsys, [*argv, "--out", "/proc/x"], "--out", "/proc/x", "cannot write")
    refused(capsys, [*argv, "--out", str(a_file / "sub")], str(a_file / "sub"), "cannot write")


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--mu", "0.4:1.2:0"], ["--mu", "start:stop:count", "count >= 1"]),
        (["--mu", "0.4:1.2"], ["--mu", "start:stop:count"]),
        (["--mu=-1,0.6"], ["mu", "allowed"]),
        (["--mu", "-1,0.6"], ["--mu=-1,0.6", "needs '='"]),
        (["--mu", "0.6", "--set", "model.mu=-1e-3"], ["model.mu", "allowed"]),
        (["--mu", "0.6", "--set", "speed=1"], ["speed"]),
        (["--mu", "0.6", "--set", "model.mu"], ["--set", "AXIS=VALUES"]),
        (["--mu", "0.6", "--method", "grip,drift"], ["'drift'", "be_lmpc"]),
        (["--mu", "0.6", "--laps", "2"], ["--laps", "integer in [3, 100]"]),
        (["--mu", "0.6", "--workers", "0"], ["--workers", "integer >= 1"]),
        (["--mu", "0.6", "--workers", "-1"], ["--workers", "integer >= 1"]),
        (["--mu", "0.6", "--backend", "osqp"], ["--backend", "daqp"]),
        (["--mu", "0.6", "--scheduler", "mpi"], ["scheduler", "allowed"]),
        (["--mu", ""], ["nothing to sweep"]),
        (["--mu", "0.6", "--scheduler", "tls://localhost:1"], ["--tls-ca-file"]),
    ],
)
def test_sweep_refuses_bad_values_before_any_instance_runs(
    capsys, no_work, tmp_path, argv, expected
):
    out = tmp_path / "out"
    refused(capsys, ["sweep", *argv, "--track", "stadium", "--out", str(out)], *expected)
    assert not out.exists()  # refused before anything was written


def test_a_bad_worker_count_in_the_environment_is_named(capsys, no_work, monkeypatch, tmp_path):
    monkeypatch.setenv("JAXDRIFT_WORKERS", "abc")
    spec = tmp_path / "s.toml"
    spec.write_text(
        'name = "s"\nkind = "sweep"\ntrack = "stadium"\nlaps = 3\n'
        f'output = "{tmp_path / "o"}"\n[sweep]\nmu = [0.6]\n'
    )
    refused(
        capsys,
        ["sweep", "--mu", "0.6", "--out", str(tmp_path / "o")],
        "JAXDRIFT_WORKERS",
        "'abc'",
        "integer >= 1",
    )
    refused(capsys, ["study", str(spec)], "JAXDRIFT_WORKERS", "'abc'")
    monkeypatch.setenv("JAXDRIFT_WORKERS", "0")
    refused(capsys, ["study", str(spec)], "JAXDRIFT_WORKERS", "'0'")


@pytest.mark.parametrize(
    "body, expected",
    [
        ("[vehicle]\nm = [3.2, 4.0]\n", ["vehicle.m", "one number"]),
        ("output = 5\n", ["output = 5", "folder"]),
        ("laps = 1\n", ["laps = 1", "[3, 100]"]),
        ("laps = = 3\n", ["s.toml", "not valid TOML", "line 4"]),
    ],
)
def test_study_spec_mistakes_name_the_key(capsys, no_work, tmp_path, body, expected):
    spec = tmp_path / "s.toml"
    head = 'name = "s"\nkind = "sweep"\ntrack = "stadium"\n'
    spec.write_text(head + body + ("" if "[sweep]" in body else "[sweep]\nmu = [0.6]\n"))
    refused(
        capsys, ["study", str(spec), "--out", str(tmp_path / "o")], "jaxdrift study:", *expected
    )


def test_study_option_mistakes(capsys, no_work, tmp_path):
    refused(capsys, ["study", str(tmp_path / "none.toml")], "none.toml", "not found")
    spec = tmp_path / "s.toml"
    spec.write_text('name = "s"\nkind = "sweep"\n[sweep]\nmu = [0.6]\n')
    refused(capsys, ["study", str(spec), "--workers", "0"], "--workers", "integer >= 1")
    refused(capsys, ["study", str(spec), "--scheduler", "local:0"], "local:N")


def test_figure_tire_refuses_a_bad_mu(capsys, tmp_path):
    refused(capsys, ["figure", "tire", "--mu=-1", "--out", str(tmp_path)], "mu", "allowed")
    refused(capsys, ["figure", "tire", "--mu", "-1e-3"], "--mu=-1e-3")


def test_debug_shows_the_traceback(capsys, no_work):
    with pytest.raises(commands.UsageError) as info:
        cli.main(["--debug", "run", "--mu", "-1"])
    assert "VehicleParams.mu" in str(info.value.__cause__)
    with pytest.raises(commands.UsageError):
        cli.main(["run", "--mu", "-1", "--debug"])
    refused(capsys, ["run", "--mu", "-1"], "VehicleParams.mu")  # and without it, one line


def test_help_lists_every_registered_backend(capsys, monkeypatch):
    monkeypatch.setitem(registry.BACKENDS, "fakeqp", registry.BACKENDS["daqp"])
    for cmd in ("run", "sweep"):
        assert cli.main([cmd, "--help"]) == 0
        out = capsys.readouterr().out
        for name in registry.BACKENDS:
            assert name in out, (cmd, name)


def test_the_estimate_matches_the_measured_benchmark():
    # README "Measured speed-up": 8 friction values x 5 laps on paper80, 41,351 steps.
    from jaxdrift.track import paper80

    est = jobs.estimate_study(8, 5, float(paper80().length), "daqp", 2, n_chunks=4)
    assert abs(est.instance_steps / 41_351 - 1) < 0.05
    # 4 chunks on 2 workers are two rounds; measured 33.3 s (map wall).
    assert 15 < est.wall_s < 60
    assert jobs.estimate_study(8, 5, 80.0, "daqp", 2, 4, stored_chunks=4).wall_s == 0


def test_every_registered_backend_has_a_step_cost_of_its_own():
    """A structured_jit sweep of 64 x 12 laps was estimated at 34 min (clarabel's cost, the
    fallback for a backend without one) and took 4 min: every backend the CLI offers is
    estimated from its own figure, the fused step below DAQP as measured."""
    from jaxdrift.commands import backend_names

    assert set(backend_names()) <= set(jobs.STEP_COST_S)
    cost = {b: jobs.estimate_study(64, 12, 80.0, b, 2, 4).sim_s for b in jobs.STEP_COST_S}
    assert cost["structured_jit"] < cost["structured"] < cost["daqp"] < cost["clarabel"]


def test_the_estimate_counts_start_up_compilation_and_bounds():
    """A 2-instance, 3-lap sweep on the stadium was estimated at 1 s (its instance-steps
    alone) and took 119 s here under load; start-up and compilation were left out. Each
    worker with a chunk now pays them once per batch shape, and bound solves add theirs."""
    from jaxdrift.track import stadium

    est = jobs.estimate_study(2, 3, float(stadium().length), "daqp", 2, n_chunks=2)
    assert est.sim_s < 5 and est.wall_s >= jobs.WORKER_START_S + jobs.COMPILE_S
    assert est.wall_s == pytest.approx(est.sim_s + est.overhead_s + est.bound_s)
    assert "start-up and compilation" in est.parts()
    # Two shapes (a static axis of two values) on one worker: two compilations; bounds add.
    two = jobs.estimate_study(
        2, 3, float(stadium().length), "daqp", 1, n_chunks=2, shapes=2, bound_s=30.0
    )
    assert two.overhead_s == pytest.approx(jobs.WORKER_START_S + 2 * jobs.COMPILE_S)
    assert two.bound_s == 30.0 and "bounds 30 s" in two.parts()
    # A cluster of unknown size: worker time, every busy worker starting once.
    many = jobs.estimate_study(8, 3, 80.0, "daqp", None, n_chunks=4)
    assert many.overhead_s == pytest.approx(4 * (jobs.WORKER_START_S + jobs.COMPILE_S))


def test_the_estimate_runs_on_the_tracks_of_a_track_axis(tmp_path):
    """A study of three 400 m circuits on a paper80 base was estimated from paper80's 80 m
    laps (2 min; it ran about an hour): a track axis' lengths are used, each its share."""
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.track import paper80, stadium

    base = {"name": "s", "kind": "sweep", "track": "paper80", "laps": 3,
            "output": str(tmp_path / "o"), "sweep": {"mu": [0.6, 0.8]}}  # fmt: skip
    assert jobs.mean_track_length(parse_spec(base)) == float(paper80().length)
    base["sweep"]["track"] = ["stadium", "paper80"]
    want = (float(stadium().length) + float(paper80().length)) / 2
    assert jobs.mean_track_length(parse_spec(base)) == pytest.approx(want, rel=1e-15)


def test_a_multistart_study_counts_the_plants_whose_multistart_solve_is_not_cached(
    monkeypatch, tmp_path
):
    """With bound = "multistart" each plant's best start is cached on a key of its own, and
    only when every start converged. The plan counted the single-start cache alone, so
    exact_physics said "bounds: 8 plants, all cached" and then solved for minutes."""
    import xarray as xr

    from jaxdrift.bound import cache as bound_cache
    from jaxdrift.bound import gap
    from jaxdrift.bound.lap import case_key
    from jaxdrift.bound.multistart import STARTS, multistart_key
    from jaxdrift.sweep.run import expand_grid
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.sweep.study_parts import bound_cases

    pytest.importorskip("casadi")
    monkeypatch.setenv("JAXDRIFT_BOUND", "on")
    where = tmp_path / "bc"
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(where))
    base = {"name": "s", "kind": "sweep", "track": "stadium", "laps": 3, "bound": "multistart",
            "output": str(tmp_path / "o"), "sweep": {"mu": [0.6, 0.8]}}  # fmt: skip
    spec = parse_spec(base)
    cases = bound_cases(spec, *expand_grid(spec.sweep))
    keys = [case_key(t, gap._one(v), gap.bound_limits(c), 400) for t, v, c in cases]
    for key, mu in zip(keys, (0.6, 0.8), strict=True):  # both single-start solves cached
        attrs = {"success": 1, "solve_time_s": 5.0, "build_time_s": 1.0, "cache_key": key,
                 "mu_base": mu}  # fmt: skip
        bound_cache.save(key, xr.Dataset(attrs=attrs), where)
    assert jobs.bound_plan(parse_spec({**base, "bound": True})).new == 0
    plan = jobs.bound_plan(spec)
    assert (plan.distinct, plan.new) == (2, 2) and "2 new minimum-time bounds" in plan.describe()
    # mu = 0.6's multi-start solve cached (its neighbour start made from mu = 0.8's solution)
    track, vp, cp = cases[0]
    near = [bound_cache.load(keys[1], where)]
    mkey = multistart_key(track, gap._one(vp), gap.bound_limits(cp), 400, STARTS, near)
    bound_cache.save(mkey, xr.Dataset(attrs={"success": 1}), where)
    assert jobs.bound_plan(spec).new == 1
    # without its neighbour's single-start solve, no multi-start solve can be cached yet
    (where / f"{keys[1]}.nc").unlink()
    assert jobs.bound_plan(spec).new == 2


def test_a_sweep_says_how_many_bounds_it_will_solve_before_it_starts(
    capsys, no_work, monkeypatch, tmp_path
):
    """The bound solves of a study are counted before it starts, against the bound cache,
    with the time one took here (or a typical one)."""
    import xarray as xr

    from jaxdrift.bound import cache as bound_cache
    from jaxdrift.bound import gap
    from jaxdrift.sweep.spec import parse_spec

    pytest.importorskip("casadi")
    monkeypatch.setenv("JAXDRIFT_BOUND", "on")
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(tmp_path / "bc"))
    base = {"name": "s", "kind": "sweep", "track": "stadium", "laps": 3,
            "output": str(tmp_path / "o"), "sweep": {"mu": [0.6, 0.8]}}  # fmt: skip
    spec = parse_spec(base)
    plan = jobs.bound_plan(spec)
    assert (plan.distinct, plan.new, plan.solved) == (2, 2, True)
    assert plan.each_s == gap.TYPICAL_SOLVE_S and "2 new minimum-time bounds" in plan.describe()
    # One of them solved before (5 s + 1 s to build): counted as cached, its time used.
    from jaxdrift.sweep.run import expand_grid
    from jaxdrift.sweep.study_parts import bound_cases

    track, vp, cp = bound_cases(spec, *expand_grid(spec.sweep))[0]
    from jaxdrift.bound.lap import case_key

    key = case_key(track, gap._one(vp), gap.bound_limits(cp), 400)
    bound_cache.save(
        key,
        xr.Dataset(attrs={"success": 1, "solve_time_s": 5.0, "build_time_s": 1.0}),
        tmp_path / "bc",
    )
    plan = jobs.bound_plan(spec)
    assert (plan.new, plan.each_s) == (1, 6.0) and "median of 1 solve of other" in plan.describe()
    # "auto" does not solve more than AUTO_MAX_NEW new plants; false asks for none.
    many = parse_spec({**base, "sweep": {"mu": [0.3 + 0.05 * i for i in range(10)]}})
    assert not jobs.bound_plan(many).solved and "not solved" in jobs.bound_plan(many).describe()
    assert jobs.bound_plan(parse_spec({**base, "bound": False})) is None
    # The command line prints it with the estimate, the bound time included.
    monkeypatch.setattr(
        "jaxdrift.sweep.study.run_study", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt)
    )
    assert (
        cli.main(
            [
                "sweep",
                "--mu",
                "0.6,0.8",
                "--laps",
                "3",
                "--track",
                "stadium",
                "--scheduler",
                "serial",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 130
    )
    err = capsys.readouterr().err
    assert "bounds: 1 new minimum-time bound to solve after the simulation, about 6 s" in err
    assert "bounds 6 s" in err


def test_a_huge_grid_is_estimated_and_needs_yes(capsys, no_work, monkeypatch, tmp_path):
    argv = ["sweep", "--mu", "0.4:1.2:1000", "--lambda-x", "0.1:0.9:1000", "--track", "stadium",
            "--out", str(tmp_path / "big")]  # fmt: skip
    t0 = time.perf_counter()
    refused(capsys, argv, "1,000,000 instances", "estimated", "--yes")
    assert time.perf_counter() - t0 < 20  # refused before the grid is expanded
    assert not (tmp_path / "big").exists()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("jaxdrift.sweep.study.run_study", interrupted)
    assert cli.main([*argv, "--yes"]) == 130
    err = capsys.readouterr().err
    assert "1,000,000 instances" in err and "estimated" in err and "workers" in err
    assert "interrupted" in err and "Traceback" not in err


def test_a_small_sweep_prints_its_estimate_and_starts(capsys, no_work, monkeypatch, tmp_path):
    seen = {}

    def fake_run_study(spec, progress=None, log=print, executor=None, recompute=False, bounds=None):
        seen["n"] = spec.n_instances
        raise KeyboardInterrupt

    monkeypatch.setattr("jaxdrift.sweep.study.run_study", fake_run_study)
    rc = cli.main(
        [
            "sweep",
            "--mu",
            "0.6,0.8",
            "--laps",
            "3",
            "--track",
            "stadium",
            "--scheduler",
            "serial",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 130 and seen == {"n": 2}
    assert "2 instances" in err and "estimated" in err and "on 1 worker " in err


def test_ctrl_c_in_run_saves_the_completed_laps(tmp_path):
    from jaxdrift.storage.store import load_dataset

    out, log = tmp_path / "run", tmp_path / "stderr.txt"
    with log.open("wb") as err:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "jaxdrift.cli",
                "run",
                "--track",
                "stadium",
                "--laps",
                "4",
                "--backend",
                "daqp",
                "--out",
                str(out),
            ],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        try:
            deadline = time.time() + 120
            while b"1/4" not in log.read_bytes() and time.time() < deadline:
                assert proc.poll() is None, log.read_text()
                time.sleep(0.2)
            assert b"1/4" in log.read_bytes(), "no lap finished in 120 s"
            proc.send_signal(signal.SIGINT)
            proc.wait(120)
        finally:
            proc.kill()
    text = log.read_text()
    assert proc.returncode == 130, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text
    assert "interrupted" in text and "partial" in text
    ds = load_dataset(out / "run.nc")
    assert ds.attrs["partial"] == 1
    assert 1 <= int(ds.laps_done) < 4 and ds.sizes["lap"] == int(ds.laps_done)
    assert (out / "laps.md").is_file()
    assert not list(Path(out).glob("fig5_overview.*"))


def test_boolean_and_integer_axes_parse_from_the_command_line():
    """``--set exact_kinematics=true,false`` and ``--set controller.N=10:20:2`` reach the
    spec as booleans and integers (they were refused: "'true'; allowed: true, false")."""
    from jaxdrift.sweep.spec import parse_spec

    kin = commands.parse_values("true,False", "exact_kinematics")
    N = commands.parse_values("10:20:2", "controller.N")
    assert kin == [True, False] and N == [10, 20] and all(type(n) is int for n in N)
    spec = parse_spec(
        {"name": "x", "kind": "sweep", "sweep": {"exact_kinematics": kin, "controller.N": N}}
    )
    assert spec.sweep["exact_kinematics"] == [True, False] and spec.sweep["controller.N"] == [
        10,
        20,
    ]
    with pytest.raises(
        commands.UsageError, match=r"controller.N=10:20:4: 13.3333 is not an integer"
    ):
        commands.parse_values("10:20:4", "controller.N")


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--mu", "0.6", "--set", "plant.mu=1.0"], "mu and plant.mu both set the plant's mu"),
        (["--mu", "0.8", "--set", "mu=0.7"], "axis 'mu' is given twice (--mu and --set mu=...)"),
        (["--set", "mu=0.6", "--set", "mu=0.7"], "axis 'mu' is given twice"),
        (["--method", "grip", "--set", "method=be_lmpc,fixed"], "axis 'method' is given twice"),
        (["--set", "plant.mu=0.6,0.8", "--set", "mu=0.6"], "plant.mu and mu both set"),
    ],
)
def test_sweep_axes_that_clash_are_refused_in_one_line_before_any_work(
    argv, says, tmp_path, capsys
):
    out = tmp_path / "never"
    assert cli.main(["sweep", *argv, "--laps", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_the_default_friction_grid_yields_to_a_friction_axis():
    """Without --mu, a --set that names a friction is the friction: no 64-point mu axis
    multiplies it (256 instances, 252 duplicates, before)."""
    args = cli.build_parser().parse_args(
        ["sweep", "--set", "plant.mu=0.6,0.8", "--set", "model.mu=0.6,0.8"]
    )
    grid, _ = commands.sweep_grid(args)
    assert grid == {"plant.mu": [0.6, 0.8], "model.mu": [0.6, 0.8]}
    args = cli.build_parser().parse_args(["sweep", "--set", "controller.q_N=200,800"])
    grid, _ = commands.sweep_grid(args)
    assert len(grid["mu"]) == 64 and grid["controller.q_N"] == [200.0, 800.0]
