"""Offline drift detector (paper eq. 14, Sec. 3.1 and "Sensitivity of the Drift Criterion").

(Just over 300 lines: one concept, the detector, with its thresholds and the vectorised
relabelling grid that must stay consistent with it.)

A sample is in the drift set D when ``|beta| >= beta_th``, ``|r| >= r_th`` and
``rho_r >= rho_th`` (all inclusive, as eq. 14 writes them). A lap is a drift lap when
membership holds for at least ``n_persist = round(T_d / T_s)`` consecutive valid samples.

Everything here is pure JAX with fixed shapes: laps are padded to a common length ``T``
with a ``valid`` mask, thresholds are traced array leaves (so changing a threshold, ``T_d``
included, never recompiles), and there is no Python branching on traced values. The
detector runs on stored trajectories only; it never feeds the controller.

Per-lap functions are written for one lap and vmapped at the edge (``detect_laps``);
``relabel_grid`` evaluates a full outer-product threshold grid in one call.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# Absorbs float error in T_d / T_s (0.30 / 0.05 = 5.999999999999999) before rounding.
_ROUND_NUDGE = 1e-9


def _as_float(value) -> jax.Array:
    # One dtype for every leaf, so jit sees the same avals whatever the user passed.
    return jnp.asarray(value, dtype=jnp.result_type(float))


def _float_field(default: float):
    return eqx.field(default=default, converter=_as_float)


# name -> (lower, upper, lower_inclusive); upper is always inclusive.
_RANGES = {
    # Upper bound pi catches thresholds passed in degrees by mistake.
    "beta_th_rad": (0.0, math.pi, True),
    "r_th": (0.0, math.inf, True),
    "rho_th": (0.0, 2.0, False),
    "t_d": (0.0, math.inf, True),
}


def _check_field(name: str, value) -> None:
    if isinstance(value, jax.core.Tracer):
        return  # built inside jit/vmap: values unknown, validated where they were concrete
    arr = np.asarray(value, dtype=np.float64)
    lo, hi, lo_inclusive = _RANGES[name]
    above_lo = arr >= lo if lo_inclusive else arr > lo
    ok = np.isfinite(arr) & above_lo & (arr <= hi)
    if not np.all(ok):
        bound = f"{'[' if lo_inclusive else '('}{lo:g}, {hi:g}]"
        bad = arr[~ok] if arr.ndim else arr
        raise ValueError(
            f"DetectorParams.{name} must be finite and in {bound}; got {np.ravel(bad)[:5]}"
        )


class DetectorParams(eqx.Module):
    """Drift-set thresholds (paper Sec. 3.1 nominal values).

    Every field is a float64 leaf and may carry leading batch axes for a sweep (vmap over
    them, or use ``relabel_grid``). Validation runs at construction from concrete values
    and names the offending field; construction from tracers skips it.

    Attributes:
        beta_th_rad: sideslip threshold on ``|beta|``, rad, in [0, pi]. Default 8 deg.
        r_th: yaw-rate threshold on ``|r|``, rad/s, >= 0. Default 0.45.
        rho_th: rear-axle utilisation threshold, in (0, 2]. Default 0.82.
        t_d: persistence time T_d, s, >= 0. Default 0.30 (6 samples at 0.05 s).
    """

    beta_th_rad: jax.Array = _float_field(math.radians(8.0))
    r_th: jax.Array = _float_field(0.45)
    rho_th: jax.Array = _float_field(0.82)
    t_d: jax.Array = _float_field(0.30)

    def __check_init__(self):
        for name in _RANGES:
            _check_field(name, getattr(self, name))


def persistence_samples(t_d, dt=0.05) -> jax.Array:
    """Number of consecutive samples ``n_persist = round(t_d / dt)``, at least 1.

    Rounds to the nearest integer after adding 1e-9, so float error cannot turn 0.30/0.05
    into 5; the nudge also sends exact ties (e.g. 5.5) up rather than to even. A floor of 1
    keeps ``t_d = 0`` meaning "any single member sample", never "every sample".

    Args:
        t_d: persistence time, s, any shape (traced is fine).
        dt: control sample period T_s, s.

    Returns:
        int array, same shape as ``t_d``.
    """
    n = jnp.round(_as_float(t_d) / dt + _ROUND_NUDGE).astype(int)
    return jnp.maximum(n, 1)


def drift_member(beta, r, rho_r, beta_th, r_th, rho_th, valid=None) -> jax.Array:
    """The drift-set test of eq. 14 (inclusive thresholds), written once for the offline
    detector and the run-time stop rule (:func:`jaxdrift.sim.stop.member`); ``valid``: a
    mask of samples that may count (None: all). NaN compares False, so non-finite samples
    never count as drift."""
    inside = (jnp.abs(beta) >= beta_th) & (jnp.abs(r) >= r_th) & (rho_r >= rho_th)
    return inside if valid is None else inside & jnp.asarray(valid, dtype=bool)


def _member(beta, r, rho_r, valid, beta_th, r_th, rho_th) -> jax.Array:
    return drift_member(beta, r, rho_r, beta_th, r_th, rho_th, valid)


def in_drift_set(beta, r, rho_r, params: DetectorParams) -> jax.Array:
    """Membership of samples in the drift set D (eq. 14), inclusive thresholds.

    Args:
        beta: sideslip angle, rad, shape (...,).
        r: yaw rate, rad/s, same shape.
        rho_r: rear-axle combined utilisation, same shape.
        params: thresholds; scalar leaves (vmap for batched ones).

    Returns:
        bool array of the samples' shape.
    """
    return _member(beta, r, rho_r, True, params.beta_th_rad, params.r_th, params.rho_th)


def run_lengths(member, valid=None) -> jax.Array:
    """Length of the consecutive membership run ending at each sample.

    A sample outside D or with ``valid`` False has length 0 and breaks the run.
    Uses cumsum minus the running max of the count at the last break (no scan).

    Args:
        member: bool, shape (..., T); runs are counted along the last axis.
        valid: bool mask of real (non-padding) samples, same shape; None = all valid.

    Returns:
        int array, shape (..., T).
    """
    m = jnp.asarray(member, dtype=bool)
    if valid is not None:
        m = m & jnp.asarray(valid, dtype=bool)
    count = jnp.cumsum(m.astype(int), axis=-1)
    last_break = lax.cummax(jnp.where(m, 0, count), axis=m.ndim - 1)
    return count - last_break


def _run_totals(member) -> jax.Array:
    """Total length of the run each sample belongs to, 0 outside runs; shape (..., T)."""
    # Forward length (ending here) + backward length (starting here) counts this sample
    # twice, so every sample of a run, its first n-1 included, sees the run's full length.
    forward = run_lengths(member)
    backward = jnp.flip(run_lengths(jnp.flip(member, axis=-1)), axis=-1)
    return jnp.where(member, forward + backward - 1, 0)


def detect_lap(beta, r, rho_r, valid, params: DetectorParams, dt=0.05) -> dict:
    """Detect sustained drift on one padded lap.

    Args:
        beta: sideslip angle, rad, shape (T,).
        r: yaw rate, rad/s, shape (T,).
        rho_r: rear-axle combined utilisation, shape (T,).
        valid: bool, shape (T,); False marks padding, which never counts.
        params: thresholds with scalar leaves.
        dt: control sample period T_s, s.

    Returns:
        dict with
        ``member`` bool (T,): sample in D and valid;
        ``sustained`` bool (T,): every sample of a run of length >= n_persist;
        ``is_drift_lap`` bool (): any sustained sample;
        ``drift_duration_s`` float (): sustained samples * dt, s;
        ``drift_fraction`` float (): sustained / valid samples (0 for an empty lap);
        ``longest_run_s`` float (): longest membership run * dt, s;
        ``n_persist`` int (): samples required, see ``persistence_samples``.
    """
    member = _member(beta, r, rho_r, valid, params.beta_th_rad, params.r_th, params.rho_th)
    totals = _run_totals(member)
    n_persist = persistence_samples(params.t_d, dt)
    sustained = totals >= n_persist  # n_persist >= 1, so non-members (total 0) never pass
    n_sustained = jnp.sum(sustained).astype(float)
    n_valid = jnp.sum(jnp.asarray(valid, dtype=bool)).astype(float)
    return {
        "member": member,
        "sustained": sustained,
        "is_drift_lap": jnp.any(sustained),
        "drift_duration_s": n_sustained * dt,
        "drift_fraction": n_sustained / jnp.maximum(n_valid, 1.0),
        "longest_run_s": jnp.max(totals).astype(float) * dt,
        "n_persist": n_persist,
    }


def detect_laps(beta, r, rho_r, valid, params: DetectorParams, dt=0.05) -> dict:
    """``detect_lap`` vmapped over a leading lap axis.

    Args:
        beta, r, rho_r, valid: shape (n_laps, T), as in ``detect_lap``.
        params: shared scalar thresholds. For batched thresholds wrap in another vmap,
            e.g. ``jax.vmap(detect_laps, in_axes=(None, None, None, None, 0))``.
        dt: control sample period, s.

    Returns:
        dict of ``detect_lap`` outputs with a leading (n_laps,) axis.
    """
    per_lap = jax.vmap(detect_lap, in_axes=(0, 0, 0, 0, None, None))
    return per_lap(beta, r, rho_r, valid, params, dt)


def first_drift_lap(is_drift_lap, lap_numbers, lap_mask=None) -> jax.Array:
    """Smallest lap number whose lap is a drift lap, or -1 when none.

    Args:
        is_drift_lap: bool, shape (..., n_laps).
        lap_numbers: int, shape (n_laps,) or (..., n_laps), e.g. ``arange(1, 13)``.
        lap_mask: optional bool broadcastable to (..., n_laps); only True laps count
            (e.g. accepted laps only).

    Returns:
        int array, shape (...,).
    """
    is_drift = jnp.asarray(is_drift_lap, dtype=bool)
    laps = jnp.broadcast_to(jnp.asarray(lap_numbers), is_drift.shape)
    if lap_mask is not None:
        # Explicit broadcast: callers' strict rank promotion would reject an implicit one.
        is_drift = is_drift & jnp.broadcast_to(jnp.asarray(lap_mask, dtype=bool), is_drift.shape)
    sentinel = jnp.iinfo(laps.dtype).max
    first = jnp.min(jnp.where(is_drift, laps, sentinel), axis=-1)
    return jnp.where(jnp.any(is_drift, axis=-1), first, -1)


@jax.jit
def _relabel_grid_core(beta, r, rho_r, valid, beta_th, r_th, rho_th, t_d, dt, laps, mask):
    lead_shape, n_samples = beta.shape[:-1], beta.shape[-1]
    flat = [jnp.reshape(x, (-1, n_samples)) for x in (beta, r, rho_r, valid)]
    n_persist = persistence_samples(t_d, dt)  # (n_td,)

    def for_state_thresholds(b_th, r_th_, rho_th_):
        # Run totals depend only on (beta, r, rho) thresholds: compute once, reuse per T_d.
        totals = _run_totals(_member(*flat, b_th, r_th_, rho_th_))  # (n_traj, T)

        def for_td(n):
            sustained = totals >= n
            return jnp.any(sustained, axis=-1), jnp.sum(sustained, axis=-1).astype(float) * dt

        return jax.vmap(for_td)(n_persist)  # each (n_td, n_traj)

    grid = jax.vmap(
        jax.vmap(jax.vmap(for_state_thresholds, (None, None, 0)), (None, 0, None)),
        (0, None, None),
    )
    is_drift, duration = grid(beta_th, r_th, rho_th)
    out_shape = (beta_th.shape[0], r_th.shape[0], rho_th.shape[0], t_d.shape[0], *lead_shape)
    is_drift = jnp.reshape(is_drift, out_shape)
    return {
        "is_drift_lap": is_drift,
        "first_drift_lap": first_drift_lap(is_drift, laps, mask),
        "drift_duration_s": jnp.reshape(duration, out_shape),
    }


def relabel_grid(
    beta, r, rho_r, valid, beta_th, r_th, rho_th, t_d, dt=0.05, lap_numbers=None, lap_mask=None
) -> dict:
    """Relabel stored laps over the outer product of threshold values in one call.

    The controller is not rerun (paper Table "detector sensitivity"). Thresholds are
    validated here when concrete; the work is one jitted, nested-vmapped computation, so
    new threshold values of the same lengths do not recompile.

    Args:
        beta, r, rho_r: trajectories, rad, rad/s, -, shape (..., n_laps, T).
        valid: bool, shape (..., n_laps, T); False marks padding.
        beta_th: sideslip thresholds, rad, shape (n_beta,).
        r_th: yaw-rate thresholds, rad/s, shape (n_r,).
        rho_th: rear-utilisation thresholds, shape (n_rho,).
        t_d: persistence times, s, shape (n_td,).
        dt: control sample period, s.
        lap_numbers: int, shape (n_laps,); default ``1..n_laps``.
        lap_mask: optional bool broadcastable to (..., n_laps); laps that may count as the
            first drift lap (e.g. accepted laps).

    Returns:
        dict with
        ``is_drift_lap`` bool (n_beta, n_r, n_rho, n_td, ..., n_laps);
        ``drift_duration_s`` float, same shape, s;
        ``first_drift_lap`` int (n_beta, n_r, n_rho, n_td, ...), -1 when none.
    """
    thresholds = DetectorParams(beta_th_rad=beta_th, r_th=r_th, rho_th=rho_th, t_d=t_d)
    leaves = [thresholds.beta_th_rad, thresholds.r_th, thresholds.rho_th, thresholds.t_d]
    for name, leaf in zip(("beta_th", "r_th", "rho_th", "t_d"), leaves, strict=True):
        if leaf.ndim != 1:
            raise ValueError(f"relabel_grid: {name} must be 1-D, got shape {leaf.shape}")
    beta = _as_float(beta)
    if beta.ndim < 2:
        raise ValueError(f"relabel_grid: need shape (..., n_laps, T), got {beta.shape}")
    n_laps = beta.shape[-2]
    laps = jnp.arange(1, n_laps + 1) if lap_numbers is None else jnp.asarray(lap_numbers)
    mask = jnp.ones((n_laps,), dtype=bool) if lap_mask is None else jnp.asarray(lap_mask, bool)
    traj = (beta, _as_float(r), _as_float(rho_r), jnp.asarray(valid, dtype=bool))
    return _relabel_grid_core(*traj, *leaves, dt, laps, mask)


def _ratio(x, th, valid) -> jax.Array:
    # A zero threshold admits every finite sample, so its ratio is +inf there; padding,
    # NaN and inf inputs get 0, which no window containing them can beat.
    x = _as_float(x)
    th = _as_float(th)
    ratio = jnp.where(th > 0, x / jnp.where(th > 0, th, 1.0), jnp.inf)
    return jnp.where(jnp.asarray(valid, dtype=bool) & jnp.isfinite(x), ratio, 0.0)


@jax.jit
def _sustained_core(beta, r, rho_r, valid, params, dt):
    ratios = jnp.stack(
        [
            _ratio(jnp.abs(_as_float(beta)), params.beta_th_rad, valid),
            _ratio(jnp.abs(_as_float(r)), params.r_th, valid),
            _ratio(rho_r, params.rho_th, valid),
        ]
    )  # (3, ..., T)
    n_samples = ratios.shape[-1]
    n = persistence_samples(params.t_d, dt)
    # Running minimum over the next n samples with a traced n (a while loop), so a new
    # T_d reuses the compiled function; windows that would run past the lap's end get 0.
    lows = lax.fori_loop(1, n, lambda j, w: jnp.minimum(w, jnp.roll(ratios, -j, axis=-1)), ratios)
    lows = jnp.where(jnp.arange(n_samples) <= n_samples - n, lows, 0.0)
    joint = jnp.min(lows, axis=0)  # (..., T)
    start = jnp.argmax(joint, axis=-1)
    at = jnp.take_along_axis(lows, start[None, ..., None], axis=-1)[..., 0]  # (3, ...)
    return {
        "beta": at[0],
        "r": at[1],
        "rho": at[2],
        "state": jnp.minimum(at[0], at[1]),
        "joint": jnp.min(at, axis=0),
        "start": start,
    }


def sustained_criterion(beta, r, rho_r, valid, params: DetectorParams, dt=0.05) -> dict:
    """Threshold-normalised values over each lap's best sustained window.

    The detector labels a lap drift when all three criteria hold at once for
    ``n = persistence_samples(t_d, dt)`` consecutive valid samples. Equivalently, with
    the per-sample joint margin ``m = min(|beta|/beta_th, |r|/r_th, rho_r/rho_th)``
    (0 on padding), when some window of ``n`` samples has ``min(m) >= 1``. This returns,
    for the window that maximises ``min(m)``, the minimum over that window of each ratio;
    so ``joint >= 1`` exactly when ``detect_lap`` says ``is_drift_lap`` (tested), and a
    point ``(state, rho)`` lies in the quadrant ``>= 1`` exactly for drift laps.

    Args:
        beta, r, rho_r: trajectories, rad, rad/s, -, shape (..., T).
        valid: bool, shape (..., T); False marks padding.
        params: thresholds with scalar leaves (traced: new values do not recompile).
        dt: control sample period, s.

    Returns:
        dict of float arrays of shape (...,):
        ``beta``, ``r``, ``rho``: the window minimum of ``|beta|/beta_th``, ``|r|/r_th``,
        ``rho_r/rho_th`` (``inf`` where a threshold is 0);
        ``state``: ``min(beta, r)``, the sideslip and yaw-rate criteria together;
        ``joint``: ``min(beta, r, rho)``, >= 1 iff the lap is a drift lap;
        ``start``: int, index of the window's first sample.
        A lap with fewer than ``n`` valid samples has every ratio 0.
    """
    return _sustained_core(beta, r, rho_r, valid, params, _as_float(dt))
