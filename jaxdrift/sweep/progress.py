"""Progress inside chunks: workers report laps as they finish them, the study counts laps.

A chunk's worker (this process, a local worker process or a Dask worker) rewrites a small
marker beside its chunk file, ``chunk_NNNNN.progress``, with the share of the chunk's
instance-laps done, each time a lap is finished; the study polls the markers of the
chunks in flight and reports ``instance-laps done / instance-laps in all``. Files rather
than a queue because they work the same for every executor and cannot block a worker: a
marker the study cannot read (a Dask worker without the study's file system) just leaves
that chunk counted when it finishes, as before.

While its chunk runs the worker also rewrites the marker every :data:`POLL_S` with the
steps its batch has driven (:class:`ChunkMarker`): laps alone cannot tell a chunk that
compiles (no lap for tens of seconds when the learning laps' functions are compiled) from
one that drives a long lap, and the study's bar leaves the compiling out of its rate.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

SUFFIX = ".progress"
POLL_S = 0.5


def first_chunk_note(
    seconds: float, steps: int, laps_left: int, steps_per_lap: float, workers: int
) -> str:
    """The line a study logs when its first chunk completes: this machine's cost of an
    instance-step (compilation included) and, while instance-laps are left, what they will
    take at that cost; nothing of time left once every lap is in."""
    cost = seconds / steps
    line = f"first chunk: {cost * 1e3:.2f} ms per instance-step here (compilation included)"
    if laps_left <= 0:
        return line
    rest = laps_left * steps_per_lap * cost / workers
    rest_text = f"{rest:.0f} s" if rest < 90 else f"{rest / 60:.0f} min"
    return f"{line}; the rest: ~{rest_text} on {workers} worker{'s' if workers > 1 else ''}"


def marker_path(chunk_path) -> Path:
    return Path(chunk_path).with_suffix(SUFFIX)


def write(chunk_path, share: float, steps: int | None = None) -> None:
    """Record that ``share`` (0..1) of a chunk is done and, if given, the ``steps`` its batch
    has driven; never raises (progress is optional)."""
    path = marker_path(chunk_path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    text = f"{min(max(float(share), 0.0), 1.0):.6f}"
    if steps is not None:
        text += f" {max(int(steps), 0)}"
    try:  # made new, never written through a link someone left at that name
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        with open(fd, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)


def read_marker(chunk_path) -> tuple[float, int | None]:
    """The share and the steps recorded for a chunk: ``(0, None)`` when there is no
    readable marker, steps None when the marker holds none."""
    try:
        fields = marker_path(chunk_path).read_text().split()
        share = min(max(float(fields[0]), 0.0), 1.0)
    except (OSError, ValueError, IndexError):
        return 0.0, None
    try:
        return share, int(fields[1]) if len(fields) > 1 else None
    except ValueError:
        return share, None


def read(chunk_path) -> float:
    """The share recorded for a chunk (0 when there is no readable marker)."""
    return read_marker(chunk_path)[0]


class ChunkMarker:
    """The marker of a chunk, kept by the worker that runs it: :meth:`laps` records the share
    done as laps finish, and while it is entered a thread rewrites it every ``every``
    seconds in which ``steps()`` (the steps the batch has driven) moved. One lock orders
    the writes of both threads (they share the temporary file's name)."""

    def __init__(self, chunk_path, steps, share: float = 0.0, every: float = POLL_S):
        self.path, self.steps, self.share, self.every = chunk_path, steps, float(share), every
        self.lock = threading.Lock()
        self.written = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True, name="chunk-marker")

    def laps(self, share: float) -> None:
        with self.lock:
            self.share = float(share)
            self._write(self._steps())

    def _steps(self) -> int | None:
        try:
            return int(self.steps())
        except Exception:  # noqa: BLE001  (a counter that cannot be read: laps alone)
            return None

    def _write(self, steps: int | None) -> None:
        write(self.path, self.share, steps)
        self.written = steps

    def _beat(self) -> None:
        while not self.stop.wait(self.every):
            with self.lock:
                steps = self._steps()
                if steps != self.written:
                    self._write(steps)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=5.0)
        return False


def clear(chunk_path) -> None:
    """Remove a chunk's marker; never raises (a folder made read-only mid-study must not
    hide the study's own message behind the clean-up's)."""
    try:
        marker_path(chunk_path).unlink(missing_ok=True)
    except OSError:
        pass


class LapCounter:
    """Instance-laps done over a study, from finished chunks and the markers of the others.

    ``report(done, total)`` is called from a polling thread whenever the count changes
    (and from :meth:`chunk_done`, to be called as each chunk completes). A report
    with a ``driven`` method (:class:`~jaxdrift.report.progress.LapProgress`) is also given
    the steps the chunks have driven (:meth:`steps`) at every poll.
    """

    def __init__(self, tasks, laps: int, done_laps: int, total_laps: int, report):
        self.laps, self.total, self.report = laps, total_laps, report
        self.base = done_laps
        self.running = {t.index: t for t in tasks}
        # steps of the finished chunks, and the last recorded by each chunk in flight
        self.base_steps, self.steps_seen = 0, {}
        self.last = -1
        self.lock = threading.Lock()
        self.emitting = threading.Lock()  # one report at a time, never a smaller count
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._poll, daemon=True, name="lap-progress")

    def __enter__(self):
        for task in self.running.values():
            clear(task.path)  # a marker left by an earlier, interrupted run
        self._emit()
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=5.0)
        for task in self.running.values():
            clear(task.path)
        return False

    def chunk_done(self, task) -> None:
        with self.lock:
            if self.running.pop(task.index, None) is not None:
                self.base += len(task.instances) * self.laps
                self.base_steps += self.steps_seen.pop(task.index, 0)
        clear(task.path)
        self._emit()

    def count(self) -> int:
        with self.lock:
            running = list(self.running.values())
            base = self.base
        partial = 0
        for t in running:
            share, steps = read_marker(t.path)
            # whole instance-laps, the share written to six digits (1/3 of 6 reads 1.999998)
            n = len(t.instances) * self.laps
            partial += int(share * n + 1e-6 * n)
            if steps is not None:
                with self.lock:
                    if t.index in self.running:
                        self.steps_seen[t.index] = max(steps, self.steps_seen.get(t.index, 0))
        return min(base + partial, self.total)

    def steps(self) -> int:
        """Steps driven so far by the chunks of this count (as their markers last said)."""
        with self.lock:
            return self.base_steps + sum(self.steps_seen.values())

    def _emit(self) -> None:
        with self.emitting:
            n = self.count()
            if n > self.last:
                self.last = n
                self.report(n, self.total)
            # a report that can tell stepping from standing still (LapProgress.driven)
            driven = getattr(self.report, "driven", None)
            if driven is not None:
                driven(self.steps())

    def _poll(self) -> None:
        while not self.stop.wait(POLL_S):
            self._emit()
