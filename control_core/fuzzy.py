"""Adaptive fuzzy systems of the AFSMC controller (Section 2.3, Eqs. 13-20).

Both subcontrollers use singleton fuzzification, product inference and center-average
defuzzification, so their output is linear in the rule centres: y = theta^T xi(x) (Eq. 13).

The normalised product basis factorises. The denominator of Eq. (15) is a sum over every rule of a
product over inputs, which equals the product over inputs of each input's membership sum:

    sum_{a1 a2 b1 b2} prod_i mu_i(x_i) = prod_i sum_{a_i} mu_i^{a_i}(x_i),

so xi is the outer product of the per-input *normalised* memberships. That costs one exp per
fuzzy set instead of one product per rule, needs no loop over the m^2 n^2 rules, and stays
well-defined far outside the sets' range, where every Gaussian underflows: the normalisation is
done with the largest exponent subtracted (a softmax), which is exactly Eq. (15).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class GaussianSets:
    """Fuzzy sets on one input with Gaussian membership functions (Eq. 14)."""

    centers: np.ndarray
    widths: np.ndarray

    def __post_init__(self) -> None:
        centers = np.asarray(self.centers, dtype=float)
        widths = np.asarray(self.widths, dtype=float)
        if centers.ndim != 1 or centers.shape != widths.shape or np.any(widths <= 0.0):
            raise ValueError("fuzzy sets need matching 1-D centres and positive widths")
        # plain-float copies for the per-cycle evaluation
        # contiguous copies for the compiled per-cycle evaluation: mu = exp(-((x - c) k)^2)
        object.__setattr__(self, "_centers", np.ascontiguousarray(centers))
        object.__setattr__(self, "_scales", 1.0 / (np.sqrt(2.0) * widths))

    @classmethod
    def uniform(cls, lo: float, hi: float, count: int, overlap: float = 0.5) -> "GaussianSets":
        """``count`` sets with centres evenly spaced over [lo, hi] (both ends included) and a
        common width such that neighbouring sets cross at membership ``overlap``."""
        if count < 2:
            raise ValueError(f"need at least 2 fuzzy sets, got {count}")
        if not hi > lo:
            raise ValueError(f"fuzzy range must have hi > lo, got [{lo}, {hi}]")
        if not 0.0 < overlap < 1.0:
            raise ValueError(f"overlap must be in (0, 1), got {overlap}")
        centers = np.linspace(lo, hi, count)
        spacing = (hi - lo) / (count - 1)
        # exp(-(spacing/2)^2 / (2 sigma^2)) = overlap at the midpoint between two centres
        sigma = spacing / (2.0 * np.sqrt(-2.0 * np.log(overlap)))
        return cls(centers=centers, widths=np.full(count, sigma))

    @property
    def count(self) -> int:
        return int(self.centers.size)

    def memberships(self, x: float) -> np.ndarray:
        """mu(x) = exp(-(x - rho)^2 / (2 sigma^2)) of every set (Eq. 14)."""
        return np.exp(-0.5 * ((x - self.centers) / self.widths) ** 2)

    def normalized(self, x: float) -> np.ndarray:
        """mu(x) / sum mu(x), computed without underflow (the largest exponent is subtracted)."""
        return _normalized(float(x), self._centers, self._scales)



@njit(cache=True)
def _normalized(x: float, centers: np.ndarray, scales: np.ndarray) -> np.ndarray:
    squares = ((x - centers) * scales) ** 2
    weights = np.exp(squares.min() - squares)
    return weights / weights.sum()


@njit(cache=True)
def _friction_basis(q1: float, q2: float, dq1: float, dq2: float, length_centers: np.ndarray,
                    length_scales: np.ndarray, velocity_centers: np.ndarray,
                    velocity_scales: np.ndarray) -> np.ndarray:
    """Eq. (15) as the outer product of the four normalised membership vectors."""
    a1 = _normalized(q1, length_centers, length_scales)
    a2 = _normalized(q2, length_centers, length_scales)
    b1 = _normalized(dq1, velocity_centers, velocity_scales)
    b2 = _normalized(dq2, velocity_centers, velocity_scales)
    m, n = a1.size, b1.size
    basis = np.empty(m * m * n * n)
    index = 0
    for i in range(m):
        for j in range(m):
            aij = a1[i] * a2[j]
            for k in range(n):
                aijk = aij * b1[k]
                for l in range(n):
                    basis[index] = aijk * b2[l]
                    index += 1
    return basis


@njit(cache=True)
def _switching_basis(s1: float, s2: float, centers: np.ndarray, scales: np.ndarray) -> np.ndarray:
    basis = np.empty((2, centers.size))
    basis[0] = _normalized(s1, centers, scales)
    basis[1] = _normalized(s2, centers, scales)
    return basis


@njit(cache=True)
def _adapt_shared(theta: np.ndarray, rate: np.ndarray, basis: np.ndarray, bound: float) -> None:
    """theta[k] += rate[k] * basis, one basis for every output k (Fuzzy_f, Eq. 16), then the
    projection onto |theta| <= bound (no projection for an infinite bound)."""
    for k in range(theta.shape[0]):
        for r in range(theta.shape[1]):
            theta[k, r] = min(max(theta[k, r] + rate[k] * basis[r], -bound), bound)


@njit(cache=True)
def _adapt_rows(theta: np.ndarray, rate: np.ndarray, basis: np.ndarray, bound: float,
                decay: float, initial: np.ndarray, step: float) -> None:
    """theta[k] += rate[k] * basis[k], a basis per output k (Fuzzy_s, Eq. 19), then a leakage
    toward the initial centres, theta - theta_0 scaled by ``decay`` = exp(-sigma dt) (the exact
    solution of dtheta/dt = -sigma (theta - theta_0) over the cycle, stable for any sigma dt;
    1: no leakage), then the projection (``step``: also onto |theta_j+1 - theta_j| <= step, see
    ``_limit_steps``; inf for none)."""
    for k in range(theta.shape[0]):
        for r in range(theta.shape[1]):
            value = theta[k, r] + rate[k] * basis[k, r]
            if decay < 1.0:
                value = initial[k, r] + (value - initial[k, r]) * decay
            theta[k, r] = min(max(value, -bound), bound)
        if step < math.inf:
            # at most r^2 sweeps a cycle (the chain relaxes like diffusion); an adaptation step
            # moves theta by far less than ``step``, so one sweep is the usual cost
            _limit_steps(theta[k], step, bound, theta.shape[1] ** 2)


@njit(cache=True)
def _limit_steps(row: np.ndarray, step: float, bound: float, sweeps: int) -> bool:
    """Move ``row`` toward {|row_j+1 - row_j| <= step, |row_j| <= bound} by cyclic projections
    onto its convex pieces: the even pairs, the odd pairs (each pair's exact projection moves
    both ends by half the excess) and the box. Each projection is onto a convex set that holds
    every admissible theta*, so the distance to any of them never grows (the update stays
    Fejer-monotone, as the Lyapunov argument of Appendix A needs) and the cycle converges into
    the intersection. True once no constraint is violated by more than rounding (within
    ``sweeps``)."""
    slack = 1e-12 * max(step, 1.0)
    for _ in range(sweeps):
        moved = False
        for start in (0, 1):
            for j in range(start, row.size - 1, 2):
                gap = row[j + 1] - row[j]
                if gap > step + slack or gap < -step - slack:
                    excess = 0.5 * (gap - math.copysign(step, gap))
                    row[j] += excess
                    row[j + 1] -= excess
                    moved = True
        for j in range(row.size):
            if row[j] > bound or row[j] < -bound:
                row[j] = min(max(row[j], -bound), bound)
                moved = True
        if not moved:
            return True
    return False


def step_for_slope(sets: GaussianSets, slope: float) -> float:
    """The largest step between neighbouring rule centres that keeps |dW_hat/ds| <= ``slope``
    (N s/m) on uniform sets of equal width. Summation by parts gives dW_hat/ds = sum_j
    (theta_j+1 - theta_j) g_j(s) with g_j = d/ds sum_{i>j} xi_i(s) >= 0 (equal-width normalised
    Gaussians are a softmax with logits linear in s), so under |theta_j+1 - theta_j| <= step the
    steepest W_hat is the ramp theta_j = j step, whose slope is (step / spacing) kappa with
    kappa = max_s d/ds sum_i c_i xi_i(s) = max_s Var_xi(s)(c) / sigma^2 (maximised on a grid,
    then refined): step = slope spacing / kappa."""
    from scipy.optimize import minimize_scalar

    centers, widths = sets.centers, sets.widths
    spacing = np.diff(centers)
    if (centers.size < 2 or not np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0)
            or not np.allclose(widths, widths[0], rtol=1e-9, atol=0.0)):
        raise ValueError("a slope bound needs uniform fuzzy sets of equal width")

    def ramp_slope(x: float) -> float:
        weights = sets.normalized(x)
        mean = weights @ centers
        return float(weights @ (centers - mean) ** 2) / widths[0] ** 2

    grid = np.linspace(centers[0], centers[-1], 20 * centers.size + 1)
    best = grid[int(np.argmax([ramp_slope(x) for x in grid]))]
    h = grid[1] - grid[0]
    refined = minimize_scalar(lambda x: -ramp_slope(x), bounds=(best - h, best + h),
                              method="bounded", options={"xatol": 1e-12 * spacing[0]})
    kappa = max(ramp_slope(best), -float(refined.fun))
    return slope * float(spacing[0]) / kappa


def product_basis(sets: tuple[GaussianSets, ...], inputs: np.ndarray) -> np.ndarray:
    """Fuzzy basis functions xi(x) over all rules (Eq. 15), first input varying slowest.

    Length prod(count_i); entries are >= 0 and sum to 1.
    """
    basis = np.asarray(sets[0].normalized(float(inputs[0])))
    for input_sets, value in zip(sets[1:], inputs[1:]):
        basis = np.multiply.outer(basis, input_sets.normalized(float(value))).ravel()
    return basis


def random_centers(rng: np.random.Generator, shape: tuple[int, ...], lo: float,
                   hi: float) -> np.ndarray:
    """Seeded random initial rule centres, uniform in [lo, hi] ("randomly assigned", 2.3.1)."""
    if hi < lo:
        raise ValueError(f"initial range must have hi >= lo, got [{lo}, {hi}]")
    return rng.uniform(lo, hi, size=shape)


class FuzzyFriction:
    """``Fuzzy_f``: friction estimate f_hat_k = theta_fk^T xi(q, dq), k = 1, 2 (Eqs. 13, 17),
    adapted by dtheta_fk/dt = -Gamma_k^-1 s_k xi(q, dq) (Eq. 16).

    Rules: m sets on each tendon length q_i and n on each velocity dq_j: m^2 n^2 rules.
    """

    def __init__(self, length_sets: GaussianSets, velocity_sets: GaussianSets,
                 gamma: np.ndarray, initial: np.ndarray, bound: float = math.inf) -> None:
        self.sets = (length_sets, length_sets, velocity_sets, velocity_sets)
        self.rule_count = length_sets.count ** 2 * velocity_sets.count ** 2
        self.gamma = np.asarray(gamma, dtype=float)
        if np.any(self.gamma <= 0.0):
            raise ValueError(f"Gamma_k must be positive, got {self.gamma}")
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (2, self.rule_count):
            raise ValueError(f"theta_f must have shape (2, {self.rule_count}), got {initial.shape}")
        if not bound > 0.0:
            raise ValueError(f"projection bound must be positive (inf for none), got {bound}")
        self.bound = float(bound)
        self.initial = np.clip(initial, -self.bound, self.bound)
        self.theta = self.initial.copy()

    def reset(self) -> None:
        self.theta[:] = self.initial  # in place: a compiled law may hold the array

    def basis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """xi(q, dq), Eq. (15), rules ordered (a1, a2, b1, b2) with a1 slowest."""
        lengths, _, velocities, _ = self.sets
        return _friction_basis(float(q[0]), float(q[1]), float(dq[0]), float(dq[1]),
                               lengths._centers, lengths._scales, velocities._centers,
                               velocities._scales)

    def estimate(self, xi: np.ndarray) -> np.ndarray:
        """f_hat = theta_f^T xi (Eq. 17), N."""
        return self.theta @ xi

    def adapt(self, s: np.ndarray, xi: np.ndarray, dt: float) -> None:
        """One explicit Euler step of Eq. (16) over the cycle time dt."""
        _adapt_shared(self.theta, -dt / self.gamma * s, xi, self.bound)


class FuzzySwitching:
    """``Fuzzy_s``: switching terms W_hat_k = theta_Wk^T xi(s_k) (Eqs. 18, 20), adapted by
    dtheta_Wk/dt = phi_k^-1 s_k xi(s_k) (Eq. 19). r sets on each s_k, one system per pair.

    Not in the paper, each switchable: the projection onto |theta| <= ``bound``, a leakage
    (sigma-modification) - ``leakage`` (theta - theta_initial) added to Eq. (19) (0: Eq. 19 as
    printed), and the projection onto |theta_j+1 - theta_j| <= ``step``, which bounds the slope
    of W_hat in s (``control_core.rate_aware``: AFSMC-RA; inf: none).
    """

    def __init__(self, surface_sets: GaussianSets, phi: np.ndarray, initial: np.ndarray,
                 bound: float = math.inf, leakage: float = 0.0, step: float = math.inf) -> None:
        self.sets = surface_sets
        self.phi = np.asarray(phi, dtype=float)
        if np.any(self.phi <= 0.0):
            raise ValueError(f"phi_k must be positive, got {self.phi}")
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (2, surface_sets.count):
            raise ValueError(f"theta_W must have shape (2, {surface_sets.count}), "
                             f"got {initial.shape}")
        if not bound > 0.0:
            raise ValueError(f"projection bound must be positive (inf for none), got {bound}")
        self.bound = float(bound)
        if not (math.isfinite(leakage) and leakage >= 0.0):
            raise ValueError(f"leakage must be a finite rate >= 0 (1/s), got {leakage}")
        self.leakage = float(leakage)
        if not step > 0.0:
            raise ValueError(f"step bound must be positive (inf for none), got {step}")
        self.step = float(step)
        self.initial = np.clip(initial, -self.bound, self.bound)
        if self.step < math.inf:  # the start obeys the slope bound too
            for row in self.initial:
                _limit_steps(row, self.step, self.bound, 1_000_000)
        self.theta = self.initial.copy()

    def reset(self) -> None:
        self.theta[:] = self.initial  # in place: a compiled law may hold the array

    def basis(self, s: np.ndarray) -> np.ndarray:
        """[xi(s_1), xi(s_2)], shape (2, r)."""
        return _switching_basis(float(s[0]), float(s[1]), self.sets._centers, self.sets._scales)

    def switching(self, xi: np.ndarray) -> np.ndarray:
        """W_hat = [theta_W1^T xi(s_1), theta_W2^T xi(s_2)] (Eq. 20), N."""
        return (self.theta * xi).sum(axis=1)

    def adapt(self, s: np.ndarray, xi: np.ndarray, dt: float) -> None:
        """One explicit Euler step of Eq. (19) over the cycle time dt."""
        _adapt_rows(self.theta, dt / self.phi * s, xi, self.bound,
                    math.exp(-self.leakage * dt), self.initial, self.step)
