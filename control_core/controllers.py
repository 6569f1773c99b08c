"""Controllers: one contract, the paper's four sliding-mode variants and the RMRC baseline.

A :class:`Controller` maps what the sensors gave at a cycle (:class:`Observation`) and the task
reference of that cycle to a generalized force F_d (Eq. 9's right-hand side, ``Q``), which the
antagonistic allocation (Eq. 12) turns into tensions. The controller holds its own adaptive
state and integrates it once per call with the real cycle time ``dt``.

Step order of :class:`SlidingModeController.step` (fixed; the tests rely on it):

1. Outer loop, Eq. (10): p_r = p_d + k_p (p_d - p); q_d, dq_d, ddq_d from p_r (``reference``);
   AFSMC-RA adds the bounded integral z and then advances it (``outer_integral``).
2. e = q - q_d, s = gamma e + de, dq_r = dq_d - gamma e, ddq_r = ddq_d - gamma de.
3. M, C, N at the measured (q, dq) (``model_terms``).
4. f_hat = theta_f^T xi(q, dq) and W_hat = theta_W^T xi(s) with the *current* parameters.
5. F_d = M ddq_r + C dq_r + N + f_hat - W_hat - K s (Eq. 21; Eq. 11 has W sgn(s), no f_hat).
6. Adapt theta_f (Eq. 16) and theta_W (Eq. 19) by one explicit Euler step of length dt: the new
   parameters act from the next cycle on.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

import numpy as np

from .laws import (DYNAMIC, ERROR, F_HAT, FORCE, STATIC, SURFACE, SWITCHING, rmrc_law,
                   sliding_mode_law)
from .fuzzy import (FuzzyFriction, FuzzySwitching, GaussianSets, random_centers,
                    step_for_slope)
from .gains import ControllerParams
from .outer_integral import integral_gain
from .rate_aware import switching_slope_bound
from .reference import JointReference, OuterLoop, TaskReference
from .robot import Robot

_ZERO2 = np.zeros(2)
_NAN2 = np.full(2, np.nan)  # no tracker sample


@dataclass(frozen=True)
class Observation:
    """The sensors at one cycle (CONVENTIONS.md: before that cycle's command acts)."""

    q: np.ndarray  # m, encoder tendon-length changes [q1, q2]
    dq: np.ndarray  # m/s
    tip: np.ndarray | None = None  # m, tracker [x, y]; None (or NaN) when no sample arrived

    def __post_init__(self) -> None:
        for name in ("q", "dq"):
            value = getattr(self, name)
            if (np.shape(value) != (2,) or not math.isfinite(value[0])
                    or not math.isfinite(value[1])):
                raise ValueError(f"observation {name} must be 2 finite numbers, got {value}")
            if not isinstance(value, np.ndarray) or value.dtype != np.float64:
                object.__setattr__(self, name, np.asarray(value, dtype=float))


@dataclass(frozen=True)
class ControlOutput:
    """F_d and the internal terms exposed for telemetry (Table 7's dynamic term among them)."""

    force: np.ndarray  # N, generalized force F_d
    reference: JointReference  # q_d, dq_d, ddq_d and p_r
    error: np.ndarray  # m, e = q - q_d
    s: np.ndarray  # m/s, sliding surface
    f_hat: np.ndarray = field(default_factory=lambda: _ZERO2.copy())  # N, Fuzzy_f estimate
    switching: np.ndarray = field(default_factory=lambda: _ZERO2.copy())  # N, W sgn(s) or W_hat
    dynamic: np.ndarray = field(default_factory=lambda: _ZERO2.copy())  # N, M ddq_r + C dq_r
    static: np.ndarray = field(default_factory=lambda: _ZERO2.copy())  # N, N(q)


def _check_dt(dt: float) -> float:
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"cycle time dt must be a positive finite number of seconds, got {dt}")
    return float(dt)


class Controller(abc.ABC):
    """The contract every controller meets."""

    name: str

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> None:
        """Return to the initial state; a seed redraws the random initial parameters."""

    @abc.abstractmethod
    def step(self, observation: Observation, reference: TaskReference,
             dt: float) -> ControlOutput:
        """One control cycle: F_d for this cycle, then the internal state advanced by dt."""


class SlidingModeController(Controller):
    """SMC (Eq. 11), AFSMC (Eq. 21) and the two ablations, by which fuzzy systems are present."""

    def __init__(self, robot: Robot, params: ControllerParams, *, friction: bool,
                 switching: bool, name: str, seed: int | None = None,
                 rate_aware: bool = False) -> None:
        self.robot, self.params, self.name = robot, params, name
        self.gamma, self.K, self.W = (np.asarray(v, dtype=float)
                                      for v in (params.gamma, params.K, params.W))
        gx, gy, gz = robot.gravity_xyz
        self._model = (robot.L, robot.H, robot.R, robot.m1, robot.m2, robot.terms.tip_mass,
                       robot.E * robot.I, gx, gy, gz, robot.terms.damping)
        # stand-ins with the right types for the variants without one fuzzy system
        unit = GaussianSets.uniform(-1.0, 1.0, 2)
        self._no_friction = FuzzyFriction(unit, unit, gamma=np.ones(2), initial=np.zeros((2, 16)))
        self._no_switching = FuzzySwitching(unit, phi=np.ones(2), initial=np.zeros((2, 2)))
        self._use_friction, self._use_switching = friction, switching
        # AFSMC-RA: W_hat's slope bounded by the control rate (control_core.rate_aware)
        self.slope_bound = switching_slope_bound(robot, params) if rate_aware else math.inf
        # AFSMC-RA: Eq. (10) with the bounded integral of control_core.outer_integral
        oi = params.outer_integral
        integral = rate_aware and oi.enabled
        self.outer_loop = OuterLoop(robot, params.outer_kp,
                                    integral_gain(robot, params, self.slope_bound)
                                    if integral else 0.0,
                                    oi.bound if integral else 0.0)
        self.friction: FuzzyFriction | None = None
        self.switching_fuzzy: FuzzySwitching | None = None
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        p = self.params
        self.outer_loop.reset()
        if self._use_friction:
            ff = p.fuzzy_f
            rules = ff.length_sets ** 2 * ff.velocity_sets ** 2
            rng = np.random.default_rng(ff.seed if seed is None else seed)
            self.friction = FuzzyFriction(
                GaussianSets.uniform(*ff.length_range, ff.length_sets, ff.overlap),
                GaussianSets.uniform(*ff.velocity_range, ff.velocity_sets, ff.overlap),
                gamma=p.Gamma, initial=random_centers(rng, (2, rules), *ff.initial),
                bound=ff.bound)
        if self._use_switching:
            fs = p.fuzzy_s
            # a distinct stream per subsystem, so the two never share random numbers
            rng = np.random.default_rng(fs.seed if seed is None else (seed, 1))
            sets = GaussianSets.uniform(*fs.surface_range, fs.sets, fs.overlap)
            initial = random_centers(rng, (2, fs.sets), *fs.initial)
            rate_aware = self.slope_bound < math.inf
            shape = p.rate_aware.initial_shape if rate_aware else fs.initial_shape
            if shape == "sign":  # start as the term it replaces, W sgn(s) (Eq. 11)
                initial += np.outer(self.W, np.sign(sets.centers))
            step = step_for_slope(sets, self.slope_bound) if rate_aware else math.inf
            self.switching_fuzzy = FuzzySwitching(sets, phi=p.phi, initial=initial,
                                                  bound=fs.bound, leakage=fs.leakage, step=step)
        self.law_arguments = self._law_arguments()

    def _law_arguments(self) -> tuple:
        """The constant arguments of ``sliding_mode_law`` (gains, model, both fuzzy systems);
        the rule centres inside are the live arrays, which the law adapts in place."""
        friction, switching = self.friction, self.switching_fuzzy
        ff = friction if friction is not None else self._no_friction
        fs = switching if switching is not None else self._no_switching
        lengths, _, velocities, _ = ff.sets
        return ((self.gamma, self.K, self.W), self._model,
                (friction is not None, ff.theta, lengths._centers, lengths._scales,
                 velocities._centers, velocities._scales, ff.gamma, ff.bound),
                (switching is not None, fs.theta, fs.sets._centers, fs.sets._scales, fs.phi,
                 fs.bound, fs.leakage, fs.initial, fs.step))

    def step(self, observation: Observation, reference: TaskReference,
             dt: float) -> ControlOutput:
        dt = _check_dt(dt)
        joint = self.outer_loop(reference, observation.tip, dt)  # Eq. (10), step 1
        return self.control_law(observation, joint, dt)

    def control_law(self, observation: Observation, ref: JointReference,
                    dt: float) -> ControlOutput:
        """Steps 2-6 for a given actuator-space reference (the inner loop of Fig. 4b), in one
        compiled call (``laws.sliding_mode_law``)."""
        out = np.empty((7, 2))
        sliding_mode_law(observation.q, observation.dq, ref.q, ref.dq, ref.ddq, dt,
                         *self.law_arguments, out)
        return ControlOutput(force=out[FORCE], reference=ref, error=out[ERROR], s=out[SURFACE],
                             f_hat=out[F_HAT], switching=out[SWITCHING], dynamic=out[DYNAMIC],
                             static=out[STATIC])


class RMRC(Controller):
    """Resolved motion rate control, Eq. (24), the kinematic baseline of Section 3.4.

    dq_c = J(q)^-1 (v_d + K_p (p_d - p)) is integrated into a commanded tendon length q_c
    (clipped to the stroke), and a PD tendon servo at the control rate turns it into the force
    the amplifiers apply: F_d = k_s (q_c - q) + d_s (dq_c - dq). It uses no dynamic model; the
    tip loop supplies the integral action that holds q against the backbone's stiffness. When
    the tracker gives no sample, p is the encoders' forward kinematics. One cycle is one compiled
    call (``laws.rmrc_law``), the one the compiled loop makes too.
    """

    name = "RMRC"

    def __init__(self, robot: Robot, params: ControllerParams) -> None:
        self.robot = robot
        self.Kp = np.asarray(params.rmrc.Kp, dtype=float)
        self.servo_kp, self.servo_kd = params.rmrc.servo_kp, params.rmrc.servo_kd
        # the constant arguments of ``rmrc_law`` (the compiled loop passes the same)
        self.law_arguments = (self.Kp, (float(self.servo_kp), float(self.servo_kd)),
                              (robot.L, robot.H, robot.R, robot.limits.stroke))
        # row 0: q_c (NaN until the first cycle starts it at q), row 1: the last dq_c
        self.command = np.full((2, 2), np.nan)

    @property
    def q_command(self) -> np.ndarray | None:
        """The commanded tendon lengths q_c (m); None before the first cycle."""
        return None if np.isnan(self.command[0, 0]) else self.command[0].copy()

    def reset(self, seed: int | None = None) -> None:
        self.command[:] = np.nan

    def step(self, observation: Observation, reference: TaskReference,
             dt: float) -> ControlOutput:
        dt = _check_dt(dt)
        tip = _NAN2 if observation.tip is None else np.asarray(observation.tip, dtype=float)
        p_d = np.asarray(reference.p, dtype=float)
        out = np.empty((7, 2))
        rmrc_law(observation.q, observation.dq, tip, p_d, np.asarray(reference.v, dtype=float),
                 dt, *self.law_arguments, self.command, out)
        ref = JointReference(q=self.command[0].copy(), dq=self.command[1].copy(),
                             ddq=_ZERO2.copy(), p_r=p_d)
        return ControlOutput(force=out[FORCE], reference=ref, error=out[ERROR],
                             s=out[SURFACE])


CONTROLLER_KINDS = ("SMC", "AFSMC", "AFSMC-RA", "SMC+Fuzzy_f", "SMC+Fuzzy_s", "RMRC")


def law_controller(kind: str, robot: Robot, params: ControllerParams,
                   seed: int | None = None) -> Controller:
    """A control law by name: the paper's SMC, AFSMC, SMC+Fuzzy_f, SMC+Fuzzy_s or RMRC, or
    AFSMC-RA (AFSMC with W_hat's slope bounded by the control rate, ``rate_aware``, and the
    bounded integral in Eq. (10), ``outer_integral``, unless ``params`` turn it off). Its model
    is ``robot``'s dynamics alone; ``control_core.make_controller`` also corrects the drive,
    sensor and shape effects the robot declares (``control_core.corrections``)."""
    fuzzy = {"SMC": (False, False), "AFSMC": (True, True), "AFSMC-RA": (True, True),
             "SMC+Fuzzy_f": (True, False), "SMC+Fuzzy_s": (False, True)}
    if kind == "RMRC":
        return RMRC(robot, params)
    if kind not in fuzzy:
        raise ValueError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLER_KINDS)})")
    friction, switching = fuzzy[kind]
    return SlidingModeController(robot, params, friction=friction, switching=switching,
                                 name=kind, seed=seed, rate_aware=kind == "AFSMC-RA")
