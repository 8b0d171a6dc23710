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

A replicated study (``replicates = K``) adds, whatever its kind, the probability of drift
over each cell's replicates as a table and a map (:mod:`jaxdrift.report.replicates`); the
``sweep`` kind's summary is that table, the other kinds' own tables describe replicate 0.

Every kind also gets ``instances.csv`` (:mod:`jaxdrift.report.instances`): one row per
instance with every axis, first drift lap, stop reason, final lap time, bound, its status
and the ratio.

A new study kind is one module here with ``write(spec, ds, out) -> list[Path]``, named as
the kind, and the kind's name in ``jaxdrift.sweep.spec.KINDS``, the one list of kinds;
:data:`KINDS` maps each to its module's writer.
"""

from __future__ import annotations

from importlib import import_module
from pathlib import Path

from jaxdrift.report import instances, replicates, sensitivity
from jaxdrift.report.common import write_summary
from jaxdrift.report.main_case import write_run_report
from jaxdrift.sweep.spec import KINDS as KIND_NAMES

__all__ = ["GRID_NEEDS", "KINDS", "grid_problem", "write_report", "write_run_report"]

# kind -> writer(spec, ds, out_dir) -> written paths: each kind the spec reader knows
# (its one list) is written by the report module of its name
KINDS = {kind: import_module(f"jaxdrift.report.{kind}").write for kind in KIND_NAMES}


def _has(*names):
    return lambda sweep: all(n in sweep for n in names)


# kind -> (what its grid must hold, as a test on the spec's [sweep] {name: values}; the same
# in words). Checked before any work (grid_problem), so no compute ends in a report that
# cannot be drawn; each writer still names its need if handed another Dataset.
GRID_NEEDS = {
    "method_ablation": (_has("method"), "a method axis (method = [...])"),
    "mismatch": (_has("plant.mu", "model.mu"), "plant.mu and model.mu"),
    "friction_patch": (_has("track"), "track over one track file per case"),
    "envelope_grid": (lambda sw: sum(k.startswith("controller.") for k in sw) >= 2,
                      "two controller.<field> axes"),
    "drivetrain": (_has("lambda_x", "mu"), "lambda_x and mu"),
    "speed_equation": (_has("mu", "exact_kinematics"), "mu and exact_kinematics = [false, true]"),
    "learning_rate": (lambda sw: any(k != "mu" for k in sw),
                      "at least one controller setting beside mu"),
    "tyre_model": (lambda sw: {"kinematics", "mu"} <= set(sw) and bool({"tire", "plant.tire"}
                                                                      & set(sw)),
                   "kinematics, mu and tire (or plant.tire and model.tire)"),
    "exact_physics": (_has("mu", "exact_kinematics"),
                      "mu and exact_kinematics = [false, true] (optionally controller.N)"),
    "learner_gates": (lambda sw: any(len(v) > 1 for v in sw.values()),
                      "at least one axis with two values or more"),
    "long_run": (_has("mu"), "mu (one value or several)"),
}  # fmt: skip


def grid_problem(spec) -> str | None:
    """Why the report of ``spec.kind`` cannot be written from ``spec``'s grid (one line
    naming the kind and what to sweep), or None."""
    need = GRID_NEEDS.get(spec.kind)
    if need is None or need[0](dict(spec.sweep)):
        return None
    return (
        f"kind = {spec.kind!r} needs a grid that sweeps {need[1]}; this spec sweeps "
        f"{', '.join(spec.sweep) or 'nothing'}"
    )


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
    out = Path(spec.output)
    replicated = "replicate" in ds.dims
    if replicated and spec.kind != "sweep":
        # The kind's own tables and figures read one run per cell: replicate 0, each cell
        # unperturbed (its headers say "replicate = 0"); the answers over the replicates
        # are written beside them for every kind.
        base = ds.isel(replicate=0)
        paths = KINDS[spec.kind](spec, base, out)
        if spec.kind in OWN_TABLES_ONLY:
            paths += write_summary(spec, base, out)
        return paths + replicates.write(spec, ds, out) + instances.write(spec, ds, out)
    paths = KINDS[spec.kind](spec, ds, out)
    if spec.kind in OWN_TABLES_ONLY:
        paths += write_summary(spec, ds, out)
    if spec.kind == "sensitivity":  # its indices' dims (output, factor) are not swept
        ds = sensitivity.runs(ds)
    # every kind: one row per instance, every axis a column (jaxdrift.instances)
    return paths + instances.write(spec, ds, out)
