"""What the engine trusts on disk (issue 41): the study lock and the files it writes never
follow a link planted in the output folder, an output folder another user could change is
refused, ``step_cost.json`` is read only when it holds plausible numbers written by this
user, an unsafe bound cache stops ``jaxdrift run`` before its first step (and nothing after
the laps loses them), and ``python -m jaxdrift.notebook_data`` answers bad input in a line."""

import json
import math
import os
import stat
import uuid

import pytest

from jaxdrift import cli, jobs
from jaxdrift.sim.timings import Timings
from jaxdrift.storage import lock, store
from jaxdrift.sweep import calibration

OTHER_UID = 65534  # we run as root in CI; as anyone else chown is not ours to do
root_only = pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a file away")


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def _victim(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    return victim


def one_line_refusal(capsys, rc, *expected, status=2):
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    return err


@pytest.fixture
def no_work(monkeypatch):
    """A simulation or study started by a test that expects a refusal fails the test."""

    def started(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", started)
    monkeypatch.setattr("jaxdrift.jobs.run_study", started)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.delenv("JAXDRIFT_WORKERS", raising=False)
    # `--no-bound` sets this in the process; monkeypatch puts the suite's value back after.
    monkeypatch.setenv("JAXDRIFT_BOUND", os.environ.get("JAXDRIFT_BOUND", "off"))


# --- item 3: the study lock, the output folder and the files written into it ---------------


def test_a_study_lock_linked_to_another_file_is_refused_and_the_file_untouched(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    victim = _victim(tmp_path)
    (out / lock.LOCK_NAME).symlink_to(victim)
    with pytest.raises(lock.FolderInUse, match="symbolic link"):
        lock.acquire(out)
    assert victim.read_text() == "precious\n"


def test_a_study_lock_hard_linked_to_another_file_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    victim = _victim(tmp_path)
    os.link(victim, out / lock.LOCK_NAME)
    with pytest.raises(lock.FolderInUse, match="other names"):
        lock.acquire(out)
    assert victim.read_text() == "precious\n"


def test_a_plain_lock_is_still_taken_and_released(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with lock.acquire(out) as held:
        assert json.loads((out / lock.LOCK_NAME).read_text())["pid"] == os.getpid()
        assert held.fd >= 0
    assert not (out / lock.LOCK_NAME).exists()


@root_only
def test_an_output_folder_of_another_user_is_refused(tmp_path):
    out = tmp_path / "theirs"
    out.mkdir(mode=0o755)
    os.chown(out, OTHER_UID, -1)
    with pytest.raises(ValueError, match=f"--out '{out}' belongs to uid {OTHER_UID}, not to"):
        jobs.check_output_dir(out)
    with pytest.raises(ValueError, match=f"belongs to uid {OTHER_UID}"):
        lock.acquire(out)
    assert f"belongs to uid {OTHER_UID}" in store.folder_problem(out)
    assert not (out / lock.LOCK_NAME).exists()
    inner = out / "mine"  # ours, inside theirs: they can rename it and put their own there
    inner.mkdir()
    with pytest.raises(ValueError, match=f"the folder {out} above it"):
        jobs.check_output_dir(inner)


def test_a_refused_output_folder_is_not_made(tmp_path):
    shared = tmp_path / "open"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(ValueError, match=f"the folder {shared} above it"):
        jobs.check_output_dir(shared / "a" / "b")
    assert "above it" in store.folder_problem(shared / "c")
    assert list(shared.iterdir()) == []


@pytest.mark.parametrize("mode", [0o777, 0o775, 0o1777])
def test_an_output_folder_others_can_write_is_refused_with_the_fix(tmp_path, mode):
    out = tmp_path / "open"
    out.mkdir()
    out.chmod(mode)
    with pytest.raises(ValueError, match="is writable by other users") as err:
        jobs.check_output_dir(out, "output")
    assert str(err.value).startswith(f"output '{out}' is writable")
    assert f"chmod go-w {out}" in str(err.value)
    with pytest.raises(ValueError, match="is writable by other users"):
        lock.acquire(out)


def test_an_output_folder_under_a_sticky_shared_folder_is_accepted(tmp_path):
    shared = tmp_path / "tmp"
    shared.mkdir()
    shared.chmod(0o1777)  # as /tmp: others cannot rename what is ours
    jobs.check_output_dir(shared / "mine")
    open_parent = tmp_path / "open"
    open_parent.mkdir()
    open_parent.chmod(0o777)
    with pytest.raises(ValueError, match=f"the folder {open_parent} above it"):
        jobs.check_output_dir(open_parent / "mine")


def test_output_folders_the_engine_makes_are_writable_by_no_one_else(tmp_path):
    old = os.umask(0o002)  # a umask that leaves folders group-writable must not matter
    try:
        out = jobs.check_output_dir(tmp_path / "a" / "b")
        assert store.folder_problem(tmp_path / "a" / "b" / "chunks") is None
        store.save_text("x", tmp_path / "a" / "b" / "bounds" / "t.md")
    finally:
        os.umask(old)
    for folder in (out, out.parent, out / "chunks", out / "bounds"):
        assert not _mode(folder) & 0o022, (folder, oct(_mode(folder)))


def test_a_write_never_follows_a_link_at_its_temporary_name(tmp_path, monkeypatch):
    victim = _victim(tmp_path)
    fixed = uuid.UUID(int=0xABCDEF12 << 96)  # hex[:8] = abcdef12
    monkeypatch.setattr(store.uuid, "uuid4", lambda: fixed)
    target = tmp_path / "out" / "identity.json"
    target.parent.mkdir()
    (target.parent / f".identity.json.{os.getpid()}.abcdef12.tmp").symlink_to(victim)
    with pytest.raises(FileExistsError):
        store.save_text("{}", target)
    assert victim.read_text() == "precious\n"
    assert not target.exists()


@pytest.mark.parametrize("name", ["results.nc", "laps.md", "chunk_00000.nc"])
def test_a_link_planted_at_a_result_is_replaced_not_followed(tmp_path, name):
    victim = _victim(tmp_path)
    target = tmp_path / name
    target.symlink_to(victim)
    store.save_text("new", target)
    assert victim.read_text() == "precious\n"
    assert not target.is_symlink() and target.read_text() == "new"


def test_a_chunk_progress_marker_never_follows_a_link(tmp_path):
    from jaxdrift.sweep import progress

    victim = _victim(tmp_path)
    chunk = tmp_path / "chunk_00003.nc"
    marker = progress.marker_path(chunk)
    (tmp_path / f".{marker.name}.{os.getpid()}").symlink_to(victim)
    progress.write(chunk, 0.5)
    assert victim.read_text() == "precious\n"
    assert progress.read(chunk) == 0.5


def test_an_animation_replaces_a_link_at_its_name_instead_of_writing_through_it(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from jaxdrift.plotting import animate

    victim = _victim(tmp_path)
    target = tmp_path / "animation_laps7.gif"
    target.symlink_to(victim)
    fig, ax = plt.subplots(figsize=(1, 1))
    (line,) = ax.plot([0, 1], [0, 1])
    anim = animation.FuncAnimation(fig, lambda i: (line,), frames=2)
    animate.save_animation(anim, target, fps=2)
    plt.close(fig)
    assert victim.read_bytes() == b"precious\n"
    assert not target.is_symlink() and target.read_bytes()[:3] == b"GIF"
    assert [p.name for p in tmp_path.iterdir()] != [] and not list(tmp_path.glob(".*"))


def test_the_cli_refuses_a_linked_lock_in_one_line(tmp_path, capsys, monkeypatch):
    import jaxdrift.sweep.study as study

    def ran(*args, **kwargs):
        raise AssertionError("the study ran past its lock")

    monkeypatch.setattr(study, "_run", ran)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    monkeypatch.setenv("JAXDRIFT_BOUND", os.environ.get("JAXDRIFT_BOUND", "off"))
    out = tmp_path / "out"
    out.mkdir()
    victim = _victim(tmp_path)
    (out / lock.LOCK_NAME).symlink_to(victim)
    rc = cli.main(
        [
            "sweep",
            "--mu",
            "0.6",
            "--track",
            "stadium",
            "--laps",
            "3",
            "--no-bound",
            "--scheduler",
            "serial",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err  # the estimate's line, then the refusal
    assert rc == 2 and "Traceback" not in err, err
    assert "jaxdrift sweep:" in err.splitlines()[-1] and "symbolic link" in err, err
    assert victim.read_text() == "precious\n"


@root_only
def test_the_cli_refuses_a_foreign_output_folder_before_any_work(tmp_path, capsys, no_work):
    out = tmp_path / "theirs"
    out.mkdir()
    os.chown(out, OTHER_UID, -1)
    for argv in (
        ["run", "--track", "stadium", "--laps", "3", "--no-bound", "--out", str(out)],
        [
            "sweep",
            "--mu",
            "0.6",
            "--track",
            "stadium",
            "--laps",
            "3",
            "--no-bound",
            "--out",
            str(out),
        ],
    ):
        rc = cli.main(argv)
        one_line_refusal(capsys, rc, f"--out '{out}' belongs to uid {OTHER_UID}")


# --- item 4: step_cost.json ---------------------------------------------------------------


def _cost_file(tmp_path, data, mode=0o600):
    path = tmp_path / "cache" / "step_cost.json"
    path.parent.mkdir(mode=0o700, exist_ok=True)
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    path.chmod(mode)
    return path


GOOD = [1.2e-3, 1.4e-3]


@pytest.mark.parametrize(
    "bad",
    [
        [0.0],
        [-1e-3],
        [math.nan],
        [math.inf],
        [1e-12],
        [5e3],
        "fast",
        {"a": 1e-3},
        1e-3,
        [True],
        [None],
        [[1e-3]],
        ["1e-3"],
    ],
)
def test_hostile_step_costs_are_ignored_with_a_warning(tmp_path, bad, capsys):
    path = _cost_file(tmp_path, {"daqp|N=25|B=8": bad, "daqp|N=25|B=16": GOOD})
    data = calibration.load(path)
    assert data == {"daqp|N=25|B=16": GOOD}
    err = capsys.readouterr().err
    assert "warning" in err and str(path) in err and "daqp|N=25|B=8" in err, err
    assert "allowed" in err, err
    # The estimate then stands on the good figures only: no traceback, nothing tiny.
    cost, source = calibration.step_cost("daqp", 25, 8, 1.4e-3, data)
    assert calibration.MIN_STEP_S <= cost <= calibration.MAX_STEP_S
    assert "scaled from N = 25, B = 16" in source


def test_a_mixed_list_keeps_its_plausible_figures(tmp_path, capsys):
    path = _cost_file(tmp_path, {"daqp|N=25|B=8": [1e-3, "x", 0, -2, 2e-3, math.nan, {}]})
    assert calibration.load(path) == {"daqp|N=25|B=8": [1e-3, 2e-3]}
    err = capsys.readouterr().err
    assert "5 of 7" in err and "daqp|N=25|B=8" in err, err


@pytest.mark.parametrize(
    "text",
    ["[1, 2]", '"x"', "not json", "\x00\xff", '{"daqp|N=x|B=8": [1]}', '{"nonsense": [0.001]}'],
)
def test_a_step_cost_file_of_the_wrong_shape_is_ignored(tmp_path, text, capsys):
    path = _cost_file(tmp_path, text)
    assert calibration.load(path) == {}
    assert str(path) in capsys.readouterr().err


def test_calibration_and_the_estimate_agree_with_a_direct_dict():
    # step_cost itself never trusts what it is given: a bad dict is the documented figure.
    for data in (
        {"daqp|N=25|B=16": [0.0]},
        {"daqp|N=25|B=16": "x"},
        {"daqp|N=25|B=16": {"a": 1}},
        {"daqp|N=25|B=16": [1e-3, "x"]},
    ):
        cost, source = calibration.step_cost("daqp", 25, 16, 1.4e-3, data)
        documented = "docs/benchmarks.md" in source
        assert calibration.MIN_STEP_S <= cost and (documented or cost == 1e-3), data


def test_a_step_cost_file_others_can_write_is_ignored(tmp_path, capsys):
    path = _cost_file(tmp_path, {"daqp|N=25|B=16": GOOD}, mode=0o666)
    assert calibration.load(path) == {}
    err = capsys.readouterr().err
    assert "writable by other users" in err and str(path) in err, err
    path.chmod(0o600)
    path.parent.chmod(0o777)  # the folder above: anyone may put their own file in its place
    assert calibration.load(path) == {}
    assert f"the folder {path.parent} above it" in capsys.readouterr().err
    path.parent.chmod(0o700)
    assert calibration.load(path) == {"daqp|N=25|B=16": GOOD}


@root_only
def test_a_step_cost_file_of_another_user_is_ignored(tmp_path, capsys):
    path = _cost_file(tmp_path, {"daqp|N=25|B=16": GOOD}, mode=0o644)
    os.chown(path, OTHER_UID, -1)
    assert calibration.load(path) == {}
    assert f"belongs to uid {OTHER_UID}" in capsys.readouterr().err


def test_record_writes_a_private_file_and_drops_bad_figures(tmp_path, monkeypatch):
    path = _cost_file(tmp_path, {"daqp|N=25|B=8": [0.0, 1e-3], "junk": "x"})
    old = os.umask(0o002)
    try:
        calibration.record({"0": {"steps": 1000, "seconds": 2.0}}, "daqp", {"0": (25, 8)}, path)
    finally:
        os.umask(old)
    assert json.loads(path.read_text()) == {"daqp|N=25|B=8": [1e-3, 2e-3]}
    assert _mode(path) == 0o600
    assert calibration.load(path) == {"daqp|N=25|B=8": [1e-3, 2e-3]}  # trusted when read back
    # A chunk whose figure is implausible (a clock jump) teaches nothing.
    calibration.record({"0": {"steps": 10**9, "seconds": 1e-3}}, "daqp", {"0": (25, 8)}, path)
    assert json.loads(path.read_text()) == {"daqp|N=25|B=8": [1e-3, 2e-3]}


def test_record_writes_nothing_into_a_folder_others_can_write(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    calibration.record(
        {"0": {"steps": 1000, "seconds": 2.0}}, "daqp", {"0": (25, 8)}, shared / "step_cost.json"
    )
    assert not (shared / "step_cost.json").exists()


def test_a_hostile_step_cost_does_not_start_a_long_sweep_unasked(
    tmp_path, capsys, no_work, monkeypatch
):
    # 128 friction values x 12 laps on paper80 with clarabel: hours by the README's figures.
    argv = ["sweep", "--mu", "0.4:1.2:128", "--backend", "clarabel", "--workers", "1",
            "--no-bound", "--out", str(tmp_path / "out")]  # fmt: skip
    for bad in ([1e-12], [0.0], [-1.0], "fast", {"x": 1}, [1e-9, "x", None, 1e9]):
        path = _cost_file(tmp_path, {f"clarabel|N=25|B={b}": bad for b in (1, 8, 16, 64)})
        monkeypatch.setenv(calibration.ENV, str(path))
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err, err
        assert "add --yes" in err.splitlines()[-1], err
        assert "warning" in err, err


# --- item 6: an unsafe bound cache, and failures after the laps ----------------------------


@pytest.fixture
def unsafe_bound_cache(tmp_path, monkeypatch):
    pytest.importorskip("casadi")
    shared = tmp_path / "bound"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("JAXDRIFT_BOUND_CACHE", str(shared))
    monkeypatch.setenv("JAXDRIFT_BOUND", "")  # bounds on, as a user's run has them
    return shared


def test_run_refuses_an_unsafe_bound_cache_before_the_first_step(
    tmp_path, capsys, no_work, unsafe_bound_cache
):
    rc = cli.main(["run", "--track", "stadium", "--laps", "3", "--out", str(tmp_path / "o")])
    one_line_refusal(
        capsys, rc, "jaxdrift run: bound cache", "writable by other users", "JAXDRIFT_BOUND_CACHE"
    )
    import jaxdrift

    with pytest.raises(ValueError, match="bound cache .* writable by other users"):
        jaxdrift.run(track="stadium", laps=3, out=str(tmp_path / "o"), progress=False)


def test_no_bound_runs_without_looking_at_the_bound_cache(
    tmp_path, monkeypatch, unsafe_bound_cache
):
    monkeypatch.setenv("JAXDRIFT_BOUND", "off")
    jobs.check_run_caches()  # nothing to refuse: the cache is not used


@pytest.fixture
def driven():
    """A hand-made 3-lap run (test_metrics) as the driver's result: no simulation."""
    from test_metrics import _synthetic_run

    import jaxdrift

    batch = _synthetic_run(jaxdrift.paper80()).batch
    batch = batch._replace(timings=Timings(advance=0.5, prepare=0.25, steps=420, timed_steps=420))
    return jobs.run_inputs(), batch


def _replay(monkeypatch, driven):
    inputs, run = driven
    monkeypatch.setattr("jaxdrift.sim.driver.run_batch", lambda *a, **k: run)
    monkeypatch.setenv("JAXDRIFT_XLA_CACHE", "off")
    return inputs


@pytest.mark.parametrize(
    "where", ["jaxdrift.bound.gap.attach_run", "jaxdrift.report.main_case.write_run_report"]
)
def test_a_failure_after_the_laps_keeps_them(tmp_path, monkeypatch, driven, where):
    inputs = _replay(monkeypatch, driven)

    def broken(*args, **kwargs):
        raise RuntimeError("broke after the laps")

    monkeypatch.setattr(where, broken)
    out = tmp_path / "out"
    monkeypatch.setattr("jaxdrift.report.main_case.FIGURES", {})
    with pytest.raises(RuntimeError, match="broke after the laps") as err:
        jobs.run_and_report(inputs.vp, inputs.cp, inputs.track, n_laps=3, out_dir=out)
    assert (out / "run.nc").is_file() and (out / "laps.md").is_file()
    ds = store.load_dataset(out / "run.nc")
    assert int(ds["laps_done"]) == 3
    assert "lap" in (out / "laps.md").read_text().lower()
    assert any("laps are saved" in note for note in getattr(err.value, "__notes__", []))


def test_ctrl_c_during_the_bound_keeps_every_lap_unmarked(tmp_path, monkeypatch, driven):
    inputs = _replay(monkeypatch, driven)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("jaxdrift.bound.gap.attach_run", interrupted)
    out = tmp_path / "out"
    res = jobs.run_and_report(
        inputs.vp, inputs.cp, inputs.track, n_laps=3, out_dir=out, on_interrupt="stop"
    )
    assert res["interrupted"] and res["laps_done"] == 3
    assert store.load_dataset(out / "run.nc").attrs["partial"] == 0
    assert "interrupted during the minimum-time bound" in (out / "laps.md").read_text()
    assert [p.name for p in res["paths"]] == ["run.nc", "laps.md"]


def test_a_run_without_failures_writes_its_report_once_complete(tmp_path, monkeypatch, driven):
    inputs = _replay(monkeypatch, driven)
    out = tmp_path / "out"
    monkeypatch.setattr("jaxdrift.report.main_case.FIGURES", {})
    res = jobs.run_and_report(inputs.vp, inputs.cp, inputs.track, n_laps=3, out_dir=out)
    names = {p.name for p in res["paths"]}
    assert {"run.nc", "laps.md", "laps.csv"} <= names
    assert len(res["paths"]) == len(set(res["paths"]))  # each file reported once
    assert "lap_time_bound" in store.load_dataset(out / "run.nc")


# --- item 7: python -m jaxdrift.notebook_data ---------------------------------------------


@pytest.fixture
def no_kernel(monkeypatch):
    import jaxdrift.notebook_data as nd

    def started(*args, **kwargs):
        raise AssertionError("a notebook ran before the input was checked")

    monkeypatch.setattr(nd, "_execute", started, raising=False)
    monkeypatch.setattr(nd, "execute_notebook", started)
    return nd


def test_notebook_data_answers_bad_input_in_one_line(tmp_path, capsys, no_kernel):
    good = tmp_path / "ok.py"
    good.write_text("x = 1\n")
    binary = tmp_path / "bin.py"
    binary.write_bytes(b"\x9e\xff\x00\x81" * 50)
    folder = tmp_path / "dir"
    folder.mkdir()
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    bad_ipynb = tmp_path / "bad.ipynb"
    bad_ipynb.write_text("{not json")
    a_file = tmp_path / "out.txt"
    a_file.write_text("")
    prog = "python -m jaxdrift.notebook_data:"
    cases = [
        ([str(tmp_path / "missing.py")], "no such file"),
        ([str(binary)], "not a text file"),
        ([str(folder)], "is a folder"),
        ([str(text)], "notes.txt"),
        ([str(bad_ipynb)], "bad.ipynb"),
        (["--out", str(a_file), str(good)], "--out"),
        ([str(good), str(tmp_path / "missing.py")], "missing.py"),  # all checked first
        (["--timeout", "0", str(good)], "--timeout 0; allowed: seconds > 0"),
        (["--timeout", "nan", str(good)], "--timeout nan"),
    ]
    for argv, expected in cases:
        rc = no_kernel.main(argv)
        one_line_refusal(capsys, rc, prog, expected)
    assert a_file.read_text() == ""
