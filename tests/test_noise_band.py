"""The noise band's fit (jaxdrift.analysis.noise_band): a known logistic curve's width and
centre recovered with intervals that hold them, a step reported as a bound only, the
common-width test, and the binomial comparisons (Fisher, the permutation test over cells)."""

import math

import numpy as np
import pytest

from jaxdrift.analysis import noise_band as nb


def curve(x, c, w):
    s = -2 * math.log(19) / w  # drift rarer as x grows, as with friction
    return 1 / (1 + np.exp(-s * (np.asarray(x) - c)))


def test_a_known_curves_width_and_centre_are_recovered_within_their_intervals():
    rng = np.random.default_rng(3)
    x = np.linspace(0.78, 0.83, 11)
    n = np.full(x.size, 400)
    k = rng.binomial(n, curve(x, 0.805, 0.02))
    b = nb.band(x, k, n)
    assert b["width_lo"] < 0.02 < b["width_hi"]
    assert b["width"] == pytest.approx(0.02, rel=0.1)
    assert b["c_lo"] < 0.805 < b["c_hi"] and b["c"] == pytest.approx(0.805, abs=1e-3)
    assert b["c_lo"] <= b["c"] <= b["c_hi"] < b["c_lo"] + 0.005
    assert b["lower"] == pytest.approx(b["c"] - b["width"] / 2) and not b["step"]
    # the level is what the width is measured between: [0.25, 0.75] is a narrower band
    assert nb.band(x, k, n, level=0.25)["width"] < 0.5 * b["width"]


def test_without_a_mixed_cell_only_an_upper_bound_is_reported():
    b = nb.band([0.78, 0.8, 0.83], [16, 16, 0], [16, 16, 16])
    assert b["width_lo"] == 0.0 and b["step"]
    # a 0.03 band would put 0.8 and 0.83 well inside it: 16 / 16 and 0 / 16 exclude that
    assert 0.0 < b["width_hi"] < 0.06
    assert 0.8 <= b["c_lo"] <= b["c_hi"] <= 0.83
    # more replicates at the same fractions bound it tighter
    assert nb.band([0.78, 0.8, 0.83], [64, 64, 0], [64] * 3)["width_hi"] < b["width_hi"]


def test_refusals():
    with pytest.raises(ValueError, match="at least two"):
        nb.band([0.8, 0.9], [3, 0], [8, 0])
    with pytest.raises(ValueError, match="every answer is the same"):
        nb.band([0.8, 0.9], [0, 0], [8, 8])
    with pytest.raises(ValueError, match="at least two data sets"):
        nb.common_width_p([([0.8, 0.9], [8, 0], [8, 8])])


def test_one_width_is_accepted_for_a_shifted_copy_and_refused_for_another_width():
    rng = np.random.default_rng(5)
    x = np.linspace(0.78, 0.83, 11)
    n = np.full(x.size, 200)
    k = rng.binomial(n, curve(x, 0.805, 0.02))
    assert nb.common_width_p([(x, k, n), (x + 0.2, k, n)]) == pytest.approx(1.0)
    x2 = np.linspace(0.9, 1.1, 11)
    k2 = rng.binomial(n, curve(x2, 1.0, 0.08))
    assert nb.common_width_p([(x, k, n), (x2, k2, n)]) < 1e-6


def test_one_centre_is_accepted_for_another_width_and_refused_for_a_shift():
    rng = np.random.default_rng(7)
    x = np.linspace(0.78, 0.83, 11)
    n = np.full(x.size, 200)
    k = rng.binomial(n, curve(x, 0.805, 0.02))
    # the same centre at another width is one centre; the same data twice, exactly
    assert nb.common_centre_p([(x, k, n), (x, k, n)]) == pytest.approx(1.0)
    wide = rng.binomial(n, curve(x, 0.805, 0.04))
    assert nb.common_centre_p([(x, k, n), (x, wide, n)]) > 0.01
    # a copy moved by a quarter of the width is another centre
    shifted = rng.binomial(n, curve(x, 0.810, 0.02))
    assert nb.common_centre_p([(x, k, n), (x, shifted, n)]) < 1e-6
    with pytest.raises(ValueError, match="at least two data sets"):
        nb.common_centre_p([(x, k, n)])


def test_fisher_and_the_permutation_test_over_cells():
    assert nb.fisher_p(5, 16, 5, 16) == pytest.approx(1.0)
    assert nb.fisher_p(0, 16, 16, 16) < 1e-6
    assert math.isnan(nb.fisher_p(0, 0, 3, 8))
    assert nb.stratified_permutation_p([(5, 16, 5, 16), (16, 16, 16, 16)]) == pytest.approx(1.0)
    # the same moderate shift in four cells: no cell alone rejects, all together do
    cells = [(3, 16, 8, 16)] * 4
    assert all(nb.fisher_p(*c) > 0.05 for c in cells)
    assert nb.stratified_permutation_p(cells) < 0.01
    # the permutation p of one cell is close to Fisher's two-sided one
    assert nb.stratified_permutation_p([(3, 16, 8, 16)]) == pytest.approx(
        nb.fisher_p(3, 16, 8, 16), abs=0.02
    )


def test_mcnemar_counts_only_the_pairs_that_disagree():
    assert nb.mcnemar_p([1, 0, 1], [1, 0, 1]) == 1.0
    # 8 pairs one way, none the other: 2 / 2^8
    assert nb.mcnemar_p([1] * 8 + [0] * 8, [0] * 16) == pytest.approx(2 / 256)
    # a missing answer leaves its pair out; a longer second source is cut to the first
    assert nb.mcnemar_p([1, np.nan], [0, 1, 1, 1]) == pytest.approx(1.0)
