"""The nominal model of Eq. (9) as a plant: perfect sensors, tendons that cannot push.

The smallest honest plant: the control core's own model, integrated by classic RK4 with the
tensions held over each control cycle (zero-order hold), plus an optional friction law
``f(dq)`` that the controller is not told of. The full simulator (Dahl/capstan friction, slack,
sensor models, loads, extra effects) builds on the same contract.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from control_core import Observation, Robot, forward_dynamics, generalized_force, tip_position

FrictionLaw = Callable[[np.ndarray], np.ndarray]


class NominalPlant:
    """State (q, dq); ``apply`` integrates one control cycle of held tensions."""

    def __init__(self, robot: Robot, *, friction: FrictionLaw | None = None,
                 max_step: float = 1.0 / 480.0) -> None:
        self.robot = robot
        self.friction = friction
        self.max_step = max_step
        self.q = np.zeros(2)
        self.dq = np.zeros(2)
        self.time = 0.0

    def reset(self, q: np.ndarray | None = None) -> None:
        self.q = np.zeros(2) if q is None else np.asarray(q, dtype=float).copy()
        self.dq = np.zeros(2)
        self.time = 0.0

    def friction_force(self, dq: np.ndarray) -> np.ndarray:
        """The true friction f of Eq. (9) at velocity dq (zero when none is set)."""
        return np.zeros(2) if self.friction is None else np.asarray(self.friction(dq))

    def observe(self) -> Observation:
        """Encoders and tracker without noise, delay or quantisation."""
        return Observation(q=self.q.copy(), dq=self.dq.copy(),
                           tip=tip_position(self.robot, self.q))

    def apply(self, tensions: np.ndarray, dt: float) -> None:
        """Hold ``tensions`` (N, T_1..T_4) for ``dt`` seconds. Negative values are slack."""
        force = generalized_force(np.maximum(np.asarray(tensions, dtype=float), 0.0))
        substeps = max(1, int(np.ceil(dt / self.max_step - 1e-9)))
        h = dt / substeps
        q, dq = self.q, self.dq

        def rhs(q_: np.ndarray, dq_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return dq_, forward_dynamics(self.robot, q_, dq_, force - self.friction_force(dq_))

        for _ in range(substeps):
            k1q, k1v = rhs(q, dq)
            k2q, k2v = rhs(q + h / 2 * k1q, dq + h / 2 * k1v)
            k3q, k3v = rhs(q + h / 2 * k2q, dq + h / 2 * k2v)
            k4q, k4v = rhs(q + h * k3q, dq + h * k3v)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            dq = dq + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise FloatingPointError(f"plant diverged at t = {self.time:.3f} s (q = {q})")
        self.q, self.dq = q, dq
        self.time += dt
