"""Offline relabelling of stored laps at other drift thresholds, and the threshold axes a
detector-sensitivity grid spans.

Thresholds here are in the units specs and reports use: ``beta_th_deg`` (deg), ``r_th``
(rad/s), ``rho_th`` (-), ``t_d`` (s). Their nominal values are the
:class:`~jaxdrift.sim.detector.DetectorParams` defaults, read by
:func:`nominal_thresholds`; nothing else in the package writes them down.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxdrift.sim.detector import DetectorParams, relabel_grid

THRESHOLDS = ("beta_th_deg", "r_th", "rho_th", "t_d")


def nominal_thresholds(overrides: dict | None = None) -> dict:
    """The :class:`DetectorParams` defaults in spec units, updated with ``overrides``
    (e.g. a study's ``[detector]`` table); a new dict each call.

    Read from the field defaults rather than an instance, so no JAX array is made and the
    values are the exact Python floats written there.
    """
    default = {f.name: float(f.default) for f in dataclasses.fields(DetectorParams)}
    nominal = {"beta_th_deg": math.degrees(default["beta_th_rad"]), "r_th": default["r_th"],
               "rho_th": default["rho_th"], "t_d": default["t_d"]}  # fmt: skip
    return nominal | {k: float(v) for k, v in (overrides or {}).items()}


def compact_samples(beta, r, rho_r, valid, beta_min, r_min, rho_min):
    """Drop samples that are outside the drift set at the loosest thresholds, keeping one
    separator after each member run, and pack the rest to the left of each lap.

    Membership only shrinks as thresholds rise, so a sample outside D at the loosest
    thresholds is outside D everywhere on the grid; runs of members keep their lengths and
    stay separated, so drift labels and durations are unchanged (tested). Returns the four
    arrays with a shorter last axis.
    """
    valid = np.asarray(valid, dtype=bool)
    with np.errstate(invalid="ignore"):
        m = valid & (np.abs(beta) >= beta_min) & (np.abs(r) >= r_min) & (rho_r >= rho_min)
    keep = m.copy()
    keep[..., 1:] |= m[..., :-1]
    n_keep = keep.sum(axis=-1)
    T = max(int(n_keep.max(initial=0)), 1)
    order = np.argsort(~keep, axis=-1, kind="stable")[..., :T]
    new_valid = np.arange(T) < n_keep[..., None]
    out = [
        np.where(new_valid, np.take_along_axis(np.asarray(a, float), order, -1), 0.0)
        for a in (beta, r, rho_r)
    ]
    return (*out, new_valid)


def relabel(
    beta, r, rho_r, valid, accepted, laps, dt, beta_th_deg, r_th, rho_th, t_d, compact=True
) -> dict:
    """One :func:`relabel_grid` call over the outer product of the threshold lists.

    Args:
        beta, r, rho_r, valid: ``(..., n_laps, T)`` trajectories (rad, rad/s, -) and mask.
        accepted: ``(..., n_laps)``; only accepted laps count as a first drift lap.
        laps: lap numbers ``(n_laps,)``. dt: control period, s.
        beta_th_deg, r_th, rho_th, t_d: 1-D threshold lists (deg, rad/s, -, s).
        compact: drop samples outside D at the loosest thresholds first (exact, but the
            compacted length depends on the thresholds, so a new setting may recompile;
            callers that relabel repeatedly at fixed shapes pass False).

    Returns:
        numpy dict: ``first_drift_lap (n_b, n_r, n_rho, n_td, ...)``, ``is_drift_lap`` and
        ``drift_duration_s`` ``(n_b, n_r, n_rho, n_td, ..., n_laps)``.
    """
    b_rad = np.radians(np.asarray(beta_th_deg, dtype=float))
    r_th, rho_th = np.asarray(r_th, dtype=float), np.asarray(rho_th, dtype=float)
    traj = (np.asarray(beta, float), np.asarray(r, float), np.asarray(rho_r, float),
            np.asarray(valid, bool))  # fmt: skip
    if compact:
        traj = compact_samples(*traj, b_rad.min(), r_th.min(), rho_th.min())
    out = relabel_grid(
        *traj,
        b_rad,
        r_th,
        rho_th,
        np.asarray(t_d, dtype=float),
        dt=dt,
        lap_numbers=np.asarray(laps, dtype=np.int64),
        lap_mask=np.asarray(accepted, dtype=bool),
    )
    return {k: np.asarray(v) for k, v in out.items()}


# ------------------------------------------------------------------ threshold axes
def _nice_step(raw: float) -> float:
    base = 10.0 ** math.floor(math.log10(raw))
    return next(m * base for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * base >= raw * (1 - 1e-9))


def threshold_axis(values, nominal, n=13, pad=0.25, lo_floor=0.0) -> np.ndarray:
    """Grid of about ``n`` round-numbered nodes spanning ``values`` and ``nominal`` (+- ``pad``
    of their span), every listed value and the nominal placed exactly (snapped onto the
    nearest node)."""
    exact = sorted(set(float(v) for v in values) | {float(nominal)})
    lo, hi = exact[0], exact[-1]
    span = hi - lo if hi > lo else max(abs(hi), 1e-3)
    lo, hi = max(lo - pad * span, lo_floor), hi + pad * span
    step = _nice_step((hi - lo) / (n - 1))
    # Refine the step (1, 0.5, 0.25, ...) until every listed value is a node, within 2n+1
    # nodes; otherwise insert the listed values between the nodes.
    for _ in range(4):
        on_grid = all(abs(v / step - round(v / step)) < 1e-6 for v in exact)
        if on_grid or (hi - lo) / (step / 2) > 2 * n:
            break
        step = _nice_step(step / 2.5)
    k0, k1 = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    grid = np.arange(k0, k1 + 1) * step
    grid = grid[grid > 0] if lo_floor >= 0 else grid
    return np.unique(np.round(np.concatenate([grid, exact]), 10))


def persistence_axis(values, nominal, dt) -> np.ndarray:
    """``T_d`` nodes: every whole number of samples up to 1.6x the largest listed value
    (persistence counts samples, so values between multiples of ``dt`` add nothing), plus
    the listed values and the nominal."""
    exact = sorted(set(float(v) for v in values) | {float(nominal)})
    k_max = max(int(np.ceil(1.6 * exact[-1] / dt)), 8)
    return np.unique(np.round(np.concatenate([np.arange(1, k_max + 1) * dt, exact]), 10))


def nearest_index(axis, v) -> int:
    """Index of the node of ``axis`` nearest to ``v``."""
    return int(np.argmin(np.abs(np.asarray(axis) - float(v))))


def detector_grid(view, lists) -> tuple[dict, dict]:
    """Axes of the detector-sensitivity grid and one relabelling over their outer product.

    Args:
        view: a :class:`~jaxdrift.analysis.study_view.StudyView` (its nominal thresholds,
            control period and ``relabel_grid``).
        lists: maps each of :data:`THRESHOLDS` to the values Table 3 varies.

    Returns:
        ``(axes, result)`` with ``axes[name]`` the 1-D grid of each threshold and
        ``result`` from :func:`relabel`.
    """
    nom = view.nominal
    axes = {"beta_th_deg": threshold_axis(lists["beta_th_deg"], nom["beta_th_deg"], 13),
            "r_th": threshold_axis(lists["r_th"], nom["r_th"], 11, pad=0.6),
            "rho_th": threshold_axis(lists["rho_th"], nom["rho_th"], 13),
            "t_d": persistence_axis(lists["t_d"], nom["t_d"], view.dt)}  # fmt: skip
    res = view.relabel_grid(axes["beta_th_deg"], axes["r_th"], axes["rho_th"], axes["t_d"])
    return axes, res
