"""What the controller planned at each step of a run recorded with its plans
(``jaxdrift run --record-plans``, ``run_batch(record_plans=True)``): the predicted states
and the local safe set its terminal state was held to.

The plan is stored as it was made (``plan``: lap x step x node x state). The safe set is not
stored: it is read again from the run's own record, by the loop's own selection
(:func:`jaxdrift.sim.loop.record_window`) at the arc length the step read it at (``sigma_N``,
stored), with the laps the safe set held then (the accepted laps before, newest first, as
the lap rules keep them). The record a run file holds is the loop's record cut into laps, so
the windows are the same samples the controller read.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np


class NoPlans(ValueError):
    """The run was not recorded with its plans."""


def has_plans(ds) -> bool:
    """Whether ``ds`` (a run) holds its plans."""
    return "plan" in ds.variables and "sigma_N" in ds.variables


def _require(ds):
    if not has_plans(ds):
        raise NoPlans(
            "this run holds no plans; run it again with --record-plans "
            "(jaxdrift.run(..., record_plans=True)) to see what the controller "
            "planned"
        )


def plan_positions(ds, lap: int):
    """``(X, Y)`` of the plan made at each step of ``lap``: two ``(step, N+1)`` arrays, NaN
    where the MPC did not drive (follower laps, fallback steps)."""
    _require(ds)
    plan = ds["plan"].sel(lap=lap)
    return (
        np.asarray(plan.sel(state="X").values, float),
        np.asarray(plan.sel(state="Y").values, float),
    )


def _controller(ds) -> dict:
    return json.loads(ds.attrs.get("config", "{}")).get("controller", {})


def stored_laps_before(accepted, lap_index: int, n_ss_laps: int) -> np.ndarray:
    """The zero-based laps the safe set reads while lap ``lap_index`` (zero-based) is
    driven: the accepted laps before it, newest first, ``n_ss_laps`` of them, the slots not
    yet filled repeating the newest (as :func:`jaxdrift.sim.loop.stored_laps`)."""
    acc = [j for j in range(lap_index - 1, -1, -1) if bool(accepted[j])][:n_ss_laps]
    acc += [-1] * (n_ss_laps - len(acc))
    return np.array([a if a >= 0 else acc[0] for a in acc], np.int32)


def safe_set_points(ds, lap: int):
    """``(X, Y)`` of the local safe set each step of ``lap`` held its plan's terminal state
    to: two ``(step, n_ss_laps * n_ss)`` arrays (the stored laps' windows in the order the
    QP has them), NaN where the MPC did not drive."""
    import jax
    import jax.numpy as jnp

    from jaxdrift.sim import loop

    _require(ds)
    cp = _controller(ds)
    n_ss, n_ss_laps, N = int(cp["n_ss"]), int(cp["n_ss_laps"]), int(cp["N"])
    L = float(ds.attrs["track_length"])
    states = [str(s) for s in ds["state"].values]
    laps = [int(k) for k in ds["lap"].values]
    starts = np.asarray(ds["sample_start"].values, np.int64)
    counts = np.asarray(ds["n_steps"].values, np.int64)
    K = int(np.max(starts + counts))
    # the loop's record, laid out again by sample index
    S = np.full(K, np.inf)
    X = np.zeros((K, len(states)))
    for i, k in enumerate(laps):
        n, a = int(counts[i]), int(starts[i])
        lap_ds = ds.sel(lap=k)
        S[a : a + n] = np.asarray(lap_ds["s"].values[:n], float) + (k - 1) * L
        for j, name in enumerate(states):
            X[a : a + n, j] = np.asarray(lap_ds[name].values[:n], float)
    lap_start = np.append(starts, starts[-1] + counts[-1]).astype(np.int32)
    lap_end = (starts + counts).astype(np.int32)
    i_lap = laps.index(int(lap))
    stored = stored_laps_before(np.asarray(ds["accepted"].values, bool), i_lap, n_ss_laps)
    sigma = np.asarray(ds["sigma_N"].sel(lap=lap).values, float)
    psi = np.asarray(ds["plan"].sel(lap=lap, state="psi").values[:, -1], float)
    steps = np.arange(sigma.size)
    k_glob = (int(starts[i_lap]) + steps).astype(np.int32)
    rec = SimpleNamespace(S=jnp.asarray(S), X=jnp.asarray(X))
    book = SimpleNamespace(lap_start=jnp.asarray(lap_start), lap_end=jnp.asarray(lap_end))
    plan_U = jnp.zeros((N, 1))  # only its length (the horizon) is read
    i_psi = states.index("psi")

    def one(k, sig, ps, lap_idx):
        st = SimpleNamespace(
            rec=rec, book=book, ctrl=SimpleNamespace(plan_U=plan_U), plant=SimpleNamespace(k=k)
        )
        return loop.record_window(st, lap_idx, sig, ps, n_ss, L, i_psi)[0]

    ok = np.isfinite(sigma)
    sig_in, psi_in = np.where(ok, sigma, 0.0), np.where(np.isfinite(psi), psi, 0.0)
    pick = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None)))
    parts = [
        np.asarray(
            pick(jnp.asarray(k_glob), jnp.asarray(sig_in), jnp.asarray(psi_in), jnp.int32(j))
        )
        for j in stored
    ]
    pts = np.concatenate(parts, axis=1)  # (step, M, nx)
    pts[~ok] = np.nan
    return pts[..., states.index("X")], pts[..., states.index("Y")]


__all__ = ["NoPlans", "has_plans", "plan_positions", "safe_set_points", "stored_laps_before"]
