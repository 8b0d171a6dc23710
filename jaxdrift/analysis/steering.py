"""How the applied steering moves within a lap: its total variation, how often it reverses
from one step to the next, and how often it moves at the rate limit.

A learner that stalls with its steering reversing every step at the rate limit is held by a
closed-loop oscillation (a limit cycle of the receding horizon), not by its safe set or
its envelope; these numbers tell the two apart from what every study already records.
"""

from __future__ import annotations

import numpy as np


def steering_activity(
    delta, valid, ddelta_max: float, Ts: float = 0.05, at_limit: float = 0.98
) -> dict:
    """Per-lap steering measures of recorded laps.

    Args:
      delta: applied steering (rad), shape ``(..., step)``, one lap per row.
      valid: bool of the same shape (False on padding).
      ddelta_max: the steering-rate limit (rad/s); Ts: the control period (s).
      at_limit: a step moves "at the limit" when ``|d delta| >= at_limit ddelta_max Ts``.

    Returns a dict of ``(...)`` arrays: ``total_variation`` (rad, the sum of ``|d delta|``),
    ``reversal_fraction`` (steps whose change has the opposite sign of the step before) and
    ``at_rate_fraction`` (steps at the rate limit); NaN for a lap with fewer than 3 samples.
    """
    d = np.asarray(delta, np.float64)
    v = np.asarray(valid, bool)
    dd = np.diff(d, axis=-1)
    ok = v[..., 1:] & v[..., :-1]
    both = ok[..., 1:] & ok[..., :-1]
    n_ok, n_both = ok.sum(-1), both.sum(-1)
    rev = (np.sign(dd[..., 1:]) * np.sign(dd[..., :-1]) < 0) & both
    at = (np.abs(dd) >= at_limit * float(ddelta_max) * float(Ts)) & ok
    with np.errstate(invalid="ignore", divide="ignore"):
        out = {
            "total_variation": np.where(
                n_ok > 1, np.sum(np.where(ok, np.abs(dd), 0.0), -1), np.nan
            ),
            "reversal_fraction": np.where(n_both > 0, rev.sum(-1) / n_both, np.nan),
            "at_rate_fraction": np.where(n_ok > 1, at.sum(-1) / n_ok, np.nan),
        }
    return out


__all__ = ["steering_activity"]
