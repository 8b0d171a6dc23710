"""Study specs (validation before any work) and resumable storage (kill -9, then resume)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from jaxdrift.sweep.spec import SpecError, load_spec, parse_spec

GOOD = {"name": "t", "kind": "sweep", "sweep": {"mu": [0.6, 0.8]}}


def _with(**over):
    d = {**GOOD, **over}
    return {k: v for k, v in d.items() if v is not None}


@pytest.mark.parametrize(
    "data,match",
    [
        (_with(colour="red"), "unknown key 'colour'"),
        (_with(kind="race"), "kind = 'race'"),
        (_with(laps=2), "laps"),
        (_with(laps="12"), "laps"),
        (_with(bound="yes"), 'bound = .yes.; allowed: true, false, "auto"'),
        (_with(bound=1), "bound = 1"),
        (_with(backend="osqp"), "backend"),
        (_with(sweep={"mu": [0.6, -0.1]}), r"VehicleParams\.mu"),
        (_with(sweep={"grip": [1.0]}), "unknown key 'grip'"),
        (_with(sweep={"method": ["be_lmpc", "drift"]}), "sweep.method"),
        (_with(sweep={"mu": {"linspace": [0.4, 1.2]}}), "sweep.mu.linspace"),
        (_with(sweep={"mu": {"arange": [0.4, 1.2, 3]}}), "sweep.mu"),
        (_with(sweep={"mu": ["a"]}), "sweep.mu"),
        (_with(sweep={}), r"\[sweep\]"),
        (_with(sweep=None), "missing required key 'sweep'"),
        (_with(vehicle={"lambda_x": 1.5}), "lambda_x"),
        (_with(vehicle={"wheels": 4}), r"\[vehicle\] unknown key 'wheels'"),
        (_with(controller={"q_s": -1.0}), "q_s"),
        (_with(detector={"rho_th": 3.0}), "detector.rho_th"),
        (_with(thresholds={"t_d": [0.2, -0.1]}), "thresholds.t_d"),
        (_with(thresholds={"speed": [1.0]}), r"\[thresholds\] unknown key 'speed'"),
        (_with(workers=0), "workers"),
        (_with(chunk_size=0), "chunk_size"),
        (_with(retries=-1), "retries"),
        (_with(retries=True), "retries"),
        (_with(scheduler="tcp://nohost"), "tcp://HOST:PORT"),
        (_with(scheduler="cluster"), "scheduler = 'cluster'"),
        (_with(scheduler=3), "scheduler"),
    ],
)
def test_spec_rejects_bad_input_naming_the_key(data, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(data)


def test_spec_expands_ranges():
    spec = parse_spec(
        _with(
            sweep={"mu": {"linspace": [0.4, 1.2, 33]}, "method": ["grip", "fixed"]},
            thresholds={"rho_th": {"linspace": [0.7, 0.9, 9]}},
        )
    )
    assert len(spec.sweep["mu"]) == 33 and spec.sweep["mu"][-1] == 1.2
    assert spec.n_instances == 66
    assert len(spec.thresholds["rho_th"]) == 9


def test_missing_or_broken_file(tmp_path):
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(bad)


STADIUM = """
name = "stadium"
half_width = 0.75
[[segments]]
length = 4.0
[[segments]]
radius = 1.5
angle_deg = 180.0
[[segments]]
length = 4.0
[[segments]]
radius = 1.5
angle_deg = 180.0
"""


def _spec(tmp_path):
    (tmp_path / "stadium.toml").write_text(STADIUM)
    (tmp_path / "tiny.toml").write_text(
        textwrap.dedent("""
        name = "tiny"
        kind = "sweep"
        track = "stadium.toml"
        laps = 3
        backend = "daqp"
        scheduler = "serial"
        chunk_size = 1
        output = "out"
        [sweep]
        mu = [0.6, 0.8, 1.0]
    """)
    )
    return tmp_path / "tiny.toml"


def test_killed_study_resumes_without_loss_or_duplicates(tmp_path):
    """A real run is killed with SIGKILL after its first chunk; the rerun completes it."""
    spec = _spec(tmp_path)
    cmd = [sys.executable, "-m", "jaxdrift.cli", "study", str(spec), "--out", str(tmp_path / "out")]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    first = tmp_path / "out" / "chunks" / "chunk_00000.nc"
    deadline = time.time() + 240
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert first.exists(), "the first chunk was never written"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    stored = sorted(p.name for p in (tmp_path / "out" / "chunks").glob("*.nc"))
    assert 1 <= len(stored) < 3 and not (tmp_path / "out" / "results.nc").exists()
    mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "out" / "chunks").glob("*.nc")}

    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "resuming" in done.stdout + done.stderr
    for p, t in mtimes.items():  # completed chunks were skipped, not redone
        assert p.stat().st_mtime_ns == t
    from jaxdrift.storage.store import load_dataset

    ds = load_dataset(tmp_path / "out" / "results.nc")
    assert list(ds.mu.values) == [0.6, 0.8, 1.0]
    assert ds.lap_time.shape[:2] == (3, 3)
    assert bool((ds.lap_time > 0).all())
    assert "tiny" in ds.attrs["spec"]

    # the same spec again finds everything stored; a different spec is refused
    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=200)
    assert again.returncode == 0 and "3 of 3 chunks already stored" in again.stdout + again.stderr
    spec.write_text(spec.read_text().replace("laps = 3", "laps = 4"))
    other = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=200)
    assert other.returncode == 2 and "different study spec" in other.stderr


# ---- issue 26 item 14: the smaller ones ----------------------------------------------------


def test_a_spec_reads_its_output_like_its_track_and_its_encoding_is_named(tmp_path, monkeypatch):
    from jaxdrift.sweep.spec import SpecError, load_spec

    folder = tmp_path / "specs"
    folder.mkdir()
    text = (
        'name = "s"\nkind = "sweep"\ntrack = "stadium"\noutput = "out"\n'
        "[controller]\nN = 15\n[sweep]\nmu = [0.6]\n"
    )
    (folder / "s.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    spec = load_spec(folder / "s.toml")
    assert spec.output == folder / "out"  # not ./out: the same study from any folder
    assert spec.controller == {"N": 15}  # a documented field, not an "unknown key"
    (folder / "bom.toml").write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert load_spec(folder / "bom.toml").name == "s"
    (folder / "u16.toml").write_bytes(text.encode("utf-16"))
    with pytest.raises(SpecError, match="UTF-16 text; TOML is UTF-8"):
        load_spec(folder / "u16.toml")


def test_a_foreign_netcdf_is_refused_not_dressed_up(tmp_path):
    import xarray as xr

    from jaxdrift.analysis.dataset import open_dataset
    from jaxdrift.storage import store

    store.save_dataset(xr.Dataset({"temperature": ("time", [1.0, 2.0])}), tmp_path / "f.nc")
    with pytest.raises(ValueError, match="is not a jaxdrift run or study file"):
        open_dataset(tmp_path / "f.nc")


def test_a_run_on_a_track_file_finds_its_track_again(tmp_path):
    import xarray as xr

    from jaxdrift.analysis.study_view import track_of
    from jaxdrift.storage.identity import track_digest
    from jaxdrift.track import load_track

    path = tmp_path / "mine.toml"
    patch = "[[friction]]\ns_start = 1.0\ns_end = 2.0\nmu = {}\n"
    path.write_text('name = "mine"\nbase = "stadium"\n' + patch.format(0.5))
    track = load_track(path)
    run = xr.Dataset(
        attrs={"track": "mine", "track_file": str(path), "track_digest": track_digest(track)}
    )
    assert track_of(run).name == "mine" and track_of(run).fr_mu.tolist() == [0.5]
    path.write_text('name = "mine"\nbase = "stadium"\n' + patch.format(0.4))
    with pytest.raises(ValueError, match="changed since the run"):
        track_of(run)
