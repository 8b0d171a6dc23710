"""Post-processing of a boundary study: the interpolated map, the level lines, their distance,
and the line exports (an xarray Dataset, CSV text). Pure numpy/scipy/contourpy; no files.

Points are ``(n, d)`` in axis units, values ``(n,)`` with NaN for failed evaluations (dropped
here). Interpolation triangulates in resolution units (each axis divided by its resolution),
the metric the sampler refines in.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.interpolate import griddata
from scipy.spatial import QhullError

MAX_GRID = 200  # grid points per axis at most
PER_RESOLUTION = 4  # default grid points per resolution step


def _finite(axes, points, values):
    V = np.asarray(values, dtype=float).ravel()
    P = np.asarray(points, dtype=float).reshape(V.size, len(axes))
    keep = np.isfinite(V)
    return P[keep], V[keep]


def grid_shape(axes) -> tuple[int, ...]:
    """Default map grid: PER_RESOLUTION points per resolution step, at most MAX_GRID per axis."""
    return tuple(min(MAX_GRID, round(a.span / a.resolution * PER_RESOLUTION) + 1) for a in axes)


def grid_map(axes, points, values, shape=None):
    """Regular-grid interpolation of sampled values (2 axes): linear inside the samples' hull,
    nearest outside it.

    Returns:
        ``xs (nx,)``, ``ys (ny,)`` in axis units and ``Z (nx, ny)`` (``Z[i, j]`` at
        ``(xs[i], ys[j])``; NaN everywhere when no value is finite).
    """
    if len(axes) != 2:
        raise ValueError(f"grid_map needs 2 axes, got {len(axes)}")
    nx, ny = grid_shape(axes) if shape is None else (int(shape[0]), int(shape[1]))
    xs = np.linspace(axes[0].lo, axes[0].hi, nx)
    ys = np.linspace(axes[1].lo, axes[1].hi, ny)
    P, V = _finite(axes, points, values)
    if V.size == 0:
        return xs, ys, np.full((nx, ny), np.nan)
    res = np.array([a.resolution for a in axes])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Q = np.stack([X.ravel(), Y.ravel()], axis=1) / res
    Z = griddata(P / res, V, Q, method="nearest")
    try:
        lin = griddata(P / res, V, Q, method="linear")
        Z = np.where(np.isfinite(lin), lin, Z)
    except (QhullError, ValueError):  # fewer than 3 points, or all on a line: nearest only
        pass
    return xs, ys, Z.reshape(nx, ny)


def crossings_1d(x, values, level: float) -> list[tuple[float, float]]:
    """Brackets ``(x_i, x_{i+1})`` between consecutive finite samples (sorted by x) on opposite
    sides of ``level`` (a value counts as above when ``>= level``), lowest first."""
    x, v = np.asarray(x, dtype=float).ravel(), np.asarray(values, dtype=float)
    keep = np.isfinite(v)
    order = np.argsort(x[keep], kind="stable")
    xs, above = x[keep][order], v[keep][order] >= level
    flip = np.flatnonzero(above[1:] != above[:-1])
    return [(float(xs[i]), float(xs[i + 1])) for i in flip]


def boundary_lines(axes, points, values, level: float, shape=None) -> list[np.ndarray]:
    """Where the sampled target crosses ``level``.

    2 axes: the level contour of ``grid_map`` (contourpy), each line ``(n, 2)`` in axis
    units. 1 axis: one ``(1, 1)`` array per bracket between consecutive finite samples on
    opposite sides of the level, at the bracket's midpoint, lowest first (the k-section
    refines the lowest; more than one means a non-monotone target).
    """
    if len(axes) == 1:
        found = crossings_1d(points, values, level)
        return [np.array([[0.5 * (a + b)]]) for a, b in found]
    if len(axes) != 2:
        raise NotImplementedError(f"boundary lines are drawn for 1 or 2 axes, got {len(axes)}")
    import contourpy

    xs, ys, Z = grid_map(axes, points, values, shape)
    if not np.isfinite(Z).all() or np.ptp(Z) == 0:
        return []
    gen = contourpy.contour_generator(xs, ys, Z.T, line_type=contourpy.LineType.Separate)
    return [np.asarray(line, dtype=float) for line in gen.lines(float(level))]


def _resample(line: np.ndarray, step: float) -> np.ndarray:
    """Points along a polyline no more than ``step`` apart (vertices kept)."""
    if len(line) < 2:
        return line
    out = [line[:1]]
    for a, b in zip(line[:-1], line[1:], strict=True):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.concatenate(out)


def _to_segments(lines) -> tuple[np.ndarray, np.ndarray]:
    starts, ends = [], []
    for line in lines:
        seg_a, seg_b = (line[:-1], line[1:]) if len(line) > 1 else (line, line)
        starts.append(seg_a)
        ends.append(seg_b)
    return np.concatenate(starts), np.concatenate(ends)


def lines_distance(lines_a, lines_b, scale, symmetric: bool = False, step: float = 0.02):
    """Largest distance from any point of the lines A to the nearest point of the lines B
    (directed Hausdorff; ``symmetric=True``: the larger of both directions).

    Each axis is divided by its ``scale`` first (e.g. a grid spacing per axis), so a result
    <= 1 means "within one spacing". A is resampled every ``step`` scaled units and measured
    exactly against B's segments. No lines in A: 0; lines in A but none in B: inf.
    """
    scale = np.asarray(scale, dtype=float)
    A = [np.asarray(x, dtype=float).reshape(-1, scale.size) / scale for x in lines_a]
    B = [np.asarray(x, dtype=float).reshape(-1, scale.size) / scale for x in lines_b]
    if symmetric:
        return max(
            lines_distance(lines_a, lines_b, scale, step=step),
            lines_distance(lines_b, lines_a, scale, step=step),
        )
    A = [x for x in A if len(x)]
    B = [x for x in B if len(x)]
    if not A:
        return 0.0
    if not B:
        return float("inf")
    pts = np.concatenate([_resample(x, step) for x in A])
    s0, s1 = _to_segments(B)
    d = s1 - s0
    dd = np.maximum((d * d).sum(-1), 1e-300)
    worst = 0.0
    for chunk in np.array_split(pts, max(1, len(pts) // 2048 + 1)):
        t = np.clip(((chunk[:, None, :] - s0) * d).sum(-1) / dd, 0.0, 1.0)
        near = s0 + t[..., None] * d
        dist = np.sqrt(((chunk[:, None, :] - near) ** 2).sum(-1)).min(axis=1)
        worst = max(worst, float(dist.max()) if dist.size else 0.0)
    return worst


def boundary_dataset(axes, lines, level: float, target: str) -> xr.Dataset:
    """The lines as a Dataset: dim ``vertex``; ``line`` (int id) and one variable per axis
    name (axis units); attrs ``level``, ``target``, ``n_lines``."""
    names = [a.name for a in axes]
    if "line" in names:
        raise ValueError("axes: an axis named 'line' clashes with the line id variable")
    arrays = [np.asarray(x, dtype=float).reshape(-1, len(axes)) for x in lines]
    V = np.concatenate(arrays) if arrays else np.zeros((0, len(axes)))
    ids = (
        np.concatenate([np.full(len(x), i, dtype=np.int64) for i, x in enumerate(arrays)])
        if arrays
        else np.zeros(0, dtype=np.int64)
    )
    data = {"line": ("vertex", ids)} | {n: ("vertex", V[:, k]) for k, n in enumerate(names)}
    return xr.Dataset(
        data, attrs={"level": float(level), "target": str(target), "n_lines": len(arrays)}
    )


def boundary_csv(axes, lines) -> str:
    """CSV text: header ``line,<axis1>,<axis2>``, one row per vertex (shortest exact floats)."""
    rows = ["line," + ",".join(a.name for a in axes)]
    for i, line in enumerate(lines):
        for v in np.asarray(line, dtype=float).reshape(-1, len(axes)):
            rows.append(f"{i}," + ",".join(repr(float(x)) for x in v))
    return "\n".join(rows) + "\n"
