"""Nothing lost, nothing silently wrong: a study's identity, its stored chunks, its folder
lock, a full disk, killed parents and the checks made before the first chunk (issue 12).

One small study (a stadium read from a track file, 3 laps, 2 chunks of one instance) is
computed once; most tests work on copies of its output folder, and those that only follow
the study's flow store the reference chunks instead of computing them (``CopyExecutor``).
"""

import csv
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from jaxdrift.storage import identity, store
from jaxdrift.storage.lock import LOCK_NAME, FolderInUse
from jaxdrift.sweep.executors import ProcessExecutor, SchedulerError, SerialExecutor, make_executor
from jaxdrift.sweep.spec import SpecError, load_spec, parse_spec
from jaxdrift.sweep.study import StudyError, run_study, study_tasks
from jaxdrift.sweep.study_parts import unsound

TRACK = """
name = "my_track"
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

SPEC = """
name = "faults"
kind = "sweep"
track = "my_track.toml"
laps = 3
chunk_size = 1
scheduler = "serial"
output = "out"
[sweep]
mu = [0.6, 1.0]
"""


def quiet(*_):
    pass


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The reference study, computed once: ``(root, spec_for, reference)``."""
    root = tmp_path_factory.mktemp("faults")
    (root / "my_track.toml").write_text(TRACK)
    (root / "spec.toml").write_text(SPEC)

    def spec_for(output, **changes):
        spec = load_spec(root / "spec.toml")
        spec.output = Path(output)
        for key, value in changes.items():
            setattr(spec, key, value)
        return spec

    reference = run_study(spec_for(root / "out"), log=quiet, executor=SerialExecutor())
    return root, spec_for, reference


def clone(base, name, parent=None) -> Path:
    """A copy of the reference study's output folder (under ``parent``, default the root)."""
    root = base[0]
    dst = Path(parent or root) / name
    shutil.copytree(root / "out", dst)
    return dst


class NoWork:
    """An executor for studies that must not compute anything."""

    name, cache_dir = "none", None

    def map(self, fn, tasks, on_done, on_failed, log=print):
        raise AssertionError(f"chunks {[t.index for t in tasks]} were computed")


class CopyExecutor:
    """Stores the reference's chunk files instead of computing them (flows, not numbers)."""

    name, cache_dir = "copy", None

    def __init__(self, base):
        self.src, self.calls = base[0] / "out" / "chunks", []

    def map(self, fn, tasks, on_done, on_failed, log=print):
        for task in tasks:
            self.calls.append(task.index)
            shutil.copy(self.src / Path(task.path).name, task.path)
            on_done(task, {})


def same_bits(a, b):
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        assert a[name].equals(b[name]), f"{name} differs"


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.tmp"))


# ---- item 2: the identity holds the track's contents, overrides and versions -------------


def test_an_edited_track_file_is_refused_naming_it_and_recomputed_on_request(base, monkeypatch):
    root, spec_for, reference = base
    out = clone(base, "track_edit")
    moved = root / "moved" / "track.toml"  # the same contents elsewhere: the same study
    moved.parent.mkdir()
    moved.write_text(TRACK)
    monkeypatch.chdir(root)
    log = []
    ds = run_study(spec_for("track_edit", track=str(moved)), log=log.append, executor=NoWork())
    assert "resuming: 2 of 2 chunks already stored" in log
    same_bits(ds, reference)

    moved.write_text(TRACK.replace("length = 4.0", "length = 8.0"))  # 17.42 m -> 25.42 m
    for _ in range(2):  # with every chunk stored, then with one deleted
        with pytest.raises(StudyError, match=f"contents of track '{moved}'"):
            run_study(spec_for("track_edit", track=str(moved)), log=quiet, executor=NoWork())
        store.remove([out / "chunks" / "chunk_00001.nc"])
    assert (out / "chunks" / "chunk_00000.nc").is_file() and (out / "results.nc").is_file()

    log, copier = [], CopyExecutor(base)
    run_study(
        spec_for("track_edit", track=str(moved)), log=log.append, executor=copier, recompute=True
    )
    assert copier.calls == [0, 1]
    assert any(
        line.startswith("recomputing every chunk") and "contents of track" in line for line in log
    )


def test_changed_overrides_and_versions_are_refused_naming_them(base, monkeypatch):
    _, spec_for, _ = base
    out = clone(base, "overrides")
    with pytest.raises(StudyError, match=r"different study spec \(vehicle.m: null -> 3.0\)"):
        run_study(spec_for(out, vehicle={"m": 3.0}), log=quiet, executor=NoWork())
    with pytest.raises(StudyError, match=r"laps: 3 -> 4"):
        run_study(spec_for(out, laps=4), log=quiet, executor=NoWork())
    real = identity.versions
    monkeypatch.setattr(identity, "versions", lambda b: {**real(b), "jax": "0.0.1"})
    with pytest.raises(StudyError, match=r'versions.jax: "[^"]+" -> "0.0.1"'):
        run_study(spec_for(out), log=quiet, executor=NoWork())


def test_the_identity_holds_the_contents_of_every_swept_track(tmp_path):
    from jaxdrift.track import load_track

    path = tmp_path / "swept.toml"
    path.write_text(TRACK)
    spec = parse_spec(
        {"name": "s", "kind": "sweep", "sweep": {"track": ["stadium", str(path)], "mu": [0.8]}}
    )
    before = identity.study_identity(spec, load_track(spec.track), load_track)
    path.write_text(TRACK.replace("length = 4.0", "length = 8.0"))
    after = identity.study_identity(spec, load_track(spec.track), load_track)
    assert before["digest"] != after["digest"]
    changed = identity.changes(before["simulation"], after["simulation"])
    assert len(changed) == 1 and changed[0].startswith(f"swept_tracks.{path}: ")
    tasks = study_tasks(spec, identity=after)
    assert {t.track_digest for t in tasks} == set(after["simulation"]["swept_tracks"].values())


def test_a_worker_refuses_a_track_that_changed_since_the_study_started(base):
    from jaxdrift.sweep.worker import InputChanged, Unrecoverable, guarded, run_chunk

    root, spec_for, _ = base
    task = study_tasks(
        spec_for(root / "unused"),
        identity={"digest": "d", "simulation": {"track": "0123456789abcdef"}},
    )[0]
    with pytest.raises(InputChanged, match="changed since the study started"):
        run_chunk(task)
    assert isinstance(guarded(run_chunk, task), Unrecoverable)  # never retried
    assert not Path(task.path).exists()


# ---- item 3: a stored chunk is trusted only if it opens and matches ----------------------


def test_a_truncated_chunk_is_computed_again_and_said_so(base):
    _, spec_for, reference = base
    out = clone(base, "truncated")
    chunk = out / "chunks" / "chunk_00001.nc"
    os.truncate(chunk, chunk.stat().st_size // 2)
    log = []
    ds = run_study(spec_for(out), log=log.append, executor=SerialExecutor())
    assert any(line.startswith("chunk 1: the stored file does not open") for line in log), log
    assert "resuming: 1 of 2 chunks already stored" in log
    same_bits(ds, reference)


def test_a_chunk_of_other_instances_or_another_identity_is_not_trusted(base):
    _, spec_for, _ = base
    out = clone(base, "swapped")
    spec = spec_for(out)
    digest = json.loads((out / "identity.json").read_text())["digest"]
    tasks = study_tasks(spec, identity={"digest": digest, "simulation": {"track": ""}})
    assert [unsound(t) for t in tasks] == [None, None]
    shutil.copy(out / "chunks" / "chunk_00000.nc", out / "chunks" / "chunk_00001.nc")
    assert unsound(tasks[1]) == "holds instances [0], not [1]"
    other = study_tasks(spec, identity={"digest": "elsewhere", "simulation": {"track": ""}})
    assert "another study identity" in unsound(other[0])


# ---- item 7: a full disk -------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MB tmpfs (needs root; skipped otherwise), unmounted after the test."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs to fill ({done.stderr.strip() or 'not root'})")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(disk: Path, leave: int) -> None:
    """Leave about ``leave`` bytes free on ``disk`` (less than a page more)."""
    with open(disk / f"filler{time.time_ns()}", "wb") as f:
        size = store.free_bytes(disk) - leave
        while size > 0:
            try:
                os.posix_fallocate(f.fileno(), 0, size)
                break
            except OSError:  # the last page can be taken by the file's own accounting
                size -= 4096
    assert store.free_bytes(disk) < leave + 8192


def test_a_full_disk_stops_the_study_at_once_and_keeps_what_was_stored(base, small_disk):
    _, spec_for, _ = base
    out = clone(base, "out", parent=small_disk)
    size = (out / "chunks" / "chunk_00001.nc").stat().st_size
    store.remove([out / "chunks" / "chunk_00001.nc", out / "results.nc"])
    kept = (out / "chunks" / "chunk_00000.nc").read_bytes()
    fill(small_disk, leave=size // 2)
    log = []
    with pytest.raises(StudyError, match=r"stopped: .*No space left on device: .* needed"):
        run_study(spec_for(out), log=log.append, executor=SerialExecutor(retries=2))
    assert not any("retrying" in line for line in log), log  # computed once, not three times
    assert (out / "chunks" / "chunk_00000.nc").read_bytes() == kept
    assert not (out / "chunks" / "chunk_00001.nc").exists()
    assert temporaries(small_disk) == []
    failed = json.loads((out / "failed.json").read_text())
    assert list(failed) == ["1"] and "No space left" in failed["1"]["error"]


def test_a_full_disk_while_exporting_keeps_the_old_results(base, small_disk, monkeypatch):
    _, spec_for, _ = base
    out = clone(base, "out", parent=small_disk)
    results = (out / "results.nc").read_bytes()
    fill(small_disk, leave=len(results) // 2)
    with pytest.raises(StudyError, match=r"cannot write .*results.nc.*No space left on device"):
        run_study(spec_for(out), log=quiet, executor=NoWork())
    assert (out / "results.nc").read_bytes() == results
    assert temporaries(small_disk) == []
    # A file system that claims room it does not have: the write itself fails, cleanly.
    with monkeypatch.context() as m:
        m.setattr(store, "free_bytes", lambda folder: 1 << 40)
        with pytest.raises(StudyError, match=r"cannot write .*results.nc.*No space left"):
            run_study(spec_for(out), log=quiet, executor=NoWork())
    assert (out / "results.nc").read_bytes() == results
    assert temporaries(small_disk) == []

    assert not (out / "failed.json").exists()  # the study succeeded: nothing failed
    fill(small_disk, leave=0)  # not a byte left: refused before anything is rewritten
    with pytest.raises(StudyError, match="No space left on device"):
        run_study(spec_for(out), log=quiet, executor=NoWork())
    assert not (out / "failed.json").exists()
    assert (out / "results.nc").read_bytes() == results
    assert temporaries(small_disk) == []


def test_a_read_only_output_is_refused_before_any_work(base, small_disk):
    _, spec_for, _ = base
    (small_disk / "out" / "chunks").mkdir(parents=True)
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    with pytest.raises(SpecError, match="is not writable"):
        run_study(spec_for(small_disk / "out"), log=quiet, executor=NoWork())


@dataclass(frozen=True)
class MarkedTask:
    index: int
    marker: str
    cache_dir: str | None = None

    @property
    def key(self) -> str:
        return f"marked-chunk-{self.index}"


def no_space_on_1(task: MarkedTask) -> dict:
    """Chunk 1 meets a full disk; every try of every chunk leaves a marker."""
    Path(task.marker, f"try{task.index}.{time.time_ns()}").write_text("")
    if task.index == 1:
        raise OSError(errno.ENOSPC, "No space left on device", "chunk_00001.nc")
    return {"index": task.index}


def test_the_processes_executor_never_retries_a_full_disk(tmp_path):
    tasks = [MarkedTask(i, str(tmp_path)) for i in range(4)]
    done, failed, log = {}, {}, []
    stopped = ProcessExecutor(workers=1, retries=2).map(
        no_space_on_1,
        tasks,
        lambda t, s: done.__setitem__(t.index, s),
        lambda t, e: failed.__setitem__(t.index, e),
        log=log.append,
    )
    tries = sorted(p.name.split(".")[0] for p in tmp_path.glob("try*"))
    assert tries == ["try0", "try1"]  # chunk 1 once; chunks 2 and 3 never started
    assert sorted(done) == [0] and list(failed) == [1]
    assert "No space left on device" in stopped and "No space" in failed[1]
    assert not any("retrying" in line for line in log)


def test_temporary_files_of_an_interrupted_write_are_removed_on_the_next_start(base):
    _, spec_for, _ = base
    out = clone(base, "debris")
    debris = [out / "chunks" / ".chunk_00001.nc.4242.0badf00d.tmp",
              out / ".results.nc.4242.deadbeef.tmp"]  # fmt: skip
    for path in debris:
        path.write_bytes(b"half a file")
    log = []
    run_study(spec_for(out), log=log.append, executor=NoWork())
    assert temporaries(out) == []
    assert sum(line.startswith("removed .") for line in log) == 2


# ---- item 8: workers end with their parent -----------------------------------------------


def _tracker(proc) -> bool:
    """multiprocessing's resource tracker (it ends with its pipe, not our concern here)."""
    try:
        return "resource_tracker" in " ".join(proc.cmdline())
    except Exception:  # noqa: BLE001  (gone already)
        return True


def test_workers_end_when_the_study_is_killed(base, tmp_path):
    psutil = pytest.importorskip("psutil")
    root = base[0]
    spec = tmp_path / "spec.toml"
    text = SPEC.replace('"my_track.toml"', f'"{root / "my_track.toml"}"')
    spec.write_text(text.replace('scheduler = "serial"', 'scheduler = "processes"\nworkers = 2'))
    env = {**os.environ, "JAXDRIFT_XLA_CACHE": "off", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "jaxdrift.cli", "study", str(spec)]
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    study = psutil.Process(proc.pid)
    workers = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            workers = [p for p in study.children(recursive=True) if not _tracker(p)]
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        assert len(workers) >= 2, "the study never started its two workers"
        time.sleep(1.0)  # let them get past their start-up
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        gone, alive = psutil.wait_procs(workers, timeout=10)
        alive = [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]
        assert not alive, f"workers {[p.pid for p in alive]} outlived their study"
    finally:
        for p in workers:
            if p.is_running():
                p.kill()
        if proc.poll() is None:
            proc.kill()


# ---- item 9: one study per folder --------------------------------------------------------

HOLD = """
import sys, time
from jaxdrift.storage.lock import acquire
acquire(sys.argv[1])
print("held", flush=True)
time.sleep(120)
"""


def test_a_second_study_on_the_folder_is_refused_and_a_stale_lock_is_taken_over(base):
    _, spec_for, reference = base
    out = clone(base, "locked")
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUse, match=rf"in use by another study \(pid {holder.pid} on "):
            run_study(spec_for(out), log=quiet, executor=NoWork())
    finally:
        holder.kill()  # as kill -9 would: its lock file stays behind
        holder.wait()
    assert str(holder.pid) in (out / LOCK_NAME).read_text()
    log = []
    ds = run_study(spec_for(out), log=log.append, executor=NoWork())
    assert any("stale lock" in line and str(holder.pid) in line for line in log), log
    assert not (out / LOCK_NAME).exists()
    same_bits(ds, reference)


# ---- item 10: no false refusals ----------------------------------------------------------


def test_report_only_changes_reuse_every_chunk_and_rewrite_the_results(base):
    _, spec_for, reference = base
    out = clone(base, "report_only")
    spec = spec_for(
        out, kind="reachability", thresholds={"rho_th": [0.7, 0.8]}, reachability={"v_att": 3.1}
    )
    log = []
    ds = run_study(spec, log=log.append, executor=NoWork())
    note = next(line for line in log if line.startswith("only report settings changed"))
    assert "kind" in note and "thresholds" in note and "reachability" in note
    same_bits(ds, reference)
    assert json.loads(ds.attrs["spec"])["thresholds"] == {"rho_th": [0.7, 0.8]}


def test_a_folder_with_nothing_stored_takes_another_spec(base):
    _, spec_for, _ = base
    out = clone(base, "failed_run")
    store.remove([*(out / "chunks").glob("*.nc"), out / "results.nc"])
    copier, log = CopyExecutor(base), []
    run_study(spec_for(out, laps=4), log=log.append, executor=copier)
    assert copier.calls == [0, 1]
    assert any("nothing is stored for its earlier spec" in line for line in log)


# ---- item 11: a re-export keeps the record of where the chunks ran -----------------------


def test_a_reexport_keeps_chunk_runs_and_wall_time(base):
    _, spec_for, reference = base
    out = clone(base, "reexport")
    ds = run_study(spec_for(out), log=quiet, executor=NoWork())
    runs = json.loads(ds.attrs["chunk_runs"])
    assert sorted(runs) == ["0", "1"] and all(r["seconds"] > 0 for r in runs.values())
    assert ds.attrs["chunk_runs"] == reference.attrs["chunk_runs"]
    assert ds.attrs["wall_time_s"] == reference.attrs["wall_time_s"] > 0
    assert ds.attrs["executor"] == "serial"
    # Issue 26 item 14: exported again from the chunks alone, it keeps them too.
    store.remove([out / "results.nc"])
    again = run_study(spec_for(out), log=quiet, executor=NoWork())
    assert again.attrs["wall_time_s"] == reference.attrs["wall_time_s"] > 0
    assert again.attrs["executor"] == "serial"


# ---- item 12: everything a study needs is checked before the first chunk -----------------


def test_output_and_track_are_checked_before_the_first_chunk(base, tmp_path):
    root, spec_for, _ = base
    (tmp_path / "a_file").write_text("")
    with pytest.raises(SpecError, match="is a file, not a folder"):
        run_study(spec_for(tmp_path / "a_file"), log=quiet, executor=NoWork())
    with pytest.raises(SpecError, match="track: .*neither a known track"):
        run_study(
            spec_for(tmp_path / "o1", track=str(tmp_path / "gone.toml")),
            log=quiet,
            executor=NoWork(),
        )
    open_track = tmp_path / "open.toml"
    open_track.write_text(TRACK.replace("angle_deg = 180.0", "angle_deg = 170.0", 1))
    with pytest.raises(SpecError, match="track: .*does not close"):
        run_study(spec_for(tmp_path / "o2", track=str(open_track)), log=quiet, executor=NoWork())


@pytest.mark.parametrize(
    "section,match",
    [
        ({"colour": 1}, r"\[reachability\] unknown key 'colour'"),
        ({"v_att": "fast"}, r"reachability.v_att: 'fast' is not a finite number"),
        ({"v_att": [2.0, 3.0]}, "reachability.v_att: expected one number"),
        ({"mu": [0.8]}, "reachability.mu: an axis needs two values"),
        ({"kappa_max": -1.0}, "reachability.kappa_max: values must be positive"),
        ({"v_range": {"linspace": [0.0, 4.0, 5]}}, "reachability.v_range: values must be positive"),
    ],
)
def test_reachability_section_is_validated(section, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(
            {"name": "r", "kind": "reachability", "sweep": {"mu": [0.8]}, "reachability": section}
        )


def test_a_bad_worker_count_in_the_environment_is_named(monkeypatch):
    monkeypatch.setenv("JAXDRIFT_WORKERS", "abc")
    with pytest.raises(SchedulerError, match="JAXDRIFT_WORKERS = 'abc'"):
        make_executor("processes")
    with pytest.raises(SpecError, match="JAXDRIFT_WORKERS = 'abc'"):
        parse_spec({"name": "w", "kind": "sweep", "sweep": {"mu": [0.8]}, "scheduler": "local"})
    assert make_executor("serial").name == "serial"


def test_study_spec_file_example_still_parses():
    spec = load_spec(Path(__file__).parents[1] / "studies" / "reachability.toml")
    assert spec.reachability["v_att"] == 2.9 and len(spec.reachability["v_range"]) == 71
    assert np.isclose(spec.reachability["mu"][-1], 1.4)


# ---- issue 26 item 3: a stored chunk carries the checksum of its data --------------------


def flip_one_bit(path: Path, name: str) -> None:
    """Flip one mantissa bit of the first value of variable ``name``, in place (the file
    still opens, as a bit flipped on disk would)."""
    import h5py

    with h5py.File(path, "r+") as f:
        values = f[name][...]
        bits = values.reshape(-1).view(np.uint64)
        bits[0] ^= np.uint64(1) << np.uint64(40)
        f[name][...] = values


def test_a_chunk_whose_data_changed_on_disk_is_computed_again_and_said_so(base):
    _, spec_for, reference = base
    out = clone(base, "bitflip")
    chunk = out / "chunks" / "chunk_00001.nc"
    flip_one_bit(chunk, "lap_time")
    assert (
        store.load_dataset(chunk)["lap_time"].values.ravel()[0]
        != reference["lap_time"].sel(mu=1.0).values[0]
    )
    copier, log = CopyExecutor(base), []
    ds = run_study(spec_for(out), log=log.append, executor=copier)
    assert copier.calls == [1]
    assert any(
        line.startswith("chunk 1: the stored file does not match its checksum") for line in log
    ), log
    same_bits(ds, reference)
    assert "data_sha256" not in ds.attrs  # results.nc is no part; no stale digest in it


def test_a_chunk_without_a_checksum_is_not_trusted(base):
    _, spec_for, _ = base
    out = clone(base, "no_checksum")
    chunk = out / "chunks" / "chunk_00000.nc"
    ds = store.load_dataset(chunk)
    del ds.attrs["data_sha256"]
    store.save_dataset(ds, chunk)
    spec = spec_for(out)
    digest = json.loads((out / "identity.json").read_text())["digest"]
    task = study_tasks(spec, identity={"digest": digest, "simulation": {"track": ""}})[0]
    assert unsound(task) == "carries no checksum (written by an earlier version)"


def test_the_data_digest_survives_a_round_trip_and_sees_one_bit(base, tmp_path):
    _, _, reference = base
    path = store.save_checked(reference, tmp_path / "r.nc")
    back = store.load_dataset(path)
    assert store.checksum_problem(back) is None
    assert store.data_digest(back) == store.data_digest(reference)
    flip_one_bit(path, "beta")
    assert "does not match" in store.checksum_problem(store.load_dataset(path))


# ---- issue 26 item 4: the engine's source is part of a study's identity ------------------


def test_an_edited_engine_is_refused_on_resume_naming_it(base, monkeypatch):
    _, spec_for, _ = base
    out = clone(base, "edited_engine")
    monkeypatch.setattr(identity, "engine_digest", lambda: "0123456789abcdef")
    with pytest.raises(
        StudyError,
        match=r'versions.jaxdrift_source: "[0-9a-f]{16}" -> '
        r'"0123456789abcdef"',
    ):
        run_study(spec_for(out), log=quiet, executor=NoWork())


def test_the_engine_digest_follows_engine_files_and_not_report_files(tmp_path):
    import jaxdrift

    pkg = tmp_path / "jaxdrift"
    shutil.copytree(
        Path(jaxdrift.__file__).parent, pkg, ignore=shutil.ignore_patterns("__pycache__")
    )
    before = identity.engine_digest(str(pkg))
    assert before == identity.engine_digest.__wrapped__(None)  # the copy is this engine
    # a report, a command-line handler and the grammar never reach a chunk
    for rel in ("report/tables.py", "cli/run.py", "commands.py"):
        edited = pkg / rel
        edited.write_text(edited.read_text() + "\n# not the engine\n")
    assert identity.engine_digest.__wrapped__(str(pkg)) == before
    params = pkg / "vehicle" / "params.py"  # the default friction: an engine change
    assert "_f(0.6)" in params.read_text()
    params.write_text(params.read_text().replace("_f(0.6)", "_f(0.61)", 1))
    assert identity.engine_digest.__wrapped__(str(pkg)) != before


# ---- issue 26 item 6: a swept detector threshold reaches the tables -----------------------

LOW = {"beta_th": 0.5, "r_th": 0.05, "rho_th": 0.05, "t_d": 0.05}  # a follower lap "drifts"


def detector_grid(reference):
    """The reference laps over the axes detector.rho_th = [0.05, 0.95] and
    detector.beta_th_deg = [0.5, 10] (r_th, t_d fixed low in the spec): what a study with
    those axes stores, since a detector axis only relabels."""
    import xarray as xr

    rho = xr.concat([reference, reference], dim="detector.rho_th")
    rho = rho.assign_coords({"detector.rho_th": [0.05, 0.95]})
    ds = xr.concat([rho, rho], dim="detector.beta_th_deg")
    ds = ds.assign_coords({"detector.beta_th_deg": [0.5, 10.0]})
    ds = ds.transpose("mu", "detector.rho_th", "detector.beta_th_deg", "lap", "step")
    ds.attrs["swept"] = "mu,detector.rho_th,detector.beta_th_deg"
    return ds


def test_reports_label_each_cell_at_its_own_detector_thresholds(base, tmp_path):
    from jaxdrift.analysis.dataset import relabel
    from jaxdrift.analysis.study_view import StudyView
    from jaxdrift.report import sweep as sweep_report

    _, spec_for, reference = base
    ds = detector_grid(reference)
    spec = spec_for(tmp_path / "det", detector={"r_th": LOW["r_th"], "t_d": LOW["t_d"]})
    spec.sweep = {"mu": [0.6, 1.0], "detector.rho_th": [0.05, 0.95],
                  "detector.beta_th_deg": [0.5, 10.0]}  # fmt: skip
    view = StudyView(ds, spec)
    want = (
        relabel(
            reference, beta_th=[0.5, 10.0], r_th=LOW["r_th"], rho_th=[0.05, 0.95], t_d=LOW["t_d"]
        )["first_drift_lap"]
        .transpose("mu", "rho_th", "beta_th")
        .values
    )
    np.testing.assert_array_equal(view.first, want)
    assert want.max() >= 1 and want.min() == -1  # the cells differ: the test can fail
    # Through the tables: the terminal summary and each split's summary file.
    lines = sweep_report.summary_text(spec, ds).splitlines()[2:]
    shown = {tuple(map(float, line.split()[:3])): line.split()[3] for line in lines}
    sweep_report.write(spec, ds, tmp_path)
    for i, mu in enumerate((0.6, 1.0)):
        for j, rho in enumerate((0.05, 0.95)):
            for k, beta in enumerate((0.5, 10.0)):
                first = str(want[i, j, k]) if want[i, j, k] >= 0 else "-"
                assert shown[(mu, rho, beta)] == first, lines
                name = f"sweep_summary_detector_rho_th{rho:g}_detector_beta_th_deg{beta:g}"
                with open(tmp_path / f"{name.replace('.', 'p')}.csv") as f:
                    rows = list(csv.DictReader(f))
                row = next(r for r in rows if float(r["mu"]) == mu)
                assert row["first drift lap"] == first.replace("-", "")


# ---- issue 26 item 8: storage failures are one line, never a traceback -------------------


def test_a_full_disk_while_drawing_the_report_is_one_line(base, small_disk, capsys, monkeypatch):
    from jaxdrift import cli

    root, _, _ = base
    out = clone(base, "out", parent=small_disk)
    monkeypatch.setenv("JAXDRIFT_BOUND", "off")
    # room for results.nc (exported afresh) and the tables, not for the figures
    size = (out / "results.nc").stat().st_size
    store.remove([out / "results.nc"])
    fill(small_disk, leave=size + 30_000)
    rc = cli.main(["study", str(root / "spec.toml"), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert not any("Traceback" in line for line in err), err
    assert err[-1].startswith("jaxdrift study: No space left on device") and ".png" in err[-1]
    assert temporaries(small_disk) == []


class ReadOnlyMidway:
    """Starts the first chunk (its progress marker written), then the chunks folder
    becomes read-only (a read-only bind mount of itself) and the chunk's write fails."""

    name, cache_dir = "ro", None

    def map(self, fn, tasks, on_done, on_failed, log=print):
        from jaxdrift.sweep import progress

        progress.write(tasks[0].path, 0.5)
        chunks = str(Path(tasks[0].path).parent)
        subprocess.run(["mount", "--bind", chunks, chunks], check=True)
        subprocess.run(["mount", "-o", "remount,bind,ro", chunks], check=True)
        return "[Errno 30] Read-only file system: 'chunk_00001.nc'"


def test_a_folder_made_read_only_midway_says_stopped(base, small_disk):
    _, spec_for, _ = base
    out = clone(base, "out", parent=small_disk)
    store.remove([out / "chunks" / "chunk_00001.nc"])
    try:
        with pytest.raises(StudyError, match=r"^stopped: \[Errno 30\] Read-only file system"):
            run_study(spec_for(out), log=quiet, executor=ReadOnlyMidway())
    finally:
        subprocess.run(["umount", str(out / "chunks")], check=False)


def test_a_lock_file_that_is_a_folder_is_named(base):
    _, spec_for, _ = base
    out = clone(base, "lock_folder")
    (out / LOCK_NAME).mkdir()
    with pytest.raises(FolderInUse, match="is a folder, not the study's lock file; remove it"):
        run_study(spec_for(out), log=quiet, executor=NoWork())


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["bound", "--mu", "0.8", "--track", "stadium", "--out", "FILE"], ["--out", "is a file"]),
        (
            ["bound", "--mu", "0.8", "--track", "stadium", "--mesh", "100000000"],
            ["--mesh 100000000", "allowed: 8 to 5000"],
        ),
        (
            ["sweep", "--mu", "0.6", "--track", "stadium", "--laps", "3", "--out", "/"],
            ["root of the file system"],
        ),
        (
            [
                "sweep",
                "--mu",
                "0.6",
                "--track",
                "stadium",
                "--laps",
                "3",
                "--set",
                "controller.N=100000",
            ],
            ["controller.N", "integer in [2, 200]"],
        ),
        (["sweep", "--mu", "1e6", "--track", "stadium", "--laps", "3"], ["mu", "(0, 3]"]),
        (["run", "--mu", "1e6", "--laps", "3"], ["mu", "(0, 3]"]),
    ],
)
def test_unbounded_or_unusable_inputs_are_refused_in_one_line(
    argv, words, tmp_path, capsys, monkeypatch
):
    from jaxdrift import cli

    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("")
    t0 = time.perf_counter()
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words), err
    assert time.perf_counter() - t0 < 10  # refused, not solved or driven first


def test_a_friction_patch_past_the_physical_range_is_refused():
    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track import friction, stadium

    with pytest.raises(ValueError, match=r"allowed: friction in \(0, 3\]"):
        friction.attach(stadium(), [(0.0, 5.0, 1e6)])
    with pytest.raises(ValueError, match=r"VehicleParams.mu = .*allowed"):
        VehicleParams(mu=1e6)
    with pytest.raises(ValueError, match=r"ControllerParams.N = 100000; allowed: integer in"):
        ControllerParams(N=100000)
