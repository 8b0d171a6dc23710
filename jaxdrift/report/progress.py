"""The terminal progress bar of runs and studies, counted in laps.

tqdm's own estimate divides the laps left by the mean rate so far, which includes
compilation (tens of seconds before the first lap ends, and again when the learning laps
start). This bar measures its rate only while steps are driven, can weight laps by their
expected cost (``weights``; the command line counts laps alike, as the main case's took
12-13 s of wall each, follower and learning), keeps its clock running while nothing
finishes (a ticker thread), and says what it is waiting for. A study's bar learns whether
its chunks are stepping from the steps their markers carry (:meth:`LapProgress.driven`).
"""

from __future__ import annotations

import os
import sys
import threading
import time

from tqdm import tqdm

# The elapsed clock and the phase (or the time left) in one field: tqdm's own remaining
# time is left out of the format because its assumptions are the ones above.
# A run whose steps stand still this long is compiling (a step takes milliseconds): the
# time is not counted in its rate, and the bar says so.
STALL_S = 2.0
_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} laps [{elapsed}{postfix}]"


def bar_class(file=None):
    """The tqdm bar to draw: its widget (``tqdm.notebook``) in a live Jupyter kernel that
    has ipywidgets, where JupyterLab shows it as a bar; its text bar in a terminal, when a
    ``file`` is given, and wherever ``JAXDRIFT_PROGRESS=text`` (the headless notebook runs
    set it, so that their saved outputs and HTML exports hold text, not widget state)."""
    if file is not None or os.environ.get(PROGRESS_ENV, "") == "text":
        return tqdm
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    if type(shell).__name__ != "ZMQInteractiveShell":  # no kernel (a terminal, IPython)
        return tqdm
    try:
        import ipywidgets  # noqa: F401
        from tqdm.notebook import tqdm as widget
    except ImportError:
        return tqdm
    return widget


PROGRESS_ENV = "JAXDRIFT_PROGRESS"


def _clock(seconds: float) -> str:
    seconds = max(int(round(seconds)), 0)
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60:02d}:{rest % 60:02d}"


class LapProgress:
    """A bar over ``total`` laps (instance-laps of ``instances`` instances).

    Args:
      total: laps in all (``instances`` x laps per instance).
      desc: the label in front of the bar.
      weights: the expected cost of each lap of one instance, in order (relative; None:
        equal). With ``instances`` running side by side, ``n`` laps done stand for
        ``n / instances`` laps of each.
      instances: how many instances share ``total``.
      compiled: a callable that turns true once the engine has compiled (None: at the first
        finished lap); until then the bar says ``waiting`` and measures nothing.
      steps: a callable giving the instance-steps driven so far, when known (a run):
        progress between lap ends then follows the steps. A study feeds its steps to
        :meth:`driven` instead, which only tells stepping from standing still.
      lap_steps: the steps a lap of weight 1 is expected to take, for the estimate
        before the first lap ends (with ``steps``).
      waiting: what the bar says before ``compiled`` (default ``compiling``).
      stalled: what it says while steps stand still later on (default ``compiling``).
      tick_s: how often the clock is redrawn.
      file, clock: where the bar is drawn (default stderr) and the time it measures by.
    """

    def __init__(
        self,
        total: int,
        desc: str,
        weights=None,
        instances: int = 1,
        compiled=None,
        steps=None,
        lap_steps: float | None = None,
        waiting: str = "compiling",
        stalled: str = "compiling",
        tick_s: float = 1.0,
        file=None,
        clock=time.perf_counter,
    ):
        self.total = int(total)
        self.instances = max(int(instances), 1)
        laps = max(self.total // self.instances, 1)
        w = [1.0] * laps if weights is None else [float(x) for x in weights][:laps]
        w += [w[-1] if w else 1.0] * (laps - len(w))
        self._cum = [0.0]
        for x in w:
            self._cum.append(self._cum[-1] + x)
        self._compiled = compiled
        self._clock = clock
        self._steps = steps
        self._lap_steps = lap_steps
        self._steps_at_lap = 0.0
        self._waiting = waiting
        self._stalled_text = stalled
        self._driven = None  # the steps a study's chunks have driven, as last fed
        self._start = None  # (time, work fraction) when the measured rate starts
        self._active = 0.0  # seconds of it in which steps were driven
        self._moved = None  # (measured seconds, work fraction) when the fraction last moved
        self._stalled = False
        self._lock = threading.Lock()
        self.closed = False
        self.bar = bar_class(file)(
            total=self.total, desc=desc, bar_format=_FORMAT, file=file, postfix=waiting
        )
        self.bar.set_postfix_str(waiting, refresh=True)
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, args=(tick_s,), daemon=True)
        self._ticker.start()

    @property
    def n(self) -> int:
        return self.bar.n

    def fraction(self, n: float | None = None) -> float:
        """The share of the expected work that ``n`` laps (default: done so far) stand for."""
        per = (self.bar.n if n is None else n) / self.instances
        whole = min(int(per), len(self._cum) - 1)
        part = self._cum[whole]
        if whole < len(self._cum) - 1:
            part += (per - whole) * (self._cum[whole + 1] - self._cum[whole])
        return part / self._cum[-1] if self._cum[-1] else 0.0

    def _work(self) -> float:
        """The work fraction now: laps done and, for a run that counts its steps, the share
        of the lap under way its steps stand for (steps per unit of weight from the laps
        already driven, before the first from ``lap_steps``)."""
        f = self.fraction()
        if self._steps is None or self.bar.n >= self.total:
            return f
        if self.bar.n % self.instances:  # instances mid-lap in a batch: laps only
            return f
        at_lap_end = self._steps_at_lap
        per_weight = at_lap_end / (f * self._cum[-1]) if f > 0 else self._lap_steps
        if not per_weight:
            return f
        lap = self.bar.n // self.instances
        lap_w = self._cum[lap + 1] - self._cum[lap]
        within = (float(self._steps()) / self.instances - at_lap_end) / (per_weight * lap_w)
        return f + min(max(within, 0.0), 0.99) * lap_w / self._cum[-1]

    def _activity(self):
        """The steps driven so far (a run's counter, or what a study fed), or None."""
        return self._steps() if self._steps is not None else self._driven

    def driven(self, steps: int) -> None:
        """The steps a study's chunks have driven so far (:class:`~jaxdrift.sweep.progress.
        LapCounter`): while they stand still the bar says ``stalled`` and leaves that time
        out of its rate, as a run's bar does from its own counter."""
        with self._lock:
            self._driven = steps

    def _postfix(self) -> str:
        now = self._clock()
        if self.bar.n >= self.total:  # nothing is left once every lap is in
            return "done"
        if self._start is None:
            ready = self._compiled() if self._compiled is not None else self.bar.n > 0
            if not ready:
                return self._waiting
            self._start = (now, self._work())
            self._seen = (now, self._activity())
            return "estimating"
        stalled = self._account(now)
        _, f0 = self._start
        f = self._work()
        if stalled:  # later phases compile too (the learning laps' functions at lap 2's end)
            return self._stalled_text
        if f <= f0 + 1e-9 or self._active < 1.0:
            return "estimating"
        return f"~{_clock(self._left(f, f0))} left"

    def _left(self, f: float, f0: float) -> float:
        """Seconds left: the measured rate when the work fraction last moved, times the work
        left then, less the measured time since, and never less than the laps after the one
        under way take at that rate. A study's fraction moves only at lap ends: the rate
        over all the measured time would climb between them."""
        if self._moved is None or f != self._moved[1]:
            self._moved = (self._active, f)
        active, at = self._moved
        rate = active / (at - f0)
        after = next(
            (c / self._cum[-1] for c in self._cum[1:] if c / self._cum[-1] > at + 1e-12), 1.0
        )
        return max(rate * (1.0 - at) - (self._active - active), rate * (1.0 - after))

    def _account(self, now: float) -> bool:
        """Add the time since the last look to the measured time, unless steps stood still
        in it for :data:`STALL_S` or more (a bar that knows the steps, :meth:`_activity`: then
        the whole interval up to the next step is left out); True while they stand still."""
        t_seen, s_seen = self._seen
        steps = self._activity()
        if steps is not None and steps == s_seen:
            self._stalled = self._stalled or now - t_seen >= STALL_S
            return self._stalled
        if not self._stalled:
            self._active += now - t_seen
        self._seen, self._stalled = (now, steps), False
        return False

    def _tick(self, every: float) -> None:
        while not self._stop.wait(every):
            with self._lock:
                if self.closed:
                    return
                self.bar.set_postfix_str(self._postfix(), refresh=True)

    def __call__(self, done: int, total: int | None = None) -> None:
        """The progress callback of a run or study: :meth:`update`, and :meth:`close` once
        the bar's last lap is in (the simulation is over: what follows prints plain lines)."""
        self.update(done)
        if int(done) >= self.total:
            self.close()

    def update(self, done: int, total: int | None = None) -> None:
        """``done`` laps finished in all (the progress callbacks' signature)."""
        with self._lock:
            if self.closed:
                return
            if self._steps is not None:
                self._steps_at_lap = float(self._steps()) / self.instances
            # the count and its postfix in one frame: tqdm's update draws the new count
            # beside the old postfix (a last lap beside the time that was left before it)
            self.bar.n = int(done)
            self.bar.set_postfix_str(self._postfix(), refresh=True)

    def write(self, text: str) -> None:
        """A line above the bar; after :meth:`close`, a plain line on stderr."""
        if self.closed:
            print(text, file=sys.stderr)
        else:
            self.bar.write(text)

    def close(self) -> None:
        """End the bar where it stands (idempotent): the simulation is over, whatever comes
        after it (the bound, saving, figures) is reported as plain lines."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._stop.set()
            self.bar.set_postfix_str(
                "done" if self.bar.n >= self.total else "stopped", refresh=False
            )
            self.bar.close()


__all__ = ["LapProgress"]
