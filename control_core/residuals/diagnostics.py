"""Is a model residual explained by noise? Whiteness and independence from the inputs.

Box-Jenkins diagnostic checking (Box, Jenkins, Reinsel & Ljung, *Time Series Analysis*, 5th ed.,
ch. 8 and 12): a residual that a model leaves is "only noise" if it is (a) white, tested with the
sample autocorrelation and the Ljung-Box portmanteau (Ljung & Box 1978), and (b) uncorrelated with
every input at every lag, tested with the sample cross-correlation after prewhitening the input.

Missing samples
---------------
A residual may contain NaN where a sensor gave no sample (an empty ``x, y`` in a ``tdcr-run/1``
log). Every function treats NaN as *missing* (``±inf`` is rejected as a bug) and also accepts an
optional boolean ``valid`` mask (True = usable); a sample is used only if it is finite and valid.
The rule is the same everywhere:

* the mean is taken over the valid samples only, ``n0`` of them;
* a lag-``k`` product enters only if *both* samples of the pair are valid; ``n_k`` counts those
  pairs (:func:`pair_counts`);
* sums are *not* rescaled per lag, which is the Box-Jenkins biased estimator with the missing
  deviations set to zero. So the estimate of a gapped series equals the estimate of the gap-free
  series obtained by filling each gap with the valid mean, the autocorrelation sequence stays
  positive semi-definite (Yule-Walker on it gives a stable AR filter), and with no gaps every
  formula reduces to the textbook one (``n_k = n - k``).

Under the white-noise hypothesis this estimator has ``var r_k ~= n_k / n0**2 <= 1 / n0``, so the
usual band ``z / sqrt(n0)`` stays valid (conservative with gaps) and the Ljung-Box weights use the
per-lag ``n_k`` in place of ``n - k``.

Independence test (chosen: Bonferroni on the prewhitened CCF)
--------------------------------------------------------------
For each input ``u`` an AR(p) model is fitted to ``u`` (Yule-Walker, order by AIC), its filter is
applied to both ``u`` and the residual (Box-Jenkins prewhitening), and the 2M+1 cross-correlations
at lags ``-M..M`` are compared with the Bonferroni band ``z_{1 - alpha/(2(2M+1))} / sqrt(n)``.
Why not Haugh's portmanteau ``S = n sum r_k**2 ~ chi2(2M+1)``: its chi-square law needs *both*
series white, because with only the input prewhitened the cross-correlations at different lags
are correlated through the residual's own autocorrelation (``cov(r_k, r_j) ~= rho_xx(j-k) / n``),
which inflates the false-alarm rate exactly when the residual is coloured - the case a model check
meets most. The Bonferroni test needs only the marginal ``r_k ~ N(0, 1/n)``, which holds whenever
one series is white whatever the other is, so its level is kept; it also points at one lag.
Under the null its false-alarm rate per input is ``1 - (1 - alpha/(2M+1))**(2M+1) <= alpha``
(0.0488 at alpha 0.05, M 20). Each test runs at ``alpha``, so for a white residual independent of
``m`` inputs ``explained_by_noise`` is False with probability ``~= 1 - (1-alpha)(1-0.0488)**m``
(0.096 for one input).

The linear CCF sees only linear dependence: a residual driven by ``sign(dq)`` (friction) of a
zero-mean velocity may be uncorrelated with ``dq`` yet dependent on it; pass such features as inputs.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, signal, stats

__all__ = [
    "ARFilter",
    "CrossResult",
    "LjungBoxResult",
    "WhitenessReport",
    "acf_band",
    "ar_order_aic",
    "autocorrelation",
    "ccf_band",
    "cross_correlation",
    "ljung_box",
    "pair_counts",
    "prewhiten",
    "whiteness_report",
]

_MIN_SAMPLES = 30  # below this the chi-square / normal approximations are not trusted
_SAMPLES_PER_LAG = 4  # Box & Jenkins: use no more than n/4 lags


# --------------------------------------------------------------------------- validation helpers


def _integer(value: object, name: str, minimum: int) -> int:
    """``value`` as an int >= ``minimum``; bools and non-integral numbers are refused."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        v = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def _alpha(alpha: float) -> float:
    a = float(alpha)
    if not 0.0 < a < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    return a


def _series(x: ArrayLike, name: str, valid: ArrayLike | None = None
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Return ``(values, mask)``: a 1-D float array and its usable-sample mask (finite and valid)."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of samples, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} is empty")
    inf = np.isinf(a)
    if inf.any():
        # NaN means "no sample"; an infinity is a computation error upstream, never a gap
        raise ValueError(f"{name} contains inf (first at sample {int(np.argmax(inf))})")
    mask = ~np.isnan(a)
    if valid is not None:
        v = np.asarray(valid)
        if v.dtype != np.bool_:
            raise ValueError(f"valid mask for {name} must be boolean, got dtype {v.dtype}")
        if v.shape != a.shape:
            raise ValueError(f"valid mask for {name} has shape {v.shape}, {name} has shape {a.shape}")
        mask = mask & v
    if not mask.any():
        raise ValueError(f"{name} has no valid samples (all NaN or masked out)")
    return a, mask


def _deviations(a: NDArray[np.float64], mask: NDArray[np.bool_], name: str
                ) -> tuple[NDArray[np.float64], float]:
    """Deviations from the valid mean, zero where missing, and their sum of squares."""
    vals = a[mask]
    if np.ptp(vals) == 0.0:
        raise ValueError(f"{name} has zero variance (all {vals.size} valid samples equal {vals[0]:g})")
    d = np.where(mask, a - vals.mean(), 0.0)
    return d, float(d @ d)


def _lag_sum(d_lead: NDArray[np.float64], d_lag: NDArray[np.float64], k: int) -> float:
    """``sum_t d_lead[t + k] * d_lag[t]`` over the overlap (any sign of k)."""
    n = d_lead.size
    if k >= 0:
        return float(d_lead[k:] @ d_lag[: n - k])
    return float(d_lead[: n + k] @ d_lag[-k:])


# --------------------------------------------------------------------------- autocorrelation


def pair_counts(valid: ArrayLike, max_lag: int) -> NDArray[np.int64]:
    """Number of lag-k pairs with both samples valid, ``n_k = sum_t v_t v_{t+k}``, k = 0..max_lag.

    With no gaps ``n_k = n - k``; ``n_0`` is the number of valid samples.
    """
    v = np.asarray(valid)
    if v.ndim != 1 or v.dtype != np.bool_:
        raise ValueError(f"valid must be a 1-D boolean array, got shape {v.shape} dtype {v.dtype}")
    m = _integer(max_lag, "max_lag", 0)
    if m >= v.size:
        raise ValueError(f"max_lag {m} must be smaller than the series length {v.size}")
    vi = v.astype(np.int64)
    return np.array([int(vi[k:] @ vi[: v.size - k]) for k in range(m + 1)], dtype=np.int64)


def autocorrelation(x: ArrayLike, max_lag: int, *, valid: ArrayLike | None = None
                    ) -> NDArray[np.float64]:
    """Sample autocorrelation ``r_k``, k = 0..max_lag, biased (Box & Jenkins eq. 2.1.12).

    ``r_k = sum_t d_t d_{t+k} / sum_t d_t**2`` with ``d_t = x_t - mean(x)``, so ``r_0 = 1``.
    NaN or ``valid == False`` samples are missing: the mean is over valid samples and a product
    enters only if both samples are valid (see the module notes; counts from :func:`pair_counts`).
    """
    a, mask = _series(x, "x", valid)
    m = _integer(max_lag, "max_lag", 0)
    if m >= a.size:
        raise ValueError(f"max_lag {m} must be smaller than the series length {a.size}")
    d, ss = _deviations(a, mask, "x")
    return np.array([_lag_sum(d, d, k) for k in range(m + 1)]) / ss


def acf_band(n: int, max_lag: int, alpha: float = 0.05, acf: ArrayLike | None = None
             ) -> NDArray[np.float64]:
    """Two-sided (1 - alpha) half-width of the sample ACF per lag, k = 0..max_lag.

    Without ``acf``: white-noise band ``z_{1-alpha/2} / sqrt(n)`` (1.96/sqrt(n) at alpha 0.05).
    With ``acf`` (r_0..r_{max_lag-1} at least): Bartlett's formula for an MA(k-1) process,
    ``z_{1-alpha/2} * sqrt((1 + 2 sum_{j<k} r_j**2) / n)`` (Box & Jenkins eq. 2.1.15), the band
    that plots use to judge each lag given the earlier ones. ``band[0] = 0``: ``r_0 = 1`` exactly.
    """
    nn = _integer(n, "n", 1)
    m = _integer(max_lag, "max_lag", 0)
    z = float(stats.norm.ppf(1.0 - _alpha(alpha) / 2.0))
    var = np.ones(m + 1)
    if acf is not None:
        r = np.asarray(acf, dtype=float)
        if r.ndim != 1 or r.size < m:
            raise ValueError(f"acf must be 1-D with at least max_lag = {m} values, got shape {r.shape}")
        if not np.all(np.isfinite(r[:m])):
            raise ValueError("acf contains NaN or inf")
        # cumulative sum_{j=1}^{k-1} r_j^2 for k = 1..m
        s = np.concatenate(([0.0], np.cumsum(r[1:m] ** 2)))
        var[1:] = 1.0 + 2.0 * s
    band = z * np.sqrt(var / nn)
    band[0] = 0.0
    return band


@dataclass(frozen=True)
class LjungBoxResult:
    """Ljung-Box portmanteau: statistic ``q``, degrees of freedom ``df``, ``p_value``."""

    q: float
    df: int
    p_value: float
    lags: int
    n: int  # valid samples used


def ljung_box(x: ArrayLike, lags: int, fitted_params: int = 0, *, valid: ArrayLike | None = None
              ) -> LjungBoxResult:
    """Ljung-Box test of whiteness (Ljung & Box 1978, Biometrika 65, 297-303).

    ``Q = n (n + 2) sum_{k=1}^{h} r_k**2 / (n - k)`` ~ chi2(h - fitted_params) for a white series;
    ``p = chi2.sf(Q, df)``. ``fitted_params`` is the number of ARMA parameters estimated from the
    series itself (0 for a residual of a physical model). With gaps ``n`` is the number of valid
    samples and ``n - k`` becomes the pair count ``n_k``, since ``var r_k ~= n_k / (n (n + 2))``.
    """
    a, mask = _series(x, "x", valid)
    h = _integer(lags, "lags", 1)
    p = _integer(fitted_params, "fitted_params", 0)
    df = h - p
    if df < 1:
        raise ValueError(f"degrees of freedom lags - fitted_params = {h} - {p} = {df} must be >= 1")
    r = autocorrelation(a, h, valid=mask)
    nk = pair_counts(mask, h)
    if np.any(nk[1:] == 0):
        k = int(np.argmax(nk[1:] == 0)) + 1
        raise ValueError(f"no pair of valid samples at lag {k}; too many gaps for {h} lags")
    n0 = int(nk[0])
    q = float(n0 * (n0 + 2) * np.sum(r[1:] ** 2 / nk[1:]))
    return LjungBoxResult(q=q, df=df, p_value=float(stats.chi2.sf(q, df)), lags=h, n=n0)


# --------------------------------------------------------------------------- cross-correlation


def cross_correlation(x: ArrayLike, u: ArrayLike, max_lag: int, *,
                      valid_x: ArrayLike | None = None, valid_u: ArrayLike | None = None
                      ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Sample cross-correlation ``r_xu(k)`` for k = -max_lag..max_lag (Box & Jenkins eq. 12.1.4).

    ``r_xu(k) = sum_t dx_{t+k} du_t / sqrt(sum dx_t**2 sum du_t**2)``, both demeaned: a positive
    lag means ``u`` leads ``x`` by k samples (an input acting on the residual later peaks at k > 0).
    Missing samples as in :func:`autocorrelation` (each series' own mean and sum of squares; a
    product enters only if both samples are valid).

    The white-noise band :func:`ccf_band` ``z / sqrt(n)`` is valid only if at least one of the two
    series is white: by Bartlett's formula ``var r_xu(k) ~= (1/n) sum_j rho_xx(j) rho_uu(j)``, which
    for two autocorrelated series is much larger than 1/n (spurious correlation). Filter both with
    :func:`prewhiten` of the input first.
    """
    a, ma = _series(x, "x", valid_x)
    b, mb = _series(u, "u", valid_u)
    if a.size != b.size:
        raise ValueError(f"x has length {a.size}, u has length {b.size}; they must match")
    m = _integer(max_lag, "max_lag", 0)
    if m >= a.size:
        raise ValueError(f"max_lag {m} must be smaller than the series length {a.size}")
    dx, sx = _deviations(a, ma, "x")
    du, su = _deviations(b, mb, "u")
    lags = np.arange(-m, m + 1, dtype=np.int64)
    ccf = np.array([_lag_sum(dx, du, int(k)) for k in lags]) / math.sqrt(sx * su)
    return lags, ccf


def ccf_band(n: int, alpha: float = 0.05) -> float:
    """Pointwise two-sided (1 - alpha) half-width ``z_{1-alpha/2} / sqrt(n)`` of a CCF lag.

    Valid only if at least one series is white (Box & Jenkins sec. 12.1.3); pass
    ``alpha / (2M + 1)`` for the Bonferroni band over lags -M..M.
    """
    nn = _integer(n, "n", 1)
    return float(stats.norm.ppf(1.0 - _alpha(alpha) / 2.0) / math.sqrt(nn))


@dataclass(frozen=True, eq=False)
class ARFilter:
    """Prewhitening filter ``e_t = u_t - sum_{j=1}^{p} ar[j-1] u_{t-j}`` of a fitted AR(p) model."""

    ar: NDArray[np.float64]  # phi_1..phi_p
    innovation_variance: float

    @property
    def order(self) -> int:
        return int(self.ar.size)

    @property
    def coefficients(self) -> NDArray[np.float64]:
        """FIR numerator ``[1, -phi_1, ..., -phi_p]`` (for ``scipy.signal.lfilter(b, 1, x)``)."""
        return np.concatenate(([1.0], -np.asarray(self.ar, dtype=float)))

    def apply(self, x: ArrayLike, *, valid: ArrayLike | None = None) -> NDArray[np.float64]:
        """Filter ``x``; the output is NaN where any of its p + 1 input samples is missing.

        The first p outputs have no history and are NaN too, so no start-up transient leaks in.
        """
        a, mask = _series(x, "x", valid)
        p = self.order
        y = signal.lfilter(self.coefficients, [1.0], np.where(mask, a, 0.0))
        # an output is usable only if its whole window of p + 1 inputs is valid
        missing = np.convolve((~mask).astype(np.int64), np.ones(p + 1, dtype=np.int64))[: a.size]
        ok = missing == 0
        ok[:p] = False
        return np.where(ok, y, np.nan)


def _yule_walker(r: NDArray[np.float64], c0: float, order: int) -> ARFilter:
    """Yule-Walker AR(order) from the autocorrelation ``r`` (B&J eq. 3.2.31)."""
    if order == 0:
        return ARFilter(ar=np.zeros(0), innovation_variance=c0)
    phi = np.asarray(linalg.solve_toeplitz(r[:order], r[1: order + 1]), dtype=float)
    # sigma^2 = c0 (1 - sum phi_j r_j); clip at 0 against rounding for a near-deterministic series
    var = max(c0 * (1.0 - float(phi @ r[1: order + 1])), 0.0)
    return ARFilter(ar=phi, innovation_variance=var)


def prewhiten(u: ArrayLike, order: int, *, valid: ArrayLike | None = None) -> ARFilter:
    """Fit AR(order) to the input ``u`` by Yule-Walker and return its prewhitening filter.

    Solves the Toeplitz system ``R phi = (r_1..r_p)`` (``scipy.linalg.solve_toeplitz``) on the
    biased, gap-aware ACF, which is positive definite, so the AR polynomial is stable. Apply the
    *same* filter to the input and to the residual (``f.apply(u)``, ``f.apply(x)``): the filtered
    input is white, so the CCF band ``z / sqrt(n)`` holds (Box & Jenkins sec. 12.2).
    """
    a, mask = _series(u, "u", valid)
    p = _integer(order, "order", 0)
    n0 = int(mask.sum())
    if p >= n0:
        raise ValueError(f"AR order {p} needs more than {p} valid samples, u has {n0}")
    _, ss = _deviations(a, mask, "u")
    return _yule_walker(autocorrelation(a, p, valid=mask), ss / n0, p)


def ar_order_aic(u: ArrayLike, max_order: int, *, valid: ArrayLike | None = None) -> int:
    """AR order p in 0..max_order minimising Akaike's ``AIC(p) = n ln sigma_p**2 + 2 p``.

    ``sigma_p**2`` is the Yule-Walker innovation variance; ties go to the smaller order.
    """
    a, mask = _series(u, "u", valid)
    pmax = _integer(max_order, "max_order", 0)
    n0 = int(mask.sum())
    if pmax >= n0:
        raise ValueError(f"max_order {pmax} needs more than {pmax} valid samples, u has {n0}")
    _, ss = _deviations(a, mask, "u")
    r = autocorrelation(a, pmax, valid=mask)
    best, best_aic = 0, math.inf
    for p in range(pmax + 1):
        var = _yule_walker(r, ss / n0, p).innovation_variance
        if var <= 0.0:  # a perfectly predictable input: this order already whitens it
            return p
        aic = n0 * math.log(var) + 2.0 * p
        if aic < best_aic - 1e-12:
            best, best_aic = p, aic
    return best


# --------------------------------------------------------------------------- the report


@dataclass(frozen=True, eq=False)
class CrossResult:
    """Independence of the residual from one input, judged on the prewhitened CCF.

    ``ccf`` is the prewhitened cross-correlation at ``lags`` (positive: input leads); ``band`` the
    pointwise (1 - alpha) half-width for plots; ``band_bonferroni`` the decision threshold;
    ``p_value`` the Bonferroni-adjusted p of the largest |ccf|; ``independent = p_value >= alpha``.
    """

    lags: NDArray[np.int64]
    ccf: NDArray[np.float64]
    band: float
    max_abs: float
    lag_of_max: int
    p_value: float
    independent: bool
    band_bonferroni: float
    prewhiten_order: int
    n: int  # sample count behind the band
    ccf_raw: NDArray[np.float64]  # before prewhitening, for plots only (band not valid for it)


@dataclass(frozen=True, eq=False)
class WhitenessReport:
    """Whiteness of a residual and its independence from each input (Box & Jenkins ch. 8, 12).

    ``white`` is ``ljung_box.p_value >= alpha``; ``explained_by_noise`` is ``white`` and
    ``independent`` for every input. ``acf_band`` is the white-noise band per lag (0 at lag 0),
    ``fraction_outside_band`` the share of lags 1..max_lag with ``|acf| > acf_band``.
    """

    n: int  # valid residual samples
    n_total: int
    max_lag: int
    alpha: float
    dt: float | None
    ljung_box: LjungBoxResult
    acf: NDArray[np.float64]
    acf_band: NDArray[np.float64]
    fraction_outside_band: float
    white: bool
    cross: dict[str, CrossResult]
    explained_by_noise: bool

    def summary(self) -> str:
        """A few lines of plain text for a report."""
        lb = self.ljung_box
        lines = [
            (f"Residual diagnosis: n = {self.n} valid of {self.n_total} samples, "
             f"lags 1..{self.max_lag}, alpha = {self.alpha:g}"),
            f"  Ljung-Box Q = {lb.q:.2f}, df = {lb.df}, p = {lb.p_value:.3g} -> "
            + ("white" if self.white else "NOT white"),
            (f"  ACF: {self.fraction_outside_band:.1%} of lags outside the white band "
             f"+/-{self.acf_band[1]:.3g}"),
        ]
        for name, c in self.cross.items():
            when = f" ({c.lag_of_max * self.dt:.4g} s)" if self.dt is not None else ""
            lines.append(
                f"  {name}: max |ccf| = {c.max_abs:.3f} at lag {c.lag_of_max}{when} "
                f"(prewhitened AR({c.prewhiten_order}), Bonferroni band {c.band_bonferroni:.3f}), "
                f"p = {c.p_value:.3g} -> " + ("independent" if c.independent else "DEPENDENT"))
        if not self.cross:
            lines.append("  no inputs checked")
        verdict = "explained by noise" if self.explained_by_noise else "NOT explained by noise"
        lines.append(f"  Verdict: residual {verdict}")
        return "\n".join(lines)


def _cross_result(a: NDArray[np.float64], ma: NDArray[np.bool_], u: NDArray[np.float64],
                  mu: NDArray[np.bool_], name: str, max_lag: int, alpha: float,
                  order: int | None) -> CrossResult:
    p = ar_order_aic(u, max_lag, valid=mu) if order is None else order
    filt = prewhiten(u, p, valid=mu)
    uf = filt.apply(u, valid=mu)
    xf = filt.apply(a, valid=ma)
    vx, vu = ~np.isnan(xf), ~np.isnan(uf)
    if not (vx.any() and vu.any()):
        # each gap removes p + 1 filtered samples, so a gappy series can vanish entirely
        raise ValueError(f"input {name!r}: no valid samples left after AR({p}) prewhitening")
    _, raw = cross_correlation(a, u, max_lag, valid_x=ma, valid_u=mu)
    lags, ccf = cross_correlation(xf, uf, max_lag)
    # var r_k ~= n_k / (n_x n_u) <= 1 / max(n_x, n_u) under independence (module notes)
    n = int(max(vx.sum(), vu.sum()))
    tests = 2 * max_lag + 1
    i = int(np.argmax(np.abs(ccf)))
    max_abs = float(abs(ccf[i]))
    p_value = min(1.0, tests * 2.0 * float(stats.norm.sf(max_abs * math.sqrt(n))))
    return CrossResult(lags=lags, ccf=ccf, band=ccf_band(n, alpha), max_abs=max_abs,
                       lag_of_max=int(lags[i]), p_value=p_value, independent=p_value >= alpha,
                       band_bonferroni=ccf_band(n, alpha / tests), prewhiten_order=p, n=n,
                       ccf_raw=raw)


def whiteness_report(residual: ArrayLike, inputs: Mapping[str, ArrayLike], *, max_lag: int = 20,
                     alpha: float = 0.05, dt: float | None = None,
                     valid: ArrayLike | None = None, prewhiten_order: int | None = None,
                     fitted_params: int = 0) -> WhitenessReport:
    """Diagnose whether ``residual`` is explained by noise (Box & Jenkins ch. 8 and 12).

    Whiteness: Ljung-Box over lags 1..max_lag, ``white = p >= alpha``. Independence from each
    input (same length, NaN = missing): AR prewhitening of the input (order by AIC up to max_lag
    unless ``prewhiten_order``), the same filter on the residual, then a Bonferroni test of
    ``max_k |r_k| <= z_{1 - alpha/(2(2M+1))} / sqrt(n)`` over k = -M..M (module notes say why this
    and not Haugh's statistic). ``dt`` (s) only labels lags in :meth:`WhitenessReport.summary`.
    Needs at least ``max(30, 4 max_lag)`` valid samples in the residual and in each input.
    """
    m = _integer(max_lag, "max_lag", 1)
    a_ = _alpha(alpha)
    if dt is not None:
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive finite sample time, got {dt!r}")
    need = max(_MIN_SAMPLES, _SAMPLES_PER_LAG * m)
    a, ma = _series(residual, "residual", valid)
    n0 = int(ma.sum())
    if n0 < need:
        raise ValueError(f"residual too short: {n0} valid samples, need at least "
                         f"max({_MIN_SAMPLES}, {_SAMPLES_PER_LAG} * max_lag) = {need}")
    _deviations(a, ma, "residual")  # zero variance check with the residual's name
    if prewhiten_order is not None:
        prewhiten_order = _integer(prewhiten_order, "prewhiten_order", 0)

    lb = ljung_box(a, m, fitted_params, valid=ma)
    acf = autocorrelation(a, m, valid=ma)
    band = acf_band(n0, m, a_)
    outside = float(np.mean(np.abs(acf[1:]) > band[1:]))
    white = lb.p_value >= a_

    cross: dict[str, CrossResult] = {}
    for name, values in inputs.items():
        if not isinstance(name, str):
            raise ValueError(f"input names must be strings, got {name!r}")
        label = f"input {name!r}"
        u, mu = _series(values, label)
        if u.size != a.size:
            raise ValueError(f"{label} has length {u.size}, residual has length {a.size}")
        nu = int(mu.sum())
        if nu < need:
            raise ValueError(f"{label} too short: {nu} valid samples, need at least {need}")
        _deviations(u, mu, label)
        cross[name] = _cross_result(a, ma, u, mu, name, m, a_, prewhiten_order)

    return WhitenessReport(
        n=n0, n_total=int(a.size), max_lag=m, alpha=a_, dt=dt, ljung_box=lb, acf=acf,
        acf_band=band, fraction_outside_band=outside, white=white, cross=cross,
        explained_by_noise=white and all(c.independent for c in cross.values()))
