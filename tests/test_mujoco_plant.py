"""The MuJoCo plant (drivers/mujoco): its MJCF, its statics against the CC model and beam theory,
a tendon that never pushes, its sensors, and closed-loop runs on it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import fsolve

mujoco = pytest.importorskip("mujoco")

from control_core import load_robot  # noqa: E402
from control_core.dynamics import model_terms  # noqa: E402
from control_core.kinematics import tip_position_3d  # noqa: E402
from drivers.base import CommandError  # noqa: E402
from drivers.mujoco import build_model, load_mujoco_plant  # noqa: E402
from drivers.mujoco.driver import MujocoDriver  # noqa: E402
from drivers.plants import load_any_plant, make_driver  # noqa: E402

ROBOTS = ("experiment", "simulation")


def settle(robot, links: int, tensions, seconds: float = 2.0) -> np.ndarray:
    """The tip [x, y, z] at rest under constant tensions (critically damped, no friction)."""
    arm = build_model(robot, links, timestep=5e-4, damping_ratio=1.0)
    model = mujoco.MjModel.from_xml_string(arm.xml)
    data = mujoco.MjData(model)
    data.ctrl[:] = tensions
    for _ in range(int(seconds / 5e-4)):
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel).max() < 1e-6  # at rest
    mujoco.mj_forward(model, data)
    return data.site_xpos[model.site("tip").id].copy()


def cc_static_tip(robot, tensions) -> np.ndarray:
    """The CC model's static tip: N(q) = Q with Q_i = T_{i+2} - T_i (CONVENTIONS.md)."""
    Q = np.array([tensions[2] - tensions[0], tensions[3] - tensions[1]])
    q = fsolve(lambda q: model_terms(robot, q, np.zeros(2))[2] - Q, -1e-3 * np.sign(Q + 1e-9),
               xtol=1e-10)
    assert np.abs(model_terms(robot, q, np.zeros(2))[2] - Q).max() < 1e-9
    return tip_position_3d(robot, q)


@pytest.mark.parametrize("name", ROBOTS)
def test_mjcf_builds_from_the_bundled_robots(name):
    robot = load_robot(name)
    arm = build_model(robot, 10, timestep=5e-4, frictionloss=0.3, damping_ratio=0.25)
    model = mujoco.MjModel.from_xml_string(arm.xml)
    assert model.njnt == 20 and model.ntendon == 4 and model.nu == 4
    assert np.allclose(model.jnt_stiffness, robot.E * robot.I / (robot.L / 10))  # k = E I / l
    assert np.all(model.dof_damping > 0.0) and np.allclose(model.tendon_frictionloss, 0.3)
    # the moving masses: m1 as a uniform rod (less the fixed base disk's half share), and m2
    moving = model.body_mass[1:].sum()
    assert moving == pytest.approx(robot.m1 * (1 - 1 / 20) + robot.m2, rel=1e-9)
    # first moment of m1 about the base: m1 L / 2, as the CC model's arc-midpoint mass
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    disks = [model.geom(f"disk{k}").id for k in range(11)]
    moment = sum(arm.disk_masses[k] * data.geom_xpos[g][2] for k, g in enumerate(disks))
    assert moment == pytest.approx(robot.m1 * robot.L / 2, rel=1e-9)
    # tendon 1 on +x, 2 on +y (CONVENTIONS.md); every tendon is L long when straight
    for i, (x, y) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1)), start=1):
        assert data.site_xpos[model.site(f"s{i}_10").id][:2] == pytest.approx(
            [x * robot.R, y * robot.R], abs=1e-12)
    assert data.ten_length == pytest.approx(np.full(4, robot.L), rel=1e-12)
    assert data.site_xpos[model.site("tip").id] == pytest.approx([0, 0, robot.L + robot.H])
    assert model.opt.gravity == pytest.approx(robot.gravity)


@pytest.mark.parametrize("name", ROBOTS)
def test_static_tip_agrees_with_the_cc_model_without_gravity(name):
    """Tendon tension alone bends a backbone at constant curvature, so MuJoCo's static tip must
    meet the CC model's: within 1 % of the deflection at 10 links for small bends (theta up to
    about 0.3 rad), and the gap shrinks as 1 / n^2 (the joints at the links' midpoints)."""
    robot = load_robot(name).replace(gravity=np.zeros(3))
    for tensions in ([2.0, 0, 0, 0], [0, 0, 0, 3.0], [1.5, 0, 0, 1.5]):
        cc = cc_static_tip(robot, tensions)
        deflection = np.linalg.norm(cc[:2])
        errors = [np.linalg.norm(settle(robot, n, tensions) - cc) for n in (10, 20)]
        assert errors[0] < 0.01 * deflection, (tensions, errors, deflection)
        assert 3.0 < errors[0] / errors[1] < 5.0  # second order in 1 / n


def test_gravity_sag_is_the_beam_s_not_the_cc_model_s():
    """Under its own weight the straight arm is a cantilever: MuJoCo's sag meets
    Euler-Bernoulli beam theory (uniform m1, m2 a force and a moment at the arc end) within 2 %
    (the experiment robot sags 0.14 rad: the linear theory's own error is about 1 %), while the
    one-mode CC model, stiffer as every Ritz model is, sags at least 15 % less."""
    robot = load_robot("experiment")
    EI, L, H, g = robot.E * robot.I, robot.L, robot.H, 9.8
    w, P = robot.m1 * g / L, robot.m2 * g
    M = P * H / 2
    sag = w * L**4 / (8 * EI) + P * L**3 / (3 * EI) + M * L**2 / (2 * EI)
    slope = w * L**3 / (6 * EI) + P * L**2 / (2 * EI) + M * L / EI
    beam = sag + H * slope
    tip = settle(robot, 10, np.zeros(4))
    assert tip[0] == pytest.approx(0.0, abs=1e-9) and tip[1] < 0.0  # down, along -y
    assert -tip[1] == pytest.approx(beam, rel=0.02)
    cc = cc_static_tip(robot, np.zeros(4))
    assert -cc[1] < 0.85 * -tip[1]


def test_a_tendon_never_pushes():
    robot = load_robot("experiment")
    driver = MujocoDriver(robot, load_mujoco_plant("mujoco"), rate=60.0)
    driver.reset(0)
    with pytest.raises(CommandError, match="T3 = -0.5 N would push"):
        driver.step(np.array([1.0, 0.0, -0.5, 0.0]))
    with pytest.raises(CommandError, match="not finite"):
        driver.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(CommandError, match="above the actuators' range"):
        driver.step(np.array([robot.limits.tension_max + 1.0, 0.0, 0.0, 0.0]))
    # MuJoCo itself cannot push either: a negative control is clamped to zero force
    driver.data.ctrl[:] = [-5.0, -5.0, -5.0, -5.0]
    mujoco.mj_step(driver.model, driver.data)
    assert np.all(driver.data.actuator_force == 0.0)
    # allow_push (an experiment without Eq. 12): a push is slack, and counted
    slack = MujocoDriver(robot, load_mujoco_plant("mujoco"), rate=60.0, allow_push=True)
    slack.reset(0)
    frame = slack.step(np.array([-2.0, 0.0, 0.0, 1.0]))
    assert slack.slack_count == 1 and frame.tensions[0] == pytest.approx(0.0, abs=0.3)
    assert np.all(slack.truth.tensions >= 0.0) and slack.truth.tensions[3] == pytest.approx(1.0)


def test_sensors_read_the_arm_as_a_rig_would():
    """q from the tendon lengths (q_i = l_i - L0, tendons 3 and 4 nearly -q), the tip from the
    site at H, tensions the applied forces, friction opposing the motion, noise as set."""
    robot = load_robot("experiment")
    spec = load_any_plant("mujoco")
    driver = make_driver(robot, spec, 60.0)
    frame = driver.reset(3)
    slid = 0
    assert np.all(frame.q == 0.0) and frame.backbone.shape == (spec.links + 2, 7)
    for _ in range(30):  # pull tendon 1: the arm bends to +x, q1 < 0
        frame = driver.step(np.array([4.0, 0.0, 0.0, 0.0]))
        truth = driver.truth
        # while it slides (not at a reversal within the cycle): the friction opposes dq
        if abs(truth.dq[0]) > 3e-3:
            assert truth.friction[0] * truth.dq[0] > 0.0
            slid += 1
            assert abs(truth.friction[0]) <= 2 * spec.frictionloss + 1e-9
    assert slid >= 5
    lengths = driver.data.ten_length - driver.rest_length
    assert frame.q[0] < -1e-3 and frame.true_tip[0] > 0.01
    assert lengths[2] == pytest.approx(-lengths[0], rel=0.05)  # incompressible, to first order
    assert abs(frame.q[0] - lengths[0]) <= spec.sensors.encoder_resolution / 2 + 1e-15
    assert frame.backbone[-1, :2] == pytest.approx(frame.true_tip)  # the tip row is the site
    seen = [frame.tip - frame.true_tip for frame in (driver.step(np.array([4.0, 0, 0, 0]))
                                                   for _ in range(300)) if frame.tip is not None]
    assert len(seen) == 300  # the tracker's 60 Hz: a sample every cycle at 60 Hz
    assert np.std(seen) == pytest.approx(spec.sensors.tracker_noise, rel=0.15)
    again = make_driver(robot, spec, 60.0)
    assert again.reset(3).tip == pytest.approx(driver.reset(3).tip)  # deterministic per seed


def test_the_simulator_and_mujoco_share_one_sensor_model():
    """The same [sensors] and seed: the cells' and the tracker's noise are the same draws in both
    plants (drivers/sensing.py), though the arms differ; the encoders count the same steps."""
    from drivers.simulator import Simulator, load_plant

    robot = load_robot("experiment")
    spec = load_mujoco_plant("mujoco")
    sim_spec = replace(load_plant("ideal"), sensors=spec.sensors)
    plants = (MujocoDriver(robot, spec, 60.0), Simulator(robot, sim_spec, rate=60.0))
    noise = {}
    for driver in plants:
        driver.reset(7)
        rows = []
        for k in range(40):  # the tracker's rate (60 Hz) at 60 Hz: a sample each cycle
            frame = driver.step(np.array([3.0, 1.0, 0.5, 2.0]))
            cells = frame.tensions - driver.truth.tensions
            rows.append(np.concatenate([cells, frame.tip - frame.true_tip]))
            resolution = spec.sensors.encoder_resolution
            assert np.allclose(frame.q / resolution, np.rint(frame.q / resolution), atol=1e-6)
        noise[type(driver).__name__] = np.array(rows)
        assert driver.stated_noise() == (spec.sensors.tracker_noise, spec.sensors.tension_noise)
    mj, sim = noise["MujocoDriver"], noise["Simulator"]
    assert np.std(sim[:, :4]) == pytest.approx(spec.sensors.tension_noise, rel=0.3)
    # the cells' noise is the same draw times the same sigma (tensions differ a little, 1e-16)
    assert np.allclose(mj, sim, rtol=0.0, atol=1e-12)


def test_a_load_pulls_the_tip_down():
    robot = load_robot("experiment")
    driver = make_driver(robot, load_any_plant("mujoco"), 60.0)
    driver.reset(0)
    for _ in range(120):
        driver.step(np.zeros(4))
    unloaded = driver.truth.tip
    driver.set_load(0.05)
    for _ in range(120):
        driver.step(np.zeros(4))
    # 50 g at the tip, about twice the end effector's weight at twice its lever: many mm lower
    assert driver.truth.tip[1] < unloaded[1] - 0.01
    with pytest.raises(ValueError, match="mass >= 0"):
        driver.set_load(-1.0)


def test_a_20_s_afsmc_ra_run_completes_and_stays_in_the_workspace():
    """The default live controller on a plant its model was not built from: 20 s of the circle
    (one lap of 20 s) on the MuJoCo arm, through the step-by-step loop, stays in the workspace
    with tensions in [0, T_max] and tracks to within a few mm (it is no claim about accuracy:
    that is the experiments' job)."""
    from app.loop.headless import run_closed_loop
    from control_core import load_controller, make_controller
    from control_core.inverse_kinematics import outside_workspace
    from control_core.trajectory_files import load_trajectory

    robot, params = load_robot("experiment"), load_controller("experiment")
    trajectory = load_trajectory("circle", robot, period=20.0, cycles=1)
    driver = make_driver(robot, load_any_plant("mujoco"), params.rate)
    run = run_closed_loop(robot, make_controller("AFSMC-RA", robot, params), trajectory, driver,
                          duration=20.0, seed=0)
    assert len(run.t) == 1200 and np.all(np.isfinite(run.true_tip))
    assert not outside_workspace(robot, run.true_tip).any()
    assert run.tensions.min() >= 0.0 and run.command.max() <= robot.limits.tension_max
    errors = np.linalg.norm(run.true_tip - run.tip_desired, axis=1)
    assert np.sqrt(np.mean(errors[run.t > 5.0] ** 2)) < 5e-3
    assert np.all(np.isfinite(run.true_friction))  # MuJoCo's own friction, for FERMSE


def test_the_core_runs_on_the_mujoco_plant_and_publishes_its_shape(tmp_path):
    """`tdcr core --plant mujoco` (so `tdcr console --plant mujoco`): the MuJoCo driver with the
    command line's damping ratio, and states that carry the arm's own disk frames."""
    from app.wire.bus import MemoryBus
    from app.cli import _make_core, build_parser
    from app.live.core_process import serve
    from app.wire.messages import Start, TakeControl, decode, encode

    argv = ["core", "--plant", "mujoco", "--damping-ratio", "0.5", "--record", str(tmp_path)]
    core, driver = _make_core(build_parser().parse_args(argv))
    assert isinstance(driver, MujocoDriver) and driver.spec.damping_ratio == 0.5
    assert "MuJoCo" in core.driver_name
    with pytest.raises(ValueError, match="damping ratio of at least"):  # (tdcr says it)
        _make_core(build_parser().parse_args(["core", "--plant", "mujoco",
                                              "--damping-ratio", "0"]))
    hub = MemoryBus.Hub()
    console, states = MemoryBus(hub), []
    console.declare_alive("tdcr/alive/console/test")

    def on_state(key, payload):
        states.append(decode(payload))
        if states[-1].seq == 1:
            console.publish("tdcr/command", encode(TakeControl(console="test")))
        if states[-1].seq == 3:
            console.publish("tdcr/command", encode(Start(console="test", period=6.0,
                                                         cycles=1)))
    console.subscribe("tdcr/state", on_state)
    serve(core, driver, MemoryBus(hub), max_cycles=240, pace=False)
    assert states[-1].mode.value in ("approach", "running")
    shape = np.array(states[-1].backbone)
    assert shape.shape == (driver.spec.links + 2, 7)
    assert shape[-1, :2] == pytest.approx(states[-1].tip, abs=2e-3)  # the tracker saw it
    # the core's own run log records that arm too, as an experiment's does on this plant
    from app.records.runlog import read_run
    from app.records.shape_columns import split_shape

    running = [s for s in states if s.mode.value == "running"]
    assert len(running) > 10
    (log,) = tmp_path.glob("*.csv")
    run = read_run(log)
    recorded, _ = split_shape(run.extras, log)
    assert recorded is not None and recorded.shape == (len(run.t), driver.spec.links + 2, 3)
    assert run.sidecar["shape"].startswith(f"the plant's own backbone: {driver.spec.links + 1}")
    # and the world it ran in, so that a retrack reruns it there (drivers.plants.live_plant)
    assert (run.header.config.plant, run.header.config.damping_ratio) == ("mujoco", 0.5)
    assert not np.isnan(recorded).any()  # at 60 Hz every row carries it (SHAPE_RATE)
    assert recorded[-1] == pytest.approx(np.array(states[-1].backbone)[:, :3], abs=1e-7)


def test_an_experiment_runs_on_the_mujoco_plant_and_a_single_tendon_run_is_slack():
    from app.studies.experiments import RunSpec, execute

    result = execute(RunSpec(robot="experiment", plant="mujoco", controller="AFSMC",
                             trajectory="circle", period=6.0, cycles=1, allocation="single"))
    assert result.sidecar["config"]["plant"] == "mujoco" and result.slack_commands > 0
    assert np.isfinite(result.metrics["rmse_mm"]) and result.metrics["min_tension_N"] >= 0.0
    with pytest.raises(ValueError, match="no capstan coefficient"):
        execute(RunSpec(robot="experiment", plant="mujoco", controller="SMC",
                        trajectory="circle", mu=0.2))


def test_the_disk_frames_are_mujoco_s_own():
    robot = load_robot("experiment")
    driver = MujocoDriver(robot, load_mujoco_plant("mujoco"), rate=60.0)
    driver.reset(0)
    for _ in range(30):
        driver.step(np.array([6.0, 0.0, 0.0, 2.0]))
    frames = driver.disk_frames()
    for row, site in zip(frames, driver._frame_sites):
        expected = np.empty(4)
        mujoco.mju_mat2Quat(expected, driver.data.site_xmat[site])
        assert row[3:] == pytest.approx(expected, abs=1e-12)
        assert row[:3] == pytest.approx(driver.data.site_xpos[site])
    assert frames[0, :3] == pytest.approx(np.zeros(3))  # the base disk does not move


def test_the_arm_needs_some_damping_and_then_its_step_resolves_it():
    """Undamped, the chain's fast modes diverge (refused by name); with the least damping
    allowed and no friction, a hard tension profile stays bounded at the plant's 0.5 ms step,
    and halving the step changes the motion by little: the step resolves the dynamics."""
    from drivers.mujoco.model import MIN_DAMPING_RATIO

    robot = load_robot("experiment")
    with pytest.raises(ValueError, match="damping ratio of at least"):
        build_model(robot, 10, timestep=5e-4, damping_ratio=0.0)
    for links in (10, 40):
        tips = []
        for step in (5e-4, 2.5e-4):
            arm = build_model(robot, links, timestep=step, damping_ratio=MIN_DAMPING_RATIO)
            model = mujoco.MjModel.from_xml_string(arm.xml)
            data = mujoco.MjData(model)
            for k in range(int(1.0 / step)):
                data.ctrl[:] = [10.0 * (k * step % 0.4 < 0.2), 0.0, 5.0, 0.0]
                mujoco.mj_step(model, data)
            assert np.all(np.isfinite(data.qpos)) and np.abs(data.qvel).max() < 10.0
            mujoco.mj_forward(model, data)
            tips.append(data.site_xpos[model.site("tip").id].copy())
        assert np.linalg.norm(tips[0] - tips[1]) < 5e-4, links


def test_tdcr_track_runs_on_the_mujoco_plant(capsys):
    from app.cli import main

    assert main(["track", "--robot", "experiment", "--plant", "mujoco", "--controllers",
                 "AFSMC-RA", "--period", "6", "--cycles", "1"]) == 0
    out = capsys.readouterr().out
    assert "MuJoCo (mujoco plant, 20 links" in out and "AFSMC-RA" in out.splitlines()[-1]


class SplitStepped(MujocoDriver):
    """The driver as it stepped before ``mj_step`` with ``nstep``: ``mj_step2``, ``mj_step1``
    per substep, in Python (the loaded path still does that), and its load in numpy."""

    def _advance(self):
        return self._advance_loaded()

    def _apply_load(self) -> None:
        load, data = self.spec.load, self.data
        if load.mass <= 0.0 or self.t < load.start:
            data.xfrc_applied[self.end_body] = 0.0
            return
        tip = data.site_xpos[self.tip_site]
        g = np.asarray(self.robot.gravity_xyz)
        if load.mode == "constant":
            force = load.mass * g
        else:
            towards = np.asarray(load.pulley) - tip
            force = load.mass * float(np.linalg.norm(g)) * towards / np.linalg.norm(towards)
        data.xfrc_applied[self.end_body, :3] = force
        data.xfrc_applied[self.end_body, 3:] = np.cross(tip - data.xipos[self.end_body], force)


@pytest.mark.parametrize("rate, frictionloss, load", [
    (60.0, 0.3, None), (1000.0, 0.3, None), (200.0, 0.0, None), (60.0, 0.3, "constant"),
    (60.0, 0.3, "pulley")])
def test_the_batched_step_gives_the_split_step_s_trajectory_bit_for_bit(rate, frictionloss,
                                                                         load):
    """The fast path changes the number of Python calls, not the physics: every reading of a
    switching, friction-reversing command sequence is the per-substep loop's, exactly."""
    robot = load_robot("experiment")
    spec = replace(load_mujoco_plant("mujoco"), frictionloss=frictionloss)
    if load is not None:
        spec = spec.with_load(0.05, load)
    fast, slow = MujocoDriver(robot, spec, rate=rate), SplitStepped(robot, spec, rate=rate)
    assert fast.substeps > fast.window_steps or rate == 1000.0
    frames = [(fast.reset(4), slow.reset(4))]
    rng = np.random.default_rng(0)
    for k in range(int(2.0 * rate) if rate < 500 else 400):
        phase = (k // max(1, int(rate / 6))) % 2  # reverses a few times a second
        command = np.array([6.0, 1.0, 0.5, 3.0]) if phase else np.array([0.5, 4.0, 7.0, 0.5])
        command = command + rng.uniform(0.0, 0.5, 4)
        frames.append((fast.step(command), slow.step(command)))
    moved = 0
    for a, b in frames:
        for name in ("t", "q", "dq", "tensions", "tip", "true_friction", "true_tip"):
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None and y is None) or np.array_equal(x, y), name
        assert a.backbone == pytest.approx(b.backbone, abs=1e-12)
        moved += abs(a.true_friction[0]) > 0.1 if frictionloss else 0
    assert np.array_equal(fast.data.qpos, slow.data.qpos)
    assert np.abs(frames[-1][0].q).max() > 1e-3  # the arm moved
    if frictionloss:
        assert moved > 10  # and slid against friction, both ways
