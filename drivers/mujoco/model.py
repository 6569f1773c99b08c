"""The arm as an MJCF model, built in code from a robot file (no MuJoCo import here).

Backbone: the arc of length L is cut into ``n`` links of length l = L / n. The joints sit at the
links' midpoints, s_k = (k - 1/2) l (k = 1..n), so a uniform bend is the polygon of the arc's
tangents: the end tangent is exact and the tip is off by O(l^2), not O(l). Each joint is two
hinges (about the local x and y axes: bending, no twist), each a spring of stiffness

    k = E I / l  (N m / rad),

so that n joints bent by theta / n each store E I theta^2 / (2 L), the CC model's Eq. (8).

Spacer disks: n + 1, at s = 0 (the base, fixed), l, 2l, ..., L (the arc end), one on each
moving link, halfway between two joints. Tendon i passes a site at radius R on every disk
(CONVENTIONS.md: 1 on +x, 2 on +y, 3 on -x, 4 on -y) and ends on the last disk; it is a spatial
tendon driven by a force actuator that can only pull (control and force in [0, T_max], gear -1:
a positive control shortens the tendon).

Masses: m1 (the backbone and its disks in the CC model, lumped at the arc midpoint) is spread as
a uniform rod over [0, L] onto the disks by the trapezoid rule - m1 / n on each inner disk and
m1 / (2 n) on the base and the end disk - so its first moment about the base is m1 L / 2, the CC
model's; the base disk's share never moves. Each disk is a thin cylinder of radius 1.25 R (so it
has the rotational inertia the CC point masses lack). m2 is the end effector, a cylinder of
radius R and height H on the last link, its centre at H / 2 along the end tangent (the CC
model's place for m2); the tip site is at H along the end tangent (Eq. 2).

Joint damping: d per hinge, from a damping ratio zeta of the CC model's first bending mode:
c = 2 zeta sqrt(k_max m_min) in tendon space (as the live simulator's structural damping), and
n hinges bent by theta / n dissipate d |dq|^2 / (n R^2), so d = c n R^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from control_core import Robot

DISK_RADIUS = 1.25  # x R: the disks' radius (inertia and drawing)
# Without joint damping the chain's highest modes (a short, light link between two stiff
# joints, neighbours in anti-phase: tens of thousands of rad/s) diverge within milliseconds even
# at 0.1 ms steps; a little damping, which implicitfast integrates implicitly, damps them
# heavily (their inertia is tiny) and keeps the arm bounded at 0.5-1 ms steps with 10-100 links.
MIN_DAMPING_RATIO = 0.05
DISK_THICKNESS = 1e-3  # m
TENDON_OFFSETS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))  # x R, tendons 1..4


@dataclass(frozen=True)
class ArmModel:
    """An MJCF document and the numbers it was built from."""

    xml: str
    links: int
    joint_stiffness: float  # N m / rad, per hinge
    joint_damping: float  # N m s / rad, per hinge
    disk_masses: tuple[float, ...]  # kg, disks 0..n (disk 0 is the fixed base)
    timestep: float  # s


def joint_damping(robot: Robot, links: int, damping_ratio: float) -> float:
    """d = c n R^2 with c = 2 zeta sqrt(k_max m_min) of the CC model (see the module doc)."""
    if damping_ratio == 0.0:
        return 0.0
    from control_core.rate_aware import lightest_mass, stiffest_static

    c = 2.0 * damping_ratio * math.sqrt(stiffest_static(robot) * lightest_mass(robot))
    return c * links * robot.R ** 2


def disk_masses(robot: Robot, links: int) -> tuple[float, ...]:
    """m1 as a uniform rod on the n + 1 disks (trapezoid rule)."""
    inner = robot.m1 / links
    return (inner / 2.0, *([inner] * (links - 1)), inner / 2.0)


def build_model(robot: Robot, links: int, *, timestep: float, frictionloss: float = 0.0,
                damping_ratio: float = 0.0, integrator: str = "implicitfast") -> ArmModel:
    """The MJCF of ``robot`` with ``links`` links (see the module doc)."""
    if not 2 <= links <= 100:
        raise ValueError(f"the backbone needs 2-100 links, got {links}")
    if not (0.0 < timestep <= 1e-3):
        raise ValueError(f"the MuJoCo timestep must be in (0, 1 ms], got {timestep} s")
    if not frictionloss >= 0.0:
        raise ValueError(f"the tendon friction loss must be >= 0 N, got {frictionloss}")
    if not damping_ratio >= MIN_DAMPING_RATIO:
        raise ValueError(f"the MuJoCo backbone needs a damping ratio of at least "
                         f"{MIN_DAMPING_RATIO:g} to be stable (got {damping_ratio:g}): without "
                         "damping its short links' modes diverge at any practical step")
    L, H, R = robot.L, robot.H, robot.R
    l = L / links
    stiffness = robot.E * robot.I / l  # k = E I / l per hinge (Eq. 8 over n joints)
    damping = joint_damping(robot, links, damping_ratio)
    masses = disk_masses(robot, links)
    radius, half = DISK_RADIUS * R, DISK_THICKNESS / 2.0
    gx, gy, gz = robot.gravity_xyz

    def sites(k: int, z: float) -> str:
        rows = [f'<site name="c{k}" pos="0 0 {z:.9g}" size="{R / 5:.6g}"/>']
        rows += [f'<site name="s{i + 1}_{k}" pos="{ox * R:.9g} {oy * R:.9g} {z:.9g}" '
                 f'size="{R / 10:.6g}"/>' for i, (ox, oy) in enumerate(TENDON_OFFSETS)]
        return "".join(rows)

    def disk(k: int, z: float) -> str:
        return (f'<geom name="disk{k}" type="cylinder" size="{radius:.9g} {half:.9g}" '
                f'pos="0 0 {z:.9g}" mass="{masses[k]:.9g}" rgba="0.6 0.6 0.65 0.5"/>')

    joint = (f'stiffness="{stiffness:.9g}" damping="{damping:.9g}" springref="0" '
             'limited="false"')
    # base: the fixed disk 0 and the first half link
    body = [sites(0, 0.0), disk(0, 0.0),
            f'<geom type="capsule" fromto="0 0 0 0 0 {l / 2:.9g}" size="{R / 4:.6g}" '
            'mass="0" rgba="0.27 0.43 0.63 1"/>']
    closing = []
    for k in range(1, links + 1):
        z = l / 2.0 if k == 1 else l  # from the previous joint to this one
        body.append(f'<body name="link{k}" pos="0 0 {z:.9g}">'
                    f'<joint name="bx{k}" type="hinge" axis="1 0 0" {joint}/>'
                    f'<joint name="by{k}" type="hinge" axis="0 1 0" {joint}/>'
                    + disk(k, l / 2.0) + sites(k, l / 2.0))
        end = l if k < links else l / 2.0  # the last link ends at the arc end
        body.append(f'<geom type="capsule" fromto="0 0 0 0 0 {end:.9g}" size="{R / 4:.6g}" '
                    'mass="0" rgba="0.27 0.43 0.63 1"/>')
        closing.append("</body>")
    # the end effector on the last link: m2 centred H/2 beyond the arc end, the tip at H
    if H > 0.0 and robot.m2 > 0.0:
        body.append(f'<geom name="end_effector" type="cylinder" size="{R:.9g} {H / 2:.9g}" '
                    f'pos="0 0 {l / 2 + H / 2:.9g}" mass="{robot.m2:.9g}" '
                    'rgba="0.3 0.6 0.3 1"/>')
    body.append(f'<site name="tip" pos="0 0 {l / 2 + H:.9g}" size="{R / 4:.6g}"/>')
    body += closing
    tendons = "".join(
        f'<spatial name="t{i}" frictionloss="{frictionloss:.9g}" width="{R / 20:.6g}">'
        + "".join(f'<site site="s{i}_{k}"/>' for k in range(links + 1)) + "</spatial>"
        for i in range(1, 5))
    top = robot.limits.tension_max
    actuators = "".join(
        f'<motor name="a{i}" tendon="t{i}" gear="-1" ctrllimited="true" ctrlrange="0 {top:.9g}" '
        f'forcelimited="true" forcerange="0 {top:.9g}"/>' for i in range(1, 5))
    xml = (f'<mujoco model="tdcr-{robot.name}-{links}">'
           f'<option timestep="{timestep:.9g}" gravity="{gx:.9g} {gy:.9g} {gz:.9g}" '
           f'integrator="{integrator}"/>'
           # no contacts: the arm moves in free space (disks never touch each other)
           '<default><geom contype="0" conaffinity="0"/></default>'
           f'<worldbody>{"".join(body)}</worldbody>'
           f'<tendon>{tendons}</tendon><actuator>{actuators}</actuator></mujoco>')
    return ArmModel(xml=xml, links=links, joint_stiffness=stiffness, joint_damping=damping,
                    disk_masses=masses, timestep=timestep)
