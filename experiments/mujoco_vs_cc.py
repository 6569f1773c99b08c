"""The MuJoCo arm against the CC two-mass model, at rest: static tips over the workspace, and
the convergence of MuJoCo's tip in the number of links.

Each case pulls one tendon with the tension T that bends the CC arm, without gravity, by a
target theta (T = E I theta / (L R), Eq. 8 with N = Q), in one of three directions: tendon 1
(the arm bends to +x, across gravity), tendon 2 (+y, up against gravity) and tendon 4 (-y, down
with it). The CC tip solves N(q) = Q (control_core.dynamics); MuJoCo's is where the arm comes to
rest (friction loss off, damping 1.0 of critical, 3 s). Three worlds:

    no gravity      tendons alone: a rod under a pure end moment bends at constant curvature, so
                    the gap is MuJoCo's discretisation (and the tendon chords between disks);
    gravity         the robot file's gravity: the arm's weight and the end effector's bend the
                    backbone non-uniformly, which one CC arc cannot follow;
    gravity, m2 = 0 the same without the end effector's mass: the share of the gap that is its
                    weight.

The gap is |p_MuJoCo - p_CC| of the tip [x, y] in mm. The convergence table gives MuJoCo's tip
for 5-40 links against the 80-link arm. Figures (PNG, matplotlib) beside the table with --out.

    python experiments/mujoco_vs_cc.py [--robot experiment] [--links 10] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import fsolve

from control_core import load_robot
from control_core.dynamics import model_terms
from control_core.kinematics import tip_position

THETAS = (0.1, 0.3, 0.6, 0.9, 1.2)  # rad, target bends (the robots' limit is 70 deg = 1.22)
DIRECTIONS = {"+x (T1)": 0, "+y (T2)": 1, "-y (T4)": 3}
STEP = 5e-4


def mujoco_tip(robot, links: int, tensions: np.ndarray, seconds: float = 3.0) -> np.ndarray:
    import mujoco

    from drivers.mujoco import build_model

    arm = build_model(robot, links, timestep=STEP, damping_ratio=1.0)
    model = mujoco.MjModel.from_xml_string(arm.xml)
    data = mujoco.MjData(model)
    data.ctrl[:] = tensions
    for k in range(int(seconds / STEP)):
        mujoco.mj_step(model, data)
        if k > 200 and np.abs(data.qvel).max() < 1e-10:
            break
    mujoco.mj_forward(model, data)
    return data.site_xpos[model.site("tip").id][:2].copy()


def cc_tip(robot, tensions: np.ndarray) -> np.ndarray:
    """N(q) = Q, Q_i = T_{i+2} - T_i (CONVENTIONS.md), from the no-gravity solution."""
    Q = np.array([tensions[2] - tensions[0], tensions[3] - tensions[1]])
    elastic = robot.E * robot.I / (robot.L * robot.R ** 2)
    q = fsolve(lambda q: model_terms(robot, q, np.zeros(2))[2] - Q, Q / elastic, xtol=1e-10)
    residual = np.abs(model_terms(robot, q, np.zeros(2))[2] - Q).max()
    if residual > 1e-9:
        raise RuntimeError(f"the CC statics did not converge for Q = {Q} (residual {residual} N)")
    return tip_position(robot, q)


def tension_for(robot, theta: float) -> float:
    return robot.E * robot.I * theta / (robot.L * robot.R)  # Eq. (8): E I theta / L = T R


def static_table(robot, links: int) -> list[dict]:
    worlds = {"no gravity": robot.replace(gravity=np.zeros(3)), "gravity": robot,
              "gravity, m2 = 0": robot.replace(m2=0.0)}
    rows = []
    for direction, tendon in DIRECTIONS.items():
        for theta in THETAS:
            tensions = np.zeros(4)
            tensions[tendon] = tension_for(robot, theta)
            row = {"direction": direction, "theta": theta, "T": tensions[tendon]}
            for world, arm in worlds.items():
                cc, mj = cc_tip(arm, tensions), mujoco_tip(arm, links, tensions)
                row[world] = float(np.linalg.norm(mj - cc)) * 1e3
                row[f"{world} cc"], row[f"{world} mj"] = cc, mj
            rows.append(row)
    return rows


def convergence_table(robot, links_list=(5, 10, 20, 40), reference: int = 80) -> list[dict]:
    rows = []
    for direction, tendon in (("+x (T1)", 0), ("-y (T4)", 3)):
        for theta in (0.3, 1.2):
            tensions = np.zeros(4)
            tensions[tendon] = tension_for(robot, theta)
            best = mujoco_tip(robot, reference, tensions)
            row = {"direction": direction, "theta": theta,
                   "gaps": [float(np.linalg.norm(mujoco_tip(robot, n, tensions) - best)) * 1e3
                            for n in links_list]}
            rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", default="experiment", help="robot set or TOML path")
    parser.add_argument("--links", type=int, default=None,
                        help="links of the MuJoCo arm (default: the mujoco plant file's)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the figures")
    args = parser.parse_args()
    robot = load_robot(args.robot)
    if args.links is None:
        from drivers.mujoco import load_mujoco_plant
        args.links = load_mujoco_plant("mujoco").links
    print(f"robot {robot.name}: L {robot.L * 1e3:g} mm, H {robot.H * 1e3:g} mm, m1 "
          f"{robot.m1 * 1e3:g} g, m2 {robot.m2 * 1e3:g} g, E I {robot.E * robot.I:.4g} N m^2; "
          f"MuJoCo arm of {args.links} links")
    rows = static_table(robot, args.links)
    print("\nstatic tip gap |p_MuJoCo - p_CC| (mm), one tendon pulled with the T that bends the "
          "CC arm by theta without gravity")
    print(f"{'direction':<9} {'theta':>5} {'T N':>6} {'CC tip x,y mm (gravity)':>24} "
          f"{'no gravity':>10} {'gravity':>8} {'g, m2=0':>8}")
    for row in rows:
        cc = row["gravity cc"] * 1e3
        print(f"{row['direction']:<9} {row['theta']:>5.2f} {row['T']:>6.2f} "
              f"{cc[0]:>11.2f},{cc[1]:>11.2f} {row['no gravity']:>10.3f} "
              f"{row['gravity']:>8.3f} {row['gravity, m2 = 0']:>8.3f}")
    links_list = (5, 10, 20, 40)
    convergence = convergence_table(robot, links_list)
    print("\nconvergence in links (gravity on): |p(n) - p(80)| (mm)")
    print(f"{'direction':<9} {'theta':>5} " + " ".join(f"{f'n={n}':>8}" for n in links_list))
    for row in convergence:
        print(f"{row['direction']:<9} {row['theta']:>5.2f} "
              + " ".join(f"{gap:>8.4f}" for gap in row["gaps"]))
    if args.out is not None:
        save_figures(robot, rows, convergence, links_list, args.out)


def save_figures(robot, rows, convergence, links_list, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for direction in DIRECTIONS:
        chosen = [r for r in rows if r["direction"] == direction]
        for world, style in (("no gravity", ":"), ("gravity", "-"), ("gravity, m2 = 0", "--")):
            axes[0].plot([r["theta"] for r in chosen], [r[world] for r in chosen], style,
                         marker="o", label=f"{direction}, {world}")
    axes[0].set_xlabel("CC bend without gravity, theta (rad)")
    axes[0].set_ylabel("|tip MuJoCo - tip CC| (mm)")
    axes[0].set_title(f"static tip gap, {robot.name} robot")
    axes[0].legend(fontsize=6)
    for row in convergence:
        axes[1].loglog(links_list, row["gaps"], marker="o",
                       label=f"{row['direction']}, theta {row['theta']}")
    axes[1].set_xlabel("links n")
    axes[1].set_ylabel("|p(n) - p(80)| (mm)")
    axes[1].set_title("convergence in n (gravity on)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    path = out / f"mujoco_vs_cc_{robot.name}.png"
    fig.savefig(path, dpi=120)
    print(f"\nfigure: {path}")


if __name__ == "__main__":
    main()
