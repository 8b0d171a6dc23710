"""Stop rules: when an instance has answered its question before its lap budget is spent.

A rule is a value (:class:`StopRule`, a pytree whose leaves may carry a batch axis like any
parameter), evaluated inside the closed loop's lap rules (:func:`jaxdrift.sim.loop.advance`)
at every finish-line crossing, never by host Python per instance:

- ``"budget"``: run every lap (the default; the loop is then the one it always was);
- ``"first_drift"``: stop after the first accepted lap the drift detector labels drift at
  the given thresholds (eq. 14 with persistence ``T_d``), the lap ``first_drift_lap``
  reports. The detector's persistence count is kept as the lap is driven, from the same
  per-sample values the offline detector reads (|beta|, |r| and the rear utilisation at
  the friction in force), so no lap is re-read;
- ``"settled"``: stop once the lap time changed by less than ``settle_tol`` (relative)
  between each of the last ``SETTLE_LAPS + 1`` accepted learning laps.

Rules combine: ``("first_drift", "settled")`` stops at whichever comes first. Why an
instance stopped is a code (:class:`StopReason`) that travels to the Dataset as
``stop_reason``, with ``laps_done``.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxdrift.sim.detector import DetectorParams, drift_member, persistence_samples
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import VehicleModel

RULES = ("budget", "first_drift", "settled")
SETTLE_LAPS = 3  # consecutive lap-to-lap changes below settle_tol
DEFAULT_SETTLE_TOL = 1e-3


class StopReason(enum.IntEnum):
    """Why an instance stopped (``BUDGET``: it ran its laps, or was still running)."""

    BUDGET = 0
    FIRST_DRIFT = 1
    SETTLED = 2
    FAILED = 3


STOP_TEXT = {StopReason.BUDGET: "budget", StopReason.FIRST_DRIFT: "first_drift",
             StopReason.SETTLED: "settled", StopReason.FAILED: "failed"}  # fmt: skip


def stop_text(code: int) -> str:
    return STOP_TEXT[StopReason(int(code))]


def parse_rules(value) -> tuple[str, ...]:
    """``"budget"``, one rule name or a list of them -> a sorted tuple without ``budget``
    (the empty tuple is the budget rule). ``ValueError`` names the allowed rules."""
    names = (
        [value]
        if isinstance(value, str)
        else list(value)
        if isinstance(value, list | tuple)
        else []
    )
    if not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"stop = {value!r}; allowed: {', '.join(RULES)} or a list of them")
    for n in names:
        if n not in RULES:
            raise ValueError(f"stop = {n!r}; allowed: {', '.join(RULES)} or a list of them")
    if "budget" in names and len(names) > 1:
        raise ValueError(
            f"stop = {value!r}: 'budget' is the absence of a rule and does not combine with others"
        )
    return tuple(sorted(set(names) - {"budget"}))


def check_settle_tol(tol) -> float:
    if isinstance(tol, bool) or not isinstance(tol, int | float) or not math.isfinite(tol):
        raise ValueError(f"settle_tol = {tol!r}; allowed: a number in (0, 0.5)")
    if not 0.0 < float(tol) < 0.5:
        raise ValueError(f"settle_tol = {tol!r}; allowed: a number in (0, 0.5)")
    return float(tol)


def _f(x):
    return jnp.asarray(x, jnp.float64)


# The nominal thresholds are DetectorParams' field defaults, their one definition.
_NOMINAL = {f.name: f.default for f in dataclasses.fields(DetectorParams)}


class StopRule(eqx.Module):
    """A stop rule as leaves: which rules are on, the settling tolerance and the detector
    thresholds the first-drift rule labels laps with (scalars, or one value per instance).

    Build it with :func:`make_rule`; ``StopRule()`` is the budget rule.
    """

    first_drift: jax.Array = eqx.field(default=False, converter=lambda x: jnp.asarray(x, bool))
    settled: jax.Array = eqx.field(default=False, converter=lambda x: jnp.asarray(x, bool))
    settle_tol: jax.Array = eqx.field(default=DEFAULT_SETTLE_TOL, converter=_f)
    beta_th_rad: jax.Array = eqx.field(default=_NOMINAL["beta_th_rad"], converter=_f)
    r_th: jax.Array = eqx.field(default=_NOMINAL["r_th"], converter=_f)
    rho_th: jax.Array = eqx.field(default=_NOMINAL["rho_th"], converter=_f)
    n_persist: jax.Array = eqx.field(
        default_factory=lambda: persistence_samples(_NOMINAL["t_d"]),
        converter=lambda x: jnp.asarray(x, jnp.int32),
    )


def make_rule(
    stop="budget", settle_tol: float = DEFAULT_SETTLE_TOL, detector=None, Ts: float = 0.05
) -> StopRule:
    """The rule ``stop`` (see :func:`parse_rules`) with the thresholds of ``detector`` (a
    :class:`~jaxdrift.sim.detector.DetectorParams`; None = the nominal ones)."""
    names = parse_rules(stop)
    det = DetectorParams() if detector is None else detector
    return StopRule(
        first_drift="first_drift" in names,
        settled="settled" in names,
        settle_tol=check_settle_tol(settle_tol),
        beta_th_rad=det.beta_th_rad,
        r_th=det.r_th,
        rho_th=det.rho_th,
        n_persist=persistence_samples(det.t_d, Ts),
    )


def member(x, rho_r, rule: StopRule, model: VehicleModel = DEFAULT_MODEL):
    """This sample is in the drift set (eq. 14, inclusive; NaN is never a member): the
    offline detector's test (:func:`~jaxdrift.sim.detector.drift_member`) at the rule's
    thresholds, reading sideslip and yaw rate where ``model`` keeps them."""
    return drift_member(
        model.sideslip(x), model.yaw_rate(x), rho_r, rule.beta_th_rad, rule.r_th, rule.rho_th
    )


def settled(lap_time, accepted, lap, rule: StopRule):
    """The lap just closed (``lap``, zero-based, its time and acceptance already written)
    ends ``SETTLE_LAPS`` lap-to-lap changes below ``settle_tol``, over accepted learning
    laps only (laps 0 and 1 are the follower's)."""
    j = lap - jnp.arange(SETTLE_LAPS + 1, dtype=jnp.asarray(lap).dtype)  # this lap, and before
    ok = jnp.all((j >= 2) & accepted[jnp.maximum(j, 0)])
    t = lap_time[jnp.maximum(j, 0)]
    change = jnp.abs(t[:-1] - t[1:]) < rule.settle_tol * t[1:]
    return ok & jnp.all(change)


__all__ = ["RULES", "StopReason", "StopRule", "make_rule", "parse_rules", "stop_text"]
