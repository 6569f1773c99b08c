"""Residual diagnostics: ACF, Ljung-Box, prewhitened CCF and the whiteness report.

Hand checks on tiny series, then seeded Monte Carlo checks of the false-positive rate (against a
binomial 99.9 % interval) and of the power of each test.
"""

from fractions import Fraction

import numpy as np
import pytest
from scipy import signal, stats

from control_core.residuals import (ARFilter, acf_band, ar_order_aic, autocorrelation, ccf_band,
                                    cross_correlation, ljung_box, pair_counts, prewhiten,
                                    whiteness_report)

ALPHA = 0.05
M = 20  # default max_lag of the report
TESTS = 2 * M + 1  # CCF lags -M..M under the Bonferroni rule
N = 1000
Z975 = stats.norm.ppf(0.975)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([20240611, *key])


def _ar1(rng: np.random.Generator, phi: float, n: int, burn: int = 500) -> np.ndarray:
    # burn-in so the series starts in its stationary distribution
    return signal.lfilter([1.0], [1.0, -phi], rng.standard_normal(n + burn))[burn:]


def _within_binomial(count: int, trials: int, p: float) -> bool:
    lo, hi = stats.binom.interval(0.999, trials, p)
    return lo <= count <= hi


# --------------------------------------------------------------------------- hand checks


def test_acf_gap_free_by_hand():
    # d = [-2.5, -1.5, -0.5, 0.5, 1.5, 2.5], sum d^2 = 17.5, lag sums 8.75 and 1.0
    np.testing.assert_allclose(autocorrelation([1, 2, 3, 4, 5, 6], 2), [1.0, 0.5, 2.0 / 35.0],
                               rtol=1e-14)


def test_ljung_box_by_hand_and_chi2_p_value():
    # Q = n (n + 2) sum r_k^2 / (n - k) = 6 * 8 * (0.5^2 / 5 + (2/35)^2 / 4)
    q_hand = 48.0 * (0.25 / 5.0 + (2.0 / 35.0) ** 2 / 4.0)
    res = ljung_box([1, 2, 3, 4, 5, 6], 2)
    assert res.q == pytest.approx(q_hand, rel=1e-13)
    assert res.df == 2 and res.n == 6
    assert res.p_value == pytest.approx(stats.chi2.sf(q_hand, 2), rel=1e-12)
    res1 = ljung_box([1, 2, 3, 4, 5, 6], 2, fitted_params=1)
    assert res1.df == 1 and res1.p_value == pytest.approx(stats.chi2.sf(q_hand, 1), rel=1e-12)


def test_ljung_box_exact_rational_irregular_series():
    x = [2, -1, 3, 0, 1, 4, -2, 5]
    n, h = len(x), 3
    mean = Fraction(sum(x), n)
    d = [Fraction(v) - mean for v in x]
    c0 = sum(v * v for v in d)
    r = [sum(d[t] * d[t + k] for t in range(n - k)) / c0 for k in range(h + 1)]
    q = n * (n + 2) * sum(r[k] ** 2 / (n - k) for k in range(1, h + 1))
    np.testing.assert_allclose(autocorrelation(x, h), [float(v) for v in r], rtol=1e-13)
    assert ljung_box(x, h).q == pytest.approx(float(q), rel=1e-13)


def test_acf_with_gap_uses_only_valid_pairs():
    x = np.array([1.0, 4.0, np.nan, 2.0, 5.0, 3.0])
    # valid mean 3, d = [-2, 1, _, -1, 2, 0], sum d^2 = 10
    # lag 1 pairs (0,1) (3,4) (4,5): -2 - 2 + 0 = -4; lag 2 (1,3) (3,5): -1; lag 3 (0,3) (1,4): 4
    r = autocorrelation(x, 3)
    np.testing.assert_allclose(r, [1.0, -0.4, -0.1, 0.4], rtol=1e-14)
    np.testing.assert_array_equal(pair_counts(~np.isnan(x), 3), [5, 3, 2, 2])
    # the same as the gap-free series with the gap filled by the valid mean ...
    np.testing.assert_allclose(autocorrelation([1, 4, 3, 2, 5, 3], 3), r, rtol=1e-14)
    # ... and as masking a real value out instead of writing NaN
    y = x.copy()
    y[2] = 100.0
    np.testing.assert_allclose(autocorrelation(y, 3, valid=~np.isnan(x)), r, rtol=1e-14)
    # Ljung-Box with gaps uses the pair counts: 5 * 7 * (0.16/3 + 0.01/2 + 0.16/2)
    assert ljung_box(x, 3).q == pytest.approx(35.0 * (0.16 / 3 + 0.01 / 2 + 0.16 / 2), rel=1e-13)
    assert ljung_box(x, 3).n == 5


def test_acf_bands_white_and_bartlett():
    np.testing.assert_allclose(acf_band(100, 3), [0.0, Z975 / 10, Z975 / 10, Z975 / 10], rtol=1e-12)
    assert acf_band(400, 1)[1] == pytest.approx(1.959964 / 20, rel=1e-6)
    # Bartlett: var r_k = (1 + 2 sum_{j<k} r_j^2) / n
    bart = acf_band(100, 3, acf=[1.0, 0.5, 0.2])
    np.testing.assert_allclose(bart, Z975 / 10 * np.sqrt([0.0, 1.0, 1.5, 1.58]), rtol=1e-12)
    assert ccf_band(100) == pytest.approx(Z975 / 10, rel=1e-12)
    assert ccf_band(100, ALPHA / TESTS) == pytest.approx(
        stats.norm.ppf(1 - ALPHA / (2 * TESTS)) / 10, rel=1e-12)


def test_cross_correlation_by_hand_and_lag_sign():
    u = np.zeros(8)
    u[0] = 1.0
    x = np.roll(u, 2)  # x_t = u_{t-2}: u leads x by 2 samples
    lags, ccf = cross_correlation(x, u, 3)
    np.testing.assert_array_equal(lags, [-3, -2, -1, 0, 1, 2, 3])
    # du = dx = 7/8 at the spike, -1/8 elsewhere; sum of squares 7/8
    assert ccf[lags == 2][0] == pytest.approx(27 / 28, rel=1e-14)
    assert ccf[lags == 0][0] == pytest.approx(-1 / 7, rel=1e-14)
    assert lags[np.argmax(ccf)] == 2
    # swapping the series mirrors the lags
    _, back = cross_correlation(u, x, 3)
    np.testing.assert_allclose(back, ccf[::-1], rtol=1e-14)


def test_prewhiten_yule_walker_and_filter():
    u = _ar1(_rng(1), 0.7, 300) + 0.3 * np.sin(np.arange(300) / 5.0)
    r = autocorrelation(u, 2)
    assert prewhiten(u, 1).ar[0] == pytest.approx(r[1], rel=1e-12)  # AR(1): phi = r_1
    phi2 = np.linalg.solve([[1.0, r[1]], [r[1], 1.0]], r[1:3])
    np.testing.assert_allclose(prewhiten(u, 2).ar, phi2, rtol=1e-10)
    # e_t = x_t - 0.5 x_{t-1}; NaN where the window holds a gap or no history
    f = ARFilter(ar=np.array([0.5]), innovation_variance=1.0)
    np.testing.assert_allclose(f.apply([1.0, 2.0, np.nan, 4.0, 5.0, 6.0]),
                               [np.nan, 1.5, np.nan, np.nan, 3.0, 3.5])
    assert prewhiten(u, 0).order == 0


def test_prewhiten_recovers_ar1_and_whitens():
    u = _ar1(_rng(2), 0.9, 20000)
    f = prewhiten(u, 1)
    assert f.ar[0] == pytest.approx(0.9, abs=0.015)  # SE sqrt((1 - phi^2)/n) = 0.003
    assert f.innovation_variance == pytest.approx(1.0, rel=0.05)
    assert ar_order_aic(u, 10) >= 1
    assert ljung_box(u, 20).p_value < 1e-10
    assert ljung_box(f.apply(u), 20).p_value > 1e-3


# --------------------------------------------------------------------------- false positives


@pytest.fixture(scope="module")
def null_reports():
    """400 white residuals of n = 1000, each with one white input independent of it."""
    out = []
    for seed in range(400):
        g = _rng(10, seed)
        out.append(whiteness_report(g.standard_normal(N), {"u": g.standard_normal(N)}))
    return out


def test_white_false_positive_rate(null_reports):
    count = sum(not r.white for r in null_reports)
    assert _within_binomial(count, 400, ALPHA), count


def test_explained_by_noise_false_positive_rate(null_reports):
    # each test runs at alpha: Ljung-Box rejects with ~alpha, the Bonferroni CCF rule with
    # 1 - (1 - alpha/41)^41 = 0.0488; independent under H0, so 1 - 0.95 * 0.9512 = 0.0963
    p_ccf = 1 - (1 - ALPHA / TESTS) ** TESTS
    expected = 1 - (1 - ALPHA) * (1 - p_ccf)
    assert expected == pytest.approx(0.0963, abs=5e-4)
    count = sum(not r.explained_by_noise for r in null_reports)
    assert _within_binomial(count, 400, expected), count
    dependent = sum(not r.cross["u"].independent for r in null_reports)
    assert _within_binomial(dependent, 400, p_ccf), dependent
    # the verdict is exactly the conjunction
    assert all(r.explained_by_noise == (r.white and r.cross["u"].independent) for r in null_reports)


def test_false_positive_rate_with_gaps():
    count = 0
    for seed in range(200):
        g = _rng(11, seed)
        x = g.standard_normal(N)
        x[g.random(N) < 0.10] = np.nan
        count += not whiteness_report(x, {}).white
    assert _within_binomial(count, 200, ALPHA), count


# --------------------------------------------------------------------------- power


def test_power_ar1_residual():
    detected = sum(not whiteness_report(_ar1(_rng(20, s), 0.3, N), {}).white for s in range(100))
    assert detected > 95


def test_power_lagged_input_and_its_lag():
    lag, hits = 3, 0
    for seed in range(100):
        g = _rng(21, seed)
        u_full = _ar1(g, 0.9, N + lag)
        u = u_full[lag:]
        x = g.standard_normal(N) + 0.3 * u_full[:N]  # x_t = e_t + 0.3 u_{t-lag}
        c = whiteness_report(x, {"u": u}).cross["u"]
        hits += (not c.independent) and c.lag_of_max == lag
    assert hits > 95


def test_prewhitening_keeps_the_level_where_the_raw_band_fails():
    # two independent autocorrelated series: the raw CCF band is far too narrow (spurious
    # correlation, var r_k ~ (1/n) sum rho_xx rho_uu = 12.8/n here); prewhitening fixes it
    thr = ccf_band(N, ALPHA / TESTS)
    raw = prew = raw_white = prew_white = 0
    trials = 150
    for seed in range(trials):
        g = _rng(22, seed)
        u = _ar1(g, 0.95, N)
        x = _ar1(g, 0.9, N)
        raw += np.max(np.abs(cross_correlation(x, u, M)[1])) > thr
        prew += not whiteness_report(x, {"u": u}).cross["u"].independent
        # a white residual: the raw band is valid already (one series white), and stays so
        w = g.standard_normal(N)
        raw_white += np.max(np.abs(cross_correlation(w, u, M)[1])) > thr
        prew_white += not whiteness_report(w, {"u": u}).cross["u"].independent
    p_ccf = 1 - (1 - ALPHA / TESTS) ** TESTS
    hi = stats.binom.interval(0.999, trials, p_ccf)[1]
    assert raw > 0.5 * trials  # measured ~0.76
    assert prew <= hi and raw_white <= hi and prew_white <= hi, (prew, raw_white, prew_white)


# --------------------------------------------------------------------------- report contents


def test_report_with_gaps_is_valid_and_consistent():
    g = _rng(30)
    x = g.standard_normal(N)
    gaps = g.random(N) < 0.10
    x[gaps] = np.nan
    u = g.standard_normal(N)
    rep = whiteness_report(x, {"u1": u}, dt=0.002)
    assert rep.n == N - gaps.sum() and rep.n_total == N and rep.ljung_box.n == rep.n
    assert np.isfinite(rep.ljung_box.q) and 0.0 < rep.ljung_box.p_value <= 1.0
    np.testing.assert_allclose(rep.acf, autocorrelation(x, M))
    np.testing.assert_allclose(rep.acf_band, acf_band(int(rep.n), M))
    assert rep.fraction_outside_band == pytest.approx(np.mean(np.abs(rep.acf[1:]) > rep.acf_band[1:]))
    c = rep.cross["u1"]
    assert np.all(np.isfinite(c.ccf)) and c.max_abs == pytest.approx(np.max(np.abs(c.ccf)))
    assert c.max_abs == pytest.approx(abs(c.ccf[c.lags == c.lag_of_max][0]))
    assert c.independent == (c.max_abs <= c.band_bonferroni)
    assert rep.explained_by_noise == (rep.white and c.independent)
    text = rep.summary()
    assert f"n = {rep.n} valid of {N}" in text and "u1" in text
    assert f"({c.lag_of_max * 0.002:.4g} s)" in text


def test_summary_names_a_failure():
    g = _rng(31)
    u_full = _ar1(g, 0.9, N + 5)
    x = _ar1(g, 0.3, N) + 0.3 * u_full[:N]
    rep = whiteness_report(x, {"tension": u_full[5:]})
    assert not rep.white and not rep.explained_by_noise
    assert rep.cross["tension"].lag_of_max == 5
    text = rep.summary()
    assert "NOT white" in text and "DEPENDENT" in text and "NOT explained by noise" in text


# --------------------------------------------------------------------------- bad inputs


def _white(n=N, seed=40):
    return _rng(seed).standard_normal(n)


@pytest.mark.parametrize("call, message", [
    (lambda: whiteness_report(_white(79), {}), "residual too short: 79 valid samples"),
    (lambda: whiteness_report(_white(29), {}, max_lag=2), "need at least max(30"),
    (lambda: whiteness_report(np.r_[_white(50), np.full(950, np.nan)], {}), "residual too short: 50 valid"),
    (lambda: whiteness_report(_white(), {"u": _white(999)}), "input 'u' has length 999"),
    (lambda: whiteness_report(np.full(N, np.nan), {}), "residual has no valid samples"),
    (lambda: whiteness_report(_white(), {"u": np.full(N, np.nan)}), "input 'u' has no valid"),
    (lambda: whiteness_report(np.full(N, 0.1), {}), "residual has zero variance"),
    (lambda: whiteness_report(_white(), {"u": np.ones(N)}), "input 'u' has zero variance"),
    (lambda: whiteness_report(np.r_[_white(999), np.inf], {}), "residual contains inf"),
    (lambda: whiteness_report(_white().reshape(2, -1), {}), "residual must be a 1-D array"),
    (lambda: whiteness_report(_white(), {}, alpha=1.5), "alpha must lie in (0, 1)"),
    (lambda: whiteness_report(_white(), {}, max_lag=0), "max_lag must be >= 1"),
    (lambda: whiteness_report(_white(), {}, dt=-1.0), "dt must be a positive"),
    (lambda: whiteness_report(_white(), {}, valid=np.ones(N)), "must be boolean"),
    (lambda: ljung_box(_white(), 5, fitted_params=5), "degrees of freedom"),
    (lambda: autocorrelation(_white(10), 10), "max_lag 10 must be smaller"),
    (lambda: autocorrelation(_white(), 2.5), "max_lag must be an integer"),
    (lambda: cross_correlation(_white(), _white(10), 3), "x has length 1000, u has length 10"),
    (lambda: prewhiten(np.full(50, 2.0), 1), "u has zero variance"),
    (lambda: acf_band(100, 3, acf=[1.0, 0.5]), "acf must be 1-D with at least max_lag"),
])
def test_bad_inputs_raise_a_named_error(call, message):
    with pytest.raises(ValueError) as info:
        call()
    assert message in str(info.value)
