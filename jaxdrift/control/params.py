"""The controller's settings (paper Table 1, eq. 17-20; SPEC section 3): a pytree whose
float fields may carry a leading batch axis; the integers that fix the QP's shape are
static. Checked as :mod:`jaxdrift.validation` says."""

from __future__ import annotations

import math
from dataclasses import fields

import equinox as eqx
import jax
import numpy as np

from jaxdrift.validation import NONNEGATIVE, POSITIVE, UNIT, Validated, is_tracer
from jaxdrift.validation import float_field as _f

# The static integers of ControllerParams: (lowest, highest). The upper ends are practical:
# the condensed QP has 3N + M + 6 variables (M = n_ss n_ss_laps) and its assembly grows
# with N^2, so a horizon of 200 steps (10 s at Ts = 0.05, longer than most laps) or a safe
# set of 8192 points is already far past what a study can afford; a larger value is a typo.
INT_RANGES = {"N": (2, 200), "n_substeps": (1, 100), "n_ss": (2, 1024), "n_ss_laps": (1, 8),
              "max_rejections": (1, 1000)}  # fmt: skip


class ControllerParams(Validated):
    """BE-LMPC settings (paper Table 1, eq. 17-20; SPEC section 3).

    Angles in rad, rates in rad/s, accelerations in m/s^2. ``N`` and the safe-set sizes are
    static because they fix the QP's shape.
    """

    Ts: jax.Array = _f(0.05)
    v_max: jax.Array = _f(10.0)
    delta_max: jax.Array = _f(0.41)
    ddelta_max: jax.Array = _f(1.0)
    beta0: jax.Array = _f(math.radians(7.0))
    beta_max: jax.Array = _f(math.radians(38.0))
    r0: jax.Array = _f(2.4)
    r_max: jax.Array = _f(6.0)
    d_plus: jax.Array = _f(0.20)
    d_minus: jax.Array = _f(0.10)
    eta0: jax.Array = _f(0.0)
    a_d_max: jax.Array = _f(3.97)
    a_b_max: jax.Array = _f(4.97)
    R_a: jax.Array = _f(1.5)
    R_delta: jax.Array = _f(18.0)
    # Input-rate cost, 0.5 R (u_k - u_{k-1})^2 summed over the horizon, u_{-1} the input
    # applied at the previous step (racing-LMPC practice; the paper has none: default 0).
    R_da: jax.Array = _f(0.0)
    R_ddelta: jax.Array = _f(0.0)
    # Trust region of the linearisation: |delta_k - delta_bar_k| <= delta_trust around the
    # warm start's steering, where the model is linearised (rad; inf: none, the paper's).
    delta_trust: jax.Array = _f(math.inf)
    # Scale of the linearised speed row's sensitivity to yaw rate, sideslip and steering
    # (1: the model's own; 0: dropped, as the paper's v_dot = a_x has none; issue 37).
    speed_sensitivity: jax.Array = _f(1.0)
    q_s: jax.Array = _f(3000.0)
    q_N: jax.Array = _f(800.0)
    # Whole-lap acceptance (paper Sec. 4.2).
    accept_margin_min: jax.Array = _f(-0.02)
    accept_fail_max: jax.Array = _f(0.15)
    accept_rho_max: jax.Array = _f(1.08)
    # Initial experience (SPEC section 3).
    v_follow: jax.Array = _f(1.2)
    N: int = eqx.field(default=25, static=True)
    n_substeps: int = eqx.field(default=10, static=True)
    n_ss: int = eqx.field(default=16, static=True)
    n_ss_laps: int = eqx.field(default=2, static=True)
    # A run stops (marked failed) after this many consecutive rejected learning laps.
    max_rejections: int = eqx.field(default=3, static=True)

    @classmethod
    def _ranges(cls):
        r = {f.name: POSITIVE for f in fields(cls)}
        r.update(
            eta0=UNIT,
            d_plus=UNIT,
            d_minus=UNIT,
            accept_margin_min=(None, None, False, False),
            accept_fail_max=UNIT,
            R_da=NONNEGATIVE,
            R_ddelta=NONNEGATIVE,
            speed_sensitivity=UNIT,
            # below a millisecond no lap fits the step limit (3000 steps: 3 s) and the RK4
            # substeps underflow; above a second the horizon spans most of a lap
            Ts=(1e-3, 1.0, True, True),
            # a steered wheel turns less than a quarter turn: the kinematic blend's
            # tan(delta) is infinite at pi/2
            delta_max=(0.0, math.pi / 2, False, False),
        )
        return r

    @classmethod
    def _inf_ok(cls):
        return frozenset({"delta_trust"})

    def __check_init__(self):
        super().__check_init__()
        for name, (lo, hi) in INT_RANGES.items():
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int) or not lo <= val <= hi:
                raise ValueError(
                    f"ControllerParams.{name} = {val!r}; allowed: integer in [{lo}, {hi}]"
                )
        pairs = (("beta0", "beta_max"), ("r0", "r_max"))
        for a, b in pairs:
            va, vb = getattr(self, a), getattr(self, b)
            if is_tracer(va) or is_tracer(vb):
                continue
            if np.any(np.asarray(va) > np.asarray(vb)):
                raise ValueError(f"ControllerParams.{a} must not exceed {b}")

    @property
    def dt_sub(self) -> jax.Array:
        return self.Ts / self.n_substeps
