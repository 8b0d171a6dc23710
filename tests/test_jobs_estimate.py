"""What a study is estimated to cost before it starts: bound solves timed from the past
solves most like them, and the compilation of the backend that runs it."""

import pytest
import xarray as xr

from jaxdrift import jobs
from jaxdrift.bound import cache as bound_cache
from jaxdrift.bound import gap
from jaxdrift.sweep.spec import parse_spec


def _solved(
    folder, name, track, seconds, mesh=400, intervals=400, model="fiala/paper", success=1, **more
):
    """A cached solve's attributes as min_time_lap writes them (its data left out)."""
    attrs = {"success": success, "solve_time_s": seconds - 1.0, "build_time_s": 1.0,
             "track": track, "n_intervals": intervals, "option_n_mesh": mesh, "model": model,
             **more}  # fmt: skip
    bound_cache.save(name * 64, xr.Dataset(attrs=attrs), folder)


def test_a_bound_is_timed_from_solves_of_its_own_track_and_mesh(monkeypatch, tmp_path):
    """A 4-instance tyre sweep was estimated at 5 s per bound from one paper80 solve and
    solved four of 40-190 s: the median of the recent solves ignored which track and mesh
    they were of. Past solves of the same track, mesh and model come first now, then the
    same track and mesh, then the same mesh, then any; the source says which were used."""
    monkeypatch.setattr(gap, "enabled", lambda: (True, ""))
    folder = tmp_path / "bc"
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(folder))
    for i, name in enumerate("abc"):
        _solved(folder, name, "paper80", 5.0 + i)
    _solved(folder, "d", "stadium", 150.0)
    _solved(folder, "e", "stadium", 90.0, success=0)  # a failed solve cost its time too
    _solved(folder, "f", "stadium", 400.0, multistart=1)  # several starts: not one solve
    base = {"name": "s", "kind": "sweep", "track": "stadium", "laps": 3, "bound": True,
            "output": str(tmp_path / "o"), "sweep": {"mu": [0.6, 0.8]}}  # fmt: skip
    plan = jobs.bound_plan(parse_spec(base))
    assert (plan.distinct, plan.new) == (2, 2)
    assert plan.each_s == 150.0, plan  # before: 6 s, the median of every recent solve
    assert "(150 s each, median of 2 solves of this track, mesh and model here)" in (
        plan.describe()
    )

    # A tyre of its own: its solves come first, the other tyre's stand in without them.
    tyres = {**base, "sweep": {"mu": [0.6], "tire": ["fiala", "magic_formula"]}}
    plan = jobs.bound_plan(parse_spec(tyres))
    assert plan.each_s == 150.0 and plan.new == 2
    assert plan.source.startswith("the mean of: ") and "of this track and mesh here for 1" in (
        plan.source
    )
    _solved(folder, "g", "stadium", 60.0, model="magic_formula/paper")
    plan = jobs.bound_plan(parse_spec(tyres))
    assert plan.each_s == pytest.approx((60.0 + 150.0) / 2)
    assert plan.source == (
        "the mean of: median of 2 solves of this track, mesh and model "
        "here for 1, median of 1 solve of this track, mesh and model here "
        "for 1"
    )

    # Another track: the solves at its mesh on other tracks, then any, then a typical one.
    from jaxdrift.track import load_track

    track = load_track("paper80")
    seen = gap.past_solves(folder)
    from jaxdrift.params import VehicleParams

    fiala = VehicleParams.of(mu=0.6)
    assert gap.solve_estimate(load_track("stadium"), fiala, 400, seen)[0] == 150.0
    each, source = gap.solve_estimate(track, fiala, 400, seen)
    assert (each, source) == (6.0, "median of 3 solves of this track, mesh and model here")
    each, source = gap.solve_estimate(track, fiala, 800, seen)
    assert source == "median of 6 solves of other meshes here" and each == 60.0
    _solved(folder, "h", "stadium", 30.0, mesh=800, intervals=800)
    each, source = gap.solve_estimate(track, fiala, 800, gap.past_solves(folder))
    assert (each, source) == (30.0, "median of 1 solve at this mesh on other tracks here")
    assert gap.solve_estimate(track, fiala, 400, []) == (gap.TYPICAL_SOLVE_S, "a typical solve")


def test_the_fused_step_s_compilation_is_counted_as_its_own():
    """`--backend structured_jit` on a 2-instance, 3-lap stadium sweep was estimated at 29 s
    (DAQP's 24 s of compilation) and compiled for 65 s: its chunk is compiled whole before
    the first step (about 32 CPU seconds per worker against DAQP's 19, measured cold on 2
    workers). Each backend's compilation is its own; the others keep DAQP's."""
    from jaxdrift.track import stadium

    length = float(stadium().length)
    daqp = jobs.estimate_study(2, 3, length, "daqp", 2, n_chunks=2)
    fused = jobs.estimate_study(2, 3, length, "structured_jit", 2, n_chunks=2)
    assert daqp.overhead_s == pytest.approx(jobs.WORKER_START_S + jobs.COMPILE_S)
    assert fused.overhead_s == pytest.approx(jobs.WORKER_START_S + 40.0)
    assert fused.wall_s > 40 and "start-up and compilation 44 s" in fused.parts()
    # two batch shapes: two compilations of the fused chunk on the one worker
    two = jobs.estimate_study(2, 3, length, "structured_jit", 1, n_chunks=2, shapes=2)
    assert two.overhead_s == pytest.approx(jobs.WORKER_START_S + 2 * 40.0)
    assert {b: jobs.compile_s(b) for b in ("clarabel", "piqp", "structured")} == dict.fromkeys(
        ("clarabel", "piqp", "structured"), jobs.COMPILE_S
    )
