"""The lane width of every vmapped computation of the closed loop.

XLA on CPU emits an operation per shape: a row reduction, a small matrix product or
``atan`` of a batch of one is rounded otherwise than the same row of a batch of eight,
and a batch of eight otherwise again than one of 64 (studies/benchmarks/layout_bits.py
measures it per operation family). Within one compiled computation of a fixed width, a
row's bits do not depend on its position (measured at widths 2, 4, 8 and 16). So the
driver's phases and the structured QP solver run every batch as groups of exactly
:data:`LANE_WIDTH` rows, each group one call of the same compiled function, padding the
last group: an instance's bits are then those of its row alone in such a group, whatever
the batch around it.
"""

from __future__ import annotations

import numpy as np

# A multiple of the widest float64 vector (AVX-512: 8 lanes, AVX2: 4).
LANE_WIDTH = 8

# Compile options of every jitted computation whose bits are a result: Eigen's matrix
# products split their work by the threads they may use, and the structured solver's
# results moved by 3.8e-11 between a process with Eigen's threads (a serial study, ``jaxdrift
# run``) and a worker without them (sweep.worker.THREAD_ENV). One thread everywhere.
COMPILER_OPTIONS = {"xla_cpu_multi_thread_eigen": False}


def padded(k: int, width: int = LANE_WIDTH) -> int:
    """``k`` rounded up to whole groups of ``width`` (at least one group)."""
    return max(1, -(-int(k) // width)) * width


def group_rows(rows, width: int = LANE_WIDTH) -> np.ndarray:
    """``rows`` padded to whole groups by repeating its first entry, as ``(groups, width)``."""
    rows = np.asarray(rows, np.intp)
    out = np.full(padded(len(rows), width), rows[0] if len(rows) else 0, np.intp)
    out[: len(rows)] = rows
    return out.reshape(-1, width)
