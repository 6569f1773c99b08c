"""The MuJoCo plant behind the ``Driver`` contract: physics someone else wrote.

Per control cycle of length dt: the commanded tensions are the actuators' controls, held
(zero-order hold) over ``substeps`` MuJoCo steps of h = dt / substeps <= the plant file's
timestep. The sensors then read the arm as a rig's would:

- q_i = l_i - L0 of tendons 1 and 2 (MuJoCo's tendon lengths; L0 their straight length), as an
  encoder on the motor would, quantised by the encoder resolution; dq the tendon velocity, or
  the encoder difference over the velocity window;
- the tensions MuJoCo applied (the actuator forces, never negative), with the tension noise;
- the tip from the site H along the end tangent, as a tracker would, with its noise and rate.

The stepping is split (``mj_step2`` then ``mj_step1``), so after each step the positions,
tendon lengths and sites are those of the new state: a frame is what the arm is at its time.
A negative command is refused (``CommandError``), as a hardware driver does, unless the driver
is built with ``allow_push=True`` (an experiment that shows what an allocation without Eq. 12
commands): then a push is slack (zero force) and counted, as the simulator does. Either way
MuJoCo's actuators cannot push: their control and force ranges are [0, T_max].
"""

from __future__ import annotations

import math

import numpy as np

from control_core import Robot

from ..base import CommandError, Driver, SensorFrame, check_command
from ..sensing import SimulatedSensors, window_steps
from ..simulator import PlantDivergedError, Truth
from .config import MujocoSpec
from .model import ArmModel, build_model


def _mujoco():
    try:
        import mujoco
    except ImportError as error:  # the optional extra
        raise ImportError("the MuJoCo plant needs the mujoco extra: pip install -e "
                          "'.[mujoco]'") from error
    return mujoco


class MujocoDriver(SimulatedSensors, Driver):
    """The arm ``robot`` in MuJoCo, in the world ``spec`` (``assets/plants/mujoco.toml``)."""

    def __init__(self, robot: Robot, spec: MujocoSpec, rate: float = 60.0, *,
                 allow_push: bool = False) -> None:
        if not (math.isfinite(rate) and rate > 0.0):
            raise ValueError(f"control rate must be positive, got {rate}")
        mujoco = self._mj = _mujoco()
        self.robot, self.spec, self.rate = robot, spec, float(rate)
        self.allow_push = allow_push
        self.dt = 1.0 / self.rate
        self.substeps = max(1, math.ceil(self.dt / spec.timestep - 1e-9))
        self.h = self.dt / self.substeps
        self.arm: ArmModel = build_model(robot, spec.links, timestep=self.h,
                                         frictionloss=spec.frictionloss,
                                         damping_ratio=spec.damping_ratio,
                                         integrator=spec.integrator)
        self.model = mujoco.MjModel.from_xml_string(self.arm.xml)
        self.data = mujoco.MjData(self.model)
        model = self.model
        self.tip_site = model.site("tip").id
        self.end_body = model.body(f"link{spec.links}").id
        self.centre_sites = np.array([model.site(f"c{k}").id for k in range(spec.links + 1)])
        self._frame_sites = np.array([*self.centre_sites.tolist(), self.tip_site])
        self._frame_bodies = model.site_bodyid[self._frame_sites]
        if np.any(model.site_quat[self._frame_sites] != [1.0, 0.0, 0.0, 0.0]):
            raise AssertionError("a disk site is rotated in its body: disk_frames assumes not")
        self._friction_kind = mujoco.mjtConstraint.mjCNSTR_FRICTION_TENDON
        self.tension_max = robot.limits.tension_max
        self.q_limit = 5.0 * robot.limits.stroke  # beyond: the run cannot be trusted
        window = spec.sensors.velocity_window
        if window_steps(window, self.h) > self.substeps:
            raise ValueError(f"velocity window {window} s is longer than the control cycle "
                             f"{self.dt} s")
        self._gravity_norm = float(np.linalg.norm(robot.gravity_xyz))
        self._kept_shapes: list[np.ndarray] | None = None
        self.reset(spec.seed)

    def keep_shapes(self) -> None:
        """From the next ``reset`` on, keep the points of every frame's backbone (disks, then
        the tip; m) for a run log (``kept_shapes``). Off by default: a live core runs for hours."""
        self._kept_shapes = []

    def kept_shapes(self) -> np.ndarray:
        """(frames, n + 2, 3): the backbone points of every frame since the last ``reset``
        (the reset's first), as ``keep_shapes`` asked."""
        if self._kept_shapes is None:
            raise RuntimeError("keep_shapes() was not called: no shapes were kept")
        return np.array(self._kept_shapes)

    # -- the Driver contract ---------------------------------------------------------------

    def reset(self, seed: int | None = None) -> SensorFrame:
        mujoco = self._mj
        self.reset_sensors(self.spec.seed if seed is None else seed, self.h)
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_step1(self.model, self.data)  # kinematics of the straight arm
        self.rest_length = self.data.ten_length.copy()  # L0 of each tendon
        n = self.data.nefc  # the constraint rows mj_step1 made: the same every step
        self._tendon_friction_rows = bool(
            n == 4 and np.all(self.data.efc_type[:n] == self._friction_kind)
            and np.array_equal(self.data.efc_id[:n], np.arange(4)))
        self.t = 0.0
        self.applied = np.zeros(4)
        self.friction = np.zeros(2)
        self.slack_count = 0
        self.diverged: str | None = None
        if self._kept_shapes is not None:
            self._kept_shapes = []
        encoder = self.read_encoder(self._true_q())
        self.previous_encoder = encoder
        return self._frame(encoder, self._true_dq())

    def step(self, tensions: np.ndarray) -> SensorFrame:
        if self.diverged is not None:
            raise PlantDivergedError(f"{self.diverged}; reset() before stepping again")
        command = check_command(tensions, allow_push=self.allow_push)
        if command.min() < 0.0:  # (only with allow_push)
            self.slack_count += int(np.count_nonzero(command < 0.0))
            command = np.maximum(command, 0.0)
        if command.max() > self.tension_max * (1.0 + 1e-9):
            i = int(np.argmax(command))
            raise CommandError(f"tension command T{i + 1} = {command[i]} N is above the "
                               f"actuators' range (0-{self.tension_max:g} N)")
        mujoco, data = self._mj, self.data
        data.ctrl[:] = command
        load = self.spec.load
        if load.mass > 0.0 and self.t >= load.start:
            earlier = self._advance_loaded()
        else:
            data.xfrc_applied[self.end_body] = 0.0
            earlier = self._advance()
        self.t += self.dt
        self.applied = data.actuator_force.copy()
        q = self._true_q()
        # (a sum is finite only if every term is: one reduction instead of two)
        if not (math.isfinite(data.qpos.sum() + data.qvel.sum())
                and np.all(np.abs(q) <= self.q_limit)
                and data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0):
            self.diverged = f"the MuJoCo plant diverged at t = {self.t:.4f} s"
            raise PlantDivergedError(f"{self.diverged}: q = {q} m (limit "
                                     f"{self.q_limit * 1e3:.0f} mm), command {command} N")
        encoder = self.read_encoder(q)
        if self.window_steps:
            if earlier is None:  # (window == cycle: the reading at the cycle's start)
                earlier = self.previous_encoder
            dq = (encoder - earlier) / (self.window_steps * self.h)
        else:
            dq = self._true_dq()
        self.previous_encoder = encoder
        return self._frame(encoder, dq)

    def close(self) -> None:
        self.data.ctrl[:] = 0.0  # no tension

    # -- the world --------------------------------------------------------------------------
    def set_load(self, mass: float, mode: str = "constant") -> None:
        """A tip load from the next ``step`` on, as ``Simulator.set_load``: ``mass`` kg hung at
        the tip (``constant``) or pulled towards the plant file's pulley (``pulley``)."""
        if not (math.isfinite(mass) and mass >= 0.0) or mode not in ("constant", "pulley"):
            raise ValueError(f"a load needs a mass >= 0 kg and mode constant or pulley, got "
                             f"{mass!r} kg, {mode!r}")
        self.spec = self.spec.with_load(mass, mode, start=0.0)

    @property
    def truth(self) -> Truth:
        return Truth(t=self.t, q=self._true_q(), dq=self._true_dq(), tip=self._true_tip(),
                     friction=self.friction.copy(), tensions=self.applied.copy())

    def disk_frames(self) -> np.ndarray:
        """The disks' frames from the base to the arc end, then the tip's: (n + 2, 7) rows of
        [x, y, z, qw, qx, qy, qz] (m, unit quaternion), the arm as MuJoCo has it."""
        data = self.data
        rows = np.empty((len(self._frame_sites), 7))
        rows[:, :3] = data.site_xpos[self._frame_sites]
        # a site has its body's orientation (none is rotated): MuJoCo's own body quaternions,
        # with the sign that makes qw >= 0 (the same rotation), as mju_mat2Quat gives it
        quats = data.xquat[self._frame_bodies]
        rows[:, 3:] = quats * np.where(quats[:, :1] < 0.0, -1.0, 1.0)
        return rows

    # -- internals -------------------------------------------------------------------------
    def _true_q(self) -> np.ndarray:
        return self.data.ten_length[:2] - self.rest_length[:2]

    def _true_dq(self) -> np.ndarray:
        return self.data.ten_velocity[:2].copy()

    def _true_tip(self) -> np.ndarray:
        return self.data.site_xpos[self.tip_site, :2].copy()

    def _advance(self) -> np.ndarray | None:
        """The cycle's substeps without a load; returns the encoder ``window_steps`` steps
        before the cycle's end (None without a window). The split stepping (``mj_step2`` ...
        ``mj_step1``) is kept where a reading falls between two steps; between readings the
        pairs ``mj_step1``, ``mj_step2`` are one ``mj_step`` (the same calls inside MuJoCo: the
        same trajectory, bit for bit, tested) with ``nstep``, so a 60 Hz cycle is a handful of
        calls instead of 68."""
        substeps, window = self.substeps, self.window_steps
        earlier = None
        if window:
            before = substeps - window  # substeps before the window's first reading
            if before:
                self._substeps(before)
                self._mj.mj_step1(self.model, self.data)
            earlier = self.read_encoder(self._true_q())
            self._substeps(window)
        else:
            self._substeps(substeps)
        self.friction = self._friction()  # of the last step's constraint solve
        self._mj.mj_step1(self.model, self.data)  # the new state's kinematics, tendon lengths
        return earlier

    def _substeps(self, n: int) -> None:
        """``n`` >= 1 steps from a state whose kinematics are current, ending before the last
        step's closing ``mj_step1`` (so its constraint forces can still be read)."""
        mujoco, model, data = self._mj, self.model, self.data
        mujoco.mj_step2(model, data)
        if n > 1:
            mujoco.mj_step(model, data, n - 1)

    def _advance_loaded(self) -> np.ndarray | None:
        """The cycle's substeps with a tip load, which follows the tip: set before every step
        from the kinematics of the step before (so one MuJoCo call cannot run several)."""
        mujoco, model, data = self._mj, self.model, self.data
        earlier = None
        for j in range(self.substeps):
            if j == self.substeps - self.window_steps:  # the encoder window_steps steps ago
                earlier = self.read_encoder(self._true_q())
            self._apply_load()
            mujoco.mj_step2(model, data)
            if j == self.substeps - 1:
                self.friction = self._friction()  # of this step's constraint solve
            mujoco.mj_step1(model, data)  # the new state's kinematics and tendon lengths
        return earlier

    def _apply_load(self) -> None:
        """The tip load as a force at the tip site on the last link (xfrc_applied acts at the
        body's centre of mass: the force's moment about it goes with it). In Python floats:
        the same products as numpy's for 3-vectors (tested bit for bit), at a tenth of the
        cost, 34 times a 60 Hz cycle."""
        load, data = self.spec.load, self.data
        if load.mass <= 0.0 or self.t < load.start:
            data.xfrc_applied[self.end_body] = 0.0
            return
        tx, ty, tz = data.site_xpos[self.tip_site].tolist()
        if load.mode == "constant":
            gx, gy, gz = self.robot.gravity_xyz
            fx, fy, fz = load.mass * gx, load.mass * gy, load.mass * gz
        else:  # a string from the tip over the pulley to the weight: m |g| towards the pulley
            px, py, pz = load.pulley
            ux, uy, uz = px - tx, py - ty, pz - tz
            pull = load.mass * self._gravity_norm
            length = float(np.linalg.norm((ux, uy, uz)))
            fx, fy, fz = pull * ux / length, pull * uy / length, pull * uz / length
        cx, cy, cz = data.xipos[self.end_body].tolist()
        rx, ry, rz = tx - cx, ty - cy, tz - cz
        data.xfrc_applied[self.end_body] = (fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz,
                                            rx * fy - ry * fx)

    def _friction(self) -> np.ndarray:
        """MuJoCo's tendon friction loss as the CC model's f per pair (actuator space, on the
        left of M ddq + ... + f = Q): tendon i's length moves with +dq_i, tendon i + 2's with
        -dq_i, and the constraint force acts on the arm, so f_i = F_{i+2} - F_i."""
        data = self.data
        n = data.nefc
        if n == 4 and self._tendon_friction_rows:  # the model's only constraints (no contacts,
            force = data.efc_force  # limits or equalities): rows 0-3, tendons 1-4 in order
            return np.array([force[2] - force[0], force[3] - force[1]])
        forces = np.zeros(4)
        rows = data.efc_type[:n] == self._friction_kind
        forces[data.efc_id[:n][rows]] = data.efc_force[:n][rows]
        return np.array([forces[2] - forces[0], forces[3] - forces[1]])

    def _frame(self, encoder: np.ndarray, dq: np.ndarray) -> SensorFrame:
        tensions = self.read_cells(self.applied)
        backbone = self.disk_frames()
        if self._kept_shapes is not None:
            self._kept_shapes.append(backbone[:, :3].copy())  # (not a view of the frame)
        return SensorFrame(t=self.t, q=encoder, dq=dq, tensions=tensions,
                           tip=self.read_tracker(self.t, self._true_tip),
                           true_friction=self.friction.copy(), true_tip=self._true_tip(),
                           backbone=backbone)
