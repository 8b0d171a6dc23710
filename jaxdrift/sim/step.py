"""One closed-loop step of a group of lanes, written once for both ways of running it.

The order of a step (the plan refresh, the record's sample, the warm-start rule, prepare
and solve or nothing, then the plant step and the lap bookkeeping) and what a lane
remembers for its next step are :func:`step`'s. The driver (:mod:`jaxdrift.sim.driver`)
runs it two ways, each a :class:`Phases`:

- the host loop: every phase a jitted, vmapped call per group of lanes, the QPs solved
  by a host solver between them, branches taken in Python;
- the fused loop (a backend with ``runs_on = "jit"``): the phases traced into one
  ``lax.while_loop``, the solver's traceable solve inside it, branches as ``lax.cond``.

Both give the same run, bit for bit (tests/test_structured_qp.py); a change to the order
of a step is made here, and both loops take it.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

from jaxdrift.sim import loop


class Flags(NamedTuple):
    """A step's per-lane flags as the step finds its lanes: ``done``, ``need`` (the MPC
    needs a fresh follower plan), ``active`` (the MPC drives: :func:`loop.mpc_active`) and
    ``lap``. numpy arrays on the host loop, traced ones in the fused loop."""

    done: Any
    need: Any
    active: Any
    lap: Any


def flags_of(st: loop.LoopState) -> Flags:
    """The flags of a (batched) loop state."""
    return Flags(st.book.done, st.ctrl.need_plan, loop.mpc_active(st), st.book.lap)


class Memory(NamedTuple):
    """What a lane keeps from its previous step for the warm-start rule: whether its QP
    was solved (``status == 0``) and its lap then. A new occupant of a lane starts from
    ``False, 0``."""

    solved_before: Any
    lap_before: Any


def fresh_start(solved_before, need, lap, lap_before):
    """The warm-start rule: a lane's solver starts afresh (no working set from the step
    before) when it was not solved at the previous step (first MPC step, fallback,
    failure, a new occupant), its plan was just refreshed or its lap changed. numpy or JAX
    arrays alike."""
    return ~solved_before | need | (lap != lap_before)


class Outcome(NamedTuple):
    """What the solve half of a step hands to :meth:`Phases.take_step`: each lane's
    ``status`` (0 solved, -1 not solved here) and ``rest``, the solution and warm-start
    plan in the form that way of running keeps them."""

    status: Any
    rest: Any


class Phases(Protocol):
    """One way of running :func:`step` on a group of lanes (or a list of groups)."""

    def any(self, mask):
        """Whether any lane of ``mask`` is set (a Python bool or a traced one)."""

    def when(self, pred, yes, no, *args):
        """``yes(*args)`` if ``pred`` else ``no(*args)``."""

    def refresh(self, st, mask):
        """A fresh follower plan for the lanes of ``mask``; no work where none is set."""

    def sample(self, st):
        """:func:`loop.sample` of every lane. A way of running the step may leave the write
        to :meth:`take_step` (nothing in between reads the record at the sample's index),
        as the host loop does to keep the two in one jitted call."""

    def solve(self, st, active, fresh) -> Outcome:
        """Prepare every lane's QP and solve those of ``active`` (``fresh``: start them
        without a working set), expanded to the full decision vector."""

    def idle(self, st, active, fresh) -> Outcome:
        """No lane runs the MPC: no QP is assembled, nothing is solved."""

    def take_step(self, st, out: Outcome):
        """:func:`loop.take_step` of every lane with the solve's outcome."""


def step(st, mem: Memory, flags: Flags, ph: Phases):
    """One closed-loop step of the lanes ``st`` with ``flags`` (:func:`flags_of`, read
    before the step) and ``mem`` (their :class:`Memory`). Returns ``(st, mem, out)``: the
    lanes after the step, what they remember of it, and the solve's :class:`Outcome`.

    The sample is written before prepare reads the record (nothing prepare reads lies at
    the sample's index, so the order does not change bits; in the fused loop it keeps the
    carried record updated in place)."""
    st = ph.refresh(st, flags.need & flags.active)
    st = ph.sample(st)
    fresh = fresh_start(mem.solved_before, flags.need, flags.lap, mem.lap_before)
    out = ph.when(ph.any(flags.active), ph.solve, ph.idle, st, flags.active, fresh)
    st = ph.take_step(st, out)
    return st, Memory(out.status == 0, flags.lap), out
