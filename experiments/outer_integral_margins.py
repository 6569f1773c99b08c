"""The outer-loop integral's gain and discrete-time margins (control_core/outer_integral.py), per
controller set and rate: the inner loop's two poles, gamma and (K + S) / m_max (S: AFSMC-RA's
slope bound, m_max: the heaviest direction of M over the stroke), the slower one omega that the
gain separates from, k_i and the gain the rule on gamma alone gave, k_i dt against the limit
1 + k_p, and the pole radius and the cycles of extra delay the model's loop (a lag at omega)
tolerates.

    python experiments/outer_integral_margins.py [--sets experiment simulation long-arm]
"""

from __future__ import annotations

import argparse

from dataclasses import replace

from control_core import load_controller, load_robot
from control_core.outer_integral import (delay_margin, gain_limit, inner_loop_rate,
                                         integral_gain, spectral_radius)
from control_core.rate_aware import heaviest_mass, switching_slope_bound


def row(name: str, rate: float) -> str:
    """One line of the table: set ``name`` at ``rate`` Hz."""
    robot, params = load_robot(name), replace(load_controller(name), rate=rate)
    kp, gamma, dt = params.outer_kp, float(min(params.gamma)), 1.0 / rate
    try:
        slope = switching_slope_bound(robot, params)
    except ValueError:
        return f"| {name} | {rate:g} | {gamma:g} | AFSMC-RA refused at this rate | | | | | | | |"
    reaching = (float(min(params.K)) + slope) / heaviest_mass(robot)
    omega, ki = inner_loop_rate(robot, params, slope), integral_gain(robot, params, slope)
    on_gamma = (1.0 + kp) * gamma / params.outer_integral.separation
    cycles = delay_margin(kp, ki, omega, dt, most=2000)
    return (f"| {name} | {rate:g} | {gamma:g} | {reaching:.1f} | {omega:.3g} | {ki:.3g} | "
            f"{on_gamma:.3g} | {ki * dt:.4f} | {gain_limit(kp, dt) / ki:.1f} | "
            f"{spectral_radius(kp, ki, omega, dt):.4f} | {cycles} ({cycles * dt * 1e3:.0f} ms) |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["experiment", "simulation", "long-arm"])
    parser.add_argument("--rates", type=float, nargs="+", default=[30.0, 60.0, 120.0, 250.0])
    args = parser.parse_args()
    print("| set | rate (Hz) | gamma (1/s) | (K + S) / m_max (1/s) | omega (1/s) | k_i (1/s) "
          "| k_i on gamma alone | k_i dt | gain margin (1 + k_p) / (k_i dt) | pole radius "
          "| delay margin (cycles, ms) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.sets:
        for rate in args.rates:
            print(row(name, rate))


if __name__ == "__main__":
    main()
