"""Study progress moves inside a chunk: workers report finished laps, not just chunks."""

import numpy as np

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
    spec = parse_spec({"name": "p", "kind": "sweep", "track": "stadium", "laps": 3,
                       "backend": "daqp", "scheduler": "processes", "workers": 1,
                       "chunk_size": 2, "bound": False, "output": str(tmp_path / "p"),
                       "sweep": {"mu": [0.6, 1.0]}})  # fmt: skip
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
    bar, out = _bar(total=4, desc="run", weights=[1, 1, 0.5, 0.5], compiled=lambda: bool(ready),
                    tick_s=60, clock=clock)  # fmt: skip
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
    bar, _ = _bar(total=4, desc="run", compiled=lambda: True, steps=lambda: steps[0],
                  lap_steps=100, tick_s=60, clock=clock)  # fmt: skip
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
