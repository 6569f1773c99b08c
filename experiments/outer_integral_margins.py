"""The outer-loop integral's gain and discrete-time margins (control_core/outer_integral.py), per
controller set and rate: k_i, k_i dt against the limit 1 + k_p, the pole radius of the model's
loop, how many cycles of extra delay it tolerates, and the inner loop's other pole, (K + S) /
m_max (S: AFSMC-RA's slope bound, m_max: the heaviest direction of M over the stroke), which
the margin's model takes to be faster than gamma.

    python experiments/outer_integral_margins.py [--sets experiment simulation long-arm]
"""

from __future__ import annotations

import argparse

from dataclasses import replace

import numpy as np

from control_core import load_controller, load_robot
from control_core.dynamics import mass_matrix
from control_core.rate_aware import _stroke_grid, switching_slope_bound
from control_core.outer_integral import (delay_margin, gain_limit, integral_gain,
                                         spectral_radius)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["experiment", "simulation", "long-arm"])
    parser.add_argument("--rates", type=float, nargs="+", default=[30.0, 60.0, 120.0, 250.0])
    args = parser.parse_args()
    print("| set | rate (Hz) | k_i (1/s) | k_i dt | limit 1 + k_p | gain margin | pole radius "
          "| delay margin (cycles, ms) | (K + S) / m_max against gamma (1/s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.sets:
        params = load_controller(name)
        ki, kp, gamma = integral_gain(params), params.outer_kp, float(min(params.gamma))
        robot = load_robot(name)
        heaviest = max(float(np.linalg.eigvalsh(mass_matrix(robot, q)).max())
                       for q in _stroke_grid(robot))
        for rate in args.rates:
            dt = 1.0 / rate
            cycles = delay_margin(kp, ki, gamma, dt, most=2000)
            try:
                slope = switching_slope_bound(robot, replace(params, rate=rate))
                pole = f"{(float(max(params.K)) + slope) / heaviest:.1f} vs {gamma:g}"
            except ValueError:
                pole = "AFSMC-RA refused at this rate"
            print(f"| {name} | {rate:g} | {ki:.3g} | {ki * dt:.4f} | {1 + kp:.2f} | "
                  f"{gain_limit(kp, dt) / ki:.1f} | {spectral_radius(kp, ki, gamma, dt):.4f} | "
                  f"{cycles} ({cycles * dt * 1e3:.0f} ms) | {pole} |")


if __name__ == "__main__":
    main()
