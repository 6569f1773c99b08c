"""AFSMC-RA's outer-loop integral: the steady task-space error of the kinematic model, removed
online at the tracker's rate.

Beyond the paper. Eq. (10), p_r = p_d + k_p (p_d - p), is proportional: if the arm's tip sits
a constant d off the CC model's at the same tendon lengths (a gravity sag one arc cannot take,
a tracker registration), the loop settles at p_d - p = -d / (1 + k_p) (on the MuJoCo arm 1.9 of
its 2.9 mm, docs/mujoco.md). The paper's own outlook (Sec. 3.5) is to extend Eq. (10). The
extension here is the integral term, with a bound:

    p_r = p_d + k_p (p_d - p) + z                                        (Eq. 10 + z)
    z_k+1 = Proj_|z| <= B ( z_k + k_i dt (p_d - p_k) )

z is the online estimate of -d (of minus any steady error the tracker sees: it moves the IK's
target by it); it is updated
once per tracker sample, after the cycle used it (the step order of the adaptive laws), and
frozen (anti-windup) while no sample arrives or while the IK pulls p_r onto the workspace's
boundary (the arm cannot follow there, so the error is not the model's). The projection onto
the disk |z| <= B bounds what the loop may move the reference by on its own.

Why this and not the alternatives of issue 22: an online fit of the correction layer's offset
would need the encoders' CC tip and the tracker to agree on a model of d (it is the same
integral of p - p_CC(q), but taken through the CC model's q, so a steady error of the inner
loop is left), and a gravity-aware shape model would change the paper's model (Eqs. 1-9) that
every controller shares. The integral removes any constant error the tracker sees, whatever
its cause, and leaves the paper's inner loop as printed.

Gain: by time-scale separation from the inner loop's slower pole, not tuned. Held on the
surface s = 0 the error decays at gamma (de = -gamma e); s itself is brought to 0 at the rate
(K + S) / m in a direction of mass m (Eq. 21's -K s and W_hat's slope in s, which is S about
s = 0 from the start: W_hat starts as W sgn(s) projected onto the slope bound S of
``rate_aware``, and Eq. (19) only raises that slope). The slower of the two, over every
direction of M(q) (Eq. 9; m_max its largest eigenvalue over the stroke), is the inner loop's
rate

    omega = min(gamma, (K + S) / m_max),     k_i = (1 + k_p) omega / separation,

so that the integral's time constant (1 + k_p) / k_i is ``separation`` (10) times 1 / omega.
Where (K + S) / m_max >= gamma, omega is gamma and k_i the same number as the rule on gamma
alone had it (which sets and rates differ: docs/outer-integral.md).

Discrete-time margin. Model the closed inner loop as a lag at omega, sampled:
x_k+1 = a x_k + (1 - a) r_k with a = exp(-omega dt), x the CC tip of q, r = p_r, the tracker
p = x + d, and p_d constant. With b = a - (1 - a) k_p and c = (1 - a) k_i dt the loop's
characteristic polynomial is

    lambda^2 - (1 + b) lambda + b + c,

and Jury's conditions give stability iff 0 < k_i dt < 1 + k_p (from b + c < 1; the others
hold for every a in (0, 1)), independent of omega. With the experiment set (k_p 0.5, omega =
gamma = 20 1/s) at 60 Hz: k_i = 3 1/s, k_i dt = 0.05 against the limit 1.5 (gain margin 30),
and the loop tolerates ``delay_margin`` cycles of extra delay (tracker latency, the inner
loop's faster pole) before it turns unstable (``tests/test_outer_integral.py`` checks the
polynomial against the recursion, and the limit).
"""

from __future__ import annotations

import math

import numpy as np

from .gains import ControllerParams
from .rate_aware import heaviest_mass, switching_slope_bound
from .robot import Robot


def inner_loop_rate(robot: Robot, params: ControllerParams,
                    slope: float | None = None) -> float:
    """omega (1/s): the slower of the inner loop's two poles, min(gamma, (K + S) / m_max), with
    S the slope bound of W_hat (``rate_aware.switching_slope_bound``; pass it if known)."""
    gamma = float(np.min(params.gamma))
    if slope is None:
        slope = switching_slope_bound(robot, params)
    reaching = (float(np.min(params.K)) + slope) / heaviest_mass(robot)
    return min(gamma, reaching)


def integral_gain(robot: Robot, params: ControllerParams, slope: float | None = None) -> float:
    """k_i (1/s): the integral's time constant ``separation`` times the inner loop's 1/omega."""
    omega = inner_loop_rate(robot, params, slope)
    return (1.0 + params.outer_kp) * omega / params.outer_integral.separation


def loop_matrix(kp: float, ki: float, omega: float, dt: float, delay: int = 0) -> np.ndarray:
    """The linear map of the model above, one cycle: state (x_k, z_k, then the ``delay`` last
    tips the tracker has not yet reported); the tracker reports x_{k - delay} (+ d)."""
    a = math.exp(-omega * dt)
    n = 2 + delay
    A = np.zeros((n, n))
    seen = 0 if delay == 0 else n - 1  # where the reported tip sits in the state
    # r_k = -k_p p_seen + z_k (p_d = 0, d = 0: deviations)
    A[0, 0] = a
    A[0, seen] += -(1.0 - a) * kp
    A[0, 1] = 1.0 - a
    A[1, 1] = 1.0
    A[1, seen] += -ki * dt
    if delay:
        A[2, 0] = 1.0  # the tip of this cycle enters the tracker's pipeline
        for j in range(3, n):
            A[j, j - 1] = 1.0
    return A


def spectral_radius(kp: float, ki: float, omega: float, dt: float, delay: int = 0) -> float:
    """The largest |eigenvalue| of ``loop_matrix``: < 1 is a stable loop."""
    return float(np.max(np.abs(np.linalg.eigvals(loop_matrix(kp, ki, omega, dt, delay)))))


def gain_limit(kp: float, dt: float) -> float:
    """The largest stable k_i (1/s) without extra delay: k_i dt < 1 + k_p."""
    return (1.0 + kp) / dt


def delay_margin(kp: float, ki: float, omega: float, dt: float, most: int = 200) -> int:
    """The most cycles of extra tracker delay with which the model's loop stays stable."""
    for delay in range(most + 1):
        if spectral_radius(kp, ki, omega, dt, delay) >= 1.0:
            return delay - 1
    return most
