"""Tracks from centreline files: TUM's racetrack-database and the F1TENTH racetracks.

Both public formats are plain CSV of a closed centreline:

- ``tum``: ``x_m, y_m, w_tr_right_m, w_tr_left_m`` (comma separated, ``#`` comments), the
  widths measured from the centreline to the right and left border; the last point does not
  repeat the first.
- ``f1tenth``: the same four columns in the maps' ``*_centerline.csv`` (commas, or
  semicolons), or a raceline ``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2``
  (semicolons), which has no widths: give ``half_width``.

:func:`import_track` scales the points and widths, fits a periodic smoothing spline
(scipy), resamples it at even arc-length steps into constant-curvature pieces (each
piece's curvature is its heading change over its length, so the pieces turn exactly as the
spline does), then nudges the curvatures by the least change that closes the loop to
round-off (end point at the start, heading a whole turn). The widths are resampled at the
pieces' joints into a :mod:`width <jaxdrift.track.width>` profile. The result is a
:class:`~jaxdrift.track.geometry.Track` in the project's own frame (start at the origin
heading +X, the file's first point as the start line, its order as the direction of
travel); :func:`write_track` stores it as a track file that ``load_track`` reads back to
the same bits.

Refused, in one line naming the place: too few points, an open line, a centreline whose
drivable area overlaps itself (a figure-of-eight, or two parts of the track closer than
their widths), a corner whose inner border crosses itself (normals that meet within the
width), and a corner tighter than the car can steer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMATS = ("tum", "f1tenth")
MIN_POINTS = 8
# A gap between the last and the first point wider than this many median spacings is an
# open line (the databases' loops end one spacing short of their start).
OPEN_GAP = 3.0


@dataclass(frozen=True)
class Centreline:
    """Points ``x, y (n,)`` [m] of a closed centreline and the half-widths to the right and
    left of it ``(n,)`` [m], in the file's order and units."""

    x: np.ndarray
    y: np.ndarray
    right: np.ndarray
    left: np.ndarray


def _numbers(path: Path, delimiter: str | None) -> np.ndarray:
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [p for p in (text.split(delimiter) if delimiter else text.split()) if p.strip()]
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            bad = line.strip()
            raise ValueError(f"{path}: line {i} is not a row of numbers: {bad!r}") from None
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise ValueError(f"{path}: rows have different numbers of columns {sorted(widths)}")
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)


def read_centreline(path, fmt: str, half_width: float | None = None) -> Centreline:
    """The centreline and widths of a ``tum`` or ``f1tenth`` file, unscaled.

    Raises ``ValueError`` for an unknown format, a file that is not rows of numbers, the
    wrong number of columns, non-finite or non-positive widths, or an F1TENTH raceline
    without ``half_width``.
    """
    path = Path(path)
    if fmt not in FORMATS:
        raise ValueError(f"format = {fmt!r}; allowed: {', '.join(FORMATS)}")
    if not path.is_file():
        raise ValueError(f"{str(path)!r} is not a file")
    body = "\n".join(ln.split("#", 1)[0] for ln in path.read_text(errors="replace").splitlines())
    a = _numbers(path, ";" if ";" in body else ",")
    cols = a.shape[1] if a.size else 0
    if fmt == "f1tenth" and cols == 7:  # a raceline: s, x, y, psi, kappa, vx, ax
        if half_width is None:
            raise ValueError(
                f"{path}: an F1TENTH raceline has no widths; give half_width "
                "(--half-width) in metres of the file"
            )
        x, y = a[:, 1], a[:, 2]
        right = left = np.full(x.shape, float(half_width))
    elif cols == 4:
        x, y, right, left = a.T
        if half_width is not None:
            right = left = np.full(x.shape, float(half_width))
    else:
        want = "4 (x, y, w_right, w_left)" + (" or 7 (a raceline)" if fmt == "f1tenth" else "")
        raise ValueError(f"{path}: {cols} columns; a {fmt} file has {want}")
    if not (np.all(np.isfinite(a)) and np.all(right > 0) and np.all(left > 0)):
        raise ValueError(f"{path}: coordinates must be finite and widths positive")
    return Centreline(x.copy(), y.copy(), np.asarray(right, float), np.asarray(left, float))


def _closed_points(c: Centreline):
    """Points with a repeated closing point dropped; refuses too few points and open lines."""
    xy = np.stack([c.x, c.y], axis=1)
    keep = np.ones(len(xy), bool)
    if len(xy) > 1 and np.hypot(*(xy[-1] - xy[0])) < 1e-9 * (1.0 + np.abs(xy).max()):
        keep[-1] = False
    xy, right, left = xy[keep], c.right[keep], c.left[keep]
    if len(xy) < MIN_POINTS:
        raise ValueError(f"{len(xy)} points; a closed centreline needs at least {MIN_POINTS}")
    step = np.hypot(*np.diff(xy, axis=0).T)
    if np.any(step <= 0.0):
        i = int(np.flatnonzero(step <= 0.0)[0])
        raise ValueError(f"points {i} and {i + 1} coincide; remove the repeated point")
    gap = float(np.hypot(*(xy[-1] - xy[0])))
    spacing = float(np.median(step))
    if gap > OPEN_GAP * spacing:
        raise ValueError(
            f"an open line: its ends are {gap:.4g} m apart, {gap / spacing:.3g} times the "
            f"median point spacing ({spacing:.4g} m); a closed centreline ends within about "
            "one spacing of its start"
        )
    return xy, right, left


def _spline(xy, smoothing: float):
    """Periodic cubic smoothing spline through ``xy`` (chord-length parameter); ``smoothing``
    is the RMS distance [m] the fit may keep from the points."""
    from scipy.interpolate import splprep

    closed = np.vstack([xy, xy[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    s = len(xy) * smoothing**2
    tck, _ = splprep(closed.T, u=u, per=1, k=3, s=s, quiet=2)
    return tck, u


def _arc_table(tck, u_end: float, n: int):
    """Parameter and arc length on a dense grid ``(n + 1,)`` (Gauss-Legendre per cell)."""
    from scipy.interpolate import splev

    grid = np.linspace(0.0, u_end, n + 1)
    nodes, weights = np.polynomial.legendre.leggauss(5)
    a, b = grid[:-1, None], grid[1:, None]
    uq = 0.5 * (a + b) + 0.5 * (b - a) * nodes[None, :]
    dx, dy = splev(uq.ravel(), tck, der=1)
    speed = np.hypot(dx, dy).reshape(uq.shape)
    cell = 0.5 * (b - a)[:, 0] * (speed @ weights)
    return grid, np.concatenate([[0.0], np.cumsum(cell)])


def _closing_correction(lengths, kappas, turn: float, tol: float = 1e-11, iters: int = 30):
    """Smallest change of ``kappas`` (least squares, weighted by length) that closes the loop:
    end point at the origin and total heading ``turn``. Gauss-Newton on the three closure
    residuals; the pose of a piece is its exact closed form (the one Track uses)."""
    from jaxdrift.track.geometry import segment_start_poses

    k = kappas.copy()
    for _ in range(iters):
        (x0, y0, th0, _), (xe, ye, the, _) = segment_start_poses(lengths, k)
        r = np.array([xe, ye, the - turn])
        if np.max(np.abs(r)) < tol:
            return k
        # Bending piece i by dk turns everything after its middle about that point.
        xm = x0 + 0.5 * lengths * np.cos(th0 + 0.5 * k * lengths)
        ym = y0 + 0.5 * lengths * np.sin(th0 + 0.5 * k * lengths)
        J = np.stack([-(ye - ym) * lengths, (xe - xm) * lengths, lengths])
        k = k - J.T @ np.linalg.solve(J @ J.T, r)
    raise ValueError(f"the loop does not close after {iters} corrections (residual {r})")


def _overlaps(xy_centre, s, widths, length):
    """First pair of centreline points farther apart along the track than pi times their
    larger width (so not neighbours around a corner) but nearer in the plane than the sum of
    their widths: the drivable area overlaps itself there. ``None`` if there is none."""
    from scipy.spatial import cKDTree

    tree = cKDTree(xy_centre)
    w_max = float(widths.max())
    for i, j in sorted(tree.query_pairs(2.0 * w_max)):
        along = abs(s[i] - s[j])
        along = min(along, length - along)
        reach = widths[i] + widths[j]
        if (
            along > math.pi * max(widths[i], widths[j])
            and np.hypot(*(xy_centre[i] - xy_centre[j])) < reach
        ):
            return i, j, along, float(np.hypot(*(xy_centre[i] - xy_centre[j]))), reach
    return None


def import_track(
    path,
    fmt: str,
    scale: float = 1.0,
    ds: float = 0.5,
    smoothing: float = 0.0,
    half_width: float | None = None,
    name: str | None = None,
    kappa_max: float | None = None,
):
    """A :class:`~jaxdrift.track.geometry.Track` from a centreline file (module doc).

    Args:
        path: the CSV file. fmt: ``"tum"`` or ``"f1tenth"``.
        scale: factor on coordinates and widths (0.1 for a full-scale circuit driven by the
            1/10-scale car).
        ds: length of the constant-curvature pieces [m, after scaling].
        smoothing: RMS distance [m, after scaling] the spline may keep from the points
            (0 interpolates them).
        half_width: one half-width on both sides [m, before scaling]: replaces the file's
            widths (required for an F1TENTH raceline).
        name: the track's name (default: the file's stem).
        kappa_max: the tightest curvature the car can drive [1/m]; default: the default
            car's kinematic limit ``tan(delta_max) / (lf + lr)``.

    Raises:
        ValueError: one line, naming the file, for what :func:`read_centreline` refuses,
            a scale, ds or smoothing out of range, and a centreline that cannot be driven
            (module doc).
    """
    path = Path(path)
    name = path.stem if name is None else name
    for label, value, lo in (("scale", scale, 0.0), ("ds", ds, 0.0), ("smoothing", smoothing, -1)):
        if isinstance(value, bool) or not (
            isinstance(value, int | float) and math.isfinite(value) and value > lo
        ):
            allowed = "a number >= 0" if label == "smoothing" else "a positive number"
            raise ValueError(f"{path}: {label} = {value!r}; allowed: {allowed}")
    if half_width is not None and not (math.isfinite(half_width) and half_width > 0):
        raise ValueError(f"{path}: half_width = {half_width!r}; allowed: a positive number")
    try:
        return _build(
            path, fmt, float(scale), float(ds), float(smoothing), half_width, name, kappa_max
        )
    except ValueError as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None


def _build(path, fmt, scale, ds, smoothing, half_width, name, kappa_max):
    from scipy.interpolate import splev

    from jaxdrift.params import ControllerParams, VehicleParams
    from jaxdrift.track.geometry import Track

    c = read_centreline(path, fmt, half_width)
    xy, right, left = _closed_points(c)
    xy, right, left = xy * scale, right * scale, left * scale
    tck, u = _spline(xy, smoothing)
    u_end = float(u[-1])
    grid, arc = _arc_table(tck, u_end, 16 * len(xy))
    length = float(arc[-1])
    n = max(MIN_POINTS, int(round(length / ds)))
    if n > 20000:
        raise ValueError(f"{n} pieces of {ds:g} m for a {length:.4g} m lap; choose a larger ds")
    s_knots = np.linspace(0.0, length, n + 1)
    u_knots = np.interp(s_knots, arc, grid)
    dx, dy = splev(u_knots, tck, der=1)
    theta = np.unwrap(np.arctan2(dy, dx))
    turn_spline = theta[-1] - theta[0]
    turn = 2.0 * math.pi * round(turn_spline / (2.0 * math.pi))
    if turn == 0.0 or abs(turn) > 2.0 * math.pi:
        raise ValueError(
            f"the centreline turns {round(turn_spline / (2 * math.pi))} full "
            "turns; a circuit turns once (a figure-of-eight, or a line that "
            "crosses itself, turns 0 or 2)"
        )
    lengths = np.diff(s_knots)
    kappas = np.diff(theta) / lengths
    kappas = _closing_correction(lengths, kappas, turn)

    if kappa_max is None:
        vp, cp = VehicleParams(), ControllerParams()
        kappa_max = math.tan(float(cp.delta_max)) / float(vp.lf + vp.lr)
    worst = int(np.argmax(np.abs(kappas)))
    if abs(kappas[worst]) > kappa_max:
        raise ValueError(
            f"a corner at s = {s_knots[worst]:.4g} m has radius {1 / abs(kappas[worst]):.4g} m, "
            f"tighter than the car can steer ({1 / kappa_max:.4g} m); import at a larger scale "
            "or smooth more"
        )

    # widths at the joints, from the points' own parameter values
    u_pts = u[:-1]
    s_pts = np.interp(u_pts, grid, arc)

    def period(v):
        return np.interp(
            s_knots[:-1], np.concatenate([s_pts, [length]]), np.concatenate([v, v[:1]])
        )

    w_left, w_right = period(left), period(right)

    px, py = splev(u_knots[:-1], tck)
    hit = _overlaps(np.stack([px, py], 1), s_knots[:-1], np.maximum(w_left, w_right), length)
    if hit is not None:
        i, j, along, dist, reach = hit
        raise ValueError(
            f"the track overlaps itself: the points at s = {s_knots[i]:.4g} m and "
            f"{s_knots[j]:.4g} m are {along:.4g} m apart along it but {dist:.4g} m apart in "
            f"the plane, less than their widths ({reach:.4g} m); a figure-of-eight or a "
            "bridge cannot be driven in the plane"
        )
    return Track.from_segments(
        lengths, kappas, name=name, closure_tol=1e-6, width=(s_knots[:-1], w_left, w_right)
    )


def write_track(track, path, source: str = "") -> Path:
    """Store ``track`` as a track file (TOML) that :func:`~jaxdrift.track.library.load_track`
    reads back to the same bits (floats written in their shortest exact form)."""
    path = Path(path)
    lines = [f"# {line}" for line in source.splitlines()] if source else []
    lines += [f"name = {_toml_str(track.name)}", "closure_tol = 1e-6"]
    if not track.has_width_profile:
        lines.append(f"half_width = {float(track.half_width)!r}")
    lines.append("segments = [")
    for ell, k in zip(np.asarray(track.seg_length), np.asarray(track.seg_kappa), strict=True):
        lines.append(f"  {{ length = {float(ell)!r}, curvature = {float(k)!r} }},")
    lines.append("]")
    if track.has_width_profile:
        lines.append("")
        lines.append("[width]")
        for key in ("s", "left", "right"):
            values = ", ".join(repr(float(v)) for v in np.asarray(getattr(track, f"wd_{key}")))
            lines.append(f"{key} = [{values}]")
    path.write_text("\n".join(lines) + "\n")
    return path


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


__all__ = ["FORMATS", "Centreline", "import_track", "read_centreline", "write_track"]
