"""Study reports: the paper's tables (3, 4, 5) and figures (7, 8) and the grid studies'
maps, written from a study Dataset (``run_study``) into ``spec.output``; and the main
run's lap table and figures (:func:`write_run_report`).

:func:`write_report` dispatches on ``spec.kind`` through :data:`KINDS`, one module per
kind. Tables are written as Markdown (with a header line naming track, method(s),
thresholds, laps and backend) and as CSV; figures as PNG and PDF, all through
:mod:`jaxdrift.storage.store`. Lap events are relabelled from the stored trajectories at the
study's nominal thresholds (the ``DetectorParams`` defaults, overridden by ``[detector]``),
so a report never depends on the thresholds a run was stored with; see
:class:`~jaxdrift.analysis.study_view.StudyView` for the definitions every table uses.

A new study kind is one module here with ``write(spec, ds, out) -> list[Path]``, one entry
in :data:`KINDS` and its name in ``jaxdrift.sweep.spec.KINDS`` (a test holds the two equal).
"""

from __future__ import annotations

from pathlib import Path

from jaxdrift.report import (
    boundary,
    detector_sensitivity,
    drivetrain,
    envelope_grid,
    exact_physics,
    friction_patch,
    friction_sweep,
    learner_gates,
    learning_rate,
    long_run,
    method_ablation,
    mismatch,
    mu_grid,
    reachability,
    speed_equation,
    sweep,
    tyre_model,
)
from jaxdrift.report.common import write_summary
from jaxdrift.report.main_case import write_run_report

__all__ = ["KINDS", "write_report", "write_run_report"]

# kind -> writer(spec, ds, out_dir) -> written paths
KINDS = {
    "friction_sweep": friction_sweep.write,
    "method_ablation": method_ablation.write,
    "detector_sensitivity": detector_sensitivity.write,
    "mu_grid": mu_grid.write,
    "reachability": reachability.write,
    "sweep": sweep.write,
    "mismatch": mismatch.write,
    "friction_patch": friction_patch.write,
    "envelope_grid": envelope_grid.write,
    "drivetrain": drivetrain.write,
    "speed_equation": speed_equation.write,
    "long_run": long_run.write,
    "learning_rate": learning_rate.write,
    "boundary": boundary.write,
    "tyre_model": tyre_model.write,
    "exact_physics": exact_physics.write,
    "learner_gates": learner_gates.write,
}

# Kinds whose tables are about something other than each instance's outcome: they also get
# the per-instance summary (lap time, bound, gap, first drift lap) as summary.md/.csv.
OWN_TABLES_ONLY = ("detector_sensitivity", "reachability")


def write_report(spec, ds) -> list[Path]:
    """Write the tables (Markdown + CSV) and figures (PNG + PDF) of ``spec.kind`` into
    ``spec.output``; returns the written paths.

    Args:
        spec: a :class:`~jaxdrift.sweep.spec.StudySpec`.
        ds: its Dataset (swept dims, then ``lap``, ``step``; see ``run_study``). A single
            run (dims ``lap``, ``step`` only) is accepted too.
    """
    if spec.kind not in KINDS:
        raise ValueError(f"unknown study kind {spec.kind!r}; allowed: {', '.join(KINDS)}")
    paths = KINDS[spec.kind](spec, ds, Path(spec.output))
    if spec.kind in OWN_TABLES_ONLY:
        paths += write_summary(spec, ds, Path(spec.output))
    return paths
