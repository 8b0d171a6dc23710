"""A sweep never grows by the default friction grid unseen: ``jaxdrift sweep --set
controller.N=20,40`` says the grid it would add and the size it makes before any work, then
asks on a terminal, runs with ``--yes`` and is refused otherwise; ``jaxdrift.sweep`` refuses
the same axes without ``yes=True``. An explicit friction axis, or no axis at all, asks
nothing."""

import io

import pytest

import jaxdrift
from jaxdrift import cli


@pytest.fixture
def started(monkeypatch):
    """The specs that got past every check (nothing runs): the sweep's grid, by call."""
    specs = []

    def run_spec(spec, args, cmd, executor):
        specs.append(spec)
        return 0

    monkeypatch.setattr(cli.study, "preflight", lambda *a, **k: None)
    monkeypatch.setattr(cli.study, "run_spec", run_spec)
    return specs


def _sweep(tmp_path, *argv):
    return cli.main(
        ["sweep", *argv, "--laps", "3", "--track", "stadium", "--out", str(tmp_path / "out")]
    )


def test_a_grown_sweep_is_refused_off_a_terminal_before_any_work(tmp_path, started, capsys):
    assert _sweep(tmp_path, "--set", "controller.N=20,40") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for text in (
        "default friction grid mu = 0.4:1.2:64 (64 values)",
        "controller.N",
        "2 x 64 = 128 instances",
        "--yes",
        "--mu",
    ):
        assert text in err, err
    assert not started and not (tmp_path / "out").exists()
    # one value of an axis asks for one run, not 64: asked about too
    assert _sweep(tmp_path, "--set", "controller.N=40") == 2
    assert "1 x 64 = 64 instances" in capsys.readouterr().err
    assert _sweep(tmp_path, "--method", "grip,fixed") == 2
    assert "method: 2 x 64 = 128" in capsys.readouterr().err


def test_yes_runs_it_and_says_so(tmp_path, started, capsys):
    assert _sweep(tmp_path, "--set", "controller.N=20,40", "--yes") == 0
    (spec,) = started
    assert len(spec.sweep["mu"]) == 64 and spec.sweep["controller.N"] == [20, 40]
    err = capsys.readouterr().err
    assert "is added to controller.N: 2 x 64 = 128 instances (--yes)" in err


@pytest.mark.parametrize("answer, rc", [("y\n", 0), ("yes\n", 0), ("n\n", 2), ("\n", 2)])
def test_on_a_terminal_it_asks(tmp_path, started, capsys, monkeypatch, answer, rc):
    monkeypatch.setattr(cli.study, "interactive", lambda: True)
    monkeypatch.setattr("sys.stdin", io.StringIO(answer))
    assert _sweep(tmp_path, "--set", "controller.N=20,40") == rc
    err = capsys.readouterr().err
    assert "2 x 64 = 128 instances" in err and "[y/N]" in err
    assert len(started) == (rc == 0)


@pytest.mark.parametrize(
    "argv",
    [
        ["--mu", "0.6", "--set", "controller.N=20,40"],
        ["--set", "plant.mu=0.6,0.8", "--set", "model.mu=0.6"],
        ["--set", "mu=0.6", "--set", "controller.N=20,40"],
    ],
)
def test_a_friction_axis_asks_nothing(tmp_path, started, capsys, argv):
    assert _sweep(tmp_path, *argv) == 0
    assert "default friction grid" not in capsys.readouterr().err
    assert "mu" not in started[0].sweep or len(started[0].sweep["mu"]) == 1


def test_no_axis_at_all_is_the_default_grid_said_aloud(tmp_path, started, capsys):
    assert _sweep(tmp_path) == 0
    assert len(started[0].sweep["mu"]) == 64
    assert "no axis given: sweeping the default friction grid mu = 0.4:1.2:64" in (
        capsys.readouterr().err
    )


def test_the_python_sweep_refuses_the_same_growth(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr("jaxdrift.api.study", lambda data, **kw: ran.append(data))
    with pytest.raises(ValueError) as err:
        jaxdrift.sweep({"controller.N": [20, 40]}, laps=3, track="stadium", out=tmp_path / "o")
    for text in (
        "default friction grid mu = 0.4:1.2:64 (64 values)",
        "controller.N",
        "2 x 64 = 128 instances",
        "yes=True",
        "{'mu': [0.6], ...}",
    ):
        assert text in str(err.value), err.value
    assert not ran and not (tmp_path / "o").exists()
    jaxdrift.sweep({"controller.N": [20, 40]}, laps=3, track="stadium", yes=True)
    jaxdrift.sweep({"mu": [0.6], "controller.N": [20, 40]}, laps=3, track="stadium")
    jaxdrift.sweep(laps=3, track="stadium")  # no axis: the default grid is the sweep
    assert [len(d["sweep"]["mu"]) for d in ran] == [64, 1, 64]


def test_run_suggests_a_sweep_that_is_not_refused(capsys):
    """``jaxdrift run --set controller.N=20,40`` points to a sweep; the one it names keeps the
    run's friction, so it is not the grown sweep refused above."""
    assert cli.main(["run", "--mu", "0.8", "--set", "controller.N=20,40"]) == 2
    err = capsys.readouterr().err
    assert "jaxdrift sweep --mu 0.8 --set controller.N=20,40" in err, err
