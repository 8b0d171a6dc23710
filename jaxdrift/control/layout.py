"""The BE-LMPC QP's index layout: the one place that knows where each block sits.

Full decision vector (:func:`jaxdrift.control.lmpc.build_qp`)::

    z = [x_0..x_N (6(N+1)), u_0..u_{N-1} (2N), eps_1..eps_N (N), lambda_1..lambda_M (M),
         e_N (6)]

Condensed decision vector (:func:`jaxdrift.control.condensed.build_condensed_qp`): the
same without the states, ``y = z[6(N+1):]``. The assembly code imports its offsets and
sizes from here, so a change of the QP is made once; backends get the part they may use
as data, :func:`stage_structure` (:class:`jaxdrift.qp.structure.StageStructure`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

from jaxdrift.qp.structure import StageStructure
from jaxdrift.vehicle.model import DEFAULT as DEFAULT_MODEL
from jaxdrift.vehicle.model import INPUT_NAMES, STATE_NAMES, VehicleModel

# The paper's single-track model's counts, for code that handles only its QPs (the recorded
# QP analyses); everything else asks its Layout (layout(cp, model)).
NX, NU = len(STATE_NAMES), len(INPUT_NAMES)
BOUNDED_STATES = VehicleModel.bounded_index()


class Layout(NamedTuple):
    """Static index layout of the full QP for horizon ``N``, ``M`` safe-set points and the
    states and inputs of ``model`` (the paper's single-track model by default)."""

    N: int
    M: int
    model: VehicleModel = DEFAULT_MODEL

    @property
    def nx(self) -> int:
        return self.model.nx

    @property
    def nu(self) -> int:
        return self.model.nu

    @property
    def bounded(self) -> tuple[int, ...]:
        """Positions of the states the envelope and speed bound (v, r, beta)."""
        return self.model.bounded_index()

    def state(self, name: str) -> int:
        """Position of a state in ``x_k`` by name."""
        return self.model.index(name)

    def input(self, name: str) -> int:
        """Position of an input in ``u_k`` by name."""
        return self.model.input_index(name)

    def per_input(self, **values) -> list:
        """One value per input, in the input order (for ``jnp.stack``)."""
        return [values[n] for n in self.model.input_names]

    def per_state(self, default, **values) -> list:
        """One value per state in the state order: ``values`` by name, ``default`` elsewhere."""
        unknown = set(values) - set(self.model.state_names)
        if unknown:
            raise ValueError(
                f"states {sorted(unknown)} are unknown; allowed: {self.model.state_names}"
            )
        return [values.get(n, default) for n in self.model.state_names]

    @property
    def ix(self) -> int:
        return 0

    @property
    def iu(self) -> int:
        return self.nx * (self.N + 1)

    @property
    def ie(self) -> int:
        return self.iu + self.nu * self.N

    @property
    def il(self) -> int:
        return self.ie + self.N

    @property
    def ieN(self) -> int:
        return self.il + self.M

    @property
    def n(self) -> int:
        """Variables of the full QP."""
        return self.ieN + self.nx

    @property
    def n_eq(self) -> int:
        """Equality rows: x_0, the dynamics, sum(lambda) = 1."""
        return self.nx * (self.N + 1) + 1

    @property
    def n_ineq(self) -> int:
        """Two-sided rows: steering rate (N), track (2N), terminal set (2 nx)."""
        return 3 * self.N + 2 * self.nx

    @property
    def m(self) -> int:
        """Variables of the condensed QP (the full vector without the states)."""
        return self.n - self.iu

    @property
    def n_states(self) -> int:
        return self.nx * (self.N + 1)

    @property
    def n_condensed_rows(self) -> int:
        """General rows of :func:`jaxdrift.control.condensed.build_condensed_qp`: steering
        rate, two track sides, the terminal set (2 nx), sum(lambda) = 1, the envelope (one
        row per bounded state and stage)."""
        return (3 + len(self.bounded)) * self.N + 2 * self.nx + 1

    @classmethod
    def from_full_sizes(cls, n: int, n_eq: int, model: VehicleModel = DEFAULT_MODEL) -> Layout:
        """The layout of a full QP of ``model`` with ``n`` variables and ``n_eq`` equality
        rows."""
        nx, nu = model.nx, model.nu
        N = (n_eq - 1) // nx - 1
        return cls(N=N, M=n - (nx * (N + 1) + (nu + 1) * N + nx), model=model)


def layout(cp, model: VehicleModel = DEFAULT_MODEL) -> Layout:
    """Layout of the QP that ``ControllerParams`` ``cp`` produce for ``model``."""
    return Layout(N=cp.N, M=cp.n_ss * cp.n_ss_laps, model=model)


def structural_state_idx(N: int, model: VehicleModel = DEFAULT_MODEL) -> tuple[int, ...]:
    """Flat indices into ``x_0..x_N`` of the bounded states (v, r, beta of x_1..x_N)."""
    return tuple(model.nx * k + j for k in range(1, N + 1) for j in model.bounded_index())


def n_condensed_rows(N: int, model: VehicleModel = DEFAULT_MODEL) -> int:
    """:attr:`Layout.n_condensed_rows` for horizon ``N``."""
    return Layout(N, 1, model).n_condensed_rows


@lru_cache(maxsize=32)
def stage_structure(N: int, M: int, model: VehicleModel = DEFAULT_MODEL) -> StageStructure:
    """What a backend may know of the BE-LMPC QP for horizon ``N``, ``M`` safe-set points
    and ``model``'s layout: sizes, the bounded states, and the per-stage families its warm
    start shifts (inputs, slacks, steering-rate and track rows, the envelope rows of
    x_1..x_N)."""
    lay = Layout(N, M, model)
    m, nx, nu = lay.m, lay.nx, lay.nu
    shift = ((0, nu), (nu * N, 1), (m, 1), (m + N, 1), (m + 2 * N, 1),
             (m + 3 * N + 2 * nx + 1, len(lay.bounded)))  # fmt: skip
    return StageStructure(
        nx=nx,
        nu=nu,
        N=N,
        n=lay.n,
        state_idx=structural_state_idx(N, model),
        shift=shift,
        n_rows=lay.n_condensed_rows,
    )


def structure_from_sizes(n: int, n_eq: int) -> StageStructure:
    """:func:`stage_structure` of a full QP with ``n`` variables and ``n_eq`` equalities."""
    lay = Layout.from_full_sizes(n, n_eq)
    if lay.N < 1 or lay.M < 1:
        raise ValueError(f"a QP of {n} variables and {n_eq} equalities is no BE-LMPC QP")
    return stage_structure(lay.N, lay.M)


__all__ = ["BOUNDED_STATES", "DEFAULT_MODEL", "Layout", "NU", "NX", "layout", "n_condensed_rows",
           "stage_structure", "structural_state_idx", "structure_from_sizes"]  # fmt: skip
