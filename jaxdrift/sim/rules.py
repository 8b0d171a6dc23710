"""The lap rules of BE-LMPC, written once in jnp (paper Algorithm 1, Sec. 4.2, eq. 18).

Methods, failure codes and rejection bits are integers that travel in arrays from the
closed loop to the Dataset (a failed instance is a value, never an exception); text is
made only when a person reads it (:func:`reject_text`, :func:`failure_text`).
"""

from __future__ import annotations

import enum

import jax.numpy as jnp

from jaxdrift.params import ControllerParams


class Method(enum.IntEnum):
    """Which envelope rule the controller follows (paper Sec. 5.3 ablation)."""

    BE_LMPC = 0  # eta rises on accepted laps, falls on rejected ones (eq. 18)
    GRIP = 1  # the sideslip bound is held at beta0; the yaw-rate bound expands
    FIXED = 2  # eta held at 0: both bounds stay at their initial values


METHODS = {m.name.lower(): int(m) for m in Method}
"""Method name -> code, as accepted by specs and the command line."""


def method_code(name: str) -> int:
    """Code of a method name; ``ValueError`` naming the allowed ones otherwise."""
    if name not in METHODS:
        raise ValueError(f"method = {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name]


class Failure(enum.IntEnum):
    """Why an instance stopped before its last lap (0: it did not)."""

    OK = 0
    NONFINITE = 1
    TIMEOUT = 2
    INITIAL = 3
    REJECTED = 4


FAILURE_TEXT = {
    Failure.OK: "",
    Failure.NONFINITE: "non-finite state",
    Failure.TIMEOUT: "lap exceeded the step limit",
    Failure.INITIAL: "initial laps were not accepted",
    Failure.REJECTED: "consecutive laps rejected",
}

# Rejection bits of a lap: one per acceptance rule, plus "the run was aborted on it".
R_NONFINITE, R_MARGIN, R_FAIL, R_RHO, R_ABORT = 1, 2, 4, 8, 16
REJECT_TEXT = (
    (R_NONFINITE, "non-finite state"),
    (R_MARGIN, "track margin"),
    (R_FAIL, "solver failures"),
    (R_RHO, "utilisation"),
    (R_ABORT, "run aborted"),
)

# Mode of each control sample.
MODE_FOLLOWER, MODE_MPC, MODE_FALLBACK = 0, 1, 2


def reject_bits(finite, margin, fail_fraction, rho_peak, aborted, cp: ControllerParams):
    """Whole-lap acceptance (paper Sec. 4.2) as a bit set; 0 means accepted.

    Args:
      finite: every state of the lap was finite. margin: min of ``half_width - |e_y|`` (m).
      fail_fraction: share of the lap's samples whose QP failed. rho_peak: max axle
      utilisation. aborted: the lap ended by a non-finite state or the step limit.
    A NaN in any metric fails its rule (the comparisons are written so NaN is False).
    """
    finite, aborted = jnp.asarray(finite, bool), jnp.asarray(aborted, bool)
    rules = (
        (~finite, R_NONFINITE),
        (~(margin >= cp.accept_margin_min), R_MARGIN),
        (~(fail_fraction <= cp.accept_fail_max), R_FAIL),
        (~(rho_peak <= cp.accept_rho_max), R_RHO),
        (aborted, R_ABORT),
    )
    return sum(jnp.where(bad, jnp.int32(bit), jnp.int32(0)) for bad, bit in rules)


def next_eta(eta, accepted, method, cp: ControllerParams):
    """Envelope level after a learning lap (eq. 18); FIXED keeps it at 0."""
    eta_next = jnp.clip(jnp.where(accepted, eta + cp.d_plus, eta - cp.d_minus), 0.0, 1.0)
    return jnp.where(method == Method.FIXED, 0.0, eta_next)


def envelope(eta, method, cp: ControllerParams):
    """Envelope bounds ``(beta_bar, r_bar)`` at level ``eta`` for a method code."""
    eta = jnp.where(method == Method.FIXED, 0.0, eta)
    beta = cp.beta0 + eta * (cp.beta_max - cp.beta0)
    beta = jnp.where(method == Method.GRIP, cp.beta0, beta)
    return beta, cp.r0 + eta * (cp.r_max - cp.r0)


def reject_text(bits: int, margin=None, fail_fraction=None, rho_peak=None) -> str:
    """The rules a lap failed, ``"; "``-joined ("" if accepted), with the lap's value of
    each failed metric where it is given (``track margin -0.050 m``)."""
    values = {R_MARGIN: (margin, "{:.3f} m"), R_FAIL: (fail_fraction, "{:.2f}"),
              R_RHO: (rho_peak, "{:.3f}")}  # fmt: skip
    parts = []
    for b, text in REJECT_TEXT:
        if int(bits) & b:
            value, fmt = values.get(b, (None, ""))
            parts.append(text if value is None else f"{text} {fmt.format(float(value))}")
    return "; ".join(parts)


def failure_text(code: int) -> str:
    return FAILURE_TEXT[Failure(int(code))]
