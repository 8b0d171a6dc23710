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
from jaxdrift.vehicle.model import INPUT_NAMES, STATE_NAMES, VehicleModel

NX, NU = len(STATE_NAMES), len(INPUT_NAMES)
# v, r, beta carry the envelope and speed bounds; X, Y, psi are free.
BOUNDED_STATES = VehicleModel.bounded_index()
# Where the QP's rows read the state and input: the position (track rows), the heading
# (safe-set alignment), the speed (arc-length guesses) and the steering (rate rows).
I_X, I_Y, I_PSI, I_V = (VehicleModel.index(n) for n in ("X", "Y", "psi", "v"))
I_A, I_DELTA = VehicleModel.input_index("a_cmd"), VehicleModel.input_index("delta")
POSITION = slice(I_X, I_Y + 1)  # (X, Y): the track rows read them as one pair
assert I_Y == I_X + 1, "the track rows read X and Y as neighbours"
BOUNDED_NAMES = VehicleModel.bounded_states


def per_input(a_cmd, delta) -> list:
    """The two values in the order of the inputs (for ``jnp.stack``)."""
    named = {"a_cmd": a_cmd, "delta": delta}
    return [named[n] for n in INPUT_NAMES]


def per_state(default, **values) -> list:
    """One value per state in the state order: ``values`` by name, ``default`` elsewhere."""
    unknown = set(values) - set(STATE_NAMES)
    if unknown:
        raise ValueError(f"states {sorted(unknown)} are unknown; allowed: {STATE_NAMES}")
    return [values.get(n, default) for n in STATE_NAMES]


class Layout(NamedTuple):
    """Static index layout of the full QP for horizon ``N`` and ``M`` safe-set points."""

    N: int
    M: int

    @property
    def ix(self) -> int:
        return 0

    @property
    def iu(self) -> int:
        return NX * (self.N + 1)

    @property
    def ie(self) -> int:
        return self.iu + NU * self.N

    @property
    def il(self) -> int:
        return self.ie + self.N

    @property
    def ieN(self) -> int:
        return self.il + self.M

    @property
    def n(self) -> int:
        """Variables of the full QP."""
        return self.ieN + NX

    @property
    def n_eq(self) -> int:
        """Equality rows: x_0, the dynamics, sum(lambda) = 1."""
        return NX * (self.N + 1) + 1

    @property
    def n_ineq(self) -> int:
        """Two-sided rows: steering rate (N), track (2N), terminal set (2 NX)."""
        return 3 * self.N + 2 * NX

    @property
    def m(self) -> int:
        """Variables of the condensed QP (the full vector without the states)."""
        return self.n - self.iu

    @property
    def n_states(self) -> int:
        return NX * (self.N + 1)

    @classmethod
    def from_full_sizes(cls, n: int, n_eq: int) -> Layout:
        """The layout of a full QP with ``n`` variables and ``n_eq`` equality rows."""
        N = (n_eq - 1) // NX - 1
        return cls(N=N, M=n - (NX * (N + 1) + 3 * N + NX))


def layout(cp) -> Layout:
    """Layout of the QP that ``ControllerParams`` ``cp`` produce."""
    return Layout(N=cp.N, M=cp.n_ss * cp.n_ss_laps)


def structural_state_idx(N: int) -> tuple[int, ...]:
    """Flat indices into ``x_0..x_N`` of the bounded states (v, r, beta of x_1..x_N)."""
    return tuple(NX * k + j for k in range(1, N + 1) for j in BOUNDED_STATES)


def n_condensed_rows(N: int) -> int:
    """General rows of :func:`jaxdrift.control.condensed.build_condensed_qp`: steering
    rate, two track sides, the terminal set (2 NX), sum(lambda) = 1, the envelope (one row
    per bounded state and stage)."""
    return (3 + len(BOUNDED_STATES)) * N + 2 * NX + 1


@lru_cache(maxsize=32)
def stage_structure(N: int, M: int) -> StageStructure:
    """What a backend may know of the BE-LMPC QP for horizon ``N`` and ``M`` safe-set
    points: sizes, the bounded states, and the per-stage families its warm start shifts
    (inputs, slacks, steering-rate and track rows, the envelope rows of x_1..x_N)."""
    lay = Layout(N, M)
    m = lay.m
    shift = ((0, NU), (NU * N, 1), (m, 1), (m + N, 1), (m + 2 * N, 1),
             (m + 3 * N + 2 * NX + 1, len(BOUNDED_STATES)))  # fmt: skip
    return StageStructure(nx=NX, nu=NU, N=N, n=lay.n, state_idx=structural_state_idx(N),
                          shift=shift, n_rows=n_condensed_rows(N))  # fmt: skip


def structure_from_sizes(n: int, n_eq: int) -> StageStructure:
    """:func:`stage_structure` of a full QP with ``n`` variables and ``n_eq`` equalities."""
    lay = Layout.from_full_sizes(n, n_eq)
    if lay.N < 1 or lay.M < 1:
        raise ValueError(f"a QP of {n} variables and {n_eq} equalities is no BE-LMPC QP")
    return stage_structure(lay.N, lay.M)


__all__ = ["BOUNDED_NAMES", "BOUNDED_STATES", "I_A", "I_DELTA", "I_PSI", "I_V", "I_X", "I_Y",
           "Layout", "NU", "NX", "POSITION", "layout", "n_condensed_rows", "per_input",
           "per_state", "stage_structure", "structural_state_idx",
           "structure_from_sizes"]  # fmt: skip
