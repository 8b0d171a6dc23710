"""The single-track model's state and input layout, by name.

State ``x = [X, Y, psi, v, r, beta]`` and input ``u = [a_cmd, delta]``. The model
(:class:`~jaxdrift.vehicle.model.VehicleModel`) carries these as its attributes; the
equations (:mod:`~jaxdrift.vehicle.plant`) read them from here, so they need not import
the model that dispatches to them.
"""

STATE_NAMES = ("X", "Y", "psi", "v", "r", "beta")
INPUT_NAMES = ("a_cmd", "delta")
# The states the QP bounds (speed, yaw rate, sideslip: the envelope); X, Y, psi are free.
BOUNDED_STATES = ("v", "r", "beta")
