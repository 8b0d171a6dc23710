"""Executors: serial, local processes and Dask run a study to the same bits, survive a killed
worker, record a chunk that keeps failing, and refuse a scheduler address nobody serves."""

import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from jaxdrift.sweep.executors import (
    LOST,
    ProcessExecutor,
    SchedulerError,
    SerialExecutor,
    make_executor,
    parse_scheduler,
)

# ---- scheduler strings -------------------------------------------------------------------


@pytest.mark.parametrize(
    "text,match",
    [
        ("tcp://", "tcp://HOST:PORT"),
        ("tcp://host", "tcp://HOST:PORT"),
        ("tcp://host:99999", "port 1-65535"),
        ("tcp://host:abc", "tcp://HOST:PORT"),
        ("tls://host", "tls://HOST:PORT"),
        ("tls://host:0", "port 1-65535"),
        ("tls:/host:8786", "allowed: 'serial'"),
        ("local:0", "N >= 1"),
        ("local:two", "N >= 1"),
        ("slurm", "allowed: 'serial'"),
    ],
)
def test_bad_scheduler_strings_are_refused(text, match):
    with pytest.raises(SchedulerError, match=match):
        parse_scheduler(text)


def test_scheduler_kinds():
    assert parse_scheduler(None) == ("processes", None)
    assert parse_scheduler("serial") == ("serial", None)
    assert parse_scheduler("local:3") == ("local", 3)
    assert parse_scheduler("tcp://10.0.0.5:8786") == ("tcp", ("10.0.0.5", 8786))
    assert parse_scheduler("tls://node1.cluster:8786") == ("tls", ("node1.cluster", 8786))


def test_nothing_listening_at_the_scheduler_address_is_a_clear_error():
    with socket.socket() as s:  # a port that was free a moment ago and has no listener
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SchedulerError, match=f"tcp://127.0.0.1:{port}: nothing listens there"):
        make_executor(f"tcp://127.0.0.1:{port}")


# ---- fault handling with cheap tasks (no JAX in the workers) ----------------------------


@dataclass(frozen=True)
class FakeTask:
    index: int
    marker: str
    cache_dir: str | None = None

    @property
    def key(self) -> str:
        return f"fake-chunk-{self.index}"


def fake_chunk(task: FakeTask) -> dict:
    """0 and 3 succeed; 1 always raises; 2 kills its own process on its first try."""
    time.sleep(0.3)
    if task.index == 1:
        raise ValueError("chunk 1 is broken")
    if task.index == 2 and not os.path.exists(task.marker):
        Path(task.marker).write_text("tried")
        os.kill(os.getpid(), signal.SIGKILL)
    return {"index": task.index, "pid": os.getpid()}


def _collect(executor, tasks):
    done, failed, log = {}, {}, []
    executor.map(
        fake_chunk,
        tasks,
        lambda t, s: done.__setitem__(t.index, s),
        lambda t, e: failed.__setitem__(t.index, e),
        log=log.append,
    )
    return done, failed, log


def test_process_executor_retries_a_killed_worker_and_records_a_failing_chunk(tmp_path):
    tasks = [FakeTask(i, str(tmp_path / f"m{i}")) for i in range(4)]
    done, failed, log = _collect(ProcessExecutor(workers=2, retries=2), tasks)
    assert sorted(done) == [0, 2, 3] and list(failed) == [1]
    assert "ValueError: chunk 1 is broken" in failed[1]
    assert sum("chunk 1" in line and "retrying" in line for line in log) == 2  # 3 tries in all
    assert any("chunk 2" in line and LOST in line for line in log)
    # only the killed worker was replaced: at most one process more than the two slots
    assert len({s["pid"] for s in done.values()}) <= 3
    assert os.getpid() not in {s["pid"] for s in done.values()}


def test_process_executor_keeps_its_workers_between_maps_only_when_asked(tmp_path):
    """A boundary study maps one round at a time; inside ``with executor:`` the same worker
    processes serve every round (each loads the engine once), and a killed one is replaced
    for the rounds after it."""
    good = [FakeTask(i, str(tmp_path / f"m{i}")) for i in (0, 3)]
    pids = lambda done: {s["pid"] for s in done.values()}  # noqa: E731
    with ProcessExecutor(workers=2) as ex:
        first, _, _ = _collect(ex, good)
        again, _, _ = _collect(ex, good)
        assert pids(first) == pids(again)
        killed, _, _ = _collect(ex, [FakeTask(2, str(tmp_path / "k"))])  # dies on its first try
        after, _, _ = _collect(ex, good)
        assert sorted(killed) == [2] and len(pids(after) - pids(first)) <= 1
    assert ex._kept is None
    plain = ProcessExecutor(workers=2)
    one, _, _ = _collect(plain, good)
    two, _, _ = _collect(plain, good)
    assert not pids(one) & pids(two)  # without it, every map starts its own workers


UNGUARDED = """
from pathlib import Path

import sys

from helper import Task, work
from jaxdrift.sweep.executors import make_executor

with Path("ran.txt").open("a") as f:  # the script's top level: how often does it run?
    f.write("top level\\n")
done = {}
make_executor(sys.argv[1], workers=2, retries=1).map(
    work, [Task(0), Task(1)], lambda t, s: done.__setitem__(t.index, s),
    lambda t, e: print("FAILED", t.index, e), log=print,
)
print("done", sorted(done))
"""

HELPER = """
import os
from dataclasses import dataclass


@dataclass(frozen=True)
class Task:
    index: int
    cache_dir: str | None = None

    @property
    def key(self):
        return f"t{self.index}"


def work(task):
    return {"pid": os.getpid()}
"""


@pytest.mark.parametrize("scheduler", ["processes", "local:2"])
def test_a_script_without_a_main_guard_runs_its_workers_once(tmp_path, scheduler):
    """A spawned worker runs its parent's main script again unless told otherwise: a
    script that starts a sweep at its top level (no ``if __name__ == "__main__":``) lost
    every chunk to workers that died starting (a Dask LocalCluster: its nannies failed
    to start). The workers leave the script out."""
    (tmp_path / "unguarded.py").write_text(UNGUARDED)
    (tmp_path / "helper.py").write_text(HELPER)
    if scheduler.startswith("local"):
        pytest.importorskip("distributed")
    script = [sys.executable, "unguarded.py", scheduler]
    out = subprocess.run(script, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done [0, 1]" in out.stdout and "FAILED" not in out.stdout, out.stdout
    assert (tmp_path / "ran.txt").read_text() == "top level\n"  # in the parent alone


def test_dask_local_cluster_reschedules_a_killed_worker_and_records_a_failing_chunk(tmp_path):
    pytest.importorskip("distributed")
    from jaxdrift.sweep.executors import DaskExecutor

    tasks = [FakeTask(i, str(tmp_path / f"m{i}")) for i in range(4)]
    done, failed, log = _collect(DaskExecutor(None, 2, retries=1), tasks)
    assert sorted(done) == [0, 2, 3] and list(failed) == [1]
    assert "ValueError: chunk 1 is broken" in failed[1]
    assert (tmp_path / "m2").exists()  # chunk 2 did kill a worker before it succeeded
    assert any("dask: 2 workers" in line for line in log)


def test_serial_executor_retries_exceptions(tmp_path):
    tasks = [FakeTask(i, str(tmp_path / f"m{i}")) for i in (0, 1, 3)]
    done, failed, log = _collect(SerialExecutor(retries=1), tasks)
    assert sorted(done) == [0, 3] and list(failed) == [1]
    assert {s["pid"] for s in done.values()} == {os.getpid()}
    assert sum("retrying" in line for line in log) == 1


# ---- real studies: the same bits on every executor, through a killed worker --------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, xla_cache):
    """A 4-instance, 3-lap study on a small track; the serial run is the reference."""
    from jaxdrift.sweep.spec import load_spec
    from jaxdrift.sweep.study import run_study

    root = tmp_path_factory.mktemp("tiny")
    (root / "tiny.toml").write_text(
        textwrap.dedent("""
        name = "tiny"
        kind = "sweep"
        track = "stadium"
        laps = 3
        chunk_size = 1
        [sweep]
        mu = [0.6, 0.8, 1.0, 1.2]
    """)
    )
    # The session's cache (conftest.py): workers load what earlier workers compiled.
    cache = xla_cache

    def spec(name):
        s = load_spec(root / "tiny.toml")
        s.output = root / name
        return s

    reference = run_study(spec("serial"), log=lambda m: None, executor=SerialExecutor())
    return spec, reference, cache


def _assert_same_bits(a, b):
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        assert a[name].equals(b[name]), f"{name} differs"
    assert np.array_equal(a.mu.values, b.mu.values)


def _run_in_thread(spec, executor, log):
    from jaxdrift.sweep.study import run_study

    out = {}

    def target():
        try:
            out["ds"] = run_study(spec, log=log.append, executor=executor)
        except BaseException as err:  # noqa: BLE001  (re-raised in the test thread)
            out["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, out


def _wait_for(path: Path, thread, timeout_s=240.0):
    deadline = time.time() + timeout_s
    while not path.exists() and thread.is_alive() and time.time() < deadline:
        time.sleep(0.05)
    assert path.exists(), "no chunk was stored"


def _finish(thread, out, timeout_s=300.0):
    thread.join(timeout_s)
    assert not thread.is_alive(), "the study did not finish"
    if "error" in out:
        raise out["error"]
    return out["ds"]


def _stored_chunks(spec):
    return sorted(p.name for p in (Path(spec.output) / "chunks").glob("*.nc"))


def test_local_processes_survive_a_killed_worker_with_the_same_bits(tiny):
    spec, reference, cache = tiny
    s = spec("processes")
    log: list[str] = []
    thread, out = _run_in_thread(s, ProcessExecutor(2, retries=2, cache_dir=cache), log)
    _wait_for(Path(s.output) / "chunks" / "chunk_00000.nc", thread)
    # Both workers are busy now (two chunks are still queued): kill one mid-chunk.
    victim = next(p for p in mp.active_children() if p.is_alive())
    os.kill(victim.pid, signal.SIGKILL)
    ds = _finish(thread, out)
    assert any(LOST in line for line in log), log
    assert _stored_chunks(s) == [f"chunk_{i:05d}.nc" for i in range(4)]
    assert not bool(ds.chunk_failed.any())
    _assert_same_bits(ds, reference)


@pytest.mark.slow  # ~2 min; the processes executor's twin stays in the default suite
def test_dask_cluster_survives_a_killed_worker_with_the_same_bits(tiny):
    distributed = pytest.importorskip("distributed")
    from jaxdrift.sweep.worker import worker_env

    spec, reference, cache = tiny
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            env=worker_env(cache),
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        s = spec("dask")
        log: list[str] = []
        executor = make_executor(cluster.scheduler_address, retries=2)
        executor.cache_dir = cache
        thread, out = _run_in_thread(s, executor, log)
        _wait_for(Path(s.output) / "chunks" / "chunk_00000.nc", thread)
        busy = {
            w: keys
            for w, keys in client.processing().items()
            if any(str(k).startswith("jaxdrift-tiny-chunk") for k in keys)
        }
        assert busy, "no worker is running a chunk"
        worker = next(iter(busy))
        pid = client.run(os.getpid, workers=[worker])[worker]
        os.kill(pid, signal.SIGKILL)
        ds = _finish(thread, out)
    assert any("dask: 2 workers" in line for line in log)
    assert _stored_chunks(s) == [f"chunk_{i:05d}.nc" for i in range(4)]
    _assert_same_bits(ds, reference)


def test_study_instances_carry_their_own_friction(tiny):
    import json

    from jaxdrift.analysis.reachability import run_reachability
    from jaxdrift.track import stadium

    _, reference, _ = tiny
    cfg = json.loads(reference.attrs["config"])
    assert cfg["swept"] == ["mu"] and "mu" not in cfg["vehicle"]
    assert run_reachability(reference.sel(mu=0.8), stadium()).attrs["mu"] == 0.8


def test_in_memory_sweep_gives_the_same_bits_as_the_study_chunk(tiny):
    """``run_sweep`` (``jaxdrift sweep``) batches like a study chunk of one instance."""
    from jaxdrift.sweep.chunk import run_sweep

    _, reference, _ = tiny
    ds = run_sweep({"mu": [0.8]}, track="stadium", laps=3)
    for name in ("lap_time", "X", "beta", "qp_status"):
        assert ds[name].sel(mu=0.8).equals(reference[name].sel(mu=0.8)), name


def test_a_chunk_that_keeps_failing_is_recorded_and_a_rerun_completes_it(tiny):
    import json

    from jaxdrift.sweep.study import run_study

    spec, reference, _ = tiny
    s = spec("failing")
    s.retries = 1
    blocker = Path(s.output) / "chunks" / "chunk_00002.nc"
    blocker.mkdir(parents=True)  # a folder where the chunk file must go: every write fails
    log: list[str] = []
    ds = run_study(s, log=log.append, executor=SerialExecutor(retries=1))
    failed = json.loads((Path(s.output) / "failed.json").read_text())
    assert list(failed) == ["2"] and failed["2"]["instances"] == [2]
    assert "IsADirectoryError" in failed["2"]["error"]
    assert json.loads(ds.attrs["failed_instances"]) == [2]
    assert ds.chunk_failed.values.tolist() == [False, False, True, False]
    assert bool(np.isnan(ds.lap_time.sel(mu=1.0)).all())
    assert ds.lap_time.sel(mu=0.6).equals(reference.lap_time.sel(mu=0.6))

    blocker.rmdir()
    log.clear()
    again = run_study(s, log=log.append, executor=SerialExecutor(retries=1))
    assert any("3 of 4 chunks already stored" in line for line in log)
    # nothing failed: no failed.json (the one the failing run wrote is gone)
    assert not (Path(s.output) / "failed.json").exists()
    record = json.loads((Path(s.output) / "run_record.json").read_text())
    assert record["wall_time_s"] == again.attrs["wall_time_s"] > 0  # what the CLI prints
    again = again.drop_vars("chunk_failed")
    _assert_same_bits(again, reference.drop_vars("chunk_failed"))


# ---- issue 26 item 9: Ctrl-C while chunks are in flight -----------------------------------

INTERRUPTED = textwrap.dedent("""
    import sys, time
    from dataclasses import dataclass
    from pathlib import Path
    from jaxdrift.sweep.executors import ProcessExecutor, DaskExecutor

    def sleepy(task):
        time.sleep(4.0)
        Path(task.marker, f"done{task.index}").write_text("")
        return {"index": task.index}

    @dataclass(frozen=True)
    class T:
        index: int
        marker: str
        cache_dir: str = None
        @property
        def key(self):
            return f"t{self.index}"

    if __name__ == "__main__":
        kind, folder = sys.argv[1], sys.argv[2]
        ex = ProcessExecutor(2) if kind == "processes" else DaskExecutor(None, 1)
        tasks = [T(i, folder) for i in range(3)]
        log = lambda m: print(m, flush=True)
        try:
            ex.map(sleepy, tasks, lambda t, s: log(f"stored {t.index}"),
                   lambda t, e: log(f"failed {t.index}"), log=log)
            log("finished")
        except KeyboardInterrupt:
            log("KeyboardInterrupt")
""")


def interrupt(tmp_path, kind, after, again=None):
    """Run the executor script in its own process group (as a terminal would), send
    SIGINT to the group ``after`` seconds after the workers started (and a second one
    ``again`` s later); returns ``(output lines, seconds from the last SIGINT to exit)``."""
    import subprocess
    import sys

    (tmp_path / "interrupted.py").write_text(INTERRUPTED)
    marks = tmp_path / "marks"
    marks.mkdir()
    default_sigint = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "interrupted.py"), kind, str(marks)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        cwd=tmp_path,
        preexec_fn=default_sigint,
    )
    time.sleep(after)
    os.killpg(proc.pid, signal.SIGINT)
    if again is not None:
        time.sleep(again)
        os.killpg(proc.pid, signal.SIGINT)
    t0 = time.perf_counter()
    out, _ = proc.communicate(timeout=60)
    return out.splitlines(), time.perf_counter() - t0, sorted(p.name for p in marks.iterdir())


def test_ctrl_c_waits_for_the_chunks_in_flight_and_says_so(tmp_path):
    lines, _, done = interrupt(tmp_path, "processes", after=2.5)
    assert (
        "interrupted: waiting for the 2 chunks in flight to be stored (Ctrl-C again to "
        "stop at once)" in lines
    ), lines
    assert done == ["done0", "done1"]  # both finished and were stored; the third never ran
    assert {"stored 0", "stored 1", "KeyboardInterrupt"} <= set(lines), lines


def test_a_second_ctrl_c_stops_at_once(tmp_path):
    lines, took, done = interrupt(tmp_path, "processes", after=2.5, again=0.5)
    assert "stopping now; the chunks in flight are computed again on the next run" in lines
    assert lines[-1] == "KeyboardInterrupt" and done == [] and took < 3.0, (lines, took)


# ---- issue 26 item 15: a local:N cluster is private to the run ----------------------------


INTRUDER = textwrap.dedent("""
    import gc, os, sys
    from distributed import Client
    from distributed.security import Security

    address = sys.argv[1]
    for other, security in ((address.replace("tls://", "tcp://"), None), (address, None),
                            (address, Security.temporary())):
        try:
            with Client(other, timeout="3s", security=security) as intruder:
                print("CONNECTED", other, intruder.run(os.getuid), flush=True)
        except Exception as err:
            print("refused", other, type(err).__name__, flush=True)
        gc.collect()  # a failed Client closes in __del__: not in the middle of the next one
""")


def test_a_local_cluster_refuses_clients_without_its_credentials(tmp_path):
    """Another local user who finds the port (here: another process without the run's
    credentials) is refused, over plain TCP, TLS without a certificate, and TLS with a
    certificate of another authority."""
    import subprocess
    import sys

    pytest.importorskip("distributed")
    from jaxdrift.sweep.executors import DaskExecutor

    (tmp_path / "intruder.py").write_text(INTRUDER)
    with DaskExecutor(None, 1)._client() as client:
        address = client.scheduler.address
        assert address.startswith("tls://127.0.0.1:")
        assert client.submit(sum, [40, 2]).result() == 42  # its own client works
        done = subprocess.run(
            [sys.executable, str(tmp_path / "intruder.py"), address],
            capture_output=True,
            text=True,
            timeout=120,
        )
    lines = [line for line in done.stdout.splitlines() if line.strip()]
    assert len(lines) == 3 and all(line.startswith("refused ") for line in lines), done


def test_an_interrupted_study_keeps_its_simulation_time_for_the_run_that_completes_it(tiny):
    """Interrupted after its chunks were stored, a study wrote no run record, and the run
    that exported them said 'simulation 0.0 s' (results.nc's wall_time_s 0): the
    interrupted run's time is now kept in run_record.json and counted."""
    import json

    from jaxdrift.sweep.study import run_study

    spec, reference, _ = tiny
    s = spec("interrupted")

    class StopsAfterAll(SerialExecutor):
        def map(self, *args, **kwargs):
            time.sleep(0.2)  # a run that took time before Ctrl-C
            super().map(*args, **kwargs)
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(s, log=lambda m: None, executor=StopsAfterAll())
    record = json.loads((Path(s.output) / "run_record.json").read_text())
    assert record["wall_time_s"] > 0.2
    log: list[str] = []
    ds = run_study(s, log=log.append, executor=SerialExecutor())
    assert any("4 of 4 chunks already stored" in line for line in log), log
    assert ds.attrs["wall_time_s"] == record["wall_time_s"]
    _assert_same_bits(ds, reference)
