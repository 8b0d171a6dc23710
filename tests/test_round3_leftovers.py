"""Issue 41 item 8, its last two: a rejected part file of a continuously batched chunk is
named in the log before it is computed again, and Ctrl-C of a ``local:N`` study ends in
the engine's one line, without worker tracebacks, keeping what is stored for the resume."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]


# ---- a rejected part file is named before it is computed again ---------------------------


def _stand_in_chunk(lap_time: float, asked: list, interrupt: bool = False):
    """A stand-in for ``simulate_chunk``: each instance answered with laps of ``lap_time``
    s and handed to ``on_instance`` as the engine's continuous batching does (``asked``
    collects the instances it was given); with ``interrupt``, a Ctrl-C after the last one,
    before the worker writes the chunk."""
    from jaxdrift.sweep.run import combine_chunks

    def simulate(names, rows, instances, track, laps, *args, on_instance=None, **kw):
        asked.extend(instances)
        parts = []
        for row, i in zip(rows, instances, strict=True):
            part = xr.Dataset(
                {
                    "first_drift_lap": ("instance", [-1]),
                    "failure": ("instance", [0]),
                    "laps_done": ("instance", [laps]),
                    "lap_time": (("instance", "lap"), np.full((1, laps), lap_time)),
                    "valid": (("instance", "lap", "step"), np.ones((1, laps, 2), bool)),
                },
                coords={
                    "instance": [i],
                    "lap": np.arange(1, laps + 1),
                    "step": [0, 1],
                    **{n: ("instance", [row[j]]) for j, n in enumerate(names)},
                },
            )
            on_instance(part)
            parts.append(part)
        if interrupt:
            raise KeyboardInterrupt
        return combine_chunks(parts), 0

    return simulate


def test_a_tampered_or_unreadable_part_is_named_and_computed_again(tmp_path, monkeypatch):
    """A continuously batched chunk interrupted after storing its instances: a part whose
    data changed and one that does not open are each named in the study's log, with the
    reason, before the chunk runs; only those two are computed again."""
    from jaxdrift.storage import store
    from jaxdrift.sweep import chunk
    from jaxdrift.sweep.executors import SerialExecutor
    from jaxdrift.sweep.spec import parse_spec
    from jaxdrift.sweep.study import run_study
    from jaxdrift.sweep.worker import parts_folder

    spec = parse_spec(
        {
            "name": "parts",
            "kind": "sweep",
            "track": "stadium",
            "laps": 3,
            "bound": False,
            "output": str(tmp_path / "out"),
            "slots": 2,
            "chunk_size": 3,
            "sweep": {"mu": [0.6, 0.8, 1.0]},
        }
    )
    first: list = []
    monkeypatch.setattr(chunk, "simulate_chunk", _stand_in_chunk(5.0, first, interrupt=True))
    with pytest.raises(KeyboardInterrupt):
        run_study(spec, log=lambda *a: None, executor=SerialExecutor())
    parts = parts_folder(tmp_path / "out" / "chunks" / "chunk_00000.nc")
    assert first == [0, 1, 2] and len(list(parts.glob("instance_*.nc"))) == 3

    changed = store.load_dataset(parts / "instance_000001.nc")
    changed["lap_time"][:] = 4.0  # the stored checksum stays that of the 5 s laps
    store.save_dataset(changed, parts / "instance_000001.nc")
    (parts / "instance_000002.nc").write_bytes(b"not a netCDF file")

    again, log = [], []
    monkeypatch.setattr(chunk, "simulate_chunk", _stand_in_chunk(7.0, again))
    ds = run_study(spec, log=log.append, executor=SerialExecutor())
    said = [line for line in log if "stored part" in line]
    assert said[0] == (
        "chunk 0: the stored part chunks/chunk_00000.parts/instance_000001.nc does not match "
        "its checksum (its data changed after it was written); computing it again"
    ), log
    assert said[1].startswith(
        "chunk 0: the stored part chunks/chunk_00000.parts/instance_000002.nc does not open ("
    ), log
    assert said[1].endswith("); computing it again") and len(said) == 2, log
    assert again == [1, 2]  # the sound part was used, the two others computed again
    np.testing.assert_array_equal(ds["lap_time"].sel(lap=1).values, [5.0, 7.0, 7.0])
    assert not parts.exists()


# ---- Ctrl-C of local:N --------------------------------------------------------------------

N_CHUNKS = 4  # one instance each, on 2 workers: some are stored before others start

SPEC = textwrap.dedent(f"""
    name = "ctrl_c"
    kind = "sweep"
    track = "stadium"
    laps = 3
    bound = false
    chunk_size = 1
    scheduler = "local:2"
    output = "out"

    [sweep]
    mu = {[0.6, 0.7, 0.8, 0.9][:N_CHUNKS]}
""")


def _study(tmp_path, xla_cache, press=None, timeout=300):
    """``jaxdrift study`` of :data:`SPEC` in a session of its own, as a terminal runs it;
    ``press(pgid)`` says when to send SIGINT to its process group (a terminal's Ctrl-C: the
    workers get it too). Returns ``(exit status, stdout, stderr, the pids left in its
    group)``."""
    (tmp_path / "spec.toml").write_text(SPEC)
    # This checkout, whatever the installed package points to; the session's XLA cache, so
    # the engine compiles once for the run and its resume.
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": path, "PYTHONUNBUFFERED": "1"}
    if xla_cache:
        env["JAXDRIFT_XLA_CACHE"] = str(xla_cache)
    said, log = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    cmd = [sys.executable, "-m", "jaxdrift.cli", "study", "spec.toml", "--yes"]
    with said.open("wb") as stdout, log.open("wb") as stderr:
        # A shell's background job (and so a test run from one) ignores SIGINT, and an
        # ignored SIGINT is inherited: the study must start with the default, as in a terminal.
        proc = subprocess.Popen(
            cmd,
            cwd=tmp_path,
            env=env,
            stdout=stdout,
            stderr=stderr,
            start_new_session=True,
            preexec_fn=_default_sigint,
        )
        try:
            deadline = time.time() + timeout
            while press and proc.poll() is None and time.time() < deadline:
                if press(proc.pid):
                    os.killpg(proc.pid, signal.SIGINT)
                    break
                time.sleep(0.05)
            proc.wait(max(1.0, deadline - time.time()))
            left = _group(proc.pid, wait_s=10.0)
        finally:
            if proc.poll() is None or _group(proc.pid):
                os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, said.read_text(), log.read_text(), left


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _group(pgid: int, wait_s: float = 0.0, command: str = "") -> list[int]:
    """The live processes of process group ``pgid`` (zombies not counted) whose command line
    holds ``command``, after waiting up to ``wait_s`` for them to end."""
    deadline = time.time() + wait_s
    while True:
        left = []
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    # pid (comm) state ppid pgrp ...: comm may hold spaces, so split after it
                    fields = (entry / "stat").read_text().rpartition(")")[2].split()
                    line = (entry / "cmdline").read_bytes().decode(errors="replace")
                except OSError:
                    continue
                if int(fields[2]) == pgid and fields[0] != "Z" and command in line:
                    left.append(int(entry.name))
        if not left or time.time() >= deadline:
            return left
        time.sleep(0.1)


def _quiet(stderr: str, rc: int) -> None:
    """What a user sees of the stop: exit 130, the engine's one line last, and nothing from
    the workers or the cluster's teardown (no traceback, no record of Dask's loggers)."""
    assert rc == 130, stderr
    for noise in ("Traceback", "KeyboardInterrupt", "Exception ignored", "distributed."):
        assert noise not in stderr, stderr
    assert stderr.rstrip().splitlines()[-1].startswith("jaxdrift study: interrupted; "), stderr


# 140-210 s on 2 shared cores (both workers compile the engine, then the resume runs the
# rest and writes the report); the start-up test below is its twin in the default suite.
@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc")
def test_ctrl_c_of_a_local_cluster_keeps_what_is_stored_and_the_resume_completes(
    tmp_path, xla_cache
):
    """Ctrl-C once a chunk is stored: the study stops at once in one line, no worker
    outlives it, and the same command then computes only the chunks that were not stored."""
    pytest.importorskip("distributed")
    chunks = tmp_path / "out" / "chunks"
    rc, _, stderr, left = _study(
        tmp_path, xla_cache, press=lambda _: any(chunks.glob("chunk_*.nc"))
    )
    _quiet(stderr, rc)
    assert not left, left
    stored = {p.name: p.stat().st_mtime_ns for p in chunks.glob("chunk_*.nc")}
    assert 1 <= len(stored) < N_CHUNKS, stored  # the rest were in flight or queued

    rc, stdout, stderr, _ = _study(tmp_path, xla_cache)
    assert rc == 0, stderr
    assert f"resuming: {len(stored)} of {N_CHUNKS} chunks already stored" in stdout + stderr
    assert {n: (chunks / n).stat().st_mtime_ns for n in stored} == stored  # not recomputed
    ds = xr.open_dataset(tmp_path / "out" / "results.nc")
    with ds:  # on the swept axis, every value driven to the end
        assert ds["mu"].values.tolist() == [0.6, 0.7, 0.8, 0.9][:N_CHUNKS]
        assert (ds["laps_done"].values == 3).all()


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc")
def test_ctrl_c_while_the_local_cluster_starts_is_heard(tmp_path, xla_cache):
    """Ctrl-C as soon as the workers' processes exist (they are still importing): the study
    stops once they are up, in the same one line, instead of a worker dying of it mid-import
    or the interrupt being lost and the study running on."""
    pytest.importorskip("distributed")
    # The workers' command line, not the resource tracker's (which ignores the signal).
    workers = "from multiprocessing.spawn import spawn_main"
    rc, stdout, stderr, left = _study(
        tmp_path, xla_cache, press=lambda pgid: _group(pgid, command=workers)
    )
    _quiet(stderr, rc)
    assert "dask: 2 workers" not in stdout, stdout  # stopped before the first chunk was sent
    assert not left, left
    assert not any((tmp_path / "out" / "chunks").glob("chunk_*.nc")), stdout


def test_the_interrupt_line_counts_stored_instances_of_unfinished_chunks(tmp_path):
    """A chunk run with slots stores its instances one by one: after a Ctrl-C they are kept
    and resumed, so the line must count them too, not say '0 chunks'."""
    from jaxdrift.commands import stored_work

    chunks = tmp_path / "chunks"
    (chunks / "chunk_00001.parts").mkdir(parents=True)
    assert stored_work(tmp_path) == "0 chunks stored"
    (chunks / "chunk_00000.nc").write_bytes(b"")
    assert stored_work(tmp_path) == "1 chunk stored"
    for i in (3, 4):
        (chunks / "chunk_00001.parts" / f"instance_00000{i}.nc").write_bytes(b"")
    assert stored_work(tmp_path) == "1 chunk stored and 2 instances of unfinished chunks"
