"""Entropy fusion (Eq. 7-10) on hand-computed vectors, plus properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from samalm.core.fusion import EPS, fuse


def test_two_unequal_scores():
    # Q = [100, 50], Q̄ = 80.  C = [2/3, 1/3]
    # H = -(2/3 ln 2/3 + 1/3 ln 1/3) = 2/3 * 0.405465 + 1/3 * 1.098612 = 0.636514
    # omega = 0.636514 / ln 2 (0.693147) = 0.918296
    # Z = 0.918296 * 75 + 0.081704 * 80 = 68.8722 + 6.5363 = 75.4085
    f = fuse([100.0, 50.0], 80.0)
    assert f.entropy == pytest.approx(0.636514, abs=1e-6)
    assert f.omega == pytest.approx(0.918296, abs=1e-6)
    assert f.z == pytest.approx(75.4085, abs=1e-4)


def test_three_scores():
    # Q = [90, 60, 30], Q̄ = 100.  C = [0.5, 1/3, 1/6]
    # H = 0.5 ln 2 + 1/3 ln 3 + 1/6 ln 6 = 0.346574 + 0.366204 + 0.298627 = 1.011404
    # omega = 1.011404 / ln 3 (1.098612) = 0.920620;  mean = 60
    # Z = 0.920620 * 60 + 0.079380 * 100 = 55.2372 + 7.9380 = 63.1752
    f = fuse([90.0, 60.0, 30.0], 100.0)
    assert f.entropy == pytest.approx(1.011404, abs=1e-6)
    assert f.omega == pytest.approx(0.920620, abs=1e-6)
    assert f.z == pytest.approx(63.1752, abs=1e-4)


def test_equal_scores_give_omega_one_and_ignore_the_global_score():
    # C = 1/N each, H = ln N, omega = 1, Z = mean = 80 whatever Q̄ is.
    f = fuse([80.0, 80.0], 20.0)
    assert f.entropy == pytest.approx(math.log(2))
    assert f.omega == pytest.approx(1.0) and f.z == pytest.approx(80.0)


def test_single_robot():
    # N = 1: omega := 1 (ln 1 = 0 would divide by zero), H = -1 * ln 1 = 0, Z = Q_1.
    f = fuse([70.0], 10.0)
    assert (f.z, f.omega, f.entropy) == (70.0, 1.0, 0.0)


def test_a_single_zero_score():
    # Q = [100, 0] -> clamped [100, 1e-6]; C = [1 - 1e-8, 1e-8];
    # H = 1e-8 * (ln 1e8 + 1) = 1e-8 * 19.42 = 1.942e-7; omega = 2.80e-7: the global score
    # decides: Z = 60 + omega * (50 - 60) = 60 - 2.8e-6.
    f = fuse([100.0, 0.0], 60.0)
    assert f.entropy == pytest.approx(1.942e-7, rel=1e-3)
    assert f.omega == pytest.approx(2.802e-7, rel=1e-3)
    assert f.z == pytest.approx(60.0 - 2.8e-6, abs=1e-7)


def test_negative_scores_are_clamped_for_C_but_not_for_the_mean():
    # Q = [-20, 80] -> clamped [1e-6, 80]; C = [1.25e-8, 1]; H = 1.25e-8 * (ln 8e7 + 1) = 2.40e-7;
    # omega = 3.46e-7; mean of the unclamped scores = 30; Z = 90 + omega * (30 - 90).
    f = fuse([-20.0, 80.0], 90.0)
    assert f.omega == pytest.approx(3.462e-7, rel=1e-3)
    assert f.z == pytest.approx(90.0 - 3.462e-7 * 60.0, abs=1e-8)
    # all negative: clamped to equal masses, omega = 1, Z = mean of unclamped = -30
    g = fuse([-20.0, -40.0], 90.0)
    assert g.omega == pytest.approx(1.0) and g.z == pytest.approx(-30.0)


def test_kappa_scales_entropy_and_omega_is_clamped():
    # kappa = 2 doubles H (1.273028); H / ln 2 = 1.8366 > 1 -> omega clamped to 1, Z = mean.
    f = fuse([100.0, 50.0], 80.0, kappa=2.0)
    assert f.entropy == pytest.approx(2 * 0.636514, abs=1e-6)
    assert f.omega == 1.0 and f.z == pytest.approx(75.0)
    # kappa = 0.5 halves omega: 0.459148; Z = 0.459148 * 75 + 0.540852 * 80 = 77.7043
    h = fuse([100.0, 50.0], 80.0, kappa=0.5)
    assert h.omega == pytest.approx(0.459148, abs=1e-6)
    assert h.z == pytest.approx(77.7043, abs=1e-4)


@pytest.mark.parametrize(("scores", "g"), [([], 50.0), ([math.nan], 50.0), ([50.0], math.inf)])
def test_bad_input(scores, g):
    with pytest.raises(ValueError):
        fuse(scores, g)


def test_bad_kappa():
    with pytest.raises(ValueError):
        fuse([1.0], 1.0, kappa=0.0)


score = st.floats(min_value=-1e4, max_value=100.0, allow_nan=False)


@given(st.lists(score, min_size=1, max_size=12), score,
       st.floats(min_value=0.05, max_value=5.0))
def test_properties(qs, g, kappa):
    f = fuse(qs, g, kappa)
    assert 0.0 <= f.omega <= 1.0
    mean = sum(qs) / len(qs)
    assert min(mean, g) - 1e-9 <= f.z <= max(mean, g) + 1e-9
    assert min(*qs, g) - 1e-9 <= f.z <= max(*qs, g) + 1e-9
    assert f.entropy >= -1e-12
    # kappa = 1: omega is exactly the normalised entropy of the clamped masses
    if kappa == 1.0 and len(qs) > 1:
        c = [min(100.0, max(EPS, q)) for q in qs]
        s = sum(c)
        h = -sum(x / s * math.log(x / s) for x in c)
        assert f.omega == pytest.approx(min(1.0, h / math.log(len(qs))), abs=1e-9)


@given(st.integers(min_value=2, max_value=10), st.floats(min_value=1e-3, max_value=100.0),
       score)
def test_equal_scores_always_give_omega_one(n, q, g):
    f = fuse([q] * n, g)
    assert f.omega == pytest.approx(1.0) and f.z == pytest.approx(q)
