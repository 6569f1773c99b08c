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
        # (centre, 1 / (sqrt(2) sigma)) as plain floats, for the per-cycle evaluation
        object.__setattr__(self, "_scaled", tuple((float(c), float(1.0 / (math.sqrt(2.0) * w)))
                                                  for c, w in zip(centers, widths)))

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

    def normalized(self, x: float) -> list[float]:
        """mu(x) / sum mu(x), computed without underflow (the largest exponent is subtracted).

        Plain floats: a handful of sets per input, evaluated every control cycle.
        """
        squares = [((x - c) * k) ** 2 for c, k in self._scaled]
        lowest = min(squares)
        weights = [math.exp(lowest - z) for z in squares]
        inverse_total = 1.0 / sum(weights)
        return [weight * inverse_total for weight in weights]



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
                 gamma: np.ndarray, initial: np.ndarray) -> None:
        self.sets = (length_sets, length_sets, velocity_sets, velocity_sets)
        self.rule_count = length_sets.count ** 2 * velocity_sets.count ** 2
        self.gamma = np.asarray(gamma, dtype=float)
        if np.any(self.gamma <= 0.0):
            raise ValueError(f"Gamma_k must be positive, got {self.gamma}")
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (2, self.rule_count):
            raise ValueError(f"theta_f must have shape (2, {self.rule_count}), got {initial.shape}")
        self.initial = initial.copy()
        self.theta = initial.copy()

    def reset(self) -> None:
        self.theta = self.initial.copy()

    def basis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """xi(q, dq), Eq. (15), rules ordered (a1, a2, b1, b2) with a1 slowest."""
        lengths, _, velocities, _ = self.sets
        mu_q1, mu_q2 = lengths.normalized(float(q[0])), lengths.normalized(float(q[1]))
        mu_v1, mu_v2 = velocities.normalized(float(dq[0])), velocities.normalized(float(dq[1]))
        # two small outer products in floats, one large one in numpy
        pair_q = [a * b for a in mu_q1 for b in mu_q2]
        pair_v = [a * b for a in mu_v1 for b in mu_v2]
        return np.multiply.outer(pair_q, pair_v).ravel()

    def estimate(self, xi: np.ndarray) -> np.ndarray:
        """f_hat = theta_f^T xi (Eq. 17), N."""
        return self.theta @ xi

    def adapt(self, s: np.ndarray, xi: np.ndarray, dt: float) -> None:
        """One explicit Euler step of Eq. (16) over the cycle time dt."""
        self.theta += (-dt / self.gamma * s)[:, None] * xi[None, :]


class FuzzySwitching:
    """``Fuzzy_s``: switching terms W_hat_k = theta_Wk^T xi(s_k) (Eqs. 18, 20), adapted by
    dtheta_Wk/dt = phi_k^-1 s_k xi(s_k) (Eq. 19). r sets on each s_k, one system per pair."""

    def __init__(self, surface_sets: GaussianSets, phi: np.ndarray, initial: np.ndarray) -> None:
        self.sets = surface_sets
        self.phi = np.asarray(phi, dtype=float)
        if np.any(self.phi <= 0.0):
            raise ValueError(f"phi_k must be positive, got {self.phi}")
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (2, surface_sets.count):
            raise ValueError(f"theta_W must have shape (2, {surface_sets.count}), "
                             f"got {initial.shape}")
        self.initial = initial.copy()
        self.theta = initial.copy()

    def reset(self) -> None:
        self.theta = self.initial.copy()

    def basis(self, s: np.ndarray) -> np.ndarray:
        """[xi(s_1), xi(s_2)], shape (2, r)."""
        return np.array([self.sets.normalized(float(s[0])), self.sets.normalized(float(s[1]))])

    def switching(self, xi: np.ndarray) -> np.ndarray:
        """W_hat = [theta_W1^T xi(s_1), theta_W2^T xi(s_2)] (Eq. 20), N."""
        return (self.theta * xi).sum(axis=1)

    def adapt(self, s: np.ndarray, xi: np.ndarray, dt: float) -> None:
        """One explicit Euler step of Eq. (19) over the cycle time dt."""
        self.theta += (dt / self.phi * s)[:, None] * xi
