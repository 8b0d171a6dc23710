"""A lap you can watch and two runs side by side: the film's frames follow the stored run
(pose, sideslip colour, drift samples), ``jaxdrift figure animate`` writes a GIF with
nothing installed and says what an MP4 needs, and ``jaxdrift.plotting.compare`` overlays
exactly the two runs' values.

The run is ``test_metrics``'s (as in ``test_plot_laps``): lap 1 rejected, lap 2 with a
sustained drift, lap 3 grip.
"""

import json

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib import animation  # noqa: E402
from PIL import Image  # noqa: E402

import jaxdrift  # noqa: E402
import jaxdrift.plotting  # noqa: E402
from jaxdrift import cli, commands  # noqa: E402
from jaxdrift.plotting import animate  # noqa: E402
from jaxdrift.sim.metrics import run_to_dataset  # noqa: E402
from jaxdrift.storage import store  # noqa: E402


@pytest.fixture(scope="module")
def run():
    from test_metrics import _synthetic_run

    vp, cp, track = jaxdrift.VehicleParams(mu=0.6), jaxdrift.ControllerParams(), jaxdrift.paper80()
    ds = run_to_dataset(_synthetic_run(track).batch, vp, cp, track, config={"study": "unit"})
    return ds, track


def _valid(ds, lap, name):
    sel = ds.sel(lap=lap)
    return np.asarray(sel[name].values, dtype=float)[sel["valid"].values.astype(bool)]


def test_frames_follow_the_run(run, tmp_path):
    ds, track = run
    fig, anim, art = animate.animate_laps(ds, [2, 3], track=track, max_frames=8, dpi=30)
    X = np.concatenate([_valid(ds, k, "X") for k in (2, 3)])
    Y = np.concatenate([_valid(ds, k, "Y") for k in (2, 3)])
    beta = np.degrees(np.concatenate([_valid(ds, k, "beta") for k in (2, 3)]))
    drift = np.concatenate([_valid(ds, k, "sustained_drift") for k in (2, 3)]).astype(bool)
    assert drift.any()  # lap 2's planted drift is in the film
    frames = art["frames"]
    assert frames[0] == 0 and frames[-1] == X.size - 1 and len(frames) <= 9
    first3 = _valid(ds, 2, "X").size  # lap 3's first sample in the film
    Ts = float(ds.attrs["Ts"])
    for i in (0, len(frames) // 2, len(frames) - 1):
        art["update"](i)
        k = frames[i]
        body = art["car"].get_xy()[[0, 2, 3, 4]]  # the corners, not the nose
        np.testing.assert_allclose(body.mean(axis=0), [X[k], Y[k]], atol=1e-9)
        # the lap under way in colour; the earlier lap a grey line up to where it began
        a = first3 if k >= first3 else 0
        np.testing.assert_allclose(art["path"].get_offsets(), np.column_stack([X, Y])[a : k + 1])
        np.testing.assert_allclose(art["path"].get_array(), np.abs(beta[a : k + 1]))
        np.testing.assert_allclose(
            np.column_stack(art["past"].get_data()), np.column_stack([X, Y])[: a + 1]
        )
        assert len(art["drift"].get_offsets()) == int(drift[a : k + 1].sum())
        # the time is the lap's, with the lap's time beside it
        lap = 3 if k >= first3 else 2
        assert f"t = {(k - a) * Ts:6.2f} s of {float(ds.lap_time.sel(lap=lap)):.2f} s" in (
            art["text"].get_text()
        )
    assert "plans" not in art  # the run holds none
    path = animate.save_animation(anim, tmp_path / "laps.gif")
    with Image.open(path) as im:
        assert im.n_frames == len(frames)
    plt.close(fig)


def _with_plans(ds):
    """The run with plans of its own making: the plan at each sample is the next N+1
    samples of its lap, and its safe set is read at the arc length of the plan's end."""
    N = json.loads(ds.attrs["config"])["controller"]["N"]
    names = ["X", "Y", "psi", "v", "r", "beta"]
    X = np.stack([ds[n].values for n in names], axis=-1)  # (lap, step, state)
    T = X.shape[1]
    take = np.minimum(np.arange(T)[:, None] + np.arange(N + 1), T - 1)
    plan = X[:, take]  # (lap, step, node, state)
    s = ds["s"].values
    sigma = s[:, take[:, -1]]
    plan[:2], sigma[:2] = np.nan, np.nan  # the follower laps make no plan
    return ds.assign(
        plan=(("lap", "step", "node", "state"), plan), sigma_N=(("lap", "step"), sigma)
    ).assign_coords(state=names)


def test_the_film_draws_the_plan_and_the_safe_set_of_each_step(run):
    from jaxdrift.analysis import plans

    ds, track = run
    ds = _with_plans(ds)
    fig, anim, art = animate.animate_laps(ds, [2, 3], track=track, max_frames=8, dpi=30)
    n2 = _valid(ds, 2, "X").size
    px, py = plans.plan_positions(ds, 3)
    sx, sy = plans.safe_set_points(ds, 3)
    assert np.isfinite(sx[5]).all() and sx.shape[1] == 32  # 2 laps of 16 points
    seen = 0
    for i, k in enumerate(art["frames"]):
        art["update"](i)
        drawn = np.column_stack(art["plan"].get_data())
        if k < n2:  # a follower lap: nothing planned, nothing drawn
            assert np.isnan(drawn).all() and len(art["safe_set"].get_offsets()) == 0
            continue
        j = k - n2
        np.testing.assert_array_equal(drawn, np.column_stack([px[j], py[j]]))
        ss = np.column_stack([sx[j], sy[j]])
        np.testing.assert_array_equal(art["safe_set"].get_offsets(), ss[np.isfinite(ss[:, 0])])
        seen += np.isfinite(ss).all()
    assert seen >= 3
    plt.close(fig)


def test_a_lap_not_in_the_run_is_named(run):
    ds, track = run
    with pytest.raises(animate.AnimationError, match="lap 9 is not in the run"):
        animate.animate_laps(ds, [2, 9], track=track)


def test_mp4_needs_ffmpeg_and_says_so(monkeypatch):
    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    with pytest.raises(animate.AnimationError, match=r"ffmpeg.*\.gif"):
        animate.writer_for("laps.mp4")
    assert isinstance(animate.writer_for("laps.gif"), animation.PillowWriter)


def test_cli_animate_and_compare(run, tmp_path, monkeypatch, capsys):
    ds, _ = run
    f = store.save_dataset(ds, tmp_path / "main" / "run.nc")
    out = tmp_path / "figs"
    argv = ["figure", "animate", str(f), "--laps", "2", "3", "--frames", "6", "--out", str(out)]
    assert cli.main(argv) == 0
    with Image.open(out / "animation_laps2-3.gif") as im:
        assert 6 <= im.n_frames <= 7  # every k-th sample and the last
    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    assert cli.main(argv + ["--format", "mp4"]) == 2
    assert "ffmpeg" in capsys.readouterr().err
    assert not (out / "animation_laps2-3.mp4").exists()
    g = store.save_dataset(ds.assign(lap_time=ds.lap_time + 1.0), tmp_path / "slow" / "run.nc")
    assert cli.main(["figure", "compare", str(f), str(g), "--out", str(out)]) == 0
    assert (out / "fig_compare_main_vs_slow.png").is_file()  # named by what it compares
    plt.close("all")


@pytest.fixture
def study_file(run, tmp_path):
    """A study over mu of two instances (the run, and the run 1 s slower per lap)."""
    ds, _ = run
    one = ds.drop_vars("mu", errors="ignore")
    two = [one, one.assign(lap_time=one.lap_time + 1.0)]
    study = xr.concat(two, dim="mu").assign_coords(mu=[0.4, 0.8])
    return store.save_dataset(study, tmp_path / "sweep" / "results.nc"), tmp_path / "figs"


def test_select_picks_an_instance_of_a_study_to_animate_or_compare(study_file, capsys):
    f, out = study_file
    argv = ["figure", "animate", str(f), "--select", "mu=0.4", "--laps", "2", "--frames", "6",
            "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    assert (out / "animation_mu0p4_laps2.gif").is_file()  # another instance: another film
    assert (
        cli.main(
            [
                "figure",
                "compare",
                str(f),
                "--select",
                "mu=0.4",
                "--select",
                "mu=0.8",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "fig_compare_mu0p4_vs_mu0p8.png").is_file()
    plt.close("all")


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (
            [],
            "is a study over mu, not a run (mu in 0.4, 0.8): pick one instance with --select, "
            "e.g. --select mu=0.4",
        ),
        (["--select", "mu=0.5"], "--select mu=0.5: {f}: mu = 0.5; allowed: one of 0.4, 0.8"),
        (
            ["--select", "mu"],
            "--select 'mu': expected AXIS=VALUE,..., e.g. --select mu=0.4,plant.tire=fiala",
        ),
        (["--select", "plant.tyre=fiala"], "no axis 'plant.tyre'; allowed: mu"),
    ],
)
def test_select_names_what_is_wrong_in_one_line(study_file, capsys, argv, says):
    f, out = study_file
    assert cli.main(["figure", "animate", str(f), *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert says.format(f=f) in err and len(err.splitlines()) == 1, err
    assert not out.exists() or not list(out.iterdir())


def test_select_on_a_run_file_is_refused(run, tmp_path, capsys):
    ds, _ = run
    f = store.save_dataset(ds, tmp_path / "main" / "run.nc")
    assert cli.main(["figure", "animate", str(f), "--select", "mu=0.6"]) == 2
    assert "is a run, not a study" in capsys.readouterr().err


def test_compare_overlays_both_runs(run):
    ds, _ = run
    # a second run: slower laps, its speed 10 % lower, its drift lap rejected
    other = ds.assign(
        lap_time=ds.lap_time + 0.7,
        v=ds.v * 0.9,
        accepted=ds.accepted.copy(data=[False, False, True]),
    )
    fig, axes, art = jaxdrift.plotting.compare(ds, other, labels=("base", "slow"))
    assert art["laps"] == (3, 3)  # each run's last accepted lap
    for line, d in zip(art["time"], (ds, other), strict=True):
        np.testing.assert_allclose(line.get_ydata(), d.lap_time.values)
    for key, name in (("v", "v"), ("beta", "beta")):
        for line, d in zip(art[key], (ds, other), strict=True):
            s, y = _valid(d, 3, "s"), _valid(d, 3, name)
            order = np.argsort(s, kind="stable")
            want = np.degrees(y[order]) if key == "beta" else y[order]
            np.testing.assert_allclose(line.get_xdata(), s[order])
            np.testing.assert_allclose(line.get_ydata(), want)
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["base", "slow"]
    fig, _, art = jaxdrift.plotting.compare(ds, other, laps=2)
    assert art["laps"] == (2, 2)
    plt.close("all")


def test_compare_legends_name_what_differs():
    same = ["s/results.nc", "s/results.nc"]
    wheres = [{"mu": "0.4", "plant.tire": "fiala"}, {"mu": "0.8", "plant.tire": "fiala"}]
    assert commands.compare_labels(same, wheres) == ["mu = 0.4", "mu = 0.8"]
    assert commands.compare_labels(["a/run.nc", "b/run.nc"], [{}, {}]) == ["a", "b"]
    assert commands.compare_labels(
        ["a/results.nc", "b/results.nc"], [{"mu": "0.4"}, {"mu": "0.4"}]
    ) == ["a", "b"]


def test_compare_takes_three_runs_or_more(run, tmp_path, capsys):
    ds, _ = run
    runs = [ds.assign(lap_time=ds.lap_time + dt) for dt in (0.0, 0.5, 1.0)]
    fig, _, art = jaxdrift.plotting.compare(*runs, laps=3)
    assert len(art["time"]) == 3 and art["laps"] == (3, 3, 3)
    assert [ln.get_label() for ln in art["time"]] == ["A", "B", "C"]
    plt.close(fig)
    with pytest.raises(
        ValueError,
        match=r"laps = 2 3; allowed: one lap for all runs or one "
        r"per run \(3\)",
    ):
        jaxdrift.plotting.compare(*runs, laps=[2, 3])
    files = [
        store.save_dataset(r, tmp_path / name / "run.nc")
        for r, name in zip(runs, ("a", "b", "c"), strict=True)
    ]
    out = tmp_path / "figs"
    assert cli.main(["figure", "compare", *map(str, files), "--out", str(out)]) == 0
    assert (out / "fig_compare_a_vs_b_vs_c.png").is_file()
    plt.close("all")
