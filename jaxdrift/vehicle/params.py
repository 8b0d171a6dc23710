"""The vehicle's parameters (paper Table 1): a pytree whose float fields may carry a
leading batch axis, so a sweep over friction or any other constant is just
``VehicleParams(mu=jnp.linspace(0.4, 1.2, 33))``; the model's equations are its static
``model`` field (:mod:`jaxdrift.vehicle.model`). Checked as :mod:`jaxdrift.validation`
says."""

from __future__ import annotations

from dataclasses import fields

import equinox as eqx
import jax
import numpy as np

from jaxdrift.track.friction import MU_MAX
from jaxdrift.validation import NONNEGATIVE, POSITIVE, UNIT, Validated, is_tracer
from jaxdrift.validation import float_field as _f
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import VehicleModel, model_class_of

G_MPS2 = 9.81


class VehicleParams(Validated):
    """Single-track vehicle with combined-slip Fiala tyres (paper Sec. 2, Table 1).

    SI units throughout. ``c_alpha_*`` are cornering stiffness per unit load (1/rad), so
    ``C_alpha = c_alpha * Fz``. ``lambda_x`` is the front share of the longitudinal force.
    """

    mu: jax.Array = _f(0.6)
    m: jax.Array = _f(3.2)
    Iz: jax.Array = _f(0.04)
    lf: jax.Array = _f(0.16)
    lr: jax.Array = _f(0.17)
    h: jax.Array = _f(0.08)
    c_alpha_f: jax.Array = _f(2.3)
    c_alpha_r: jax.Array = _f(2.3)
    F_d_max: jax.Array = _f(12.7)
    F_b_max: jax.Array = _f(15.9)
    P_max: jax.Array = _f(24.0)
    v_eps: jax.Array = _f(0.5)
    c_rr: jax.Array = _f(0.018)
    c_d: jax.Array = _f(0.045)
    lambda_x: jax.Array = _f(0.5)
    g: jax.Array = _f(G_MPS2)
    # SPEC section 1 choices for what the paper leaves open.
    v_rr: jax.Array = _f(0.1)  # rolling-resistance activation speed, sigma = tanh(v / v_rr)
    v_blend_lo: jax.Array = _f(0.5)  # kinematic model below this speed
    v_blend_hi: jax.Array = _f(0.9)  # dynamic model above this speed
    tau_kin: jax.Array = _f(0.05)  # relaxation time of beta, r to kinematic values (s)
    load_floor: jax.Array = _f(0.05)  # axle load floor as a fraction of m g
    eps_lat: jax.Array = _f(1e-3)  # floor of the residual lateral capacity (N)
    # Magic-formula tyre only (jaxdrift.vehicle.tires.magic_formula): the force at full
    # sliding as a fraction of the peak (1 = no fall-off), and the curvature factor E.
    mf_sliding: jax.Array = _f(1.0)
    mf_E: jax.Array = _f(0.0)
    # Which equations: tyre law and speed equation (jaxdrift.vehicle.model). Static: each
    # model is its own compiled graph, and plant and controller model may differ.
    model: VehicleModel = eqx.field(default=DEFAULT_MODEL, static=True)

    @classmethod
    def _ranges(cls):
        r = {f.name: POSITIVE for f in fields(cls)}
        r.update(
            mu=(0.0, MU_MAX, False, True),
            lambda_x=UNIT,
            c_rr=NONNEGATIVE,
            c_d=NONNEGATIVE,
            h=NONNEGATIVE,
            load_floor=(0.0, 0.5, False, True),
            v_blend_lo=NONNEGATIVE,
            mf_sliding=(0.0, 1.0, False, True),
            # below -1 - C^2/2 for every C in [1, 2): the bound that depends on mf_sliding
            # is checked in __check_init__ (mf_E_floor)
            mf_E=(-3.0, 1.0, False, False),
        )
        return r

    def __check_init__(self):
        super().__check_init__()
        if not isinstance(self.model, VehicleModel):
            raise ValueError(
                f"VehicleParams.model = {self.model!r}; allowed: a VehicleModel, e.g. "
                "VehicleModel(tire='magic_formula', kinematics='exact')"
            )
        E, sliding = self.mf_E, self.mf_sliding
        if not (is_tracer(E) or is_tracer(sliding)):
            E, sliding = np.broadcast_arrays(np.asarray(E, float), np.asarray(sliding, float))
            floor = mf_E_floor(sliding)
            bad = E < floor
            if np.any(bad):
                i = np.flatnonzero(bad.ravel())[0]
                e, f, s = (float(a.ravel()[i]) for a in (E, floor, sliding))
                raise ValueError(
                    f"VehicleParams.mf_E = {e!r} is out of range at mf_sliding = {s:g}; "
                    f"allowed: [{f:.4g}, 1) (E >= -1 - C^2/2 with C = 2 - (2/pi) "
                    "asin(mf_sliding): below it the magic formula steepens past its cornering "
                    "stiffness B C D as the slip grows)"
                )
        lo, hi = self.v_blend_lo, self.v_blend_hi
        if not (is_tracer(lo) or is_tracer(hi)) and np.any(np.asarray(hi) <= np.asarray(lo)):
            raise ValueError(
                "VehicleParams.v_blend_hi must exceed v_blend_lo; allowed: v_blend_hi > "
                f"v_blend_lo = {np.asarray(lo)}"
            )

    @property
    def wheelbase(self) -> jax.Array:
        return self.lf + self.lr

    @classmethod
    def of(cls, **kw) -> VehicleParams:
        """``VehicleParams`` from flat keys, the model's choices among them: ``tire`` and
        ``kinematics`` (``"paper"``/``"exact"``), or the boolean ``exact_kinematics`` (the
        spelling of earlier studies; true is ``kinematics = "exact"``), and ``model``, the
        model's class (:func:`jaxdrift.vehicle.model.model_class_of`: a ``VehicleModel``
        subclass, or a study file's model entry), built with that tyre and kinematics."""
        model_class = model_class_of(kw.pop("model", VehicleModel))
        tire = kw.pop("tire", DEFAULT_MODEL.tire)
        kin = kw.pop("kinematics", None)
        if "exact_kinematics" in kw:
            exact = kw.pop("exact_kinematics")
            if not isinstance(exact, bool | np.bool_):
                raise ValueError(
                    f"VehicleParams.exact_kinematics = {exact!r}; allowed: True, False"
                )
            implied = "exact" if exact else "paper"
            if kin is not None and kin != implied:
                raise ValueError(
                    f"kinematics = {kin!r} and exact_kinematics = {bool(exact)} "
                    "contradict each other; give one of them"
                )
            kin = implied
        return cls(**kw, model=model_class(tire=tire, kinematics=kin or DEFAULT_MODEL.kinematics))


def mf_E_floor(mf_sliding):
    """The lowest curvature factor E of the magic formula at ``mf_sliding``: -1 - C^2/2,
    C = 2 - (2/pi) asin(mf_sliding) (jaxdrift.vehicle.tires.magic_formula).

    The law ties B C D to the cornering stiffness, the slope at zero slip (Pacejka eq.
    4.50), which a tyre's curve never exceeds as the slip grows. With x = B tan(alpha),
    sin(C arctan(x - E (x - arctan x))) = C x - C ((1 + E)/3 + C^2/6) x^3 + O(x^5), so the
    slope falls from zero slip only while E >= -1 - C^2/2; below it the curve steepens with
    slip. Over the whole slip range the floor is the same (measured: the largest slope is
    the one at zero slip at the floor, and lies past zero just below it). C runs over
    [1, 2), so the floor over (-3, -1.5]. E < 1 is the other end: at E = 1 the argument
    stays bounded and the force no longer reaches mf_sliding D at 90 deg.
    """
    C = 2.0 - 2.0 / np.pi * np.arcsin(np.asarray(mf_sliding, dtype=float))
    return -1.0 - C * C / 2.0
