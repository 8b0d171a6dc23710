"""Closed tracks made of straights and constant-curvature arcs.

(About 400 lines: the Track pytree and its projection are one concept; the friction map's
logic lives in friction.py, the track library in library.py.)

A :class:`Track` is an ``equinox.Module`` whose leaves are float64 arrays, so it
can be passed through ``jax.jit`` / ``jax.vmap`` like any other parameter pytree.
Every method is written for one point (scalar ``s`` or scalar ``X, Y``) and is
branch-free; the arc-length services also broadcast over arrays, and
:meth:`Track.project` broadcasts through ``jnp.vectorize``. vmap it otherwise.

Conventions: start/finish line at the origin, initial heading +X, arc length
``s`` in metres wrapped to ``[0, L)``, heading unwrapped along one lap (it runs
from 0 to the total turn, 2 pi for a counter-clockwise loop), lateral offset
``e_y`` positive to the LEFT of the direction of travel. Non-finite inputs give NaN
(curvature, heading, position, projection), never a plausible finite answer.

A track may carry a friction map ``mu(s)`` (:mod:`jaxdrift.track.friction`), read with
:meth:`Track.friction`, and a width profile (:mod:`jaxdrift.track.width`: left and right
half-widths along ``s``), read with :meth:`Track.width_left` / :meth:`Track.width_right`;
a track without either behaves as it did before they existed, bit for bit (each service
takes a static branch on the map's shape).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.track import friction as _fr
from jaxdrift.track import width as _wd

_TWO_PI = 2.0 * math.pi
# Closure tolerance cap (m and rad): looser would let an open path pass for a loop.
CLOSURE_TOL_MAX = 1e-3


def _chord(ds, kappa):
    """Displacement factor and mid-heading offset of a segment piece of length ``ds``.

    The chord of an arc of length ``ds`` and curvature ``kappa`` has length
    ``ds * sinc(kappa ds / 2)`` and points along the mid-heading; the same formula
    is exact for a straight (``kappa = 0``), so no branch is needed.
    """
    half_turn = 0.5 * kappa * ds
    return ds * jnp.sinc(half_turn / jnp.pi), half_turn


def segment_start_poses(lengths: np.ndarray, kappas: np.ndarray):
    """Start pose of every segment and the end pose of the loop (float64 numpy).

    Returns ``(x0, y0, theta0, s0)`` of shape ``(S,)`` each and ``(x_end, y_end,
    theta_end, length)``; each segment is advanced with its exact closed form.
    """
    n = lengths.shape[0]
    x0, y0, th0, s0 = (np.zeros(n) for _ in range(4))
    x = y = th = s = 0.0
    for i in range(n):
        x0[i], y0[i], th0[i], s0[i] = x, y, th, s
        ell, k = float(lengths[i]), float(kappas[i])
        chord = ell * float(np.sinc(0.5 * k * ell / math.pi))
        x += chord * math.cos(th + 0.5 * k * ell)
        y += chord * math.sin(th + 0.5 * k * ell)
        th += k * ell
        s += ell
    return (x0, y0, th0, s0), (x, y, th, s)


# Projection windows on tracks of more segments than this search only the segments near
# the window (window_pieces of them) instead of all: an imported circuit has ~800.
GATHER_MIN = 64
WINDOW_MAX = 6.0  # m, the widest window the engine projects with


def _window_pieces(lengths: np.ndarray, s0: np.ndarray, total: float) -> int:
    """``Track.window_pieces``: the most segments a window of ``2 * WINDOW_MAX`` m meets
    (starting in any segment, counted around the loop), plus the one before it; 0 where
    that is every segment or the track is small."""
    S = lengths.shape[0]
    if S <= GATHER_MIN:
        return 0
    ext = np.concatenate([s0, s0 + total, s0 + 2.0 * total])
    # a window starting in segment i meets i and every segment starting before its end
    reach = np.searchsorted(ext, s0 + lengths + 2.0 * WINDOW_MAX, side="left") - np.arange(S)
    k = int(reach.max()) + 2
    return 0 if k >= S else k


class Track(eqx.Module):
    """A closed loop of straights and arcs, with its geometric services.

    All fields are float64 arrays; ``S`` is the number of segments.

    Attributes:
        seg_length: ``(S,)`` segment lengths [m].
        seg_kappa: ``(S,)`` segment curvatures [1/m], positive = left turn.
        seg_s0: ``(S,)`` arc length at each segment start [m].
        seg_x0, seg_y0: ``(S,)`` segment start point [m].
        seg_theta0: ``(S,)`` heading at each segment start [rad], unwrapped.
        length: ``()`` lap length ``L`` [m].
        half_width: ``()`` half of the drivable width [m]; on a track with a width profile,
            the largest half-width on either side (what the projection's search radius needs;
            the corridor itself is read with :meth:`width_left` / :meth:`width_right`).
        fr_s_start, fr_s_end, fr_mu: ``(P,)`` friction patches: arc-length interval [m]
            (``s_start > s_end`` crosses the start line) and friction coefficient.
        fr_prof_s, fr_prof_mu: ``(Q,)`` tabulated friction profile: knots in ``[0, L)``
            [m], strictly increasing, and values; periodic, piecewise-linear.
            ``P = 0`` / ``Q = 0``: no patches / no profile.
        wd_s, wd_left, wd_right: ``(K,)`` width profile: knots in ``[0, L)`` [m], strictly
            increasing, and the half-widths to the left and right of the centreline there
            [m]; periodic, piecewise-linear. ``K = 0``: ``half_width`` on both sides.
        name: the track's name (static, so it never becomes a tracer).
    """

    seg_length: jax.Array
    seg_kappa: jax.Array
    seg_s0: jax.Array
    seg_x0: jax.Array
    seg_y0: jax.Array
    seg_theta0: jax.Array
    length: jax.Array
    half_width: jax.Array
    fr_s_start: jax.Array
    fr_s_end: jax.Array
    fr_mu: jax.Array
    fr_prof_s: jax.Array
    fr_prof_mu: jax.Array
    wd_s: jax.Array
    wd_left: jax.Array
    wd_right: jax.Array
    name: str = eqx.field(static=True, default="track")
    # Segments a projection window (up to WINDOW_MAX m each way) can meet, plus one; 0: the
    # window search tries every segment (every track of GATHER_MIN segments or fewer).
    window_pieces: int = eqx.field(static=True, default=0)

    # ------------------------------------------------------------ construction
    @classmethod
    def from_segments(
        cls,
        lengths: Sequence[float],
        curvatures: Sequence[float],
        half_width: float = 0.75,
        name: str = "track",
        closure_tol: float = 1e-6,
        width: tuple[Sequence[float], Sequence[float], Sequence[float]] | None = None,
    ) -> Track:
        """Build and validate a track from segment lengths [m] and curvatures [1/m].

        ``width``: a width profile ``(s, left, right)`` (:func:`width.attach`), which then
        replaces ``half_width`` (not checked, not used).

        Raises:
            ValueError: on non-positive or non-finite lengths, a segment turning
                more than a full circle, a non-positive half-width or one not below the
                smallest corner radius (the inner edge would cross itself), a
                ``closure_tol`` outside ``(0, 1e-3]``, or a loop that does not close
                (end point farther than ``closure_tol`` m from the origin, or heading
                change not a multiple of 2 pi to ``closure_tol`` rad).
        """
        if not jax.config.jax_enable_x64:
            raise RuntimeError(
                "jaxdrift tracks are float64: call "
                "jax.config.update('jax_enable_x64', True) before building one"
            )
        ell = np.asarray(lengths, dtype=np.float64).reshape(-1)
        kap = np.asarray(curvatures, dtype=np.float64).reshape(-1)
        if ell.shape != kap.shape or ell.size == 0:
            raise ValueError(
                f"track {name!r}: need as many curvatures as lengths (>= 1), "
                f"got {ell.size} lengths and {kap.size} curvatures"
            )
        bad = np.flatnonzero(~(np.isfinite(ell) & (ell > 0.0)))
        if bad.size:
            raise ValueError(
                f"track {name!r}: segment lengths must be positive and finite; "
                f"segments {bad.tolist()} have {ell[bad].tolist()} m"
            )
        if not np.all(np.isfinite(kap)):
            raise ValueError(f"track {name!r}: curvatures must be finite")
        # The projection wraps arc angles into one turn, so no single arc may overlap itself.
        over = np.flatnonzero(np.abs(kap * ell) > _TWO_PI * (1.0 + 1e-12))
        if over.size:
            raise ValueError(f"track {name!r}: segments {over.tolist()} turn more than 2 pi")
        if width is not None:
            half_width = 1.0  # replaced by the profile's, which is checked corner by corner
        if not (math.isfinite(half_width) and half_width > 0.0):
            raise ValueError(f"track {name!r}: half_width must be positive, got {half_width}")
        arcs = np.flatnonzero(kap != 0.0)
        if arcs.size and width is None:
            tight = arcs[np.argmax(np.abs(kap[arcs]))]
            r_min = 1.0 / abs(float(kap[tight]))
            if half_width >= r_min:
                raise ValueError(
                    f"track {name!r}: half_width = {half_width:g} m must be below the "
                    f"smallest corner radius, {r_min:.6g} m (segment {int(tight)}); the "
                    "inner edge would cross itself"
                )
        if not (math.isfinite(closure_tol) and 0.0 < closure_tol <= CLOSURE_TOL_MAX):
            raise ValueError(
                f"track {name!r}: closure_tol = {closure_tol!r} must be in "
                f"(0, {CLOSURE_TOL_MAX:g}] (m and rad); a looser tolerance would accept "
                "a path that is not a closed loop"
            )

        (x0, y0, th0, s0), (x_end, y_end, th_end, total) = segment_start_poses(ell, kap)
        pos_err = math.hypot(x_end, y_end)
        head_err = abs(th_end - _TWO_PI * round(th_end / _TWO_PI))
        if pos_err > closure_tol or head_err > closure_tol:
            raise ValueError(
                f"track {name!r} does not close: closure error {pos_err:.3e} m "
                f"(end point ({x_end:.6g}, {y_end:.6g}) m), heading error "
                f"{head_err:.3e} rad (total turn {th_end:.9g} rad); "
                f"tolerance {closure_tol:g}"
            )
        f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
        none = np.zeros(0)
        track = cls(
            seg_length=f64(ell),
            seg_kappa=f64(kap),
            seg_s0=f64(s0),
            seg_x0=f64(x0),
            seg_y0=f64(y0),
            seg_theta0=f64(th0),
            length=f64(total),
            half_width=f64(half_width),
            fr_s_start=f64(none),
            fr_s_end=f64(none),
            fr_mu=f64(none),
            fr_prof_s=f64(none),
            fr_prof_mu=f64(none),
            wd_s=f64(none),
            wd_left=f64(none),
            wd_right=f64(none),
            name=name,
            window_pieces=_window_pieces(ell, s0, total),
        )
        if width is None:
            return track
        try:
            return _wd.attach(track, *width)
        except (TypeError, ValueError) as e:
            raise ValueError(f"track {name!r}: {e}") from None

    def with_friction(
        self,
        patches: Sequence[tuple[float, float, float]] = (),
        profile: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> Track:
        """This track with its friction map replaced; see :func:`friction.attach`."""
        return _fr.attach(self, patches, profile)

    def with_width(
        self, s: Sequence[float], left: Sequence[float], right: Sequence[float]
    ) -> Track:
        """This track with a width profile; see :func:`width.attach`."""
        return _wd.attach(self, s, left, right)

    @property
    def has_width_profile(self) -> bool:
        """Whether the width varies along the track (static: decided by the profile's shape)."""
        return self.wd_s.shape[0] > 0

    def defining_leaves(self) -> tuple[str, ...]:
        """Names of the leaves that define this track (the others follow from them), for
        content digests: a width profile's only where there is one, so a constant-width
        track's digests are the ones it always had."""
        return DEFINING_LEAVES + (WIDTH_LEAVES if self.has_width_profile else ())

    @property
    def num_segments(self) -> int:
        """Number of segments ``S``."""
        return self.seg_length.shape[0]

    @property
    def has_friction_map(self) -> bool:
        """Whether friction varies along the track (static: decided by the map's shapes)."""
        return self.fr_mu.shape[0] > 0 or self.fr_prof_s.shape[0] > 0

    @property
    def total_turn(self) -> jax.Array:
        """Heading change over one lap [rad]: 2 pi for a counter-clockwise loop."""
        return self.seg_theta0[-1] + self.seg_kappa[-1] * self.seg_length[-1]

    # ------------------------------------------------------ services at s
    def wrap(self, s):
        """Arc length ``s`` [m] (any shape) wrapped into ``[0, L)``."""
        s = jnp.mod(s, self.length)
        # mod of a tiny negative number rounds to L itself; fold it back to 0.
        return jnp.where(s >= self.length, s - self.length, s)

    def segment_index(self, s):
        """Index of the segment containing ``s`` (wrapped); joints belong to the next one."""
        idx = jnp.searchsorted(self.seg_s0, self.wrap(s), side="right") - 1
        return jnp.clip(idx, 0, self.num_segments - 1)

    def _local(self, s):
        idx = self.segment_index(s)
        return idx, self.wrap(s) - self.seg_s0[idx]

    def centerline(self, s):
        """Centreline point at arc length ``s`` [m] -> ``(X, Y)`` [m], each shaped like ``s``."""
        idx, ds = self._local(s)
        chord, half_turn = _chord(ds, self.seg_kappa[idx])
        mid = self.seg_theta0[idx] + half_turn
        return self.seg_x0[idx] + chord * jnp.cos(mid), self.seg_y0[idx] + chord * jnp.sin(mid)

    def heading(self, s):
        """Centreline heading at ``s`` [rad], unwrapped within the lap (0 at the start)."""
        idx, ds = self._local(s)
        return self.seg_theta0[idx] + self.seg_kappa[idx] * ds

    def curvature(self, s):
        """Centreline curvature at ``s`` [1/m], positive = turning left; NaN if ``s`` is not
        finite."""
        kappa = self.seg_kappa[self.segment_index(s)]
        return jnp.where(jnp.isfinite(s), kappa, jnp.nan)

    def friction(self, s, mu_base):
        """Friction coefficient at arc length ``s`` [m] (wrapped): the map over ``mu_base``.

        The profile's value if the track has one, else ``mu_base``; then the last patch
        containing ``s`` overrides it. Returns ``mu_base`` itself where nothing applies
        (bit for bit, also under jit/vmap), and ``mu_base`` unchanged on a track without a
        map. With a map, a non-finite ``s`` gives NaN. ``s`` and ``mu_base`` broadcast;
        written for one point, vmap it.
        """
        if not self.has_friction_map:
            return mu_base
        s = jnp.asarray(s, dtype=jnp.float64)
        sw = self.wrap(s)
        mu = mu_base
        if self.fr_prof_s.shape[0]:
            mu = _fr.profile_value(sw, self.fr_prof_s, self.fr_prof_mu, self.length)
        if self.fr_mu.shape[0]:
            mu = _fr.patch_value(sw, self.fr_s_start, self.fr_s_end, self.fr_mu, mu)
        return jnp.where(jnp.isfinite(s), mu, jnp.nan)

    def width_left(self, s):
        """Drivable half-width to the left of the centreline at ``s`` [m]: ``half_width``
        itself (the scalar leaf, not a copy) on a track without a width profile."""
        if not self.has_width_profile:
            return self.half_width
        return _fr.profile_value(self.wrap(s), self.wd_s, self.wd_left, self.length)

    def width_right(self, s):
        """Drivable half-width to the right of the centreline at ``s`` [m] (see
        :meth:`width_left`)."""
        if not self.has_width_profile:
            return self.half_width
        return _fr.profile_value(self.wrap(s), self.wd_s, self.wd_right, self.length)

    def side_margin(self, s, e_y):
        """Signed distance [m] from the offset ``e_y`` at ``s`` to the nearer border:
        ``half_width - |e_y|`` without a width profile, else ``min(left - e_y, right + e_y)``;
        negative outside the track."""
        if not self.has_width_profile:
            return self.half_width - jnp.abs(e_y)
        return jnp.minimum(self.width_left(s) - e_y, self.width_right(s) + e_y)

    def tangent(self, s):
        """Unit tangent at ``s`` -> shape ``s.shape + (2,)``."""
        th = self.heading(s)
        return jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1)

    def normal(self, s):
        """Unit left normal (tangent rotated +90 deg) at ``s`` -> shape ``s.shape + (2,)``."""
        th = self.heading(s)
        return jnp.stack([-jnp.sin(th), jnp.cos(th)], axis=-1)

    def frenet_to_xy(self, s, e_y):
        """Point at arc length ``s`` [m] and left offset ``e_y`` [m] -> ``(X, Y)`` [m]."""
        cx, cy = self.centerline(s)
        th = self.heading(s)
        return cx - e_y * jnp.sin(th), cy + e_y * jnp.cos(th)

    # ------------------------------------------------------------ projection
    def _closest(self, X, Y, t_lo, t_hi, x0, y0, th0, kappa):
        """Nearest point to ``(X, Y)`` on each segment piece ``t in [t_lo, t_hi]``.

        All segment arguments broadcast together; returns ``(t, dist2, e_y, rank)``,
        where ``rank`` is ``dist2`` nudged up for clipped (end-point) answers.
        """
        t_straight = (X - x0) * jnp.cos(th0) + (Y - y0) * jnp.sin(th0)
        is_arc = kappa != 0.0
        k_safe = jnp.where(is_arc, kappa, 1.0)
        dx = X - (x0 - jnp.sin(th0) / k_safe)  # vector from the arc centre
        dy = Y - (y0 + jnp.cos(th0) / k_safe)
        # At the centre every arc point is equally near; pick any direction, and keep
        # atan2 (and its gradient) away from (0, 0) so nothing turns into NaN.
        at_centre = dx * dx + dy * dy < 1e-24
        alpha = jnp.arctan2(jnp.where(at_centre, 0.0, dy), jnp.where(at_centre, 1.0, dx))
        theta_star = alpha + jnp.sign(k_safe) * (0.5 * jnp.pi)
        # Wrap around the piece's mid-angle: clipping then picks the nearer end.
        t_mid = 0.5 * (t_lo + t_hi)
        d_theta = jnp.mod(theta_star - (th0 + kappa * t_mid) + jnp.pi, _TWO_PI) - jnp.pi
        t_arc = t_mid + d_theta / k_safe
        t_free = jnp.where(is_arc, t_arc, t_straight)
        t = jnp.clip(t_free, t_lo, t_hi)

        chord, half_turn = _chord(t, kappa)
        ex = X - (x0 + chord * jnp.cos(th0 + half_turn))
        ey = Y - (y0 + chord * jnp.sin(th0 + half_turn))
        th = th0 + kappa * t
        d2 = ex * ex + ey * ey
        # Near a joint, a neighbour's end point is as near as the true foot point to
        # round-off (distances differ by ~ds^2); prefer the foot point so s is exact.
        rank = jnp.where(t == t_free, d2, d2 * (1.0 + 1e-9) + 1e-24)
        return t, d2, -jnp.sin(th) * ex + jnp.cos(th) * ey, rank

    def _nearest_global(self, X, Y):
        t, d2, e_y, rank = self._closest(
            X,
            Y,
            0.0,
            self.seg_length,
            self.seg_x0,
            self.seg_y0,
            self.seg_theta0,
            self.seg_kappa,
        )
        i = jnp.argmin(rank)
        return self.wrap(self.seg_s0[i] + t[i]), e_y[i], d2[i]

    def _project_global(self, X, Y):
        s, e_y, _ = self._nearest_global(X, Y)
        return _nan_unless_finite(X, Y, s, e_y)

    def _project_windowed(self, X, Y, s_prev, window):
        L = self.length
        w = jnp.minimum(window, L)
        s_c = self.wrap(s_prev)
        if self.window_pieces and isinstance(window, (int, float)) and window <= WINDOW_MAX:
            # only the segments from the one before the window's start on can meet it: the
            # same candidates (each with the same inputs) as the search over all of them
            first = self.segment_index(s_c - w) - 1
            pick = jnp.mod(
                first + jnp.arange(self.window_pieces, dtype=first.dtype), self.num_segments
            )
            seg = lambda a: a[pick]  # noqa: E731
        else:
            seg = lambda a: a  # noqa: E731
        # Each segment is tried at shifts -L, 0, +L so the window can straddle the
        # start/finish line; the piece inside the window is [t_lo, t_hi] (S, 3).
        base = seg(self.seg_s0)[:, None] + jnp.stack([-L, 0.0 * L, L])[None, :]
        t_lo = jnp.maximum(0.0, s_c - w - base)
        t_hi = jnp.minimum(seg(self.seg_length)[:, None], s_c + w - base)
        valid = t_lo <= t_hi
        t_lo = jnp.where(valid, t_lo, 0.0)
        t_hi = jnp.where(valid, t_hi, 0.0)

        def nearest(base, t_lo, t_hi, valid):
            """Nearest point on the valid pieces ``(S, c)``: ``(s, e_y, d2)``."""
            col = lambda a: a[:, None]  # noqa: E731
            t, d2, e_y, rank = self._closest(
                X,
                Y,
                t_lo,
                t_hi,
                col(seg(self.seg_x0)),
                col(seg(self.seg_y0)),
                col(seg(self.seg_theta0)),
                col(seg(self.seg_kappa)),
            )
            d2 = jnp.where(valid, d2, jnp.inf).reshape(-1)  # inf when nothing is in the window
            i = jnp.argmin(jnp.where(valid, rank, jnp.inf).reshape(-1))
            return self.wrap((base + t).reshape(-1)[i]), e_y.reshape(-1)[i], d2[i]

        def one_shift(args):
            # Two shifts of a segment meet the window only if L <= 2w + its length, so
            # below that the valid pieces are those of one shift per segment: the same
            # candidates with the same inputs in the same order, a third of the work
            # (the projection is a third of a step's assembly on the 16-segment paper80).
            j = jnp.argmax(args[3], axis=1)[:, None]
            return nearest(*(jnp.take_along_axis(a, j, axis=1) for a in args))

        one = (2.0 * w + jnp.max(self.seg_length) < L * (1.0 - 1e-9)) & _SINGLE_SHIFT
        # the same for every point of a track: under vmap this stays a branch, not a select
        s_win, e_win, d2_win = jax.lax.cond(
            one, one_shift, lambda a: nearest(*a), (base, t_lo, t_hi, valid)
        )
        # s_prev was wrong when the windowed answer is far from the centreline, or
        # when it sits on the window's edge (the local minimum lies outside the
        # window) while the global one is nearer: then go global.
        gap = jnp.abs(jnp.mod(s_win - s_c + 0.5 * L, L) - 0.5 * L)
        far = ~(d2_win <= (2.0 * self.half_width) ** 2)

        # The global search is needed only then; as a loop of zero or one pass it runs only
        # when some point needs it (under vmap, a batched cond would run it for every point,
        # and on a circuit of 800 pieces it costs ~6x the rest of the projection). The
        # body reads the pass count (x - 0 * passes: exact, -0.0 included): a body of
        # loop-invariant inputs alone would be hoisted out of the loop, and run every time.
        def global_pass(c):
            zero = c[0].astype(X.dtype) * 0.0
            return c[0] + 1, *self._nearest_global(X - zero, Y - zero), jnp.asarray(False)

        s_global, e_global, d2_global = jax.lax.while_loop(
            lambda c: c[4],
            global_pass,
            (jnp.zeros((), jnp.int32), s_win, e_win, d2_win, far | (gap >= w - 1e-9)),
        )[1:4]
        on_edge = (gap >= w - 1e-9) & (d2_global < d2_win)
        use_global = far | on_edge
        return _nan_unless_finite(
            X,
            Y,
            jnp.where(use_global, s_global, s_win),
            jnp.where(use_global, e_global, e_win),
        )

    def project(self, X, Y, s_prev=None, window=3.0):
        """Closest centreline point of ``(X, Y)`` [m] -> ``(s, e_y)`` [m].

        ``s`` is in ``[0, L)``; ``e_y`` is the offset along the left normal at ``s``.
        With ``s_prev`` [m], only centreline within ``window`` m of ``s_prev``
        (measured around the loop, across the finish line) is searched first; the
        global nearest point is used when nothing in the window is within
        ``2 * half_width`` of the point, or when the windowed answer lies on the
        window's edge and the global one is nearer. Inputs broadcast. A non-finite
        ``X`` or ``Y`` gives ``(nan, nan)``.
        """
        X, Y, window = (jnp.asarray(a, dtype=jnp.float64) for a in (X, Y, window))
        if s_prev is None:
            return _project_global_jit(self, X, Y)
        return _project_windowed_jit(self, X, Y, jnp.asarray(s_prev, jnp.float64), window)

    def margin(self, X, Y, s_prev=None, window=3.0):
        """Signed track margin [m] of ``(X, Y)`` (:meth:`side_margin` at its projection):
        negative outside the track."""
        s, e_y = self.project(X, Y, s_prev, window)
        return self.side_margin(s, e_y)


# See Track.defining_leaves.
DEFINING_LEAVES = ("seg_length", "seg_kappa", "half_width", "fr_s_start", "fr_s_end", "fr_mu",
                   "fr_prof_s", "fr_prof_mu")  # fmt: skip
WIDTH_LEAVES = ("wd_s", "wd_left", "wd_right")


# Read when a projection is traced; the tests switch it off to compare the one-shift
# search with the full one.
_SINGLE_SHIFT = True


def _nan_unless_finite(X, Y, s, e_y):
    # argmin over NaN/inf distances still picks some segment; do not report its s.
    ok = jnp.isfinite(X) & jnp.isfinite(Y)
    return jnp.where(ok, s, jnp.nan), jnp.where(ok, e_y, jnp.nan)


# Compiled once per track layout and input shape (inlined when called under an outer
# jit); op-by-op dispatch of the ~100 small ops of a projection is slow otherwise.
_project_global_jit = jax.jit(lambda tr, X, Y: jnp.vectorize(tr._project_global)(X, Y))
_project_windowed_jit = jax.jit(
    lambda tr, X, Y, s_prev, window: jnp.vectorize(tr._project_windowed)(X, Y, s_prev, window)
)
