"""The BE-LMPC QP's index layout: the one place that knows where each block sits.

Full decision vector (:func:`jaxdrift.control.lmpc.build_qp`)::

    z = [x_0..x_N (6(N+1)), u_0..u_{N-1} (2N), eps_1..eps_N (N), lambda_1..lambda_M (M),
         e_N (6)]

Condensed decision vector (:func:`jaxdrift.control.condensed.build_condensed_qp`): the
same without the states, ``y = z[6(N+1):]``. The assembly code, the condensing code and
the backends import their offsets and sizes from here, so a change of the QP is made once.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxdrift.vehicle.plant import NU, NX

# v, r, beta carry the envelope and speed bounds; X, Y, psi are free.
BOUNDED_STATES = (3, 4, 5)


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


__all__ = ["BOUNDED_STATES", "Layout", "NU", "NX", "layout", "structural_state_idx"]
