"""What the CC model's residual on the MuJoCo plant looks like, in numbers (docs/mujoco.md).

    python experiments/mujoco_residual.py [--runs FIT.csv HELD.csv] [--out DIR]

What `tdcr residual` answers on a MuJoCo run, and how much its correction improves tracking, is
``experiments/mujoco_retrack.py``'s. This script looks at the residual itself: how large each
part is and how much of it a term of a given shape would explain on a held-out run (fitted on
the first run, scored on the second; nothing here enters the catalogue). Without ``--runs`` it records AFSMC on the circle, seeds 0 and 1, on
the MuJoCo plant (as `tdcr experiment free-space --plant mujoco` does; about 30 s).

- Kinematic residual, ``e = p_tracker - p_CC(q)`` (the declared model's Eq. 2 at the encoders):
  its mean, its spread about the mean, the tracker's noise floor, and the held-out RMS once a
  constant or a constant plus a linear function of q (fitted on the first run) is removed.
- Force residual, ``r = Q - (M ddq + C dq + N + f_declared)`` as `tdcr residual` computes it:
  its RMS; MuJoCo's own friction (the run's ``true_friction`` columns) against the declared
  Dahl/capstan law - the size of each while the pair slides and how each follows the pulling
  tension -; the share of r's mean square that ``f_MuJoCo - f_declared`` (through the same
  kernel) accounts for; and, held out, what a constant Coulomb term ``a sgn(dq)`` (a
  tension-independent friction bound) or a linear function of q would explain.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from app.records.runlog import read_run
from control_core.residuals.model_residuals import (DEFAULT_WINDOW_S, force_residual,
                                                    kernel_average, kinematic_residual)
from drivers.mujoco import load_mujoco_plant

SLIDING = 0.5e-3  # m/s: |dq| above this a pair slides (the circle's peak |dq| is about 2.5 mm/s)


def record(out: Path) -> tuple[Path, Path]:
    """AFSMC on the circle on the MuJoCo plant, seeds 0 (fit) and 1 (held out)."""
    from app.studies.experiments import RunSpec, execute, run_log_columns
    from app.records.runlog import write_run

    paths = []
    for seed in (0, 1):
        result = execute(RunSpec(robot="experiment", plant="mujoco", controller="AFSMC",
                                 trajectory="circle", seed=seed))
        stem = out / result.spec.name
        write_run(stem, result.sidecar, run_log_columns(result.log, result.shape))
        paths.append(stem.with_suffix(".csv"))
    return paths[0], paths[1]


def held_out_share(fit_x: np.ndarray, fit_y: np.ndarray, test_x: np.ndarray,
                   test_y: np.ndarray) -> float:
    """1 - MSE(test_y - test_x b) / MSE(test_y), b the least-squares fit on the first run."""
    b, *_ = np.linalg.lstsq(fit_x, fit_y, rcond=None)
    return float(1.0 - np.mean((test_y - test_x @ b) ** 2) / np.mean(test_y ** 2))


def kinematic(run) -> tuple[np.ndarray, np.ndarray]:
    """The rows with a tracker sample: e (m) and q there."""
    e = kinematic_residual(run.robot, run.q, run.tip)
    seen = np.all(np.isfinite(e), axis=1)
    return e[seen], run.q[seen]


def forces(run) -> dict[str, np.ndarray]:
    """The force residual, its declared friction term, and MuJoCo's friction through the same
    kernel, per pair (N, (n, 2)); the pulling tension, the declared bound f_c and dq."""
    robot = run.robot
    fr = force_residual(robot, run.t, run.q, run.tensions, window_s=DEFAULT_WINDOW_S,
                        dq=run.dq)
    truth = np.column_stack([run.extras["true_friction1"], run.extras["true_friction2"]])
    pull = np.column_stack([np.maximum(run.tensions[:, 0], run.tensions[:, 2]),
                            np.maximum(run.tensions[:, 1], run.tensions[:, 3])])
    theta = np.hypot(run.q[:, 0], run.q[:, 1]) / robot.R
    bound = pull * (1.0 - np.exp(-robot.friction.mu * theta))[:, None]
    return {"residual": fr.residual, "declared": fr.terms["friction"], "truth": truth,
            "truth_seen": kernel_average(run.t, truth, DEFAULT_WINDOW_S), "pull": pull,
            "bound": bound, "dq": fr.dq}


def friction_by_speed(ramps: tuple[float, ...] = (2.0, 8.0, 32.0)) -> None:
    """MuJoCo's friction loss of pair 1 while tendon 1's tension ramps up at each rate (N/s):
    the faster the ramp, the faster the arm slides; the median over the ramp's 0.5 s."""
    from control_core import load_robot
    from drivers.mujoco.driver import MujocoDriver

    driver = MujocoDriver(load_robot("experiment"), load_mujoco_plant("mujoco"), rate=60.0)
    rows = []
    for ramp in ramps:
        driver.reset(0)
        seen = []
        for k in range(36):
            driver.step(np.array([0.5 + ramp * k / 60.0, 0.5, 0.5, 0.5]))
            seen.append((abs(driver.truth.dq[0]), abs(driver.truth.friction[0])))
        speed, friction = np.median(np.array(seen[5:]), axis=0)
        rows.append(f"{speed * 1e3:.1f} mm/s: {friction:.3f} N")
    print("  MuJoCo's friction loss of a pair sliding steadily (tension ramps of "
          f"{', '.join(f'{r:g}' for r in ramps)} N/s): " + "; ".join(rows))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs=2, type=Path, metavar=("FIT", "HELD"),
                        help="two MuJoCo run logs (default: record AFSMC, seeds 0 and 1)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the recorded runs go (default: a temporary folder)")
    args = parser.parse_args(argv)
    if args.runs is None:
        out = args.out or Path(tempfile.mkdtemp(prefix="mujoco-residual-"))
        out.mkdir(parents=True, exist_ok=True)
        args.runs = list(record(out))
    fit, held = (read_run(path) for path in args.runs)
    print(f"fit on {args.runs[0]}, held out {args.runs[1]}")

    print("\nKinematic residual e = p_tracker - p_CC(q), mm:")
    (e_fit, q_fit), (e_held, q_held) = kinematic(fit), kinematic(held)
    noise = load_mujoco_plant(str(fit.header.config.plant)).sensors.tracker_noise
    for name, e in (("fit", e_fit), ("held out", e_held)):
        mean = e.mean(axis=0)
        about = np.sqrt(np.mean(np.sum((e - mean) ** 2, axis=1)))
        print(f"  {name:8s}: mean x {mean[0] * 1e3:+.3f}, y {mean[1] * 1e3:+.3f}; RMS "
              f"{np.sqrt(np.mean(np.sum(e ** 2, axis=1))) * 1e3:.3f}, about the mean "
              f"{about * 1e3:.3f} (samples {len(e)})")
    true_e = np.column_stack([held.extras["true_x"], held.extras["true_y"]]) - (
        held.tip - kinematic_residual(held.robot, held.q, held.tip))
    true_e = true_e[np.all(np.isfinite(true_e), axis=1)]
    low, high = np.percentile(true_e, [5, 95], axis=0) * 1e3
    print(f"  without the tracker's noise (MuJoCo's true tip, held out): x "
          f"{true_e[:, 0].mean() * 1e3:+.3f} (5-95 %: {low[0]:+.3f} to {high[0]:+.3f}), y "
          f"{true_e[:, 1].mean() * 1e3:+.3f} ({low[1]:+.3f} to {high[1]:+.3f}); RMS about the "
          f"mean {np.sqrt(np.mean(np.sum((true_e - true_e.mean(axis=0)) ** 2, axis=1))) * 1e3:.3f}")
    ones_fit, ones_held = np.ones((len(e_fit), 1)), np.ones((len(e_held), 1))
    for name, x_fit, x_held in (("a constant", ones_fit, ones_held),
                                ("a constant + A q", np.hstack([ones_fit, q_fit]),
                                 np.hstack([ones_held, q_held]))):
        b, *_ = np.linalg.lstsq(x_fit, e_fit, rcond=None)
        left = e_held - x_held @ b
        print(f"  held out, {name} fitted on the first run removed: RMS "
              f"{np.sqrt(np.mean(np.sum(left ** 2, axis=1))) * 1e3:.3f} mm "
              f"({held_out_share(x_fit, e_fit, x_held, e_held) * 100:.1f} % of the mean "
              "square explained)")
    print(f"  the tracker's noise floor (the plant file's {noise * 1e3:g} mm per axis): "
          f"{noise * np.sqrt(2) * 1e3:.3f} mm RMS")

    print("\nForce residual r = Q - (M ddq + C dq + N + f_declared), N per pair:")
    f_fit, f_held = forces(fit), forces(held)
    for name, f in (("fit", f_fit), ("held out", f_held)):
        r = f["residual"]
        mismatch = f["truth_seen"] - f["declared"]
        share = 1.0 - np.mean((r - mismatch) ** 2) / np.mean(r ** 2)
        print(f"  {name:8s}: RMS {np.sqrt(np.mean(r ** 2, axis=0)).round(3)} (pairs 1, 2); "
              f"f_MuJoCo - f_declared accounts for {share * 100:.1f} % of its mean square")
    f = f_held
    sliding = np.abs(f["dq"]) > SLIDING
    for i in range(2):
        s = sliding[:, i]
        truth, bound, pull = np.abs(f["truth"][s, i]), f["bound"][s, i], f["pull"][s, i]
        print(f"  pair {i + 1} while sliding ({s.mean() * 100:.0f} % of the rows, held out): "
              f"|f_MuJoCo| {truth.mean():.3f} +- {truth.std():.3f}, corr. with the pulling "
              f"tension {np.corrcoef(truth, pull)[0, 1]:+.2f}; the declared bound f_c "
              f"{bound.min():.3f} to {bound.max():.3f} (mean {bound.mean():.3f}), corr. "
              f"{np.corrcoef(bound, pull)[0, 1]:+.2f}")
    speeds = (0.5e-3, 1e-3, 2e-3, 4e-3, np.inf)  # m/s
    print("  |f_MuJoCo| (N, held out, both pairs) by the residual's smoothed |dq| (mm/s): " + "; ".join(
        f"{lo * 1e3:g}-{hi * 1e3:g}: {np.abs(f['truth'][s]).mean():.3f}"
        f" ({np.count_nonzero(s)} rows)"
        for lo, hi in zip(speeds[:-1], speeds[1:])
        if np.any(s := (np.abs(f["dq"]) >= lo) & (np.abs(f["dq"]) < hi))))
    print(f"  (the plant file's bound: {2 * load_mujoco_plant('mujoco').frictionloss:g} N a pair)")
    friction_by_speed()
    regressors = {  # per pair i: the columns of a term of that shape
        "a sgn(dq_i) + c (Coulomb, tension-free)":
            lambda g, run, i: np.column_stack([np.sign(g["dq"][:, i]), np.ones(len(run))]),
        "b dq_i + c (viscous)":
            lambda g, run, i: np.column_stack([g["dq"][:, i], np.ones(len(run))]),
        "c + A q": lambda g, run, i: np.column_stack([np.ones(len(run)), run.q]),
    }
    for name, columns in regressors.items():
        shares = [held_out_share(columns(f_fit, fit, i), f_fit["residual"][:, i],
                                 columns(f_held, held, i), f_held["residual"][:, i])
                  for i in range(2)]
        print(f"  held out, {name} fitted on the first run: {shares[0] * 100:.1f} % / "
              f"{shares[1] * 100:.1f} % of the mean square (pairs 1 / 2)")

if __name__ == "__main__":
    main()
