"""Tests for control_core.metrics (paper Sec. 3.1: RMSE, SD, SE Eq. (22), FERMSE, Welch Eq. (23))."""

from __future__ import annotations

import dataclasses
import math
import statistics

import numpy as np
import pytest
from scipy import stats

from control_core.metrics import (
    WelchResult,
    cohens_d,
    error_sd,
    fermse,
    relative,
    rmse,
    shape_error,
    summarize,
    tracking_errors,
    welch_one_tailed,
)


def _circle(radius: np.ndarray, center: tuple[float, float], theta: np.ndarray) -> np.ndarray:
    return np.column_stack([center[0] + radius * np.cos(theta), center[1] + radius * np.sin(theta)])


# --------------------------------------------------------------------------- tracking errors


def test_tracking_errors_are_euclidean_norms_2d_and_3d() -> None:
    p_d = np.zeros((3, 2))
    p = np.array([[0.003, 0.004], [0.0, -0.002], [-0.006, 0.008]])
    np.testing.assert_allclose(tracking_errors(p, p_d), [0.005, 0.002, 0.010], rtol=1e-12)

    p3 = np.array([[1.0, 2.0, 2.0], [0.0, 0.0, -7.0]])
    np.testing.assert_allclose(tracking_errors(p3, np.zeros((2, 3))), [3.0, 7.0], rtol=1e-12)


def test_rmse_of_constant_offset_equals_offset() -> None:
    theta = np.linspace(0.0, 2 * np.pi, 200)
    p_d = _circle(np.full_like(theta, 0.03), (0.01, -0.02), theta)
    p = p_d + np.array([0.003, -0.004])  # |offset| = 5 mm
    assert rmse(p, p_d) == pytest.approx(0.005, rel=1e-12)
    # a constant error has no dispersion
    assert error_sd(p, p_d) == pytest.approx(0.0, abs=1e-15)


def test_rmse_is_root_mean_square_of_norms() -> None:
    p_d = np.zeros((2, 2))
    p = np.array([[0.003, 0.0], [0.0, 0.004]])
    # sqrt((3^2 + 4^2) / 2) mm, not the mean (3.5 mm) nor per-axis RMSE
    assert rmse(p, p_d) == pytest.approx(math.sqrt(12.5) * 1e-3, rel=1e-12)


def test_error_sd_uses_ddof_1() -> None:
    p_d = np.zeros((4, 2))
    p = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0], [0.0, -4.0]]) * 1e-3  # norms 1, 2, 3, 4 mm
    # sample SD of [1,2,3,4] = sqrt(5/3) (population SD would be sqrt(5/4))
    assert error_sd(p, p_d) == pytest.approx(math.sqrt(5.0 / 3.0) * 1e-3, rel=1e-12)


# --------------------------------------------------------------------------- shape error, Eq. (22)


@pytest.mark.parametrize("center", [(0.0, 0.0), (0.012, -0.034)])
def test_shape_error_of_circle_with_radial_error_between_r_minus_a_and_r_plus_b(
    center: tuple[float, float],
) -> None:
    r, a, b = 0.02, 0.001, 0.0015
    theta = np.linspace(0.0, 2 * np.pi, 721)  # contains the extremes of sin(3 theta)
    radius = r - a + (a + b) * (1.0 + np.sin(3.0 * theta)) / 2.0
    assert radius.min() == pytest.approx(r - a, abs=1e-12)
    assert radius.max() == pytest.approx(r + b, abs=1e-12)
    p = _circle(radius, center, theta)
    assert shape_error(p, center) == pytest.approx(a + b, rel=1e-9)


def test_shape_error_of_perfect_circle_is_zero_but_offset_center_is_not() -> None:
    theta = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
    p = _circle(np.full_like(theta, 0.03), (0.0, 0.0), theta)
    assert shape_error(p, (0.0, 0.0)) == pytest.approx(0.0, abs=1e-15)
    # measured about a centre shifted by 2 mm: distances range over [28, 32] mm
    assert shape_error(p, (0.002, 0.0)) == pytest.approx(0.004, rel=1e-9)


def test_shape_error_3d() -> None:
    p = np.array([[0.01, 0.0, 0.1], [0.0, 0.02, 0.1], [-0.015, 0.0, 0.1]])
    assert shape_error(p, np.array([0.0, 0.0, 0.1])) == pytest.approx(0.01, rel=1e-12)


# --------------------------------------------------------------------------- relative, FERMSE


def test_relative_matches_paper_table_2() -> None:
    # Table 2, circular SMC: RMSE 1.275 mm -> 0.86 %, SD 0.575 mm -> 0.39 % of L = 0.148 m
    assert relative(1.275e-3, 0.148) == pytest.approx(100 * 1.275 / 148, rel=1e-12)
    assert round(relative(1.275e-3, 0.148), 2) == 0.86
    assert round(relative(0.575e-3, 0.148), 2) == 0.39


def test_fermse_per_tendon_pair() -> None:
    t = np.linspace(0.0, 1.0, 101)
    f_true = np.column_stack([np.sin(t), 0.5 * np.cos(t)])
    f_hat = f_true + np.array([0.09, -0.106])
    np.testing.assert_allclose(fermse(f_hat, f_true), [0.09, 0.106], rtol=1e-12)

    f_hat2 = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 3.0], [-1.0, 0.0]])
    np.testing.assert_allclose(fermse(f_hat2, np.zeros((4, 2))), [1.0, 1.5], rtol=1e-12)


# --------------------------------------------------------------------------- Welch t-test, Cohen's d


def test_welch_against_hand_computation() -> None:
    a = [1.0, 2.0, 3.0]  # mean 2, var 1
    b = [2.0, 4.0, 7.0, 9.0]  # mean 5.5, var 29/3
    se2 = 1.0 / 3.0 + (29.0 / 3.0) / 4.0  # = 2.75
    t_hand = (2.0 - 5.5) / math.sqrt(se2)
    df_hand = se2**2 / ((1.0 / 3.0) ** 2 / 2.0 + ((29.0 / 3.0) / 4.0) ** 2 / 3.0)
    p_hand = stats.t.cdf(t_hand, df_hand)  # lower tail: H1 mean_a < mean_b

    res = welch_one_tailed(a, b)
    assert res.t == pytest.approx(t_hand, rel=1e-12)
    assert res.t == pytest.approx(-2.1105794120, rel=1e-9)
    assert res.df == pytest.approx(df_hand, rel=1e-12)
    assert res.df == pytest.approx(3.7768786127, rel=1e-9)
    assert res.p_value == pytest.approx(p_hand, rel=1e-9)
    assert 0.05 < res.p_value < 0.06
    assert (res.n_a, res.n_b) == (3, 4)
    assert res.cohens_d == pytest.approx(-3.5 / math.sqrt(6.2), rel=1e-12)


def test_welch_against_statistics_module_unequal_sizes() -> None:
    a = [0.4, 0.7, 0.5, 0.9, 0.6, 0.3]
    b = [1.1, 0.8, 1.9, 1.4, 0.7, 2.2, 1.0, 1.6, 1.3]
    ma, mb = statistics.mean(a), statistics.mean(b)
    wa, wb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    t_hand = (ma - mb) / math.sqrt(wa + wb)
    df_hand = (wa + wb) ** 2 / (wa**2 / (len(a) - 1) + wb**2 / (len(b) - 1))

    res = welch_one_tailed(a, b)
    assert res.t == pytest.approx(t_hand, rel=1e-12)
    assert res.df == pytest.approx(df_hand, rel=1e-12)
    assert res.p_value == pytest.approx(stats.t.cdf(t_hand, df_hand), rel=1e-9)
    # Welch df is strictly below the pooled-variance df n_a + n_b - 2 here
    assert res.df < len(a) + len(b) - 2


def test_cohens_d_against_hand_computation() -> None:
    a = [1.0, 2.0, 3.0]
    b = [2.0, 4.0, 7.0, 9.0]
    # pooled var = (2*1 + 3*29/3) / 5 = 6.2; the unweighted (s_a^2+s_b^2)/2 would give 16/3
    assert cohens_d(a, b) == pytest.approx(-3.5 / math.sqrt(6.2), rel=1e-12)
    assert cohens_d(b, a) == pytest.approx(3.5 / math.sqrt(6.2), rel=1e-12)
    # equal spreads: d = mean difference / common SD
    assert cohens_d([0.0, 2.0], [10.0, 12.0]) == pytest.approx(-10.0 / math.sqrt(2.0), rel=1e-12)


def test_clear_improvement_is_significant_and_reverse_is_not() -> None:
    rng = np.random.default_rng(1234)
    afsmc = np.abs(rng.normal(0.6e-3, 0.3e-3, 800))
    smc = np.abs(rng.normal(1.3e-3, 0.6e-3, 900))
    better = welch_one_tailed(afsmc, smc)
    assert better.t < 0
    assert better.p_value < 1e-3
    assert better.cohens_d < -0.8
    assert str(better).count("p < 0.001") == 1

    worse = welch_one_tailed(smc, afsmc)
    assert worse.p_value > 0.5
    assert worse.t == pytest.approx(-better.t, rel=1e-12)
    assert worse.df == pytest.approx(better.df, rel=1e-12)
    assert worse.p_value == pytest.approx(1.0 - better.p_value, abs=1e-12)


def test_welch_result_str_like_paper_and_frozen() -> None:
    r = WelchResult(t=-63.03, df=8221.5, p_value=1e-200, cohens_d=-1.25, n_a=5000, n_b=5000)
    assert str(r) == "t(8221.5) = -63.03, p < 0.001, Cohen's d = -1.25"
    r2 = WelchResult(t=-2.1105, df=3.7769, p_value=0.05325, cohens_d=-1.4056, n_a=3, n_b=4)
    assert str(r2) == "t(3.8) = -2.11, p = 0.053, Cohen's d = -1.41"
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.t = 0.0  # type: ignore[misc]


# --------------------------------------------------------------------------- summarize


def test_summarize_circle_row_in_mm() -> None:
    L = 0.148
    theta = np.linspace(0.0, 2 * np.pi, 721)
    center = (0.01, 0.02)
    p_d = _circle(np.full_like(theta, 0.035), center, theta)
    # radial error of +1 mm on half the samples, -1 mm on the other half: |e| = 1 mm everywhere
    sign = np.where(np.arange(theta.size) % 2 == 0, 1.0, -1.0)
    p = _circle(0.035 + 0.001 * sign, center, theta)
    row = summarize(p, p_d, L, center=center)
    assert set(row) == {"rmse_mm", "sd_mm", "se_mm", "rmse_rel_pct", "sd_rel_pct"}
    assert row["rmse_mm"] == pytest.approx(1.0, rel=1e-9)
    assert row["sd_mm"] == pytest.approx(0.0, abs=1e-9)
    assert row["se_mm"] == pytest.approx(2.0, rel=1e-9)
    assert row["rmse_rel_pct"] == pytest.approx(100.0 * 0.001 / L, rel=1e-9)
    assert row["sd_rel_pct"] == pytest.approx(0.0, abs=1e-9)


def test_summarize_without_center_has_no_se() -> None:
    p_d = np.zeros((4, 2))
    p = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0], [0.0, -4.0]]) * 1e-3
    row = summarize(p, p_d, 0.2)
    assert row["se_mm"] is None
    assert row["rmse_mm"] == pytest.approx(math.sqrt(30.0 / 4.0), rel=1e-12)
    assert row["sd_mm"] == pytest.approx(math.sqrt(5.0 / 3.0), rel=1e-12)
    assert row["sd_rel_pct"] == pytest.approx(math.sqrt(5.0 / 3.0) * 1e-3 / 0.2 * 100, rel=1e-12)


# --------------------------------------------------------------------------- bad input


def test_nan_is_rejected_with_message() -> None:
    p = np.zeros((3, 2))
    p[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"p contains NaN"):
        tracking_errors(p, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"p_d contains NaN"):
        rmse(np.zeros((3, 2)), p)
    with pytest.raises(ValueError, match=r"p contains NaN"):
        shape_error(p, (0.0, 0.0))
    with pytest.raises(ValueError, match=r"errors_a contains NaN"):
        welch_one_tailed([1.0, np.nan, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"f_hat contains NaN"):
        fermse(np.array([[np.nan, 0.0]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"length must be finite"):
        relative(1.0, float("nan"))


def test_shape_problems_are_rejected_with_message() -> None:
    with pytest.raises(ValueError, match=r"shape mismatch"):
        tracking_errors(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"shape mismatch"):
        error_sd(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(N, 2\) or \(N, 3\)"):
        rmse(np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"\(N, 2\) or \(N, 3\)"):
        rmse(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"center must have shape \(2,\)"):
        shape_error(np.zeros((3, 2)), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"shape mismatch"):
        fermse(np.zeros((3, 2)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"length must be positive"):
        relative(1.0, 0.0)


def test_too_few_samples_are_rejected_with_message() -> None:
    with pytest.raises(ValueError, match=r"errors_a needs at least 2 samples, got 1"):
        welch_one_tailed([1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"errors_b needs at least 2 samples, got 0"):
        welch_one_tailed([1.0, 2.0], [])
    with pytest.raises(ValueError, match=r"at least 2 samples"):
        cohens_d([1.0, 2.0], [3.0])
    with pytest.raises(ValueError, match=r"error_sd needs at least 2 samples"):
        error_sd(np.zeros((1, 2)), np.ones((1, 2)))
    with pytest.raises(ValueError, match=r"no samples"):
        rmse(np.zeros((0, 2)), np.zeros((0, 2)))


def test_zero_variance_is_rejected_with_message() -> None:
    with pytest.raises(ValueError, match=r"zero variance"):
        welch_one_tailed([1.0, 1.0, 1.0], [2.0, 2.0])
    with pytest.raises(ValueError, match=r"zero variance"):
        cohens_d([1.0, 1.0], [2.0, 2.0])


def test_seed_interval_is_the_student_t_interval_of_the_mean():
    from control_core.metrics import seed_interval

    values = [1.0, 2.0, 3.0, 4.0]
    interval = seed_interval(values)
    half = stats.t.ppf(0.975, 3) * np.std(values, ddof=1) / 2.0
    assert (interval.mean, interval.n) == (2.5, 4)
    assert interval.low == pytest.approx(2.5 - half) and interval.high == pytest.approx(2.5 + half)
    with pytest.raises(ValueError):
        seed_interval([1.0])  # one seed has no spread


def test_proportion_interval_is_wilsons_and_stays_inside_0_1():
    from control_core.metrics import proportion_interval

    low, high = proportion_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(0.7225, abs=1e-4)  # Wilson, z = 1.96
    low, high = proportion_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = proportion_interval(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-4) and high == pytest.approx(0.7634, abs=1e-4)
    with pytest.raises(ValueError):
        proportion_interval(3, 2)
