"""A batch's final state as one labelled Dataset, in one pass (SPEC section 4).

(Over 300 lines because the schema's metadata tables (variables, CF flags, the units of
every sweepable parameter) live beside the functions that apply them, so a new variable or
parameter is described in one place.)

:func:`batch_dataset` turns a :class:`~jaxdrift.sim.driver.BatchRun` into an
``xarray.Dataset`` with dims ``instance`` x ``lap`` x ``step``: the record gathered into
laps with vectorised index arithmetic (no per-instance objects), axle forces from one
jitted vmapped ``axle_forces`` call at the friction recorded for each sample, the offline
detector from one ``detect_laps`` call over every lap of every instance, and the per-lap
metrics the paper reports. Padding follows the schema everywhere: NaN for floats, False
for flags, -1 for integer codes, "" for strings (:func:`fill_value`).

The schema is xarray- and CF-minded: ``s`` and ``time`` are coordinates, categorical
variables carry ``flag_values``/``flag_meanings`` (:func:`annotate`), the file says what
made it (``Conventions``, ``title``, ``source``, ``history``), and :func:`upgrade` reads a
Dataset of the earlier schema as a current one.
"""

from __future__ import annotations

import json
from dataclasses import fields
from importlib import metadata

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxdrift.params import ControllerParams, VehicleParams, broadcast, in_axes_of
from jaxdrift.qp.lanes import COMPILER_OPTIONS, LANE_WIDTH, group_rows
from jaxdrift.sim import rules
from jaxdrift.sim.detector import DetectorParams, detect_laps, first_drift_lap
from jaxdrift.sim.driver import BatchRun
from jaxdrift.sim.loop import LapBook, Record
from jaxdrift.sim.stop import stop_text
from jaxdrift.sim.timings import Timings
from jaxdrift.storage.scope import numerics_scope
from jaxdrift.track.friction import friction_map_table
from jaxdrift.track.geometry import Track
from jaxdrift.track.width import width_table

FORCE_KEYS = ("a_x", "Fxf", "Fxr", "Fyf", "Fyr", "Fzf", "Fzr", "rho_f", "rho_r", "alpha_f",
              "alpha_r")  # fmt: skip
_VERSION_PACKAGES = ("jaxdrift", "jax", "numpy", "xarray", "clarabel", "qpsolvers", "daqp")
_BUCKET = 4096  # samples; pads the record so runs of similar length share one compile

# name -> (units, long_name)
TRAJ_META = {
    "X": ("m", "global x position"),
    "Y": ("m", "global y position"),
    "psi": ("rad", "yaw angle"),
    "v": ("m/s", "speed"),
    "r": ("rad/s", "yaw rate"),
    "beta": ("rad", "sideslip angle"),
    "a_cmd": ("m/s^2", "commanded longitudinal acceleration"),
    "delta": ("rad", "front steering angle"),
    "a_x": ("m/s^2", "realised longitudinal acceleration"),
    "Fxf": ("N", "front axle longitudinal force"),
    "Fxr": ("N", "rear axle longitudinal force"),
    "Fyf": ("N", "front axle lateral force"),
    "Fyr": ("N", "rear axle lateral force"),
    "Fzf": ("N", "front axle normal load"),
    "Fzr": ("N", "rear axle normal load"),
    "rho_f": ("1", "front axle combined utilisation"),
    "rho_r": ("1", "rear axle combined utilisation"),
    "alpha_f": ("rad", "front slip angle"),
    "alpha_r": ("rad", "rear slip angle"),
    "mu_road": ("1", "tyre-road friction in force over the sample's control period"),
    "s": ("m", "arc length in the lap's frame"),
    "e_y": ("m", "lateral offset from the centreline (left positive)"),
    "time": ("s", "time since the lap's first sample"),
    "in_drift_set": ("1", "sample in the drift set D (eq. 14)"),
    "sustained_drift": ("1", "sample of a drift-set run lasting at least T_d"),
    "qp_status": ("1", "QPStatus code, -1 where no QP was solved"),
    "mode": ("1", "0 follower, 1 MPC, 2 fallback follower, -1 padding"),
    "valid": ("1", "real sample (False = padding)"),
}
LAP_META = {
    "lap_time": ("s", "lap time, finish-line crossings interpolated"),
    "accepted": ("1", "whole-lap acceptance"),
    "event": ("1", "G grip, D drift, X rejected, '' not driven"),
    "eta": ("1", "envelope level used on the lap (NaN for path-following laps)"),
    "max_abs_beta_deg": ("deg", "maximum |sideslip|"),
    "rms_beta_deg": ("deg", "root-mean-square sideslip"),
    "max_abs_r": ("rad/s", "maximum |yaw rate|"),
    "max_rho_r": ("1", "maximum rear axle utilisation"),
    "max_rho_f": ("1", "maximum front axle utilisation"),
    "v_max": ("m/s", "peak speed"),
    "v_min": ("m/s", "minimum speed"),
    "v_std": ("m/s", "speed standard deviation"),
    "min_track_margin": ("m", "minimum of half_width - |e_y|"),
    "fail_fraction": ("1", "fraction of lap samples whose MPC QP failed"),
    "drift_duration": ("s", "total time in sustained drift-set membership"),
    "drift_fraction": ("1", "fraction of lap samples in sustained drift"),
    "reject_bits": ("1", "acceptance rules that failed, as bits (see jaxdrift.sim.rules)"),
    "reject_reason": ("1", "acceptance rules that failed, empty if accepted"),
    "n_steps": ("1", "control samples in the lap (-1 where not driven)"),
    "sample_start": ("1", "index of the lap's first sample in the run (-1 where not driven)"),
    "event_code": ("1", "lap event as a code: -1 not driven, 0 grip, 1 drift, 2 rejected"),
}
INSTANCE_META = {
    "first_drift_lap": ("1", "first accepted drift lap (-1 none)"),
    "failure": ("1", "why the run stopped early: 0 it did not (see jaxdrift.sim.rules.Failure)"),
    "failure_reason": ("1", "why the run stopped early, empty if it completed"),
    "laps_done": ("1", "laps the run completed"),
    "stop_reason": ("1", "why the run stopped: budget, first_drift, settled or failed"),
    "plant_mu": ("1", "the road's friction coefficient (outside any friction map patch)"),
    "model_mu": ("1", "the friction the controller's model believes"),
}

# A replicated study (``replicates = K``): the perturbation, and the answer over the
# replicates of each cell (jaxdrift.analysis.replicates), over the cells' dims.
REPLICATE_META = {
    "perturbed_value": ("1", "value the perturbed field (the perturbation_field attr) ran "
                             "with in this replicate"),
    "perturbation_z": ("1", "standard normal z of each replicate (0 for replicate 0): the "
                            "field runs at its value x (1 + perturbation_size x z)"),
    "drift_probability": ("1", "fraction of the answering replicates that drift within the "
                               "lap budget"),
    "drift_probability_lower": ("1", "lower end of the 95 % Wilson score interval of "
                                     "drift_probability"),
    "drift_probability_upper": ("1", "upper end of the 95 % Wilson score interval of "
                                     "drift_probability"),
    "drift_undecided": ("1", "the 95 % Wilson interval of drift_probability contains 0.5"),
    "drift_count": ("1", "replicates that drift within the lap budget"),
    "replicates_answered": ("1", "replicates that drifted or completed without failure "
                                 "(the denominator of drift_probability)"),
    "first_drift_lap_median": ("1", "median first drift lap of the replicates that drift"),
    "first_drift_lap_min": ("1", "earliest first drift lap of the replicates that drift"),
    "first_drift_lap_max": ("1", "latest first drift lap of the replicates that drift"),
    "lap_time_mean": ("s", "mean over the replicates of the final recoverable lap time"),
    "lap_time_std": ("s", "sample standard deviation (ddof 1) over the replicates of the "
                          "final recoverable lap time"),
}  # fmt: skip
# A run with its plans recorded (``jaxdrift run --record-plans``): what the controller
# predicted at each step (jaxdrift.analysis.plans reads them; the film draws them).
PLAN_META = {
    "plan": ("", "the MPC's plan made at this sample: predicted states x_0..x_N (dims node, "
                 "state; each state in its own unit), NaN where the MPC did not drive"),
    "plan_input": ("", "the plan's inputs u_0..u_{N-1} (dims stage, input; u_0 is the "
                       "input applied), NaN where the MPC did not drive"),
    "sigma_N": ("m", "lap arc length at which this sample's local safe set was read (the "
                     "plan's terminal query), NaN where the MPC did not drive"),
}  # fmt: skip

# The dims of a recorded plan, beside a sample's (lap, step): no sweep axis.
PLAN_DIMS = ("node", "stage", "state", "input")

# Trajectory variables stored as coordinates: what a lap's samples are plotted against.
SAMPLE_COORDS = ("s", "time")
CONVENTIONS = "CF-1.10"
# The lap event letters (``event``) and their codes (``event_code``).
EVENT_CODES = {"": -1, "G": 0, "D": 1, "X": 2}
# CF categorical attributes: name -> (flag_values, flag_meanings). Strings cannot carry
# flag_values in CF, hence the integer ``event_code`` beside the letters of ``event``.
FLAGS = {
    "event_code": ((-1, 0, 1, 2), "not_driven grip drift rejected"),
    "mode": ((-1, rules.MODE_FOLLOWER, rules.MODE_MPC, rules.MODE_FALLBACK),
             "padding path_follower mpc fallback_follower"),
    "qp_status": ((-1, 0, 1, 2, 3, 4, 5),
                  "no_qp solved infeasible max_iter numerical nonfinite other"),
    "failure": (tuple(int(f) for f in rules.Failure),
                " ".join(f.name.lower() for f in rules.Failure)),
}  # fmt: skip
# Bit fields: name -> (flag_masks, flag_meanings); -1 marks a lap not driven.
MASKS = {"reject_bits": (tuple(b for b, _ in rules.REJECT_TEXT),
                         " ".join(t.replace(" ", "_") for _, t in rules.REJECT_TEXT))}  # fmt: skip

# Units and long names of the parameters a sweep axis may name (``mu``, ``plant.mu``,
# ``controller.beta_max``, ``detector.t_d``, ...): field -> (units, long_name).
VEHICLE_META = {
    "mu": ("1", "tyre-road friction coefficient"),
    "m": ("kg", "vehicle mass"),
    "Iz": ("kg m2", "yaw moment of inertia"),
    "lf": ("m", "CoG to front axle"),
    "lr": ("m", "CoG to rear axle"),
    "h": ("m", "CoG height"),
    "c_alpha_f": ("rad-1", "front cornering stiffness per unit load"),
    "c_alpha_r": ("rad-1", "rear cornering stiffness per unit load"),
    "F_d_max": ("N", "maximum drive force"),
    "F_b_max": ("N", "maximum brake force"),
    "P_max": ("W", "maximum drive power"),
    "v_eps": ("m/s", "speed floor of the power limit"),
    "c_rr": ("1", "rolling resistance coefficient"),
    "c_d": ("kg/m", "drag coefficient"),
    "lambda_x": ("1", "front share of the longitudinal force"),
    "g": ("m/s^2", "gravitational acceleration"),
    "v_rr": ("m/s", "rolling-resistance activation speed"),
    "v_blend_lo": ("m/s", "speed below which the kinematic model applies"),
    "v_blend_hi": ("m/s", "speed above which the dynamic model applies"),
    "tau_kin": ("s", "relaxation time to the kinematic sideslip and yaw rate"),
    "load_floor": ("1", "axle load floor as a fraction of m g"),
    "eps_lat": ("N", "floor of the residual lateral capacity"),
    "mf_sliding": ("1", "magic-formula force at full sliding over its peak"),
    "mf_E": ("1", "magic-formula curvature factor E"),
    "tire": ("", "lateral tyre law (jaxdrift.vehicle.tires)"),
    "kinematics": ("", "speed equation: the paper's (v_dot = a_x) or the exact one"),
    "exact_kinematics": ("1", "exact planar kinematics (True) or the paper's (False)"),
}
CONTROLLER_META = {
    "Ts": ("s", "control period"),
    "v_max": ("m/s", "speed limit"),
    "delta_max": ("rad", "steering limit"),
    "ddelta_max": ("rad/s", "steering rate limit"),
    "beta0": ("rad", "initial sideslip envelope"),
    "beta_max": ("rad", "final sideslip envelope"),
    "r0": ("rad/s", "initial yaw-rate envelope"),
    "r_max": ("rad/s", "final yaw-rate envelope"),
    "d_plus": ("1", "envelope step after an accepted lap"),
    "d_minus": ("1", "envelope step back after a rejected lap"),
    "eta0": ("1", "initial envelope level"),
    "a_d_max": ("m/s^2", "maximum commanded acceleration"),
    "a_b_max": ("m/s^2", "maximum commanded deceleration"),
    "R_a": ("1", "input weight on the acceleration"),
    "R_delta": ("1", "input weight on steering"),
    "R_da": ("1", "weight on the change of acceleration per step"),
    "R_ddelta": ("1", "weight on the change of steering per step"),
    "delta_trust": ("rad", "trust region of the steering around the linearisation point"),
    "speed_sensitivity": ("1", "scale of the linearised speed's sensitivity to r, beta, delta"),
    "q_s": ("1", "slack weight"),
    "q_N": ("1", "terminal weight"),
    "accept_margin_min": ("m", "minimum track margin of an accepted lap"),
    "accept_fail_max": ("1", "largest share of failed QPs in an accepted lap"),
    "accept_rho_max": ("1", "largest axle utilisation in an accepted lap"),
    "v_follow": ("m/s", "path-follower speed"),
    "N": ("1", "prediction horizon (samples)"),
    "n_substeps": ("1", "plant integration substeps per control period"),
    "n_ss": ("1", "safe-set points per lap"),
    "n_ss_laps": ("1", "laps in the safe set"),
    "max_rejections": ("1", "consecutive rejected laps that stop a run"),
}
DETECTOR_META = {
    "beta_th_deg": ("deg", "drift threshold on |sideslip|"),
    "r_th": ("rad/s", "drift threshold on |yaw rate|"),
    "rho_th": ("1", "drift threshold on rear axle utilisation"),
    "t_d": ("s", "drift persistence time T_d"),
}
OTHER_AXES = {
    "method": (None, "BE-LMPC variant: be_lmpc, grip (sideslip bound held), fixed (envelope held)"),
    "replicate": ("1", "replicate of the cell: 0 runs it unperturbed, k > 0 perturbed by "
                       "perturbation_z[k]"),
    "track": (None, "track name or track file"),
    "model_friction": (None, "friction the model believes: scalar, or the track's map"),
}  # fmt: skip


def axis_meta(name: str) -> tuple[str | None, str] | None:
    """``(units, long_name)`` of a sweep axis name (``mu``, ``model.mu``, ``controller.N``,
    ``detector.t_d``, ``method``, ...); units None for words; None for an unknown name."""
    if name in OTHER_AXES:
        return OTHER_AXES[name]
    if name in VEHICLE_META:
        return VEHICLE_META[name][0], f"{VEHICLE_META[name][1]} (plant and model)"
    ns, _, field = name.partition(".")
    table = {
        "plant": VEHICLE_META,
        "model": VEHICLE_META,
        "controller": CONTROLLER_META,
        "detector": DETECTOR_META,
    }.get(ns, {})
    if field not in table:
        return None
    who = {"plant": "plant: ", "model": "controller's model: "}.get(ns, "")
    return table[field][0], who + table[field][1]


def annotate(ds: xr.Dataset, swept=()) -> xr.Dataset:
    """Set the schema's attributes on ``ds`` (in place, returned): units and long_name of
    every known variable and of the ``swept`` coordinates, the CF flag attributes of the
    categorical variables, and ``Conventions``."""
    for name, (units, long_name) in {
        **TRAJ_META,
        **LAP_META,
        **INSTANCE_META,
        **REPLICATE_META,
        **PLAN_META,
    }.items():
        if name in ds.variables:
            ds[name].attrs.update(units=units, long_name=long_name)
    for name, (values, meanings) in FLAGS.items():
        if name in ds.variables:
            ds[name].attrs.update(
                flag_values=np.asarray(values, ds[name].dtype), flag_meanings=meanings
            )
    for name, (masks, meanings) in MASKS.items():
        if name in ds.variables:
            ds[name].attrs.update(
                flag_masks=np.asarray(masks, ds[name].dtype), flag_meanings=meanings
            )
    if "event" in ds.variables:
        ds["event"].attrs["comment"] = "codes with CF flag attributes: event_code"
    if "lap" in ds.coords:
        ds["lap"].attrs.update(units="1", long_name="lap number")
    if "step" in ds.coords:
        ds["step"].attrs.update(units="1", long_name="control sample within the lap")
    for name in swept:
        meta = axis_meta(name) if name in ds.coords else None
        if meta is not None:
            units, long_name = meta
            ds[name].attrs.update(long_name=long_name, **({"units": units} if units else {}))
    ds.attrs["Conventions"] = CONVENTIONS
    return ds


def event_codes(events) -> np.ndarray:
    """``event_code`` (int8) of an array of event letters; anything else (padding that
    came back as NaN, say) is -1, not driven."""
    events = np.asarray(events)
    code = np.full(events.shape, -1, np.int8)
    for letter, value in EVENT_CODES.items():
        if letter:
            code[events == letter] = value
    return code


def add_history(ds: xr.Dataset, text: str) -> xr.Dataset:
    """Append a timestamped line to the CF ``history`` attribute (in place, returned)."""
    import datetime

    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    old = str(ds.attrs.get("history", ""))
    ds.attrs["history"] = (old + "\n" if old else "") + f"{now} {text}"
    return ds


def _version() -> str:
    try:
        return metadata.version("jaxdrift")
    except metadata.PackageNotFoundError:
        return "unknown"


def source_text() -> str:
    """The CF ``source``: what made the data."""
    return (
        f"jaxdrift {_version()}: closed-loop simulation of a 1:10 car (single-track "
        "plant, combined-slip Fiala tyres) under BE-LMPC, in JAX"
    )


def fill_value(dtype):
    """The schema's padding for a dtype: NaN, False, -1 or ''."""
    kind = np.dtype(dtype).kind
    return {"f": np.nan, "b": False, "i": -1, "u": 0, "U": "", "S": b"", "O": ""}[kind]


def _versions() -> dict:
    # The machine and XLA's instruction set decide last bits as much as the versions do.
    out = {k: numerics_scope()[k] for k in ("machine", "isa", "jaxlib")}
    for name in _VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def params_dict(p) -> dict:
    """Leaves of a parameter pytree as plain JSON values (lists where batched)."""
    out = {}
    for f in fields(p):
        if f.name == "model":  # the vehicle's model, as its spec keys
            out.update(tire=p.model.tire, kinematics=p.model.kinematics)
            continue
        val = np.asarray(getattr(p, f.name))
        out[f.name] = val.item() if val.ndim == 0 else val.tolist()
    return out


def _forces_one(x, u, mu, p):
    return p.model.diagnostics(x, u, eqx.tree_at(lambda q: q.mu, p, mu))


_forces = jax.jit(
    jax.vmap(jax.vmap(_forces_one, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, 0)),
    compiler_options=COMPILER_OPTIONS,
)


def record_forces(rec: Record, plant_b: VehicleParams) -> dict:
    """``axle_forces`` at every recorded sample (numpy dict of ``(B, K)``), each at the
    friction in force for that sample (``plant.mu`` where none was recorded).

    Computed in blocks of ``LANE_WIDTH`` instances by ``_BUCKET`` samples, the same shape
    for every batch, a sample always at the same place in its block: XLA rounds a
    computation otherwise at another shape (:mod:`jaxdrift.qp.lanes`), and an instance's
    forces must not depend on the batch it is labelled in (a chunk, or one stored part)."""
    B, K = rec.S.shape
    n = max(_BUCKET, -(-K // _BUCKET) * _BUCKET)
    pad = lambda a: np.concatenate([a, np.zeros((B, n - K) + a.shape[2:])], axis=1)  # noqa: E731
    mu = np.where(np.isfinite(rec.mu), rec.mu, np.asarray(plant_b.mu)[:, None])
    X, U, mu = pad(np.asarray(rec.X)), pad(np.asarray(rec.U)), pad(mu)
    out = {k: np.empty((B, n)) for k in FORCE_KEYS}
    for g, rows in enumerate(group_rows(np.arange(B))):
        real = slice(g * LANE_WIDTH, min((g + 1) * LANE_WIDTH, B))
        p = jax.tree_util.tree_map(lambda a, r=rows: a[r], plant_b)
        for b in range(0, n, _BUCKET):
            cols = slice(b, b + _BUCKET)
            F = _forces(
                jnp.asarray(X[rows, cols]),
                jnp.asarray(U[rows, cols]),
                jnp.asarray(mu[rows, cols]),
                p,
            )
            for k in FORCE_KEYS:
                out[k][real, cols] = np.asarray(F[k])[: real.stop - real.start]
    return {k: v[:, :K] for k, v in out.items()}


def _lap_sum(a, valid):
    """Sum over each lap's valid samples, in sample order: numpy's pairwise ``sum`` splits a
    row where its length says, and the rows are padded to the batch's longest lap, so its
    bits would depend on the other instances of the batch."""
    return np.cumsum(np.where(valid, a, 0.0), axis=-1)[..., -1]


def _masked(op, a, valid, empty):
    # Reduction over the valid samples of each lap; NaN inside a lap propagates.
    return np.where(valid.any(axis=-1), op(np.where(valid, a, empty), axis=-1), np.nan)


def _side_margin(track: Track, traj: dict) -> np.ndarray:
    """Distance to the nearer border at every sample (m): ``half_width - |e_y|`` on a
    constant-width track (the numbers it always stored), the profile's otherwise."""
    if not track.has_width_profile:
        return float(track.half_width) - np.abs(traj["e_y"])
    s = np.nan_to_num(traj["s"])  # a padded sample's s is NaN; its e_y keeps it NaN
    return np.asarray(track.side_margin(s, traj["e_y"]))


def batch_dataset(
    run: BatchRun,
    plant: VehicleParams,
    cp: ControllerParams,
    track: Track,
    methods,
    model: VehicleParams | None = None,
    detector: DetectorParams | None = None,
    config: dict | None = None,
    model_friction: str = "scalar",
) -> xr.Dataset:
    """Per-instance, per-lap padded trajectories and metrics of a batch.

    Args:
      run: the driver's :class:`BatchRun`. plant, model, cp: the parameters it ran with
        (scalar or batched leaves). methods: one name, or one per instance.
      detector: drift thresholds for ``in_drift_set``, ``sustained_drift`` and events;
        None = the nominal ``DetectorParams()``.
      config: extra JSON-serialisable settings stored under ``config["run"]``.

    Returns dims ``instance`` (0..B-1), ``lap`` (1..n), ``step``; see docs/reference/schema.md.
    """
    detector = DetectorParams() if detector is None else detector
    book, rec = run.book, run.rec
    B = rec.S.shape[0]
    plant_b = broadcast(plant, B)
    model_b = broadcast(plant if model is None else model, B)
    names = [methods] * B if isinstance(methods, str) else [str(m) for m in methods]
    L, Ts, half_width = float(track.length), float(cp.Ts), float(track.half_width)

    laps_done = np.asarray(book.lap, np.int64)
    n = max(int(laps_done.max()), 1)
    lap_idx = np.arange(n)
    driven = lap_idx[None, :] < laps_done[:, None]  # (B, n)
    starts = np.where(driven, book.lap_start[:, :n], 0).astype(np.int64)
    ends = np.where(driven, book.lap_end[:, :n], 0).astype(np.int64)
    n_steps = ends - starts
    T = max(int(n_steps.max()), 1)
    step = np.arange(T)
    valid = step[None, None, :] < n_steps[:, :, None]  # (B, n, T)
    K = rec.S.shape[1]
    idx = np.clip(starts[:, :, None] + step, 0, K - 1).reshape(B, n * T)

    def gather(a, fill):
        out = np.take_along_axis(a, idx, axis=1).reshape(B, n, T)
        return np.where(valid, out, fill)

    vm = plant_b.model
    glob = {name: rec.X[..., i] for i, name in enumerate(vm.state_names)}
    glob.update({name: rec.U[..., i] for i, name in enumerate(vm.input_names)})
    glob.update(record_forces(rec, plant_b))
    glob["mu_road"] = rec.mu
    glob["e_y"] = rec.EY
    traj = {k: gather(np.asarray(v, np.float64), np.nan) for k, v in glob.items()}
    traj["s"] = gather(rec.S, np.nan) - lap_idx[None, :, None] * L
    traj["time"] = np.where(valid, step * Ts, np.nan)
    qp_status = gather(rec.status.astype(np.int64), -1)
    mode = gather(rec.mode.astype(np.int64), -1)

    # Thresholds may differ per instance (a detector sweep axis): vmap over instances.
    detect = jax.vmap(detect_laps, in_axes=(0, 0, 0, 0, in_axes_of(detector), None))
    j = jnp.asarray
    det = detect(j(traj["beta"]), j(traj["r"]), j(traj["rho_r"]), j(valid), detector, Ts)
    det = {k: np.asarray(v) for k, v in det.items()}
    accepted = np.asarray(book.accepted[:, :n], bool) & driven
    is_drift = det["is_drift_lap"].astype(bool) & driven
    event = np.where(~driven, "", np.where(~accepted, "X", np.where(is_drift, "D", "G")))
    laps = lap_idx + 1
    first = np.asarray(
        first_drift_lap(jnp.asarray(is_drift), jnp.asarray(laps), jnp.asarray(accepted)), np.int64
    )

    beta_deg = np.degrees(traj["beta"])
    n_valid = np.where(driven, np.maximum(n_steps, 1), np.nan)
    v_mean = _lap_sum(traj["v"], valid) / n_valid
    bits = np.where(driven, book.reject[:, :n], -1).astype(np.int64)
    lapf = lambda a: np.where(driven, a, np.nan)  # noqa: E731
    per_lap = {
        "lap_time": lapf(book.lap_time[:, :n]),
        "accepted": accepted,
        "event": event.astype("U1"),
        "event_code": event_codes(event),
        "eta": lapf(book.eta_lap[:, :n]),
        "max_abs_beta_deg": _masked(np.max, np.abs(beta_deg), valid, -np.inf),
        "rms_beta_deg": np.sqrt(_lap_sum(beta_deg**2, valid) / n_valid),
        "max_abs_r": _masked(np.max, np.abs(traj["r"]), valid, -np.inf),
        "max_rho_r": _masked(np.max, traj["rho_r"], valid, -np.inf),
        "max_rho_f": _masked(np.max, traj["rho_f"], valid, -np.inf),
        "v_max": _masked(np.max, traj["v"], valid, -np.inf),
        "v_min": _masked(np.min, traj["v"], valid, np.inf),
        "v_std": np.sqrt(_lap_sum((traj["v"] - v_mean[..., None]) ** 2, valid) / n_valid),
        "min_track_margin": _masked(np.min, _side_margin(track, traj), valid, np.inf),
        "fail_fraction": np.sum(qp_status > 0, axis=-1) / n_valid,
        "drift_duration": lapf(det["drift_duration_s"].astype(np.float64)),
        "drift_fraction": lapf(det["drift_fraction"].astype(np.float64)),
        "reject_bits": bits,
        "n_steps": np.where(driven, n_steps, -1),
        "sample_start": np.where(driven, starts, -1),
    }
    rho_peak = np.fmax(per_lap["max_rho_r"], per_lap["max_rho_f"])
    reasons = [
        [rules.reject_text(b, m, f, r) if b >= 0 else "" for b, m, f, r in zip(*rows, strict=True)]
        for rows in zip(
            bits, per_lap["min_track_margin"], per_lap["fail_fraction"], rho_peak, strict=True
        )
    ]
    per_lap["reject_reason"] = np.array(reasons, dtype=str).reshape(B, n)
    if per_lap["reject_reason"].dtype.itemsize == 0:
        per_lap["reject_reason"] = per_lap["reject_reason"].astype("U1")

    dims3, dims2 = ("instance", "lap", "step"), ("instance", "lap")
    data = {k: (dims3, v) for k, v in traj.items()}
    extra_coords = {}
    if rec.plan is not None:
        plan = np.asarray(rec.plan, np.float64)
        plan = plan[np.arange(B)[:, None], idx].reshape(B, n, T, *plan.shape[2:])
        data["plan"] = (dims3 + ("node", "state"), np.where(valid[..., None, None], plan, np.nan))
        plan_u = np.asarray(rec.plan_U, np.float64)
        plan_u = plan_u[np.arange(B)[:, None], idx].reshape(B, n, T, *plan_u.shape[2:])
        data["plan_input"] = (dims3 + ("stage", "input"),
                              np.where(valid[..., None, None], plan_u, np.nan))  # fmt: skip
        data["sigma_N"] = (dims3, gather(np.asarray(rec.sigma_N, np.float64), np.nan))
        extra_coords = {"node": np.arange(plan.shape[3]), "stage": np.arange(plan_u.shape[3]),
                        "state": np.array(vm.state_names, dtype=str),
                        "input": np.array(vm.input_names, dtype=str)}  # fmt: skip
    data.update(
        in_drift_set=(dims3, det["member"].astype(bool) & valid),
        sustained_drift=(dims3, det["sustained"].astype(bool) & valid),
        qp_status=(dims3, qp_status),
        mode=(dims3, mode),
        valid=(dims3, valid),
    )
    data.update({k: (dims2, v) for k, v in per_lap.items()})
    failure = np.asarray(book.failed, np.int64)
    data.update(
        first_drift_lap=("instance", first),
        failure=("instance", failure),
        failure_reason=("instance", np.array([rules.failure_text(c) for c in failure], str)),
        laps_done=("instance", laps_done),
        stop_reason=(
            "instance",
            np.array(
                [stop_text(c) for c in np.broadcast_to(np.asarray(book.stop, np.int64), (B,))],
                dtype="U11",
            ),
        ),
        plant_mu=("instance", np.asarray(plant_b.mu, np.float64)),
        model_mu=("instance", np.asarray(model_b.mu, np.float64)),
    )
    if data["failure_reason"][1].dtype.itemsize == 0:
        data["failure_reason"] = ("instance", data["failure_reason"][1].astype("U1"))
    coords = {"instance": np.arange(B), "lap": laps, "step": step,
              "method": ("instance", np.array(names, dtype=str)), **extra_coords}  # fmt: skip
    ds = annotate(xr.Dataset(data, coords=coords).set_coords(SAMPLE_COORDS), ["method"])

    det_cfg = params_dict(detector)
    cfg = {
        "vehicle": params_dict(plant),
        "model": None if model is None else params_dict(model),
        "controller": params_dict(cp),
        "detector": det_cfg,
        "track": {
            "name": track.name,
            "length": L,
            "half_width": half_width,
            "width": width_table(track),
            "friction": friction_map_table(track),
        },
        "model_friction": model_friction,
        "run": config or {},
    }
    ds.attrs.update(
        track=track.name,
        Ts=Ts,
        track_length=L,
        half_width=half_width,
        delta_max=float(np.max(np.asarray(cp.delta_max))),
        **{k: float(np.max(det_cfg[k])) for k in ("beta_th_rad", "r_th", "rho_th", "t_d")},
        config=json.dumps(cfg, sort_keys=True),
        versions=json.dumps(_versions(), sort_keys=True),
        timings=json.dumps(run.timings.as_dict()),
        title=f"BE-LMPC laps on {track.name}: {B} instance{'s' if B > 1 else ''}",
        source=source_text(),
    )
    return add_history(
        ds, f"jaxdrift {_version()} batch_dataset: {B} instance(s), {n} lap(s) on {track.name}"
    )


def single_run_dataset(ds: xr.Dataset) -> xr.Dataset:
    """The one instance of a batch of one as a run file: dims ``lap`` x ``step``, with
    ``mu`` (the road's) and ``method`` as scalar coordinates, so runs concatenate along
    either (``xr.concat([a, b], dim="mu")``); the per-run values (``mu``, ``method``,
    ``failed``) are also in the attrs."""
    one = ds.isel(instance=0).drop_vars("instance")
    one = one.isel(lap=slice(0, max(int(one.laps_done), 1)))
    T = max(int(one.n_steps.max()), 1)
    one = one.isel(step=slice(0, T))
    one = one.assign_coords(mu=float(one.plant_mu))
    annotate(one, ["mu", "method"])
    method, mu = str(one.method.values), float(one.plant_mu)
    one.attrs.update(
        method=method,
        mu=mu,
        model_mu=float(one.model_mu),
        failed=str(one.failure_reason.values),
        title=f"BE-LMPC run on {one.attrs['track']}: {method}, mu = {mu:g}",
    )
    return one


def upgrade(ds: xr.Dataset) -> xr.Dataset:
    """A Dataset written by an earlier schema in the current one (a current one unchanged):
    ``s`` and ``time`` as coordinates, ``event_code``, a singleton ``method`` dim made a
    scalar coordinate, a run's ``mu`` as a scalar coordinate, the CF attributes."""
    missing = [n for n in SAMPLE_COORDS if n in ds.data_vars]
    earlier = bool(missing) or ("event" in ds and "event_code" not in ds)
    if missing:
        ds = ds.set_coords(missing)
    if "event" in ds and "event_code" not in ds:
        ds = ds.assign(event_code=(ds["event"].dims, event_codes(ds["event"].values)))
    if "method" in ds.dims and ds.sizes["method"] == 1:
        ds = ds.isel(method=0)
    swept = [d for d in ds.dims if d not in ("instance", "lap", "step")]
    if not swept and "instance" not in ds.dims and "mu" not in ds.coords:
        mu = ds.attrs.get("mu", float(ds["plant_mu"]) if "plant_mu" in ds else None)
        if mu is not None:
            ds = ds.assign_coords(mu=float(mu))
    ds = annotate(ds.copy(), swept + [c for c in ("mu", "method") if c in ds.coords])
    if "source" not in ds.attrs:
        ds.attrs["source"] = source_text()
    if "title" not in ds.attrs:
        what = f"study {ds.attrs['study']}" if "study" in ds.attrs else "run"
        ds.attrs["title"] = f"BE-LMPC {what} on {ds.attrs.get('track', 'a track')}"
    return add_history(ds, "read from the earlier schema and upgraded") if earlier else ds


def hand_run(
    X,
    U,
    s_unwrapped,
    e_y,
    qp_status,
    mode,
    lap_start,
    lap_end,
    lap_time,
    accepted,
    reject,
    eta,
    failed=0,
    mu=None,
    timings=None,
) -> BatchRun:
    """A :class:`BatchRun` of one instance from hand-made arrays (tests, imported data).

    Samples are global (``X (K, 6)``, ...) and laps index into them, as the record does.
    """
    n = len(lap_time)
    K = np.shape(X)[0]
    f = lambda a, dt=np.float64: np.asarray(a, dt)[None]  # noqa: E731
    mu = np.full(K, np.nan) if mu is None else mu
    rec = Record(
        X=f(X),
        U=f(U),
        S=f(s_unwrapped),
        EY=f(e_y),
        status=f(qp_status, np.int32),
        mode=f(mode, np.int32),
        mu=f(mu),
    )
    book = LapBook(
        lap=np.array([n]),
        lap_fail=np.zeros(1),
        lap_margin=np.zeros(1),
        lap_rho=np.zeros(1),
        lap_finite=np.ones(1, bool),
        rejected_in_row=np.zeros(1),
        t_cross_prev=np.zeros(1),
        acc=np.zeros((1, 2)),
        done=np.ones(1, bool),
        failed=np.array([failed]),
        lap_start=f(np.append(lap_start, lap_end[-1] if n else 0), np.int64),
        lap_end=f(lap_end, np.int64),
        lap_time=f(lap_time),
        accepted=f(accepted, bool),
        reject=f(reject, np.int64),
        eta_lap=f(eta),
    )
    return BatchRun(
        book, rec, np.array([K]), np.zeros(1, np.int32), Timings.from_dict(timings or {})
    )
