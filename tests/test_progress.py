"""Study progress moves inside a chunk: workers report finished laps, not just chunks."""

import numpy as np
import pytest

from jaxdrift.sweep import progress as lap_progress
from jaxdrift.sweep.spec import parse_spec
from jaxdrift.sweep.study import run_study


def test_markers_round_trip_and_never_raise(tmp_path):
    chunk = tmp_path / "chunk_00000.nc"
    assert lap_progress.read(chunk) == 0.0
    lap_progress.write(chunk, 0.25)
    assert lap_progress.read(chunk) == 0.25
    lap_progress.write(chunk, 7.0)  # clipped: a share
    assert lap_progress.read(chunk) == 1.0
    lap_progress.clear(chunk)
    assert not lap_progress.marker_path(chunk).exists()
    lap_progress.write(tmp_path / "missing" / "chunk.nc", 0.5)  # unwritable: ignored


def test_a_study_reports_laps_from_inside_its_chunk_in_a_worker_process(tmp_path):
    """One chunk of two instances, three laps each, in a worker process: the callback sees
    laps finish one by one (more calls than chunks), counts never go down, and it ends at
    instance-laps in all; no marker is left behind."""
    spec = parse_spec(
        {
            "name": "p",
            "kind": "sweep",
            "track": "stadium",
            "laps": 3,
            "backend": "daqp",
            "scheduler": "processes",
            "workers": 1,
            "chunk_size": 2,
            "bound": False,
            "output": str(tmp_path / "p"),
            "sweep": {"mu": [0.6, 1.0]},
        }
    )
    calls = []
    run_study(spec, progress=lambda done, total: calls.append((done, total)), log=lambda *a: None)
    done = np.array([c[0] for c in calls])
    assert {c[1] for c in calls} == {6}
    assert done[-1] == 6 and np.all(np.diff(done) > 0)
    inside = done[(done > 0) & (done < 6)]
    assert inside.size >= 2, calls  # laps counted before the chunk completed
    assert not list((tmp_path / "p" / "chunks").glob("*.progress"))


class _Clock:
    """A clock the test moves by hand."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _bar(**kw):
    import io

    from jaxdrift.report.progress import LapProgress

    out = io.StringIO()
    return LapProgress(file=out, **kw), out


def test_the_bar_says_compiling_and_keeps_its_clock_running_until_the_first_step():
    """Before: 0/12 [00:00<?] for ~20 s, drawn once. Now redrawn every tick, saying why."""
    import time

    ready = []
    bar, out = _bar(total=12, desc="run", compiled=lambda: bool(ready), tick_s=0.02)
    time.sleep(0.3)
    frames = out.getvalue().split("\r")
    assert sum("compiling" in f for f in frames) >= 5, frames[-3:]
    ready.append(True)
    time.sleep(0.1)
    assert "compiling" not in out.getvalue().split("\r")[-1]
    bar.close()


def test_the_time_left_is_measured_after_compilation_and_weighs_shorter_laps():
    """Laps that cost 1, 1, 0.5, 0.5 (as learning laps get shorter), 30 s of compilation
    first: after two laps of 10 s each the time left is 10 s. A mean rate over the elapsed
    time would say 25 s (50 s for 2 laps); equal laps from the measured rate, 20 s."""
    clock, ready = _Clock(), []
    bar, out = _bar(
        total=4,
        desc="run",
        weights=[1, 1, 0.5, 0.5],
        compiled=lambda: bool(ready),
        tick_s=60,
        clock=clock,
    )
    clock.t = 30.0
    ready.append(True)
    bar.update(0)  # the first look after compilation starts the measured rate
    for lap in (1, 2):
        clock.t += 10.0
        bar.update(lap)
    assert bar._postfix() == "~00:10 left", out.getvalue()[-200:]
    bar.close()


def test_a_batch_counts_instance_laps_and_the_bar_closes_once_at_the_end(capsys):
    """Two instances x 3 laps: 3 instance-laps stand for 1.5 laps of each. After close (the
    simulation is over) updates are ignored and lines print plainly."""
    bar, out = _bar(total=6, desc="study", weights=[1, 1, 2], instances=2, tick_s=60)
    assert bar.fraction(3) == 1.5 / 4
    bar.update(6)
    bar.close()
    bar.update(3)  # late: ignored
    bar.write("minimum-time bound 1/2")
    bar.close()
    assert "6/6" in out.getvalue().split("\r")[-1] and bar.n == 6
    assert "minimum-time bound 1/2" in capsys.readouterr().err


def test_a_run_that_stops_stepping_says_compiling_and_that_time_is_not_measured():
    """The learning laps compile at lap 2's end (tens of seconds without a step): the bar
    says so, and its rate leaves that time out (before: the time left grew through it)."""
    clock, steps = _Clock(), [0]
    bar, _ = _bar(
        total=4,
        desc="run",
        compiled=lambda: True,
        steps=lambda: steps[0],
        lap_steps=100,
        tick_s=60,
        clock=clock,
    )
    bar._postfix()  # compiled: the measured rate starts at t = 0
    for _ in range(10):  # lap 1: 100 steps in 10 s
        clock.t += 1.0
        steps[0] += 10
        bar._postfix()
    bar.update(1)
    left = bar._postfix()
    for _ in range(30):  # 30 s without a step
        clock.t += 1.0
        assert bar._postfix() in ("compiling", left)
    assert bar._postfix() == "compiling"
    clock.t += 1.0
    steps[0] += 10
    # 10 s measured for 110 steps; 290 to go (the stall and the second after it left out)
    assert bar._postfix() == "~00:26 left"
    bar.close()


def test_a_study_bar_says_compiling_while_its_chunks_stand_still_and_leaves_it_out():
    """A study's bar counted every second after its first lap: a 4-instance, 5-lap stadium
    sweep's chunks stood still 26 s while the learning laps compiled and the time left
    climbed 0:15 -> 3:28 through it (the job ended 8 s later). The chunks' steps now tell
    it when they stand still: it says compiling and leaves that time out."""
    clock = _Clock()
    bar, out = _bar(
        total=20,
        desc="study",
        instances=4,
        tick_s=60,
        clock=clock,
        waiting="starting workers and compiling",
    )
    assert bar._postfix() == "starting workers and compiling"
    steps = 400
    bar.driven(steps)
    clock.t = 16.0
    bar(4, 20)  # every instance's first lap: the measured rate starts here
    for _ in range(4):  # 4 s of steps for the second laps
        clock.t += 1.0
        steps += 100
        bar.driven(steps)
        bar._postfix()
    bar(8, 20)
    assert bar._postfix() == "~00:12 left"  # 4 s for 0.2 of the work, 0.6 to go
    for _ in range(26):  # the learning laps compile: no step anywhere
        clock.t += 1.0
        bar._postfix()
    assert bar._postfix() == "compiling", out.getvalue()[-200:]
    clock.t += 1.0
    bar.driven(steps + 100)
    bar(12, 20)
    # 4 s measured for 0.4 of the work (before: 31 s, so ~00:31 left)
    assert bar._postfix() == "~00:04 left"
    bar(20, 20)  # the study's callback: the bar closes at its last lap
    assert bar.closed and "done" in out.getvalue().split("\r")[-1]


def test_between_a_study_s_lap_ends_the_time_left_counts_down():
    """A study's work moves only when laps end; the time left divided the measured time by
    the work done at the last lap end, so it climbed until the next one (0:07 -> 0:20 in
    4.5 s of a stadium sweep, then 0:07 again). It now counts down from the estimate made
    at the lap end, to no less than the laps after the one under way take."""
    clock = _Clock()
    bar, _ = _bar(total=5, desc="study", tick_s=60, clock=clock)
    bar.update(1)  # the measured rate starts at the first lap's end
    clock.t = 10.0
    bar.update(2)  # 10 s per lap: 30 s left
    assert bar._postfix() == "~00:30 left"
    clock.t = 15.0
    assert bar._postfix() == "~00:25 left"  # before: ~00:45
    clock.t = 28.0
    assert bar._postfix() == "~00:20 left"  # the two laps after the one under way
    clock.t = 30.0
    bar.update(3)
    assert bar._postfix() == "~00:30 left"  # 15 s per lap, measured
    bar.close()


def test_nothing_claims_time_left_once_the_last_lap_is_in(capsys):
    """The last update drew '5/5 laps [00:12, ~00:00 left]' before the bar closed with
    'done', and a study whose first chunk was its last logged 'the rest: ~0 min'."""
    clock = _Clock()
    bar, out = _bar(total=5, desc="run", tick_s=60, clock=clock)
    bar.bar.mininterval = 0  # every update draws, as one a lap apart does
    for lap in range(1, 6):
        clock.t += 3.0
        bar.update(lap)
    bar.close()
    frames = [f for f in out.getvalue().split("\r") if "5/5" in f]
    assert frames and not any("left" in f for f in frames), frames
    assert "done" in frames[-1]
    assert "~00:06 left" in out.getvalue()  # before the last lap it did say so

    done = lap_progress.first_chunk_note(10.0, 2000, 0, 100.0, 2)
    assert "rest" not in done and "left" not in done and "min" not in done
    assert done.startswith("first chunk: 5.00 ms per instance-step")
    more = lap_progress.first_chunk_note(10.0, 2000, 40, 100.0, 2)
    assert more.endswith("the rest: ~10 s on 2 workers")


def test_a_chunk_s_marker_carries_its_steps_to_the_study_bar(tmp_path):
    """The worker's marker holds the steps its batch has driven, rewritten while they move;
    the lap counter hands their sum, finished chunks included, to a report that takes it."""
    import time
    from types import SimpleNamespace

    a, b = (
        SimpleNamespace(index=i, path=tmp_path / f"chunk_{i:05d}.nc", instances=[0, 1])
        for i in (0, 1)
    )
    fed = []

    class Report:
        def __call__(self, done, total):
            pass

        def driven(self, steps):
            fed.append(steps)

    counter = lap_progress.LapCounter([a, b], 3, 0, 12, Report())
    driven = [0]
    with lap_progress.ChunkMarker(a.path, lambda: driven[0], every=0.01) as marker:
        marker.laps(1 / 3)
        assert lap_progress.read_marker(a.path) == (pytest.approx(1 / 3, abs=1e-6), 0)
        driven[0] = 250
        deadline = time.monotonic() + 5.0
        while lap_progress.read_marker(a.path)[1] != 250 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert lap_progress.read_marker(a.path)[1] == 250  # written while steps moved
    lap_progress.write(b.path, 0.0, 40)
    counter._emit()
    assert counter.count() == 2 and fed[-1] == 290
    counter.chunk_done(a)  # its marker is gone; its steps stay counted
    assert fed[-1] == 290 and counter.count() == 6
    lap_progress.write(b.path, 0.5, 90)
    counter._emit()
    assert fed[-1] == 340 and counter.count() == 9
    assert lap_progress.read(tmp_path / "none.nc") == 0.0
    lap_progress.write(b.path, 0.5)  # a marker without steps (a worker of an older version)
    assert lap_progress.read_marker(b.path) == (0.5, None)


def test_the_bar_is_a_widget_in_a_live_jupyter_kernel_and_text_elsewhere(monkeypatch):
    """JupyterLab shows tqdm's widget as a bar (its text bar is a wall of stderr lines
    there); a terminal, a given file and the headless runs (JAXDRIFT_PROGRESS=text, which
    keeps widget state out of saved outputs) get the text bar."""
    import sys
    import types

    import tqdm
    import tqdm.notebook

    from jaxdrift.report.progress import PROGRESS_ENV, bar_class

    class ZMQInteractiveShell:  # what ipykernel's shell is called
        pass

    fake = types.SimpleNamespace(get_ipython=lambda: ZMQInteractiveShell())
    monkeypatch.delenv(PROGRESS_ENV, raising=False)
    monkeypatch.setitem(sys.modules, "IPython", fake)
    assert bar_class() is tqdm.notebook.tqdm
    assert bar_class(file=sys.stderr) is tqdm.tqdm
    monkeypatch.setenv(PROGRESS_ENV, "text")
    assert bar_class() is tqdm.tqdm
    monkeypatch.delenv(PROGRESS_ENV)
    fake.get_ipython = lambda: None  # IPython imported, no kernel (a terminal)
    assert bar_class() is tqdm.tqdm
    monkeypatch.delitem(sys.modules, "IPython")
    assert bar_class() is tqdm.tqdm
