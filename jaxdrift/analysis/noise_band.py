"""How wide is a noise band? A logistic curve fitted to replicated drift answers over one
axis, the band where it lies between two levels with a likelihood interval of its width, a
test that two data sets share one width, and the comparison of two binomial answers
(Fisher's exact test, a permutation test over several cells).

Near a drift edge each replicate answers 1 (drift within the lap budget) or 0 at its cell
value ``x``. The model is ``P(x) = 1 / (1 + exp(-s (x - c)))``: ``c`` the centre (the 50 %
point) and ``s`` the steepness (negative where drift gets rarer as ``x`` grows, as with
friction). Between the levels ``lo`` and ``1 - lo`` it spans ``w = 2 logit(1 - lo) / |s|``,
the band's width: the definition of a boundary study's ``band = [0.05, 0.95]``, read off a
fitted curve instead of bracketing points, so that every replicate of every cell counts.
What it assumes (one sigmoid, no second crossing) is what the per-cell counts let a reader
check.

Intervals are profile-likelihood intervals (the values whose deviance from the best fit is
at most the chi-square quantile, 3.84 for 95 %), not bootstrap or normal ones: with one or
two mixed cells the likelihood often has its supremum at ``w -> 0`` (the data cannot tell a
step from a steep curve), and the interval is then ``[0, upper]``, which is what such data
do say.
"""

from __future__ import annotations

import math

import numpy as np

BAND_LEVEL = 0.05  # the band's lower level; the upper is 1 - BAND_LEVEL
CHI2_95 = 3.841459  # the chi-square (1 degree of freedom) 95 % quantile
_GRID = 241  # widths per profile, log-spaced over eight decades of the axis' span


def _nll(c, s, x, k, n) -> float:
    eta = s * (x - c)
    # the binomial log likelihood of k in n at P = 1 / (1 + e^-eta), without overflow
    return float(np.sum(n * np.logaddexp(0.0, eta) - k * eta))


def _arrays(x, k, n):
    x, k, n = (np.asarray(a, np.float64) for a in (x, k, n))
    keep = n > 0
    x, k, n = x[keep], k[keep], n[keep]
    if x.size < 2:
        raise ValueError(f"{x.size} cell(s) with answers; a fit needs at least two")
    if k.sum() == 0 or k.sum() == n.sum():
        raise ValueError("every answer is the same: no edge to fit")
    return x, k, n


def _best_c(s, x, k, n):
    """The centre that fits best at a fixed steepness (the likelihood is log-concave in
    ``c``: one bounded scalar search finds it) and its negative log likelihood."""
    from scipy.optimize import minimize_scalar

    span = float(x.max() - x.min())
    res = minimize_scalar(
        lambda c: _nll(c, s, x, k, n),
        method="bounded",
        bounds=(x.min() - span, x.max() + span),
        options=dict(xatol=1e-9 * span),
    )
    return float(res.x), float(res.fun)


def _widths(span: float):
    return span * np.logspace(-6, 2, _GRID)


def _sign(x, k, n) -> float:
    """Which way drift goes along x: -1 where it gets rarer as x grows."""
    p = k / n
    return -1.0 if np.sum((x - x.mean()) * (p - p.mean())) < 0 else 1.0


def profile(x, k, n, level: float = BAND_LEVEL) -> dict:
    """The profile of the negative log likelihood over the band's width.

    Returns ``widths`` (a log grid over eight decades of the cells' span), ``nll`` (the best
    over ``c`` at each width), ``centres`` (that best ``c``) and ``sign`` (of ``s``).
    """
    x, k, n = _arrays(x, k, n)
    sign = _sign(x, k, n)
    span = float(x.max() - x.min())
    ws = _widths(span)
    logit = math.log((1.0 - level) / level)
    cs, nl = np.empty(ws.size), np.empty(ws.size)
    for i, w in enumerate(ws):
        cs[i], nl[i] = _best_c(sign * 2.0 * logit / w, x, k, n)
    return dict(widths=ws, nll=nl, centres=cs, sign=sign)


def band_width(s: float, level: float = BAND_LEVEL) -> float:
    """The width in ``x`` of the band where the curve lies in ``[level, 1 - level]``:
    ``2 logit(1 - level) / |s|`` (0 for an infinite ``s``)."""
    if not math.isfinite(s):
        return 0.0
    return 2.0 * math.log((1.0 - level) / level) / abs(s)


def band(x, k, n, level: float = BAND_LEVEL) -> dict:
    """The fitted band, from ``k`` drifts in ``n`` answered replicates at each ``x``.

    Returns ``width`` (the best width; the profile grid's smallest, ``1e-6`` of the span,
    where the supremum lies at a step), ``c`` (the centre there), ``lower`` / ``upper``
    (the band's ends, ``c -+ width / 2``), ``width_lo`` / ``width_hi`` (its 95 %
    profile-likelihood interval; ``width_lo`` 0 where a step fits within it, ``width_hi``
    infinite where the cells cannot bound it), ``c_lo`` / ``c_hi`` (the centre's 95 %
    profile-likelihood interval, the width free), ``step`` (True where the best fit is a step:
    no width is resolved, only an upper bound), ``nll``, ``s`` (the steepness at ``width``)
    and ``sign`` (its sign).
    Refused (ValueError): fewer than two cells with answers, or answers all one way.
    """
    from scipy.optimize import brentq, minimize_scalar

    pr = profile(x, k, n, level)
    ws, nl, cs, sign = pr["widths"], pr["nll"], pr["centres"], pr["sign"]
    xa, ka, na = _arrays(x, k, n)
    logit = math.log((1.0 - level) / level)

    def prof(lw):  # the profile at width e^lw
        return _best_c(sign * 2.0 * logit / math.exp(lw), xa, ka, na)

    i = int(np.argmin(nl))
    lws = np.log(ws)
    w_best, c_best, nll_best = float(ws[i]), float(cs[i]), float(nl[i])
    if 0 < i < ws.size - 1:  # refine between the grid neighbours
        res = minimize_scalar(
            lambda lw: prof(lw)[1], method="bounded", bounds=(lws[i - 1], lws[i + 1])
        )
        if res.fun < nll_best:
            w_best, nll_best = math.exp(res.x), float(res.fun)
            c_best = prof(res.x)[0]
    cut = nll_best + CHI2_95 / 2.0
    inside = nl <= cut
    lo_i, hi_i = int(np.argmax(inside)), int(ws.size - 1 - np.argmax(inside[::-1]))

    def edge(a, b):  # the width between grid points a and b where the deviance is the cut
        return math.exp(brentq(lambda lw: prof(lw)[1] - cut, lws[a], lws[b], xtol=1e-10))

    w_lo = 0.0 if inside[0] else edge(lo_i - 1, lo_i)
    w_hi = math.inf if inside[-1] else edge(hi_i, hi_i + 1)
    c_lo, c_hi = _centre_interval(xa, ka, na, sign, logit, cut)
    return dict(
        width=w_best,
        c=c_best,
        lower=c_best - w_best / 2,
        upper=c_best + w_best / 2,
        width_lo=w_lo,
        width_hi=w_hi,
        c_lo=min(c_lo, c_best),
        c_hi=max(c_hi, c_best),
        step=bool(i == 0),
        nll=nll_best,
        sign=sign,
        s=sign * 2.0 * logit / w_best,
    )


def _centre_interval(x, k, n, sign, logit, cut):
    """The profile-likelihood interval of the centre: the centres whose best fit over the
    width (the same width range as :func:`profile`) stays within ``cut``; the axis' span
    beyond the outermost cells is where it stops looking."""
    from scipy.optimize import brentq, minimize_scalar

    span = float(x.max() - x.min())
    lw_lo, lw_hi = np.log(_widths(span)[[0, -1]])

    def prof(c):  # best negative log likelihood at centre c (unimodal in log width)
        res = minimize_scalar(
            lambda lw: _nll(c, sign * 2.0 * logit / math.exp(lw), x, k, n),
            method="bounded",
            bounds=(lw_lo, lw_hi),
        )
        return float(res.fun)

    grid = np.linspace(x.min() - span, x.max() + span, 601)
    vals = np.array([prof(c) for c in grid])
    inside = vals <= cut
    if not inside.any():  # the grid missed a narrow optimum: the best grid point alone
        j = int(np.argmin(vals))
        return float(grid[j]), float(grid[j])
    a, b = int(np.argmax(inside)), int(grid.size - 1 - np.argmax(inside[::-1]))
    lo = grid[a] if a == 0 else brentq(lambda c: prof(c) - cut, grid[a - 1], grid[a])
    hi = grid[b] if b == grid.size - 1 else brentq(lambda c: prof(c) - cut, grid[b], grid[b + 1])
    return float(lo), float(hi)


def common_width_p(groups, level: float = BAND_LEVEL) -> float:
    """The likelihood-ratio test that several data sets (``groups``: a list of ``(x, k,
    n)``, e.g. one per lap budget) share one band width, each with its own centre: the
    deviance between one width for all and a width each, against a chi-square with one
    degree of freedom fewer than the groups. Widths are compared on the common grid of
    :func:`profile` (over the widest span), so a step counts as the grid's smallest
    width."""
    from scipy.stats import chi2

    if len(groups) < 2:
        raise ValueError("a comparison needs at least two data sets")
    arrs = [_arrays(*g) for g in groups]
    span = max(float(x.max() - x.min()) for x, _, _ in arrs)
    ws = _widths(span)
    logit = math.log((1.0 - level) / level)
    tot = np.zeros(ws.size)
    sep = 0.0
    for x, k, n in arrs:
        sign = _sign(x, k, n)
        nl = np.array([_best_c(sign * 2.0 * logit / w, x, k, n)[1] for w in ws])
        tot += nl
        sep += nl.min()
    dev = 2.0 * (tot.min() - sep)
    return float(chi2.sf(max(dev, 0.0), len(arrs) - 1))


def _nll_over_widths(c, steep, x, k, n):
    """``_nll`` at centre ``c`` for every steepness in ``steep`` at once."""
    eta = steep[:, None] * (x[None, :] - c)
    return np.sum(n * np.logaddexp(0.0, eta) - k * eta, axis=1)


def common_centre_p(groups, level: float = BAND_LEVEL) -> float:
    """The likelihood-ratio test that several data sets (``groups``: a list of ``(x, k,
    n)``, e.g. one per drive split) share one centre, each with its own width: the deviance
    between one centre for all and a centre each, against a chi-square with one degree of
    freedom fewer than the groups. Widths range over :func:`profile`'s grid (over the widest
    span); the common centre is found on a grid over the groups' cells, then refined."""
    from scipy.optimize import minimize_scalar
    from scipy.stats import chi2

    if len(groups) < 2:
        raise ValueError("a comparison needs at least two data sets")
    arrs = [_arrays(*g) for g in groups]
    span = max(float(x.max() - x.min()) for x, _, _ in arrs)
    logit = math.log((1.0 - level) / level)
    steep = [_sign(x, k, n) * 2.0 * logit / _widths(span) for x, k, n in arrs]
    sep = sum(
        min(_best_c(sv, x, k, n)[1] for sv in st) for st, (x, k, n) in zip(steep, arrs, strict=True)
    )

    def joint(c):  # every group at its best width, all at centre c
        return sum(
            float(_nll_over_widths(c, st, x, k, n).min())
            for st, (x, k, n) in zip(steep, arrs, strict=True)
        )

    lo = min(float(x.min()) for x, _, _ in arrs)
    hi = max(float(x.max()) for x, _, _ in arrs)
    grid = np.linspace(lo, hi, 401)
    i = int(np.argmin([joint(c) for c in grid]))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(joint, method="bounded", bounds=(a, b), options=dict(xatol=1e-9 * span))
    null = min(float(res.fun), joint(grid[i]))
    dev = 2.0 * (null - sep)
    return float(chi2.sf(max(dev, 0.0), len(arrs) - 1))


def fisher_p(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p of Fisher's exact test that ``k1`` of ``n1`` and ``k2`` of ``n2`` come
    from one probability (the 2 x 2 table of drift / no drift by source)."""
    from scipy.stats import fisher_exact

    if n1 <= 0 or n2 <= 0:
        return math.nan
    return float(fisher_exact([[k1, n1 - k1], [k2, n2 - k2]])[1])


def stratified_permutation_p(pairs, draws: int = 20000, seed: int = 0) -> float:
    """One p over several cells that two sources answer each cell alike: ``pairs`` is a
    list of ``(k1, n1, k2, n2)``, one per cell.

    The statistic is the sum over cells of ``|k1/n1 - k2/n2|``; under the hypothesis that
    both sources draw from the same probability in each cell (which may differ from cell
    to cell), the labels of a cell's ``n1 + n2`` answers are exchangeable, so each draw
    shuffles them within every cell (a hypergeometric split of the cell's drifts) and the
    p is the share of draws at least as extreme, counted with the observed one. Cells where
    every answer is alike add nothing and are kept (they cannot move the statistic).
    """
    rng = np.random.default_rng(seed)
    obs = 0.0
    sims = np.zeros(draws)
    for k1, n1, k2, n2 in pairs:
        if n1 <= 0 or n2 <= 0:
            continue
        obs += abs(k1 / n1 - k2 / n2)
        a = rng.hypergeometric(k1 + k2, n1 + n2 - k1 - k2, n1, size=draws)
        sims += np.abs(a / n1 - (k1 + k2 - a) / n2)
    # a small tolerance: equal statistics computed in another order must count as equal
    return float((1 + np.sum(sims >= obs - 1e-12)) / (draws + 1))


def mcnemar_p(y1, y2) -> float:
    """Exact two-sided McNemar p for paired answers (replicate k of one source against
    replicate k of the other, the same perturbation): under equal probabilities the pairs
    that disagree split evenly between the two ways. Pairs with a missing answer are left
    out; 1.0 where no pair disagrees."""
    from scipy.stats import binomtest

    y1, y2 = np.asarray(y1, np.float64), np.asarray(y2, np.float64)
    r = min(y1.size, y2.size)
    y1, y2 = y1[:r], y2[:r]
    both = np.isfinite(y1) & np.isfinite(y2)
    up = int(np.sum((y1 == 1) & (y2 == 0) & both))
    down = int(np.sum((y1 == 0) & (y2 == 1) & both))
    if up + down == 0:
        return 1.0
    return float(binomtest(up, up + down, 0.5).pvalue)
