"""The simulator driver: the plant physics (``control_core.physics``) plus actuators, sensors, loads.

Per control cycle of length dt: the commanded tensions (negative entries are slack: zero force)
pass through the effects' tension delay, are held (zero-order hold) and the plant is
integrated over dt in fixed steps of at most 1 ms; then the sensors are read: quantised encoders
(behind the drive's compliance and play, if an effect has them: ``ArmTerms``) and their velocity
estimate, the tension sensors, and a tracker sample when its clock ticked (noise, latency).

Where no effect that is on refuses it (``Effect.compiled``: an actuation delay, a tracker
latency, an encoder play), a step is one compiled call (``kernels.plant_cycle``, which the
compiled closed loop calls too): at 1 kHz the Python steps cost more than the integration.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from dataclasses import dataclass

import numpy as np

from control_core import Robot
from control_core.robot import ModelEffects
from control_core.effects import EFFECTS, Effect, arm_terms, having, series, tracker_delay
from control_core.kinematics import point_kinematics, tip_point

from ..base import Driver, SensorFrame, check_command
from ..sensing import SimulatedSensors, tracker_due
from .config import EffectsSpec, PlantSpec
from .kernels import (FRAME_DQ, FRAME_FRICTION, FRAME_Q, FRAME_SIZE, FRAME_TENSIONS, FRAME_TIP,
                      FRAME_TRUE_TIP, integrate_cycle, load_start_step, plant_cycle,
                      read_encoders, remember_steps)


def combine_effects(plant: EffectsSpec, declared: ModelEffects) -> EffectsSpec:
    """Effects of a simulated world whose robot file declares some itself: each registered
    effect's parameters combine as it says (``Effect.combine``)."""
    return EffectsSpec(**{k: v for effect in EFFECTS.values()
                          for k, v in _combined(effect, plant, declared).items()})


def _combined(effect: Effect, plant: EffectsSpec, declared: ModelEffects) -> dict[str, float]:
    """A registered effect's parameters in a world with ``plant``'s and ``declared``'s."""
    if not effect.declared:
        return effect.values(plant)
    if effect.combine == "one":
        if effect.on(plant) and effect.on(declared):
            raise ValueError(f"{effect.name} is both declared by the robot and set in the plant "
                             "file")
        return effect.values(plant if effect.on(plant) else declared)
    join = series if effect.combine == "series" else operator.add
    return {p.name: join(getattr(plant, p.name), getattr(declared, p.name))
            for p in effect.parameters}


class PlantDivergedError(RuntimeError):
    """The simulated state became non-finite or ran away: the run cannot be trusted."""


@dataclass(frozen=True)
class Truth:
    """What the simulator knows and the sensors do not show, at the frame's time."""

    t: float
    q: np.ndarray  # m, true tendon-length changes
    dq: np.ndarray  # m/s
    tip: np.ndarray  # m, true tip [x, y]
    friction: np.ndarray  # N, Dahl friction of each pair (Eq. B.1), actuator space
    tensions: np.ndarray  # N, tensions acting on the tendons (after delay and slack)


class Simulator(SimulatedSensors, Driver):
    """A simulated rig: ``robot`` is the *true* arm, ``spec`` the world around it."""

    def __init__(self, robot: Robot, spec: PlantSpec, rate: float = 60.0) -> None:
        if not rate > 0.0:
            raise ValueError(f"control rate must be positive, got {rate}")
        self.robot, self.spec, self.rate = robot, spec, float(rate)
        # the world's effects: the plant file's plus any the robot's model declares
        self.effects = combine_effects(spec.effects, robot.effects)
        self.terms = arm_terms(self.effects)  # its parts of the compiled arm and drive
        self.latency = tracker_delay(self.effects)  # s, the tracker's (Effect.tracker_delay)
        # the registered effects that displace the tip from the arc's end, as they are on
        self._tip_shifts = [effect.tip_shift for effect in having("tip_shift", self.effects)]
        self._shaft_effects = having("shaft", self.effects)
        self._arm_forces = [effect.arm_force for effect in having("arm_force", self.effects)]
        self.dt = 1.0 / self.rate
        self.substeps = max(1, math.ceil(self.dt / spec.step - 1e-9))
        self.h = self.dt / self.substeps
        friction = robot.friction
        f = spec.friction
        self.friction_on = bool(f.enabled and (friction is not None or f.mu is not None))
        self.mu = f.mu if f.mu is not None else (friction.mu if friction else 0.0)
        self.sigma = f.sigma if f.sigma is not None else (friction.sigma if friction else 1.0)
        self.alpha = f.alpha if f.alpha is not None else (friction.alpha if friction else 1.0)
        if self.friction_on and (f.sigma is None and friction is None):
            raise ValueError("plant friction needs sigma: set it in the plant or the robot file")
        self.elastic = robot.E * robot.I / (robot.L * robot.R * robot.R)
        self.gravity = robot.gravity_xyz
        self.slack_count = 0
        self.q_limit = 5.0 * robot.limits.stroke  # beyond: the run cannot be trusted
        self.v_limit = 10.0  # m/s
        self._load_states = self._build_load_states()
        self.physics = self._physics_arguments()
        self._table = np.empty((self.substeps, 4))
        self._encoder_rows = np.empty((2, 2))
        # the compiled step's (kernels.plant_cycle) scratch, kept across cycles
        self._draws, self._readings = np.zeros(6), np.empty((2, 2))
        # its views: the cells', the tracker's after the cells' or alone (made once: a slice
        # is an object a cycle would make)
        self._cell_draws = self._draws[:4]
        self._tracker_draws = (self._draws[0:2], self._draws[4:6])
        self._clock, self._counters = np.zeros(2), np.zeros(2, dtype=np.int64)
        self.reset(spec.seed)

    # -- the Driver contract ---------------------------------------------------------------

    def reset(self, seed: int | None = None) -> SensorFrame:
        self.reset_sensors(self.spec.seed if seed is None else seed, self.h)
        self.t = 0.0
        self.state = np.zeros(6)  # q1, q2, dq1, dq2, f1, f2: straight, at rest, no friction
        self.applied = np.zeros(4)
        self.pending: deque[tuple[float, np.ndarray]] = deque()  # (time it acts, tensions)
        self.q_trace = np.zeros((self.substeps, 2))
        self.tip_trace = np.zeros((self.substeps, 2))
        # the true q over the last window_steps integration steps (oldest first, the last is
        # now): a window may span earlier cycles (5 ms at 1 kHz); before the reset the arm was
        # at rest where it starts
        self.q_history = np.zeros((self.window_steps + 1, 2))
        self.tip_history: deque[tuple[float, np.ndarray]] = deque()
        self.backlash_sign = np.ones(2)
        # what the encoder shafts follow (a play's state), from the arm at rest where it starts
        self._shafts = [effect.shaft(self.effects) for effect in self._shaft_effects]
        self.slack_count = 0
        self.diverged: str | None = None
        self._compiled_step = self.compiled_step_refusal() is None
        self._sensors = self.sensor_arguments()
        self._record_tip(0.0, self._tip(self.state[:2]), self.state[:2])
        encoder = self._read_encoders(self.state[:2])
        return self._frame(encoder, encoder)

    def set_load(self, mass: float, mode: str = "constant") -> None:
        """Switch the tip load from now on: ``mass`` kg hung at the tip (``constant``) or
        pulled through the plant file's pulley (``pulley``); 0 takes it off. It acts from the
        next ``step`` and stays through a ``reset`` (a reset homes the arm; the world stays).
        The plant's own world, not the robot's declared model: no controller is told of it."""
        if not (math.isfinite(mass) and mass >= 0.0) or mode not in ("constant", "pulley"):
            raise ValueError(f"a load needs a mass >= 0 kg and mode constant or pulley, got "
                             f"{mass!r} kg, {mode!r}")
        self.spec = self.spec.with_load(mass, mode, start=0.0)
        self._load_states = self._build_load_states()
        self.physics = self._physics_arguments()

    def step(self, tensions: np.ndarray) -> SensorFrame:
        if self.diverged is not None:
            raise PlantDivergedError(f"{self.diverged}; reset() before stepping again")
        command = check_command(tensions, allow_push=True)
        if self._compiled_step:
            return self._step_compiled(command)
        if command.min() < 0.0:
            self.slack_count += int(np.count_nonzero(command < 0.0))
            command = np.maximum(command, 0.0)  # a tendon cannot push: a push is slack
        table = self._tension_table(command)
        # the load may start inside this cycle: integrate up to its start, then with it
        start_step = load_start_step(self.t, self.spec.load.start, self.h, self.substeps,
                                     self.spec.load.mass > 0.0)
        for first, last in ((0, start_step), (start_step, self.substeps)):
            if last > first:
                self._integrate(table, first, last, loaded=first >= start_step)
        self.applied = table[-1].copy()
        self.t += self.dt
        if self.latency > 0.0:
            for j in range(self.substeps):
                self._record_tip(self.t - self.dt + (j + 1) * self.h, self.tip_trace[j].copy(),
                                 self.q_trace[j])
        else:
            self._record_tip(self.t, self.tip_trace[-1].copy(), self.q_trace[-1])
        seen = self._played(self.q_trace)  # what the encoder shaft follows, step by step
        if self.window_steps:  # the reading window_steps integration steps ago
            remember_steps(self.q_history, seen)
            both = self._encoder_rows
            both[0], both[1] = seen[-1], self.q_history[0]
            encoder, earlier = self._read_encoders(both)
        else:
            encoder = earlier = self._read_encoders(seen[-1])
        return self._frame(encoder, earlier)

    def compiled_step_refusal(self) -> str | None:
        """None if ``kernels.plant_cycle`` models this plant (then ``step`` is that one
        compiled call), else the reason it does not."""
        for effect in EFFECTS.values():
            if not effect.compiled and effect.on(self.effects):
                return effect.refusal
        return None

    def sensor_arguments(self) -> tuple:
        """``kernels.plant_cycle``'s sensors (the drive's effects on the encoders too)."""
        sensors, terms = self.spec.sensors, self.terms
        return (terms.stiffness, terms.play, terms.play_pair - 1,
                sensors.encoder_resolution, self.window_steps, sensors.tension_noise,
                sensors.tracker_noise, sensors.tracker_rate)

    def _step_compiled(self, command: np.ndarray) -> SensorFrame:
        """``step`` as one compiled call (``kernels.plant_cycle``): the same arithmetic and
        draws as the Python steps below, without their per-step arrays; the frame's arrays are
        views of one new array (a caller may keep the frame)."""
        sensors, z = self.spec.sensors, self._draws
        if sensors.tension_noise > 0.0:  # the simulator's order: the cells, then the tracker
            self.rng.standard_normal(out=self._cell_draws)
        if sensors.tracker_noise > 0.0 and tracker_due(self.t + self.dt, self.next_tracker_sample,
                                                       sensors.tracker_rate)[0]:
            self.rng.standard_normal(out=self._tracker_draws[sensors.tension_noise > 0.0])
        clock, counters = self._clock, self._counters
        clock[0], clock[1], counters[0] = self.t, self.next_tracker_sample, self.slack_count
        frame = np.empty(FRAME_SIZE)
        failed, due = plant_cycle(command, self.dt, clock, counters, self.physics, self.substeps,
                                  self.spec.load.start, self.spec.load.mass > 0.0,
                                  self._sensors, self.state, self.applied, self.backlash_sign,
                                  self.q_trace, self.q_history, self.tip_trace, self._table,
                                  self._encoder_rows, self._readings, z, frame)
        self.slack_count = int(counters[0])
        if failed >= 0:
            self.raise_diverged(self.t + (failed + 1) * self.h, self._table[failed])
        self.t, self.next_tracker_sample = float(clock[0]), float(clock[1])
        tip = frame[FRAME_TRUE_TIP]
        history = self.tip_history  # (no latency: the last two samples are all it keeps)
        history.append((self.t, tip))
        if len(history) > 2:
            history.popleft()
        return SensorFrame(t=self.t, q=frame[FRAME_Q], dq=frame[FRAME_DQ],
                           tensions=frame[FRAME_TENSIONS], tip=frame[FRAME_TIP] if due else None,
                           true_friction=frame[FRAME_FRICTION], true_tip=tip)

    def _played(self, trace: np.ndarray) -> np.ndarray:
        """q along this cycle's integration steps as the encoder shafts follow it: through the
        registered effects' shafts (``Effect.shaft``, e.g. a play), or ``trace`` itself."""
        for shaft in self._shafts:
            trace = shaft.follow(trace)
        return trace

    # -- what the sensors do not show -------------------------------------------------------
    @property
    def truth(self) -> Truth:
        return Truth(t=self.t, q=self.state[:2].copy(), dq=self.state[2:4].copy(),
                     tip=self.tip_history[-1][1].copy(), friction=self.state[4:6].copy(),
                     tensions=self.applied.copy())

    # -- internals -------------------------------------------------------------------------
    def _tension_table(self, command: np.ndarray) -> np.ndarray:
        """Tensions acting in each integration step of this cycle (``ArmTerms.tension_delay``)."""
        delay = self.terms.tension_delay
        table = self._table
        if delay <= 0.0:
            table[:] = command
            return table
        self.pending.append((self.t + delay, command.copy()))  # the caller may reuse its array
        for j in range(self.substeps):
            step_time = self.t + j * self.h + 1e-12
            while self.pending and self.pending[0][0] <= step_time:
                self.applied = self.pending.popleft()[1]
            table[j] = self.applied
        return table

    def _integrate(self, table: np.ndarray, first: int, last: int, loaded: bool) -> None:
        if self._arm_forces:
            self._integrate_forced(table, first, last, loaded)
            return
        failed = integrate_cycle(self.state, table, first, last, loaded, self.physics,
                                 self.q_trace, self.tip_trace)
        if failed >= 0:
            self.raise_diverged(self.t + (first + failed + 1) * self.h, table[first + failed])

    def _integrate_forced(self, table: np.ndarray, first: int, last: int, loaded: bool) -> None:
        """``_integrate`` step by step with the registered effects' forces inside the arm
        (``Effect.arm_force``, at each step's start: Q_i less F_i), each through the tendon on
        the side it acts on (F_i > 0: tendon i). The capstan friction's pulling tension is then
        the tendons' (an error of at most F (1 - exp(-mu theta)) where F passes through the
        pulling tendon: 6 mN at 1 N on the experiment robot)."""
        driven = table.copy()
        for j in range(first, last):
            for arm_force in self._arm_forces:
                force = arm_force(self.effects, self.state[:2], self.robot)
                for i in range(2):
                    driven[j, i if force[i] > 0.0 else i + 2] += abs(force[i])
            failed = integrate_cycle(self.state, driven, j, j + 1, loaded, self.physics,
                                     self.q_trace, self.tip_trace)
            if failed >= 0:
                self.raise_diverged(self.t + (j + 1) * self.h, table[j])

    def raise_diverged(self, t: float, command: np.ndarray) -> None:
        """Mark the plant diverged at time t (under ``command``) and raise the error naming it."""
        self.diverged = f"the plant diverged at t = {t:.4f} s"
        raise PlantDivergedError(
            f"plant ran away or became non-finite at t = {t:.4f} s: from q = "
            f"{self.state[:2]} m, dq = {self.state[2:4]} m/s, the integration step left "
            f"|q| <= {self.q_limit * 1e3:.0f} mm, |dq| <= {self.v_limit:g} m/s (command "
            f"{command} N)")

    def _physics_arguments(self) -> tuple:
        """The constant arguments of ``kernels.integrate_cycle``: the integration step, the
        arm, the load with and without the load on, friction, and the divergence limits."""
        (unloaded, _), (loaded, string_force) = self._load_states[False], self._load_states[True]
        px, py, pz = self.spec.load.pulley
        return (self.h, self.robot.R, self.robot.L, self.robot.H, self.elastic, *self.gravity,
                unloaded, loaded, self.terms.damping, string_force, px, py, pz,
                self.mu, self.sigma, self.alpha, self.friction_on, self.q_limit, self.v_limit)

    def _build_load_states(self) -> dict[bool, tuple[np.ndarray, float]]:
        robot, load = self.robot, self.spec.load
        g = math.sqrt(sum(x * x for x in self.gravity))
        states = {}
        for loaded in (False, True):
            tip_mass = self.terms.tip_mass
            if loaded and load.mode == "constant":
                tip_mass += load.mass
            points = np.array([
                [0.25, robot.L / 4.0, 0.0, robot.L / 2.0, 0.0, robot.m1],  # arc midpoint
                [1.0, robot.L, robot.H / 2.0, robot.L, robot.H / 2.0, robot.m2],  # end effector
                [1.0, robot.L, robot.H, robot.L, robot.H, tip_mass],  # at the tip
            ])
            states[loaded] = (points, load.mass * g if (loaded and load.mode == "pulley") else 0.0)
        return states

    def _tip(self, q: np.ndarray) -> np.ndarray:
        position = point_kinematics(tip_point(self.robot), self.robot.R, float(q[0]),
                                    float(q[1]))[0]
        return np.array(position[:2])

    def _record_tip(self, t: float, tip: np.ndarray, q: np.ndarray) -> None:
        """Keep the true tip at ``t`` (the CC arc's end of the true q, plus the registered
        effects' shifts), as long as the tracker's latency needs it."""
        latency, effects = self.latency, self.effects
        for shift in self._tip_shifts:
            tip = tip + shift(effects, q, self.robot)
        self.tip_history.append((t, tip))
        while len(self.tip_history) > 2 and self.tip_history[1][0] <= t - latency - self.dt:
            self.tip_history.popleft()

    def _read_encoders(self, q: np.ndarray) -> np.ndarray:
        """Encoder readings of the tendon lengths ``q`` (shape (2,), or (k, 2) for k instants of
        this cycle), by ``kernels.read_encoders``."""
        terms = self.terms
        reading = np.empty(q.shape)  # a new array: the frame keeps it
        read_encoders(q.reshape(-1, 2), self.applied, terms.stiffness, terms.play,
                      terms.play_pair - 1, self.backlash_sign,
                      self.spec.sensors.encoder_resolution, reading.reshape(-1, 2))
        return reading

    def _velocity(self, encoder: np.ndarray, earlier: np.ndarray) -> np.ndarray:
        """The amplifier's estimate: encoder difference over the window (true dq without one)."""
        if not self.window_steps or self.t == 0.0:
            return self.state[2:4].copy()
        return (encoder - earlier) / (self.window_steps * self.h)

    def _seen_tip(self) -> np.ndarray:
        """The tip the tracker sees now (a copy): the true tip its delay ago."""
        latency = self.latency
        if latency > 0.0:
            seen_at = self.t - latency
            times = [t for t, _ in self.tip_history]
            index = int(np.searchsorted(times, seen_at + 1e-12)) - 1
            return self.tip_history[max(index, 0)][1].copy()
        return self.tip_history[-1][1].copy()

    def _frame(self, encoder: np.ndarray, earlier: np.ndarray) -> SensorFrame:
        tensions = self.read_cells(self.applied)
        return SensorFrame(t=self.t, q=encoder, dq=self._velocity(encoder, earlier),
                           tensions=tensions, tip=self.read_tracker(self.t, self._seen_tip),
                           true_friction=self.state[4:6].copy(),
                           true_tip=self.tip_history[-1][1].copy())
