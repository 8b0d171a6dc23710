"""A vehicle model with another state count, as a study file names it
(``[vehicle] model = "lag_model.py:LagModel"``): the single-track model and one more state,
a first-order lag of the acceleration command that feeds back into nothing."""

from dataclasses import dataclass

import jax.numpy as jnp

from jaxdrift.vehicle.model import VehicleModel

TAU = 0.2  # s, the lag's time constant


@dataclass(frozen=True)
class LagModel(VehicleModel):
    """The paper's model and ``a_lag``: ``d a_lag / dt = (a_cmd - a_lag) / tau``."""

    state_names = (*VehicleModel.state_names, "a_lag")

    @property
    def name(self) -> str:
        return super().name + "+a_lag"

    def _split(self, x):
        n = len(VehicleModel.state_names)
        return x[:n], x[n]

    def dynamics(self, x, u, p):
        body, lag = self._split(x)
        a_cmd = u[self.input_index("a_cmd")]
        return jnp.concatenate([super().dynamics(body, u, p), ((a_cmd - lag) / TAU)[None]])

    def diagnostics(self, x, u, p):
        return super().diagnostics(self._split(x)[0], u, p)

    def casadi_dynamics_fx(self, ca, x, delta, Fx, c, mu):
        # The bound's form: the input is the applied force, and the plant's a_cmd is Fx / m.
        body, lag = self._split(x)
        rows = super().casadi_dynamics_fx(ca, body, delta, Fx, c, mu)
        return [*rows, (Fx / c["m"] - lag) / TAU]
