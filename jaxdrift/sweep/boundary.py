"""Adaptive boundary sampling: where a scalar target crosses a level, in rounds of batches.

A boundary study evaluates points in rounds (one round = up to ``batch`` points run as one
vmapped batch) and wants the set where the target crosses ``level`` (e.g. a 0/1 "drifts
within 12 laps" label at 0.5). The sampler proposes each round from what was told before and
nothing else, so a study resumes by replaying its stored rounds into a fresh sampler::

    s = BoundarySampler(axes, level=0.5, budget=90, batch=16)
    while pts := s.ask():
        s.tell(pts, evaluate(pts))      # NaN = failed evaluation

1 axis: batched k-section (monotone target). 2 axes: ``adaptive.Learner2D``; 3+ axes:
``adaptive.LearnerND``; both with an isoline loss floored at the per-axis resolution.
Post-processing (maps, lines, exports) is in ``jaxdrift.sweep.boundary_lines``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import griddata
from scipy.spatial import QhullError

from jaxdrift.sweep.boundary_lines import crossings_1d

METHODS = ("auto", "ksection", "adaptive")


@dataclass(frozen=True)
class Axis:
    """One continuous axis ``[lo, hi]``; ``resolution`` (axis units) is the spacing below which
    sampling stops (1-D: the answer is known to +-resolution)."""

    name: str
    lo: float
    hi: float
    resolution: float

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"axis name must be a non-empty string, got {self.name!r}")
        lo, hi, res = (float(v) for v in (self.lo, self.hi, self.resolution))
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"axis {self.name!r}: lo must be < hi (finite), got [{lo}, {hi}]")
        if not (math.isfinite(res) and 0.0 < res < hi - lo):
            raise ValueError(
                f"axis {self.name!r}: resolution must be in (0, hi - lo = {hi - lo:g}), got {res}"
            )
        for field, v in (("lo", lo), ("hi", hi), ("resolution", res)):
            object.__setattr__(self, field, v)

    @property
    def span(self) -> float:
        return self.hi - self.lo


def straddle_size(P, V, level: float) -> np.ndarray:
    """Isoline loss of simplices: the longest edge where the vertex values straddle ``level``
    and that edge is longer than 1, else 0.

    Args:
        P: ``(..., d+1, d)`` vertices in resolution units (each axis divided by its resolution).
        V: ``(..., d+1)`` vertex values.
    """
    P, V = np.asarray(P, dtype=float), np.asarray(V, dtype=float)
    size = np.linalg.norm(P[..., :, None, :] - P[..., None, :, :], axis=-1).max(axis=(-2, -1))
    lo, hi = V.min(axis=-1), V.max(axis=-1)
    straddle = (lo <= level) & (hi >= level) & (hi > lo)
    return np.where(straddle & (size > 1.0 + 1e-9), size, 0.0)


def _first_grid(axes, batch: int) -> list[tuple[float, ...]]:
    """Round 1 of the adaptive method: a regular grid of at most ``batch`` points including all
    corners; counts start at 2 per axis and grow on the axis with the widest spacing in
    resolution units (ties: the first axis) while the product stays <= batch."""
    n = [2] * len(axes)
    while True:
        gap = [a.span / a.resolution / (k - 1) for a, k in zip(axes, n, strict=True)]
        i = int(np.argmax(gap))
        if math.prod(n) // n[i] * (n[i] + 1) > batch:
            break
        n[i] += 1
    ticks = [np.linspace(a.lo, a.hi, k) for a, k in zip(axes, n, strict=True)]
    grids = np.meshgrid(*ticks, indexing="ij")
    return [tuple(float(x) for x in p) for p in np.stack([g.ravel() for g in grids], axis=1)]


class BoundarySampler:
    """Proposes rounds of points near where the target crosses ``level``; deterministic.

    Args:
        axes: the continuous axes (1 for k-section; 2 or more for the adaptive method).
        level: the level whose crossing is sought (target units).
        budget: the most points evaluated in all (>= batch).
        batch: the most points per round (>= 2**len(axes): round 1 needs the corners).
        method: "auto" (1 axis: "ksection", else "adaptive"), "ksection" or "adaptive".

    Attributes:
        points, values: all told so far, in told order (values ``(n,)``, NaN = failed);
        round_of: the round of each.
        rounds: rounds told. bracket (1-D): the final ``(lo, hi)`` around the crossing, None
        when the ends do not bracket one. warnings: strings for the report.
    """

    def __init__(self, axes, level: float, budget: int, batch: int, method: str = "auto"):
        axes = list(axes)
        if not axes or not all(isinstance(a, Axis) for a in axes):
            raise ValueError("axes must be a non-empty list of Axis")
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise ValueError(f"axes: names must be unique, got {names}")
        real = isinstance(level, numbers.Real) and not isinstance(level, bool)
        if not (real and math.isfinite(level)):
            raise ValueError(f"level must be a finite number, got {level!r}")
        d = len(axes)
        for field, v, lo in (("batch", batch, 2**d), ("budget", budget, batch)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(
                    f"{field} must be an integer >= {lo} ("
                    + ("2**number of axes" if field == "batch" else "batch")
                    + f"), got {v!r}"
                )
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if method == "auto":
            method = "ksection" if d == 1 else "adaptive"
        if method == "ksection" and d != 1:
            raise ValueError(f"method 'ksection' needs exactly 1 axis, got {d}")
        if method == "adaptive" and d == 1:
            raise ValueError("method 'adaptive' needs 2 or more axes; 1 axis uses 'ksection'")
        self.axes, self.level = tuple(axes), float(level)
        self.budget, self.batch, self._method = int(budget), int(batch), method
        self.points: list[tuple[float, ...]] = []
        self._values: list[float] = []
        self._round_of: list[int] = []
        self.rounds, self.warnings, self.bracket = 0, [], None
        self._asked, self._stop, self._n_cross = None, "", 0
        self._res = np.array([a.resolution for a in axes])
        if method == "adaptive":
            self._learner = self._make_learner()

    # -- public --------------------------------------------------------------------------------
    @property
    def method(self) -> str:
        return self._method

    @property
    def values(self) -> np.ndarray:
        return np.array(self._values, dtype=float)

    @property
    def round_of(self) -> np.ndarray:
        """The round (1, 2, ...) each told point was asked in, ``(n,)``."""
        return np.array(self._round_of, dtype=int)

    @property
    def done(self) -> bool:
        return bool(self._stop) or len(self.points) >= self.budget

    def ask(self) -> list[tuple[float, ...]]:
        """The next round (<= batch points; fewer near the end of the budget); [] when done.
        Asking again before telling returns the same round."""
        if self._asked is None and not self.done:
            n = min(self.batch, self.budget - len(self.points))
            if self.rounds == 0:
                pts = self._round_one(n)
            elif self._method == "ksection":
                a, b = self.bracket
                pts = [(a + (b - a) * k / (n + 1),) for k in range(1, n + 1)]
            else:
                pts = self._ask_learner(n)
            if not pts:
                self._stop = "every straddling simplex is below the resolution"
                return []
            self._asked = pts
        return list(self._asked or [])

    def tell(self, points, values) -> None:
        """Values of the round just asked, in the order asked (NaN or inf = failed)."""
        asked = self._asked
        if asked is None:
            raise ValueError("tell() without a pending ask(): call ask() first")
        P = np.asarray(points, dtype=float)
        V = np.asarray(values, dtype=float).ravel()
        if V.shape != (len(asked),):
            raise ValueError(f"values: expected {len(asked)} values, got {V.size}")
        if P.shape != (len(asked), len(self.axes)) or not np.allclose(
            P, np.asarray(asked), rtol=0.0, atol=1e-12 * self._res.min()
        ):
            raise ValueError("points: tell() takes the points of the round just asked, in order")
        V = np.where(np.isfinite(V), V, np.nan)
        self._asked = None
        self.points += asked
        self._values += [float(v) for v in V]
        self.rounds += 1
        self._round_of += [self.rounds] * len(asked)
        if n_bad := int(np.isnan(V).sum()):
            self.warnings.append(
                f"round {self.rounds}: {n_bad} of {V.size} evaluations failed (NaN) and are ignored"
            )
        if self._method == "ksection":
            self._tell_ksection()
        else:
            self._tell_learner(asked, V)

    def describe(self) -> str:
        """One sentence for the report: method, loss, stopping rule, outcome."""
        n, r, lv, b = len(self.points), self.rounds, f"{self.level:g}", self.batch
        stop = self._stop or ("the budget is spent" if n >= self.budget else "not finished")
        if self._method == "ksection":
            a = self.axes[0]
            head = f"Batched k-section on {a.name} over [{a.lo:g}, {a.hi:g}]"
            if self.rounds and self.bracket is None:
                return (
                    f"{head}: the {n} points of round 1 do not bracket a crossing of "
                    f"level {lv} (all on one side), so it stopped after round 1."
                )
            where = (
                ""
                if self.bracket is None
                else (
                    f"; the crossing of level {lv} lies in [{self.bracket[0]:.6g}, "
                    f"{self.bracket[1]:.6g}], estimate {sum(self.bracket) / 2:.6g}"
                )
            )
            return (
                f"{head}: round 1 spaces {b} points equally incl. the ends, each later "
                f"round up to {b} equally inside the bracket ({b + 1}-fold narrower), until "
                f"it is <= 2 x resolution = {2 * a.resolution:g} wide or the budget "
                f"{self.budget} is spent; stopped because {stop} after {n} points in {r} "
                f"rounds{where}."
            )
        kind = "Learner2D" if len(self.axes) == 2 else "LearnerND"
        return (
            f"adaptive.{kind} over {' x '.join(a.name for a in self.axes)}: a regular grid, "
            f"then rounds of up to {b} points by an isoline loss (longest edge, in "
            f"resolution units, of simplices whose values straddle level {lv}; zero at <= 1 "
            f"resolution), until that loss is zero or the budget {self.budget} is spent; "
            f"stopped because {stop} after {n} points in {r} rounds."
        )

    # -- round one and k-section -----------------------------------------------------------------
    def _round_one(self, n: int) -> list[tuple[float, ...]]:
        if self._method == "ksection":
            a = self.axes[0]
            return [(float(x),) for x in np.linspace(a.lo, a.hi, n)]
        return _first_grid(self.axes, n)

    def _tell_ksection(self) -> None:
        found = crossings_1d(self.points, self._values, self.level)
        if len(found) > 1 and len(found) != self._n_cross:
            self.warnings.append(
                f"non-monotone target: {len(found)} crossings of level "
                f"{self.level:g} seen after round {self.rounds}; the lowest "
                f"is refined"
            )
        self._n_cross = len(found)
        if not found:  # only after round 1: a bracket's finite ends always keep a crossing
            self._stop = "round 1 does not bracket a crossing"
            return
        previous, self.bracket = self.bracket, found[0]
        if previous == self.bracket:
            self.warnings.append(f"round {self.rounds} failed inside the bracket (NaN); stopping")
            self._stop = "a round failed inside the bracket"
        elif self.bracket[1] - self.bracket[0] <= 2 * self.axes[0].resolution * (1 + 1e-12):
            self._stop = "the bracket is <= 2 x resolution wide"

    # -- adaptive ----------------------------------------------------------------------------
    def _make_learner(self):
        import adaptive

        level, res = self.level, self._res
        if len(self.axes) == 2:
            (a, b) = self.axes
            learner = adaptive.Learner2D(None, bounds=[(a.lo, a.hi), (b.lo, b.hi)])
            # Scaled coordinates proportional to resolution units, so the learner's own point
            # choice (centroid or longest-edge midpoint) is isotropic in resolution units.
            learner.aspect_ratio = (b.span / b.resolution) / (a.span / a.resolution)
            unit = learner.xy_scale / res
            learner.stack_size = 1  # each ask recomputes the losses (adaptive's advice)

            def loss(ip):
                S = ip.tri.simplices
                return straddle_size(ip.tri.points[S] * unit, ip.values[S][..., 0], level)

            learner.loss_per_triangle = loss
            return learner
        unit_nd = np.array([a.span for a in self.axes]) / res

        def loss_nd(simplex, values, value_scale):
            v = np.asarray(values, dtype=float).ravel()
            return float(straddle_size(np.asarray(simplex) * unit_nd, v, level * value_scale))

        bounds = [(a.lo, a.hi) for a in self.axes]
        try:  # the pure-Python triangulation: a Rust one, where installed, might order ties apart
            return adaptive.LearnerND(None, bounds, loss_nd, triangulation_backend="python")
        except TypeError:  # adaptive < 1.4 has only the Python triangulation
            return adaptive.LearnerND(None, bounds, loss_nd)

    def _ask_learner(self, n: int) -> list[tuple[float, ...]]:
        """Up to n points of positive loss. Learner2D: one ``ask(1)`` at a time, each pending
        (interpolated) so the next goes elsewhere, then ``remove_unfinished``; its ``ask(n,
        tell_pending=False)`` takes the n top losses of one triangulation and fills rounds less
        (linear test boundary: 8 rounds, 90 points against 6, 79). LearnerND's does the former;
        its losses do not increase along a round, so the zero-loss tail is cut."""
        learner = self._learner
        if len(self.axes) > 2:
            points, losses = learner.ask(n, tell_pending=False)
            keep = [p for p, l in zip(points, losses, strict=True) if l > 0]
            return [tuple(float(x) for x in p) for p in keep]
        out, seen = [], set(self.points)
        while len(out) < n:
            (p,), (l,) = learner.ask(1)
            p = tuple(float(x) for x in p)
            if not l > 0 or p in seen:
                break
            out.append(p)
            seen.add(p)
        learner.remove_unfinished()
        return out

    def _tell_learner(self, asked, V) -> None:
        # The learner never sees NaN: a failed point is told the interpolant of the finite
        # values told so far (nearest outside their hull; the level when there are none), so
        # the learner neither re-asks it nor sees a feature there. Post-processing drops it.
        surrogate = V.copy()
        bad = ~np.isfinite(V)
        if bad.any():
            P, A = np.asarray(self.points) / self._res, np.asarray(self._values)
            ok = np.isfinite(A)
            Q = np.asarray(asked)[bad] / self._res
            if ok.sum() == 0:
                surrogate[bad] = self.level
            else:
                near = griddata(P[ok], A[ok], Q, method="nearest")
                try:
                    lin = griddata(P[ok], A[ok], Q, method="linear")
                except (QhullError, ValueError):  # too few or degenerate finite points
                    lin = near
                surrogate[bad] = np.where(np.isfinite(lin), lin, near)
        self._learner.tell_many(asked, [float(v) for v in surrogate])
        if self._learner.loss() <= 0:
            A = self.values[np.isfinite(self.values)]
            one_side = A.size == 0 or (A >= self.level).all() or (A < self.level).all()
            self._stop = (
                "no value lies across the level: no crossing found"
                if one_side
                else "every straddling simplex is below the resolution"
            )


# -- a probability band along one axis, from replicated points ------------------------------
BAND = (0.05, 0.95)
BAND_HALF_WIDTH = 0.1  # a point's interval is precise enough at this half-width
BAND_START = 4  # replicates a new point is asked with first


class BandSampler:
    """Where a probability lies between two levels along one axis: each point is asked
    with a few replicates first and more only while its Wilson interval straddles a level
    of the band and is wider than ``half_width`` (up to ``cap``); new points go into the
    brackets where the estimated probability crosses a level, until each is at most
    2 x resolution wide. Deterministic: a study resumes by replaying what it was told.

    Args:
        axis: the continuous axis. band: ``(low, high)`` levels of the probability.
        budget: the most instances (point-replicates) in all. batch: points per round of
        new points (round 1 spaces them over the axis, its ends included). start: the
        replicates of a new point; cap: the most of any point (>= start).

    ``ask()`` returns requests ``(x, k0, k1)``: replicates ``k0 .. k1 - 1`` at ``x`` (the
    replicate numbers are global, so replicate k of a point is one perturbation however
    late it is asked); ``tell(requests, outcomes)`` takes each request's ``k1 - k0``
    outcomes (1 drift, 0 none, NaN no answer) in the order asked.
    """

    def __init__(
        self,
        axis: Axis,
        budget: int,
        batch: int,
        start: int = BAND_START,
        cap: int = 64,
        band=BAND,
        half_width: float = BAND_HALF_WIDTH,
    ):
        lo, hi = (float(b) for b in band)
        if not 0.0 < lo < hi < 1.0:
            raise ValueError(f"band must be two levels 0 < low < high < 1, got {band!r}")
        if not 2 <= int(start) <= int(cap):
            raise ValueError(f"start must be in [2, cap = {cap}], got {start!r}")
        if int(batch) < 2 or int(budget) < int(batch) * int(start):
            raise ValueError(f"batch >= 2 and budget >= batch x start, got {batch}, {budget}")
        if not 0.0 < float(half_width) <= 0.5:
            raise ValueError(f"half_width must be in (0, 0.5], got {half_width!r}")
        self.axis, self.band = axis, (lo, hi)
        self.budget, self.batch = int(budget), int(batch)
        self.start, self.cap = int(start), int(cap)
        self.half_width = float(half_width)
        self.sites: dict[float, list[float]] = {}  # x -> outcome of each replicate, in order
        self.round_of: dict[float, int] = {}  # the round each point was first asked in
        self.rounds, self.warnings, self._asked, self._stop = 0, [], None, ""

    @property
    def method(self) -> str:
        return "band"

    @property
    def used(self) -> int:
        return sum(len(v) for v in self.sites.values())

    @property
    def done(self) -> bool:
        return bool(self._stop)

    def table(self) -> dict:
        """Per point, sorted by x: ``x``, ``n`` (answers), ``k`` (drifts), ``replicates``,
        ``p`` and its Wilson bounds ``lower``/``upper`` (arrays)."""
        from jaxdrift.analysis.replicates import wilson_interval

        xs = np.array(sorted(self.sites), dtype=float)
        y = [np.asarray(self.sites[x], float) for x in xs]
        n = np.array([np.isfinite(v).sum() for v in y], dtype=np.int64)
        k = np.array([np.nansum(v) for v in y], dtype=np.int64)
        lo, hi = wilson_interval(k, n)
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(n > 0, k / np.maximum(n, 1), np.nan)
        reps = np.array([len(v) for v in y], dtype=np.int64)
        return {"x": xs, "n": n, "k": k, "replicates": reps, "p": p, "lower": lo, "upper": hi}

    def _straddles(self, lo, hi):
        return np.any([(lo <= q) & (hi >= q) for q in self.band], axis=0)

    def _more_replicates(self, t) -> list[tuple[float, int, int]]:
        half = (t["upper"] - t["lower"]) / 2
        need = (
            self._straddles(t["lower"], t["upper"])
            & ~(half <= self.half_width)
            & (t["replicates"] < self.cap)
        )
        return [
            (float(x), int(r), int(min(2 * r, self.cap)))
            for x, r in zip(t["x"][need], t["replicates"][need], strict=True)
        ]

    def brackets(self, t=None) -> dict:
        """``{level: [(a, b), ...]}``: brackets between neighbouring points whose estimated
        probability lies on either side of each level, lowest first."""
        t = self.table() if t is None else t
        return {q: crossings_1d(t["x"], t["p"], q) for q in self.band}

    def _new_points(self, t) -> list[tuple[float, int, int]]:
        wide = []
        for found in self.brackets(t).values():
            for br in dict.fromkeys(found[:1] + found[-1:]):  # the band's outer edges
                if br[1] - br[0] > 2 * self.axis.resolution * (1 + 1e-12) and br not in wide:
                    wide.append(br)
        if not wide:
            return []
        m = max(1, self.batch // len(wide))
        pts = sorted({a + (b - a) * j / (m + 1) for a, b in sorted(wide) for j in range(1, m + 1)})
        return [(float(x), 0, self.start) for x in pts if x not in self.sites]

    def ask(self) -> list[tuple[float, int, int]]:
        """The next round of requests; [] when done. Asking again before telling returns
        the same round."""
        if self._asked is not None or self.done:
            return list(self._asked or [])
        if self.rounds == 0:
            a = self.axis
            req = [(float(x), 0, self.start) for x in np.linspace(a.lo, a.hi, self.batch)]
        else:
            t = self.table()
            req = self._more_replicates(t)
            if not req:
                req = self._new_points(t)
                if not req:
                    self._stop = (
                        "every edge bracket is <= 2 x resolution wide and no "
                        "point's interval needs more replicates"
                    )
                    return []
        left, out = self.budget - self.used, []
        for x, k0, k1 in req:  # as many as the budget holds, in order
            k1 = min(k1, k0 + left)
            if k1 - k0 < (self.start if k0 == 0 else 1):
                break
            out.append((x, k0, k1))
            left -= k1 - k0
        if not out:
            self._stop = "the budget is spent"
            return []
        self._asked = out
        return list(out)

    def tell(self, requests, outcomes) -> None:
        if self._asked is None:
            raise ValueError("tell() without a pending ask(): call ask() first")
        if [tuple(r) for r in requests] != self._asked:
            raise ValueError("requests: tell() takes the requests of the round just asked")
        self.rounds += 1
        bad = 0
        for (x, k0, k1), ys in zip(self._asked, outcomes, strict=True):
            ys = np.asarray(ys, float).ravel()
            if ys.shape != (k1 - k0,):
                raise ValueError(f"outcomes at {x}: expected {k1 - k0}, got {ys.size}")
            got = self.sites.setdefault(x, [])
            if len(got) != k0:
                raise ValueError(f"at {x}: replicates {k0}.. told after {len(got)}")
            got += [float(v) if np.isfinite(v) else np.nan for v in ys]
            self.round_of.setdefault(x, self.rounds)
            bad += int(np.sum(~np.isfinite(ys)))
        if bad:
            self.warnings.append(
                f"round {self.rounds}: {bad} replicates failed (no answer) and are left out"
            )
        self._asked = None
        if self.used >= self.budget:
            self._stop = "the budget is spent"

    def edges(self) -> list[dict]:
        """The band's edges: for each level, every crossing of the estimated probability
        (``estimate``: linear between the bracketing points) with its range (``low``,
        ``high``: the span of the points around it whose 95 % interval contains the level,
        out to the nearest point whose interval excludes it; NaN where no point on that
        side excludes it, an open end) and the bracket."""
        t = self.table()
        x, p, lo, hi = t["x"], t["p"], t["lower"], t["upper"]
        out = []
        for q, found in self.brackets(t).items():
            holds = (lo <= q) & (hi >= q)
            for a, b in found:
                i, j = int(np.searchsorted(x, a)), int(np.searchsorted(x, b))
                pa, pb = p[i], p[j]
                est = a + (b - a) * (pa - q) / (pa - pb) if pa != pb else 0.5 * (a + b)
                left, right = i, j
                while left >= 0 and holds[left]:
                    left -= 1
                while right < x.size and holds[right]:
                    right += 1
                nan = float("nan")
                out.append(
                    {
                        "level": q,
                        "estimate": float(est),
                        "bracket": (a, b),
                        "low": float(x[left]) if left >= 0 else nan,
                        "high": float(x[right]) if right < x.size else nan,
                    }
                )
        return sorted(out, key=lambda e: e["estimate"])

    def band_extent(self) -> tuple[float, float] | None:
        """``(first, last)`` edge estimates: where the probability leaves and re-enters
        the levels' outside; None when it never crosses a level."""
        e = self.edges()
        return (e[0]["estimate"], e[-1]["estimate"]) if e else None

    def describe(self) -> str:
        a, (ql, qh) = self.axis, self.band
        stop = self._stop or "not finished"
        pts, used = len(self.sites), self.used
        head = (
            f"Probability band {ql:g} < p < {qh:g} on {a.name} over [{a.lo:g}, {a.hi:g}]: "
            f"round 1 spaces {self.batch} points incl. the ends with {self.start} "
            f"replicates each; a point whose 95 % Wilson interval straddles a level and is "
            f"wider than +-{self.half_width:g} gets twice its replicates (at most "
            f"{self.cap}); then up to {self.batch} new points go into the outer brackets "
            f"of each level, until they are <= 2 x resolution = {2 * a.resolution:g} wide "
            f"or {self.budget} instances are spent; stopped because {stop} after {pts} "
            f"points, {used} instances, {self.rounds} rounds"
        )
        ext = self.band_extent()
        if ext is None:
            return head + "; the estimated probability crosses neither level."
        return head + f"; the band spans {ext[0]:.6g} to {ext[1]:.6g}."
