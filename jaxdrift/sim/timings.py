"""What a run of the closed-loop driver measured, as one typed value.

The first call of each jitted phase traces it and compiles it (or loads it from the
persistent compilation cache): seconds, against milliseconds for a step. That time is kept
apart (``warmup``), and the steps it covered are left out of the timed counts, so a
per-step figure is the steady state's, whatever the run's length.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

_COUNTS = ("steps", "timed_steps", "loop_steps", "timed_loop_steps", "slot_steps",
           "busy_slot_steps")  # fmt: skip


@dataclass
class Timings:
    """Wall seconds per phase and step counts of one or more driver runs (a Timings handed
    to several runs adds them up).

    Host loop: ``prepare`` (linearise and assemble), ``solve``, ``advance`` (plant step and
    lap bookkeeping) and ``host`` (reading flags, refilling lanes). Fused step
    (``runs_on = "jit"``): ``fused``, its calls, each running many steps. ``warmup``: the
    first calls of the phases, not in the totals above. ``steps``: MPC instance-steps
    solved, ``timed_steps`` those whose time is in ``prepare`` and ``solve``;
    ``loop_steps``: steps of the loop, ``timed_loop_steps`` those in ``advance`` or
    ``fused``; ``slot_steps`` / ``busy_slot_steps``: lane-steps stepped / holding an
    unfinished instance (their ratio is the occupancy); ``qp``: the backend's outcome
    counts (``solves``, ``fallbacks``, ... of the structured backend)."""

    prepare: float = 0.0
    solve: float = 0.0
    advance: float = 0.0
    host: float = 0.0
    fused: float = 0.0
    warmup: float = 0.0
    steps: int = 0
    timed_steps: int = 0
    loop_steps: int = 0
    timed_loop_steps: int = 0
    slot_steps: int = 0
    busy_slot_steps: int = 0
    lane_width: int = 0
    lane_groups: int = 0
    interrupted: bool = False
    qp: dict[str, int] = field(default_factory=dict)

    def count_qp(self, counts: dict) -> None:
        """Add the backend's outcome counts of a run."""
        for name, n in counts.items():
            self.qp[name] = self.qp.get(name, 0) + int(n)

    def as_dict(self) -> dict[str, float]:
        """Flat numbers, the QP counts as ``qp_<name>``: what results store (JSON)."""
        out = {f.name: float(getattr(self, f.name)) for f in fields(self) if f.name != "qp"}
        out.update({f"qp_{k}": float(v) for k, v in self.qp.items()})
        return out

    @classmethod
    def from_dict(cls, d: dict) -> Timings:
        """The value :meth:`as_dict` stored (keys it does not know are ignored; results
        stored before ``warmup`` existed read with every step timed)."""
        known = {f.name for f in fields(cls)} - {"qp"}
        t = cls(
            **{
                k: (
                    int(v)
                    if k in _COUNTS or k.startswith("lane")
                    else bool(v)
                    if k == "interrupted"
                    else float(v)
                )
                for k, v in d.items()
                if k in known
            }
        )
        if "timed_steps" not in d:
            t.timed_steps, t.timed_loop_steps = t.steps, t.loop_steps
        t.qp = {k[3:]: int(v) for k, v in d.items() if k.startswith("qp_")}
        return t

    def per_step_ms(self) -> dict[str, float]:
        """Steady-state milliseconds: ``prepare`` and ``solve`` per MPC instance-step,
        ``advance`` and ``fused`` per loop step (NaN where nothing was timed)."""
        nan = float("nan")
        per = lambda s, n: 1e3 * s / n if n else nan  # noqa: E731
        return {
            "prepare": per(self.prepare, self.timed_steps),
            "solve": per(self.solve, self.timed_steps),
            "advance": per(self.advance, self.timed_loop_steps),
            "fused": per(self.fused, self.timed_loop_steps),
        }


__all__ = ["Timings"]
