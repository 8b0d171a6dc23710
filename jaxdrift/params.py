"""Parameter pytrees: vehicle (paper Table 1), controller (Table 1 and SPEC section 3).

Every float field is a pytree leaf and may carry a leading batch axis, so a sweep over
friction or any other constant is just ``VehicleParams(mu=jnp.linspace(0.4, 1.2, 33))``.
Only values that fix array shapes (horizon length, safe-set sizes, substeps) are static.

Validation runs once, at construction from concrete values; it names the offending field
and its allowed range, and rejects values that are not real numbers, leaves of more than
one dimension, and 1-D leaves of different (or zero) lengths. Pytree unflattening (inside
``jit``/``vmap``) bypasses it, and tracer leaves are not checked.
"""

from __future__ import annotations

import math
from dataclasses import fields

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdrift.track.friction import MU_MAX
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import VehicleModel, model_class_of

G_MPS2 = 9.81

# (lower, upper, lower_inclusive, upper_inclusive); None = unbounded.
_Range = tuple[float | None, float | None, bool, bool]
_POS: _Range = (0.0, None, False, False)
_NONNEG: _Range = (0.0, None, True, False)
_UNIT: _Range = (0.0, 1.0, True, True)


def _describe(rng: _Range) -> str:
    lo, hi, lo_inc, hi_inc = rng
    left = "(-inf" if lo is None else ("[" if lo_inc else "(") + f"{lo:g}"
    right = "inf)" if hi is None else f"{hi:g}" + ("]" if hi_inc else ")")
    return f"{left}, {right}"


def _is_tracer(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def _check_field(cls_name: str, name: str, value, rng: _Range, inf_ok: bool = False) -> None:
    """``inf_ok``: +inf is allowed (a bound that is absent by default)."""
    if _is_tracer(value):
        return
    arr = np.asarray(value, dtype=np.float64)
    lo, hi, lo_inc, hi_inc = rng
    bad = np.isnan(arr) | (arr == -np.inf) if inf_ok else ~np.isfinite(arr)
    if lo is not None:
        bad |= (arr < lo) if lo_inc else (arr <= lo)
    if hi is not None:
        bad |= (arr > hi) if hi_inc else (arr >= hi)
    if np.any(bad):
        offending = float(arr[bad].ravel()[0]) if arr.ndim else float(arr)
        allowed = _describe(rng)[:-4] + "inf]" if inf_ok else _describe(rng) + " and finite"
        raise ValueError(f"{cls_name}.{name} = {offending!r} is out of range; allowed: {allowed}")


def _check_shapes(cls_name: str, values: dict) -> None:
    """Every concrete leaf is a scalar or 1-D, and the 1-D ones share one non-zero length.

    That length is the sweep axis (``in_axes_of`` batches exactly those leaves), so a
    mismatch would otherwise surface much later as a vmap error naming no field.
    """
    first: tuple[str, int] | None = None
    for name, value in values.items():
        if _is_tracer(value):
            continue
        shape = np.shape(value)
        if len(shape) > 1:
            raise ValueError(
                f"{cls_name}.{name} has shape {shape}; allowed: a scalar or a 1-D sweep axis"
            )
        if len(shape) == 1:
            if shape[0] == 0:
                raise ValueError(f"{cls_name}.{name} is empty; a sweep axis needs >= 1 value")
            if first is None:
                first = (name, shape[0])
            elif shape[0] != first[1]:
                raise ValueError(
                    f"{cls_name}.{name} has {shape[0]} values but {first[0]} has {first[1]}; "
                    "swept fields must share one length"
                )


class _Validated(eqx.Module):
    """Base: converts float fields to float64 arrays and checks their ranges and shapes."""

    def __check_init__(self):
        cls_name = type(self).__name__
        ranges = type(self)._ranges()
        floats = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if not f.metadata.get("static", False)
        }
        for name, value in floats.items():
            # The converter leaves what is not a real number as it came, to be named here.
            if isinstance(value, _NotANumber):
                raise ValueError(f"{cls_name}.{name} = {value.raw!r} is not a number")
        _check_shapes(cls_name, floats)
        for name, value in floats.items():
            _check_field(cls_name, name, value, ranges[name], name in type(self)._inf_ok())

    @classmethod
    def _ranges(cls) -> dict[str, _Range]:
        raise NotImplementedError

    @classmethod
    def _inf_ok(cls) -> frozenset[str]:
        """Fields that may be +inf (an absent bound)."""
        return frozenset()


class _NotANumber:
    """Placeholder the converter stores for a value that is not real numeric data."""

    def __init__(self, raw):
        self.raw = raw


def _to_float64(value):
    if _is_tracer(value):
        return jnp.asarray(value, dtype=jnp.float64)
    try:
        kind = value.dtype.kind if isinstance(value, jax.Array) else np.asarray(value).dtype.kind
    except (TypeError, ValueError):  # ragged nested sequences
        kind = "O"
    # Booleans, complex numbers and strings would convert (or half-convert) silently.
    if kind not in "iuf":
        return _NotANumber(value)
    return jnp.asarray(value, dtype=jnp.float64)


def _f(default: float):
    return eqx.field(default=default, converter=_to_float64)


class VehicleParams(_Validated):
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
        r = {f.name: _POS for f in fields(cls)}
        r.update(
            mu=(0.0, MU_MAX, False, True),
            lambda_x=_UNIT,
            c_rr=_NONNEG,
            c_d=_NONNEG,
            h=_NONNEG,
            load_floor=(0.0, 0.5, False, True),
            v_blend_lo=_NONNEG,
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
        if not (_is_tracer(E) or _is_tracer(sliding)):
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
        if not (_is_tracer(lo) or _is_tracer(hi)) and np.any(np.asarray(hi) <= np.asarray(lo)):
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


# The static integers of ControllerParams: (lowest, highest). The upper ends are practical:
# the condensed QP has 3N + M + 6 variables (M = n_ss n_ss_laps) and its assembly grows
# with N^2, so a horizon of 200 steps (10 s at Ts = 0.05, longer than most laps) or a safe
# set of 8192 points is already far past what a study can afford; a larger value is a typo.
INT_RANGES = {"N": (2, 200), "n_substeps": (1, 100), "n_ss": (2, 1024), "n_ss_laps": (1, 8),
              "max_rejections": (1, 1000)}  # fmt: skip


class ControllerParams(_Validated):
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
        r = {f.name: _POS for f in fields(cls)}
        r.update(
            eta0=_UNIT,
            d_plus=_UNIT,
            d_minus=_UNIT,
            accept_margin_min=(None, None, False, False),
            accept_fail_max=_UNIT,
            R_da=_NONNEG,
            R_ddelta=_NONNEG,
            speed_sensitivity=_UNIT,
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
            if _is_tracer(va) or _is_tracer(vb):
                continue
            if np.any(np.asarray(va) > np.asarray(vb)):
                raise ValueError(f"ControllerParams.{a} must not exceed {b}")

    @property
    def dt_sub(self) -> jax.Array:
        return self.Ts / self.n_substeps


def batch_size(tree) -> int:
    """Size of the leading batch axis shared by the batched leaves (1 if none)."""
    sizes = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(tree) if np.ndim(x) > 0}
    if len(sizes) > 1:
        raise ValueError(f"batched leaves disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def broadcast(tree, size: int):
    """Give every leaf a leading axis of ``size`` (scalars are repeated), ready for vmap."""
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (size,) + jnp.shape(x)[1:] if jnp.ndim(x) else (size,)),
        tree,
    )


def in_axes_of(tree):
    """vmap ``in_axes`` pytree batching only the leaves that carry a leading axis."""
    return jax.tree_util.tree_map(lambda x: 0 if jnp.ndim(x) > 0 else None, tree)
