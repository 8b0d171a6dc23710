"""Global sensitivity through SALib: a design over continuous factors, and its indices.

A :class:`Design` names the factors (each a range, sampled uniformly, or uniformly in
log10 for a ``"log"`` factor), the method and the sample count; :meth:`Design.sample`
gives the points SALib asks for and :func:`analyse` the indices of one output over them,
each with its confidence interval (a bootstrap half-width at ``confidence``).

``morris``: ``samples`` trajectories of ``D + 1`` points each (elementary effects on a
grid of ``levels`` levels); ``mu_star`` is the mean absolute effect in output units per
whole range of the factor (a log factor: per whole range of its log10), ``mu_signed`` the
mean signed effect (SALib's ``mu``), ``sigma`` their spread (interactions and
non-linearity). ``sobol``: ``samples`` base points (a power of
two) in blocks of ``D + 2`` points (``2 D + 2`` with ``second_order``); ``S1`` the share of
the output's variance a factor explains alone, ``ST`` with all its interactions.

A point whose output is missing (its run failed) takes its whole trajectory or block out
of the analysis: the estimators read each group as a unit, and the groups left are still
a sample of the same design (``groups_used`` says how many).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

METHODS = ("morris", "sobol")
SCALES = ("linear", "log")
MIN_GROUPS = 2  # a spread (sigma, a bootstrap interval) needs two groups at least
INDICES = {"morris": ("mu_star", "mu_signed", "sigma"), "sobol": ("S1", "ST")}
# SALib's names where ours differ: its mu would clash with the friction factor's name.
SALIB_NAME = {"mu_signed": "mu"}
# Each index with its interval, in the order tables list them.
CONFIDENCE_OF = {"mu_star": "mu_star_conf", "S1": "S1_conf", "ST": "ST_conf", "S2": "S2_conf"}


@dataclass(frozen=True)
class Factor:
    """One continuous factor: an axis name and its range, ``scale`` linear or log."""

    name: str
    low: float
    high: float
    scale: str = "linear"

    def bounds(self) -> list[float]:
        """The range in SALib's space (log10 of the ends for a log factor)."""
        if self.scale == "log":
            return [float(np.log10(self.low)), float(np.log10(self.high))]
        return [float(self.low), float(self.high)]

    def value(self, x: np.ndarray) -> np.ndarray:
        """Values in the factor's units from SALib's space."""
        x = np.asarray(x, np.float64)
        out = 10.0**x if self.scale == "log" else x
        # Sobol' points reach the ends up to rounding: keep every value in the range a
        # parameter's own check was told about.
        return np.clip(out, self.low, self.high)


@dataclass(frozen=True)
class Design:
    """A sampling plan: ``method`` (morris or sobol) over ``factors`` with ``samples``
    trajectories (morris) or base points (sobol)."""

    method: str
    factors: tuple[Factor, ...]
    samples: int
    levels: int = 4
    second_order: bool = False
    seed: int = 0

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.factors]

    @property
    def group_size(self) -> int:
        """Points per trajectory (morris) or per block (sobol)."""
        d = len(self.factors)
        if self.method == "morris":
            return d + 1
        return 2 * d + 2 if self.second_order else d + 2

    @property
    def n_runs(self) -> int:
        return self.samples * self.group_size

    def problem(self) -> dict:
        return {
            "num_vars": len(self.factors),
            "names": self.names,
            "bounds": [f.bounds() for f in self.factors],
        }

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X, values)``, both ``(n_runs, D)``: SALib's points and the factors' values
        (a log factor's ``10**x``), in the order the analysis reads them."""
        if self.method == "morris":
            from SALib.sample import morris

            X = morris.sample(self.problem(), self.samples, num_levels=self.levels, seed=self.seed)
        else:
            from SALib.sample import sobol

            X = sobol.sample(
                self.problem(), self.samples, calc_second_order=self.second_order, seed=self.seed
            )
        X = np.asarray(X, np.float64)
        values = np.stack([f.value(X[:, j]) for j, f in enumerate(self.factors)], axis=1)
        return X, values


def _plain(a) -> np.ndarray:
    """A SALib result (possibly masked) as a float array, NaN where masked."""
    return np.ma.filled(np.ma.asarray(a, dtype=np.float64), np.nan)


def analyse(
    design: Design, X: np.ndarray, Y: np.ndarray, confidence: float = 0.95, resamples: int = 1000
) -> dict:
    """The indices of one output ``Y`` (``(n_runs,)``, NaN where missing) over ``X``.

    Returns a dict of arrays over the factors (``(D,)``; ``S2``/``S2_conf`` ``(D, D)``,
    the upper triangle), the index names of :data:`INDICES` and their ``*_conf``
    half-widths, with ``groups_used`` (int) and ``index_note`` (why the indices are NaN, or '').
    """
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    d, g = len(design.factors), design.group_size
    if Y.shape != (design.n_runs,) or X.shape != (design.n_runs, d):
        raise ValueError(
            f"analyse: expected {design.n_runs} points of {d} factors, got "
            f"X {X.shape} and Y {Y.shape}"
        )
    keep = np.all(np.isfinite(Y.reshape(-1, g)), axis=1)
    rows = np.repeat(keep, g)
    names = INDICES[design.method]
    out = {
        k: np.full(d, np.nan)
        for k in names + tuple(CONFIDENCE_OF[k] for k in names if k in CONFIDENCE_OF)
    }
    if design.method == "sobol" and design.second_order:
        out.update(S2=np.full((d, d), np.nan), S2_conf=np.full((d, d), np.nan))
    out["groups_used"] = int(keep.sum())
    out["index_note"] = ""
    if keep.sum() < MIN_GROUPS:
        out["index_note"] = (
            f"{int(keep.sum())} of {design.samples} groups have every output; "
            f"at least {MIN_GROUPS} are needed"
        )
        return out
    Xk, Yk = X[rows], Y[rows]
    seed = design.seed
    with warnings.catch_warnings():
        # SALib's own warnings (a constant output's 0/0) become the note below.
        warnings.simplefilter("ignore", RuntimeWarning)
        if design.method == "morris":
            from SALib.analyze import morris

            res = morris.analyze(
                design.problem(),
                Xk,
                Yk,
                num_resamples=resamples,
                conf_level=confidence,
                num_levels=design.levels,
                seed=seed,
            )
        else:
            if not np.ptp(Yk) > 0:
                out["index_note"] = (
                    "the output is the same at every point: no variance to apportion"
                )
                return out
            from SALib.analyze import sobol

            res = sobol.analyze(
                design.problem(),
                Yk,
                calc_second_order=design.second_order,
                num_resamples=resamples,
                conf_level=confidence,
                seed=seed,
            )
    for k in out:
        if SALIB_NAME.get(k, k) in res:
            out[k] = _plain(res[SALIB_NAME.get(k, k)])
    return out


__all__ = ["Design", "Factor", "METHODS", "SCALES", "analyse"]
