"""The stage structure of a QP, as data: what a structure-exploiting backend may know.

A backend that condenses or warm-starts by stage must know how the decision vector is
laid out, but not which controller built it. The controller hands it a
:class:`StageStructure` (``jaxdrift.control.layout.stage_structure`` for BE-LMPC), so no
module here knows the BE-LMPC problem. The layout it describes::

    z = [x_0 .. x_N (nx each), u_0 .. u_{N-1} (nu each), the rest]

with equality rows ``x_0 = x_t`` then ``x_{k+1} = A_k x_k + B_k u_k + c_k`` first.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np


class StageStructure(NamedTuple):
    """A stage-structured QP (hashable: a static argument under ``jit``).

    Attributes:
        nx, nu: states and inputs per stage. N: stages.
        n: variables of the full QP (``nx (N+1) + nu N`` and the rest).
        state_idx: flat indices into ``x_0..x_N`` of the states whose bounds become rows
            of the condensed QP.
        shift: warm-start families of the condensed QP, ``(start, width)`` in a solver's
            constraint order (the ``m`` simple bounds on ``y``, then the general rows):
            ``width`` entries per stage for ``N`` stages, which the next solve takes one
            stage on (stage ``N - 1`` keeps its own).
        n_rows: the general rows of the condensed QP that ``shift`` is written for.
    """

    nx: int
    nu: int
    N: int
    n: int
    state_idx: tuple[int, ...]
    shift: tuple[tuple[int, int], ...] = ()
    n_rows: int = -1

    @property
    def n_states(self) -> int:
        return self.nx * (self.N + 1)

    @property
    def m(self) -> int:
        """Variables of the condensed QP (the full vector without the states)."""
        return self.n - self.n_states

    def shift_source(self, n_rows: int, on: bool = True) -> np.ndarray:
        """Where each constraint of the next solve takes its warm-start state from: its
        own index, or the next stage's within a ``shift`` family. Identity when ``on`` is
        off or the QP has another row count than the one the families are written for."""
        return _shift_source(self, int(n_rows), bool(on))


@lru_cache(maxsize=64)
def _shift_source(s: StageStructure, n_rows: int, on: bool) -> np.ndarray:
    src = np.arange(s.m + n_rows)
    if not on or n_rows != s.n_rows:
        return src
    k = np.minimum(np.arange(s.N) + 1, s.N - 1)
    for start, width in s.shift:
        src[start : start + width * s.N] = (start + width * k[:, None] + np.arange(width)).ravel()
    return src
