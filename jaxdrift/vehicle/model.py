"""The vehicle model as a value: which equations a plant or a controller's model obeys.

A :class:`VehicleModel` names a tyre law (:mod:`jaxdrift.vehicle.tires`) and a
kinematics choice (:data:`KINEMATICS`). It is frozen and hashable, so it rides on
``VehicleParams`` as a static field: a batch shares one model, each model is compiled
once, and a sweep over models is a sweep over shape groups. Everything the closed loop,
the controller, the results and the bound need from the equations is a method here, so no
module outside ``vehicle/`` imports the plant's functions by name::

    from jaxdrift.vehicle.params import VehicleParams
    from jaxdrift.vehicle.model import VehicleModel

    p = VehicleParams(mu=0.6, model=VehicleModel(tire="magic_formula", kinematics="exact"))
    xdot = p.model.dynamics(x, u, p)

State ``x = [X, Y, psi, v, r, beta]`` and input ``u = [a_cmd, delta]`` are the same for
every model here; :meth:`VehicleModel.index` gives positions by name.
"""

from __future__ import annotations

import hashlib
import math
import sys
import types
from dataclasses import dataclass

from jaxdrift.vehicle.names import BOUNDED_STATES, INPUT_NAMES, STATE_NAMES
from jaxdrift.vehicle.tires import TIRES, tire_law

KINEMATICS = {
    "paper": "the paper's eq. 2: v_dot = a_x, so sliding costs no speed",
    "exact": "exact planar kinematics of the CG (SPEC section 8)",
}


@dataclass(frozen=True)
class VehicleModel:
    """A tyre law and a kinematics choice; ``VehicleModel()`` is the paper's model."""

    tire: str = "fiala"
    kinematics: str = "paper"

    state_names = STATE_NAMES
    input_names = INPUT_NAMES
    bounded_states = BOUNDED_STATES

    def __post_init__(self):
        if not isinstance(self.tire, str) or self.tire not in TIRES:
            raise ValueError(f"tire = {self.tire!r} is unknown; allowed: {', '.join(TIRES)}")
        if not isinstance(self.kinematics, str) or self.kinematics not in KINEMATICS:
            raise ValueError(
                f"kinematics = {self.kinematics!r} is unknown; allowed: {', '.join(KINEMATICS)}"
            )

    @property
    def name(self) -> str:
        """``tire/kinematics``, as :func:`model_from_name` reads it."""
        return f"{self.tire}/{self.kinematics}"

    def __str__(self) -> str:
        return self.name

    @property
    def exact(self) -> bool:
        """The exact speed and sideslip equations (SPEC section 8)."""
        return self.kinematics == "exact"

    @property
    def tire_law(self):
        """The tyre module (``lateral(ops, alpha, Fz, Fx, mu, c_alpha, p)``)."""
        return tire_law(self.tire)

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @classmethod
    def index(cls, name: str) -> int:
        """Position of a state by name (``ValueError`` names the states)."""
        if name not in cls.state_names:
            raise ValueError(f"state {name!r} is unknown; allowed: {', '.join(cls.state_names)}")
        return cls.state_names.index(name)

    @classmethod
    def input_index(cls, name: str) -> int:
        """Position of an input by name (``ValueError`` names the inputs)."""
        if name not in cls.input_names:
            raise ValueError(f"input {name!r} is unknown; allowed: {', '.join(cls.input_names)}")
        return cls.input_names.index(name)

    @classmethod
    def bounded_index(cls) -> tuple[int, ...]:
        return tuple(cls.index(n) for n in cls.bounded_states)

    # Accessors: what a lap, a detector or a figure reads of a state; any leading batch
    # shape. Positions come from the names, so a model with another layout keeps them.
    @classmethod
    def pose(cls, x):
        """``(X, Y, psi)`` (m, m, rad)."""
        return x[..., cls.index("X")], x[..., cls.index("Y")], x[..., cls.index("psi")]

    @classmethod
    def position(cls, x):
        """``(X, Y)`` (m)."""
        return x[..., cls.index("X")], x[..., cls.index("Y")]

    @classmethod
    def heading(cls, x):
        return x[..., cls.index("psi")]

    @classmethod
    def speed(cls, x):
        return x[..., cls.index("v")]

    @classmethod
    def yaw_rate(cls, x):
        return x[..., cls.index("r")]

    @classmethod
    def sideslip(cls, x):
        return x[..., cls.index("beta")]

    @classmethod
    def initial_state(cls, v0):
        """The state on the start line, heading +X, at speed ``v0`` (m/s): zero everywhere
        but the speed (a JAX array; ``v0`` may be traced)."""
        import jax.numpy as jnp

        return jnp.zeros(len(cls.state_names), jnp.float64).at[cls.index("v")].set(v0)

    # The equations (JAX, one instance: vmap them).
    def dynamics(self, x, u, p):
        """``xdot = f(x, u)`` (6,): :func:`jaxdrift.vehicle.plant.dynamics` of this model."""
        from jaxdrift.vehicle.plant import dynamics

        return dynamics(x, u, p, self)

    def diagnostics(self, x, u, p) -> dict:
        """Axle forces, loads, slip angles and utilisations (the keys of
        :func:`jaxdrift.vehicle.plant.axle_forces`): what results, lap acceptance and the
        detector read."""
        from jaxdrift.vehicle.plant import axle_forces

        return axle_forces(x, u, p, self)

    def step(self, x, u, p, Ts=0.05, n_substeps: int = 10):
        """One control period under zero-order hold (RK4 substeps)."""
        from jaxdrift.vehicle.integrate import plant_step

        return plant_step(x, u, p, Ts, n_substeps, self)

    def linearize(self, X, U, p, Ts=0.05):
        """ZOH-discretised ``(A, B, c)`` along ``X (N, 6)``, ``U (N, 2)``."""
        from jaxdrift.vehicle.integrate import linearize

        return linearize(X, U, p, Ts, self)

    def linearize_point(self, x, u, p, Ts=0.05):
        from jaxdrift.vehicle.integrate import linearize_point

        return linearize_point(x, u, p, Ts, self)

    # The CasADi form (for the minimum-time bound).
    def casadi_dynamics_fx(self, ca, x, delta, Fx, c: dict, mu):
        """``xdot`` (list of ``nx``) for applied longitudinal force ``Fx``: the bound's form,
        see :mod:`jaxdrift.vehicle.symbolic`. A model with another layout overrides it (the
        bound assembles ``x`` by name, :func:`jaxdrift.bound.model.spatial_dynamics`)."""
        from jaxdrift.vehicle.symbolic import dynamics_fx

        return dynamics_fx(ca, x, delta, Fx, c, mu, model=self)

    def casadi_dynamics(self, ca, x, u, c: dict, mu=None):
        from jaxdrift.vehicle.symbolic import dynamics

        return dynamics(ca, x, u, c, mu, model=self)

    def inputs_of_force(self, Fx, delta, m) -> dict:
        """The plant's inputs, by name, that apply the longitudinal force ``Fx`` (N) and the
        steering angle ``delta`` (rad), held over an interval: how the minimum-time bound,
        whose inputs are the force and the steering (:meth:`casadi_dynamics_fx`), hands its
        lap to the plant. Here ``a_cmd = Fx / m``; a model with other inputs overrides it,
        with one entry for each of its ``input_names``."""
        return {"a_cmd": Fx / m, "delta": delta}

    def bound_state_range(self, name: str) -> tuple[float, float, float]:
        """``(guess, lo, hi)`` of a state beyond the single-track six in the minimum-time
        bound's NLP (the bound sets the six itself): its start value and bounds. Here 0,
        unbounded; a model whose extra state needs a start or a range overrides this."""
        self.index(name)  # a ValueError for a state the model does not have
        return 0.0, -math.inf, math.inf


DEFAULT = VehicleModel()


def model_from_name(name: str) -> VehicleModel:
    """``"tire/kinematics"`` or a bare tyre name (paper kinematics) -> the model."""
    tire, _, kin = str(name).partition("/")
    return VehicleModel(tire=tire, kinematics=kin or "paper")


def registered_models() -> list[VehicleModel]:
    """Every tyre with every kinematics choice."""
    return [VehicleModel(t, k) for t in TIRES for k in KINEMATICS]


# Model classes read from source text, by (source digest, class name): each text runs once
# per process, so every chunk of a study shares one class (one compiled graph per shape).
_FROM_SOURCE: dict[tuple[str, str], type] = {}


def source_digest(source: str) -> str:
    """The sha256 of a model file's text, as a study's identity holds it."""
    return hashlib.sha256(source.encode()).hexdigest()


def model_class_from_source(source: str, class_name: str, where: str = "vehicle.model"):
    """The :class:`VehicleModel` subclass ``class_name`` defined by the Python ``source`` (a
    model file's text). The text runs as a module of its own, ``jaxdrift_model_<digest>``,
    so a study's workers, which are handed the text rather than a path, build the class a
    study file names wherever they run. ``ValueError`` names ``where`` and what is wrong."""
    key = (source_digest(source), class_name)
    if key in _FROM_SOURCE:
        return _FROM_SOURCE[key]
    name = f"jaxdrift_model_{key[0][:16]}"
    module = sys.modules.get(name)
    if module is None:
        module = types.ModuleType(name)
        module.__file__ = f"<{where}>"
        sys.modules[name] = module  # dataclasses look their module up while they are made
        try:
            exec(compile(source, module.__file__, "exec"), module.__dict__)
        except Exception as err:
            del sys.modules[name]
            why = f"{type(err).__name__}: {err}"
            raise ValueError(f"{where}: the model file does not run ({why})") from err
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, VehicleModel)):
        found = sorted(
            n for n, v in vars(module).items()
            if isinstance(v, type) and issubclass(v, VehicleModel) and v.__module__ == name
        )  # fmt: skip
        raise ValueError(
            f"{where}: the file defines no VehicleModel subclass {class_name!r}; it defines "
            f"{', '.join(found) or 'none'}"
        )
    _FROM_SOURCE[key] = cls
    return cls


def model_entry(file: str, class_name: str, source: str) -> dict:
    """A study file's model (``[vehicle] model = "FILE:CLASS"``) as the study keeps it: the
    file as written, the class, the text and its digest (the text travels to the workers;
    the digest is what a resumed study compares)."""
    return {"file": file, "class": class_name, "sha256": source_digest(source), "source": source}


def model_class_of(entry) -> type:
    """The model class a ``model`` key names: a :class:`VehicleModel` subclass as it is, or
    a study's :func:`model_entry` (its text checked against its digest, then run once)."""
    if isinstance(entry, type) and issubclass(entry, VehicleModel):
        return entry
    if not (isinstance(entry, dict) and {"file", "class", "source", "sha256"} <= set(entry)):
        raise ValueError(
            f"vehicle.model = {entry!r}; allowed: a VehicleModel subclass, or a study file's "
            '"FILE.py:CLASS"'
        )
    where = f"vehicle.model ({entry['file']}:{entry['class']})"
    if source_digest(entry["source"]) != entry["sha256"]:
        raise ValueError(f"{where}: the model's text does not match its digest")
    return model_class_from_source(entry["source"], entry["class"], where)
