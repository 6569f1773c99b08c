"""Tracking-performance metrics of the AFSMC paper (Sections 3.1-3.4, Tables 2-5).

All functions are pure and work in SI units (metres, newtons); only :func:`summarize`
reports millimetres, because it reproduces one row of the paper's tables.

Definitions used throughout (paper Section 3.1):

* tracking error of a sample: ``e_k = ||p_k - p_d,k||_2`` (Euclidean norm of the tip error);
* RMSE: ``sqrt(mean(e_k^2))``;
* SD: sample standard deviation of ``e_k`` (ddof = 1);
* SE: Eq. (22), ``max_k ||p_k - p_cen|| - min_k ||p_k - p_cen||``;
* relative RMSE / SD: percent of the backbone length L;
* FERMSE: RMSE of the friction estimate per tendon pair;
* one-tailed Welch t-test, Eq. (23), with Satterthwaite degrees of freedom, and Cohen's d.

Samples with no tracker reading (empty ``x, y`` in a ``tdcr-run/1`` log, read as NaN) must be
dropped by the caller; every function here rejects NaN/inf with a ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

__all__ = [
    "SeedInterval",
    "WelchResult",
    "cohens_d",
    "error_sd",
    "fermse",
    "proportion_interval",
    "relative",
    "rmse",
    "seed_interval",
    "shape_error",
    "summarize",
    "tracking_errors",
    "welch_one_tailed",
]

_P_THRESHOLD = 1e-3  # below this the paper prints "p < 0.001"


# --------------------------------------------------------------------------- validation helpers


def _points(x: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return ``x`` as a finite float array of shape (N, 2) or (N, 3), N >= 1."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"{name} must have shape (N, 2) or (N, 3), got shape {a.shape}")
    if a.shape[0] < 1:
        raise ValueError(f"{name} has no samples (shape {a.shape})")
    if not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise ValueError(f"{name} contains NaN or inf (first at sample {bad})")
    return a


def _samples(x: ArrayLike, name: str, min_n: int = 1) -> NDArray[np.float64]:
    """Return ``x`` as a finite 1-D float array with at least ``min_n`` samples."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of samples, got shape {a.shape}")
    if a.size < min_n:
        raise ValueError(f"{name} needs at least {min_n} samples, got {a.size}")
    if not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise ValueError(f"{name} contains NaN or inf (first at sample {bad})")
    return a


def _finite_scalar(x: float, name: str) -> float:
    v = float(x)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


# --------------------------------------------------------------------------- tracking metrics


def tracking_errors(p: ArrayLike, p_d: ArrayLike) -> NDArray[np.float64]:
    """Per-sample tip error norm ``||p_k - p_d,k||_2`` in metres (Sec. 3.1).

    ``p`` (measured) and ``p_d`` (desired) must both have shape (N, 2) or (N, 3), the same
    shape, and contain no NaN/inf. Returns an array of shape (N,).
    """
    a = _points(p, "p")
    b = _points(p_d, "p_d")
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: p has shape {a.shape}, p_d has shape {b.shape}")
    return np.linalg.norm(a - b, axis=1)


def rmse(p: ArrayLike, p_d: ArrayLike) -> float:
    """Tip RMSE ``sqrt(mean(||p - p_d||^2))`` in metres (Sec. 3.1, Tables 2-5 "RMSE")."""
    e = tracking_errors(p, p_d)
    return float(np.sqrt(np.mean(e**2)))


def error_sd(p: ArrayLike, p_d: ArrayLike) -> float:
    """SD of the tip error norm in metres (Sec. 3.1, Tables 2-5 "SD").

    Sample standard deviation with ddof = 1 (Bessel's correction) of ``||p_k - p_d,k||``;
    needs at least 2 samples.
    """
    e = tracking_errors(p, p_d)
    if e.size < 2:
        raise ValueError(f"error_sd needs at least 2 samples, got {e.size}")
    return float(np.std(e, ddof=1))


def shape_error(p: ArrayLike, center: ArrayLike) -> float:
    """Shape error, Eq. (22): ``max_k ||p_k - p_cen|| - min_k ||p_k - p_cen||`` in metres.

    ``p`` is the measured trajectory (N, 2) or (N, 3); ``center`` is the centre of the desired
    circle, shape (2,) or (3,) matching ``p``. The sup/inf of Eq. (22) are taken over the samples.
    """
    a = _points(p, "p")
    c = np.asarray(center, dtype=float)
    if c.ndim != 1 or c.shape[0] != a.shape[1]:
        raise ValueError(
            f"center must have shape ({a.shape[1]},) to match p of shape {a.shape}, got shape {c.shape}"
        )
    if not np.all(np.isfinite(c)):
        raise ValueError("center contains NaN or inf")
    r = np.linalg.norm(a - c, axis=1)
    return float(np.max(r) - np.min(r))


def relative(value: float, length: float) -> float:
    """``value / length * 100``: percent of the backbone length L (Tables 2-5 "Relative RMSE/SD")."""
    v = _finite_scalar(value, "value")
    L = _finite_scalar(length, "length")
    if L <= 0.0:
        raise ValueError(f"length must be positive, got {L}")
    return v / L * 100.0


def fermse(f_hat: ArrayLike, f_true: ArrayLike) -> NDArray[np.float64]:
    """Friction-estimation RMSE per tendon pair, in newtons (Sec. 3.1, "FERMSE", Fig. 6).

    ``f_hat`` (estimated) and ``f_true`` (theoretical) have shape (N, k); returns
    ``sqrt(mean_k((f_hat - f_true)^2))`` per column, shape (k,).
    """
    a = np.asarray(f_hat, dtype=float)
    b = np.asarray(f_true, dtype=float)
    for arr, name in ((a, "f_hat"), (b, "f_true")):
        if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
            raise ValueError(f"{name} must have shape (N, k) with N, k >= 1, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise ValueError(f"{name} contains NaN or inf (first at sample {bad})")
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: f_hat has shape {a.shape}, f_true has shape {b.shape}")
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


# --------------------------------------------------------------------------- statistics


def cohens_d(a: ArrayLike, b: ArrayLike) -> float:
    """Cohen's d effect size ``(mean_a - mean_b) / s_pooled`` (Sec. 3.1, after Eq. (23)).

    The paper does not state its variant; this uses the classical pooled SD
    ``s_pooled^2 = ((n_a-1) s_a^2 + (n_b-1) s_b^2) / (n_a + n_b - 2)`` with ddof = 1 sample
    variances and no small-sample (Hedges) correction. Negative when ``a`` (AFSMC) has the
    smaller mean, matching the paper's sign (d = -1.25 in Table 2).
    """
    x = _samples(a, "a", min_n=2)
    y = _samples(b, "b", min_n=2)
    na, nb = x.size, y.size
    pooled_var = ((na - 1) * np.var(x, ddof=1) + (nb - 1) * np.var(y, ddof=1)) / (na + nb - 2)
    if pooled_var <= 0.0:
        raise ValueError("Cohen's d is undefined: both samples have zero variance")
    return float((np.mean(x) - np.mean(y)) / np.sqrt(pooled_var))


def _satterthwaite_df(x: NDArray[np.float64], y: NDArray[np.float64]) -> float:
    """Welch-Satterthwaite df ``(va/na + vb/nb)^2 / ((va/na)^2/(na-1) + (vb/nb)^2/(nb-1))``."""
    na, nb = x.size, y.size
    wa = np.var(x, ddof=1) / na
    wb = np.var(y, ddof=1) / nb
    return float((wa + wb) ** 2 / (wa**2 / (na - 1) + wb**2 / (nb - 1)))


@dataclass(frozen=True)
class WelchResult:
    """Result of :func:`welch_one_tailed` (paper Eq. (23) and the "t-test results" lines of Tables 2-5)."""

    t: float
    df: float
    p_value: float
    cohens_d: float
    n_a: int
    n_b: int

    def __str__(self) -> str:
        if self.p_value < _P_THRESHOLD:
            p_txt = "p < 0.001"
        else:
            p_txt = f"p = {self.p_value:.3f}"
        return f"t({self.df:.1f}) = {self.t:.2f}, {p_txt}, Cohen's d = {self.cohens_d:.2f}"


def welch_one_tailed(errors_a: ArrayLike, errors_b: ArrayLike) -> WelchResult:
    """One-tailed Welch t-test, Eq. (23): H0 mean_a = mean_b vs H1 mean_a < mean_b.

    ``errors_a`` (AFSMC) and ``errors_b`` (SMC) are 1-D samples of tracking-error norms, each with
    at least 2 samples and not both of zero variance. ``t`` and ``p`` come from
    ``scipy.stats.ttest_ind(equal_var=False, alternative="less")``; ``df`` is the
    Welch-Satterthwaite value computed here (and cross-checked against scipy's). Samples pooled
    "on two trajectories" are simply concatenated by the caller.
    """
    x = _samples(errors_a, "errors_a", min_n=2)
    y = _samples(errors_b, "errors_b", min_n=2)
    if np.var(x, ddof=1) == 0.0 and np.var(y, ddof=1) == 0.0:
        raise ValueError("Welch t-test is undefined: both samples have zero variance")
    res = stats.ttest_ind(x, y, equal_var=False, alternative="less")
    df = _satterthwaite_df(x, y)
    scipy_df: Any = getattr(res, "df", None)
    if scipy_df is not None and not np.isclose(float(scipy_df), df, rtol=1e-9, atol=0.0):
        raise RuntimeError(f"Satterthwaite df {df} disagrees with scipy's {float(scipy_df)}")
    return WelchResult(
        t=float(res.statistic),
        df=df,
        p_value=float(res.pvalue),
        cohens_d=cohens_d(x, y),
        n_a=int(x.size),
        n_b=int(y.size),
    )


# --------------------------------------------------------------------------- over seeds


@dataclass(frozen=True)
class SeedInterval:
    """Mean of one figure over seeds with its two-sided 95 % t-interval (a claim about a
    controller holds over seeds, not for one run)."""

    mean: float
    low: float
    high: float
    n: int

    def __str__(self) -> str:
        return f"{self.mean:.3f} [{self.low:.3f}, {self.high:.3f}]"


def seed_interval(values: ArrayLike, confidence: float = 0.95) -> SeedInterval:
    """Mean and Student-t interval of one value per seed; for runs that share a seed, pass
    the paired differences (or ratios) so the interval is the paired one."""
    x = _samples(values, "values", min_n=2)
    mean = float(np.mean(x))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, x.size - 1) * np.std(x, ddof=1)
                 / np.sqrt(x.size))
    return SeedInterval(mean=mean, low=mean - half, high=mean + half, n=int(x.size))


def proportion_interval(successes: int, trials: int,
                        confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion (how often a run bursts over seeds): unlike the
    normal approximation it stays inside [0, 1] and is not empty at 0 or n successes."""
    if not (isinstance(trials, int) and trials > 0 and 0 <= successes <= trials):
        raise ValueError(f"need 0 <= successes <= trials, trials > 0; got {successes}/{trials}")
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials**2)) / (1 + z * z / trials)
    # exactly 0 and 1 at the ends, where the formula gives them up to rounding
    low = 0.0 if successes == 0 else float(centre - half)
    high = 1.0 if successes == trials else float(centre + half)
    return low, high


# --------------------------------------------------------------------------- table row


def summarize(
    p: ArrayLike,
    p_d: ArrayLike,
    length: float,
    center: ArrayLike | None = None,
) -> dict[str, float | None]:
    """One row of Tables 2-5, in millimetres and percent of L.

    ``p``, ``p_d`` in metres, ``length`` the backbone length L in metres, ``center`` the
    desired circle's centre in metres (circular trajectories only). Returns
    ``{"rmse_mm", "sd_mm", "se_mm" (None when center is None), "rmse_rel_pct", "sd_rel_pct"}``.
    """
    r = rmse(p, p_d)
    sd = error_sd(p, p_d)
    se = None if center is None else shape_error(p, center) * 1e3
    return {
        "rmse_mm": r * 1e3,
        "sd_mm": sd * 1e3,
        "se_mm": se,
        "rmse_rel_pct": relative(r, length),
        "sd_rel_pct": relative(sd, length),
    }
