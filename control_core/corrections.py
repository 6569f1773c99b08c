"""A correction layer that lets any :class:`Controller` use the drive, sensor and shape effects
of a model (``robot.effects``, e.g. found by ``tdcr residual`` and written to ``model.toml``).

The dynamics effects (a tip payload, a backbone damping, a stiffness) enter the control law
through the controller's own model. The others do not: the law sees the encoders, the tracker
and the force it commands as if they were ideal, and the arm as the CC arc. :class:`CorrectedController`
wraps a controller and undoes them around it, with the same physics as the simulator's effects
of the same names (``drivers/simulator``) and the residual analysis's ``declared_q``:

- a series stiffness k of the tendons (``ArmTerms.stiffness``, e.g. ``tendon_compliance``): the
  motor-side encoder reads ``q + Q / (2 k)``; the reading is corrected with the generalized
  force acting at that time (the command the wrapper issued, acting the tension delay after it
  was issued).
- a force-sided play b (``ArmTerms.play``, e.g. ``backlash``): the encoder reads
  ``q + (b/2) sgn(Q_pair)``, the sign of the latest non-zero acting Q of the pair; subtracted.
- a tracker delay l (``Effect.tracker_delay``, e.g. ``tracker_latency``): a tracker sample
  shows the tip of ``l`` earlier; it is shifted to now by the motion the (corrected) encoders
  saw in between, ``p(q(t)) - p(q(t - l))``, the encoder path interpolated between cycles (the
  encoders have no latency).
- a tension delay d (``ArmTerms.tension_delay``, e.g. ``actuation_delay``): the force commanded
  now acts at ``t + d``. The wrapper predicts the
  state then (a Smith predictor): the declared model (M, C, N, damping, and the controller's
  own friction estimate f_hat) integrated from the measured state over the commands still in
  flight, and gives the controller that predicted state with the reference extrapolated to
  ``t + d``, so the force it computes is the one needed when it acts.
- each registered effect's term (``control_core.effects``, ``Effect.correction``): on the
  encoder reading first (``encoder_play``'s ``Reading``: the half play added on the side of the
  reading's latest motion), and into the law's model's frame after the tracker's latency and
  before the Smith predictor (``tip_offset``'s ``ArcFrame``: the tracker sample and the
  reference moved into the CC arc's frame).

The wrapper is pure (no I/O, no threads; state reset by :meth:`reset`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .controllers import ControlOutput, Controller, Observation, law_controller
from .effects import arm_terms, corrections, having, tracker_delay
from .effects.play import pulled_side
from .dynamics import model_terms
from .kinematics import tip_position
from .reference import TaskReference
from .gains import ControllerParams
from .robot import ModelEffects, Robot

PREDICTION_STEP = 1e-3  # s, the Smith predictor's integration step


@dataclass(frozen=True)
class _Reference:
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


def needs_correction_layer(effects: ModelEffects) -> bool:
    """Whether ``effects`` declares an effect the law alone does not use (drive, sensor, shape):
    a tension delay, a compliance or play in the drive (``ArmTerms``), a tracker delay, or a
    registered effect's correction term."""
    terms = arm_terms(effects)
    return bool(terms.tension_delay or terms.stiffness or terms.play
                or having("correction", effects) or tracker_delay(effects) > 0.0)


class CorrectedController(Controller):
    """``inner`` with its observations corrected and, under an actuation delay, its state
    predicted to when its command acts (module docstring)."""

    def __init__(self, inner: Controller, robot: Robot) -> None:
        self.inner, self.robot, self.drive = inner, robot, robot.terms
        self.correction_terms = corrections(robot.effects)
        self.latency = tracker_delay(robot.effects)
        self.frame_terms = [term for term in self.correction_terms if term.moves_frame]
        self.name = f"{inner.name}+corrections"
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        self.t = 0.0
        # commands issued: (time they act, generalized force); the force before any is zero
        self.commands: deque[tuple[float, np.ndarray]] = deque([(-np.inf, np.zeros(2))])
        self.backlash_side = 1.0
        self.q_history: deque[tuple[float, np.ndarray]] = deque()
        self.f_hat = np.zeros(2)
        for term in self.correction_terms:
            term.reset()

    # -- what acts, and what the encoders and tracker really saw -----------------------------
    def _acting(self, t: float) -> np.ndarray:
        """The generalized force acting at ``t``: the latest command whose delayed start <= t."""
        force = self.commands[0][1]
        for start, value in self.commands:
            if start <= t + 1e-12:
                force = value
            else:
                break
        return force

    def _encoders(self, q: np.ndarray) -> np.ndarray:
        drive = self.drive
        out = np.array(q, dtype=float)
        for term in self.correction_terms:
            out = term.encoders(out)
        if drive.stiffness or drive.play:
            acting = self._acting(self.t)
            if drive.stiffness:
                out -= acting / (2.0 * drive.stiffness)
            if drive.play:
                pair = int(drive.play_pair) - 1
                self.backlash_side = pulled_side(self.backlash_side, float(acting[pair]))
                out[pair] -= 0.5 * drive.play * self.backlash_side
        return out

    def _q_at(self, t: float) -> np.ndarray:
        times = [s for s, _ in self.q_history]
        values = np.array([v for _, v in self.q_history])
        return np.array([np.interp(t, times, values[:, j]) for j in range(2)])

    def _tracker(self, tip: np.ndarray | None, q: np.ndarray) -> np.ndarray | None:
        latency = self.latency
        if tip is None or not np.all(np.isfinite(tip)) or not latency:
            return tip
        seen = self._q_at(self.t - latency)
        return (np.asarray(tip, dtype=float) + tip_position(self.robot, q)
                - tip_position(self.robot, seen))

    # -- the Smith predictor ----------------------------------------------------------------
    def _predict(self, q: np.ndarray, dq: np.ndarray, horizon: float) -> tuple[np.ndarray,
                                                                                np.ndarray]:
        """(q, dq) at ``t + horizon`` under the commands in flight, by the declared model with
        the controller's friction estimate (semi-implicit Euler, ``PREDICTION_STEP``)."""
        steps = max(int(np.ceil(horizon / PREDICTION_STEP - 1e-9)), 1)
        h = horizon / steps
        damping = self.drive.damping
        q, dq = q.copy(), dq.copy()
        for j in range(steps):
            M, C, N = model_terms(self.robot, q, dq)
            force = self._acting(self.t + j * h)
            ddq = np.linalg.solve(M, force - C @ dq - N - damping * dq - self.f_hat)
            dq = dq + h * ddq
            q = q + h * dq
        return q, dq

    def step(self, observation: Observation, reference: TaskReference,
             dt: float) -> ControlOutput:
        q = self._encoders(observation.q)
        self.q_history.append((self.t, q))
        keep = self.t - self.latency - 2.0 * dt
        while len(self.q_history) > 2 and self.q_history[1][0] <= keep:
            self.q_history.popleft()
        tip = self._tracker(observation.tip, q)
        if self.frame_terms:  # the registered effects' terms: into the law's model's frame
            p = np.asarray(reference.p, dtype=float)
            for term in self.frame_terms:
                tip, p = term.to_model_frame(tip, p)
            reference = _Reference(p=p, v=reference.v, a=reference.a)
        dq = np.asarray(observation.dq, dtype=float)
        delay = self.drive.tension_delay
        if delay > 0.0:
            q_now = q
            q, dq = self._predict(q, dq, delay)
            if tip is not None and np.all(np.isfinite(tip)):
                tip = tip + tip_position(self.robot, q) - tip_position(self.robot, q_now)
            p, v, a = (np.asarray(x, dtype=float) for x in (reference.p, reference.v,
                                                            reference.a))
            reference = _Reference(p=p + delay * v + 0.5 * delay ** 2 * a, v=v + delay * a, a=a)
        output = self.inner.step(Observation(q=q, dq=dq, tip=tip), reference, dt)
        self.f_hat = np.asarray(output.f_hat, dtype=float)
        self.commands.append((self.t + delay, np.asarray(output.force, dtype=float).copy()))
        while len(self.commands) > 1 and self.commands[1][0] <= self.t - dt:
            self.commands.popleft()
        self.t += dt
        return output


def corrected_controller(inner: Controller, robot: Robot) -> Controller:
    """``inner`` wrapped in :class:`CorrectedController` when ``robot`` declares a drive,
    sensor or shape effect, else ``inner`` itself (the dynamics effects are in its own model;
    a controller already wrapped is not wrapped again)."""
    if isinstance(inner, CorrectedController) or not needs_correction_layer(robot.effects):
        return inner
    return CorrectedController(inner, robot)


def make_controller(kind: str, robot: Robot, params: ControllerParams,
                    seed: int | None = None) -> Controller:
    """The controller ``kind`` (``controllers.law_controller``) with all of ``robot``'s model in
    it: its dynamics in the law, its drive, sensor and shape effects through the correction
    layer. So a ``model.toml`` that ``tdcr residual`` wrote is used whole wherever a robot file
    is (``tdcr track``, ``tdcr core``, ``tdcr experiment``)."""
    return corrected_controller(law_controller(kind, robot, params, seed=seed), robot)
