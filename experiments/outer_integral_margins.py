"""The outer-loop integral's gain and discrete-time margins (control_core/outer_integral.py), per
controller set and rate: k_i, k_i dt against the limit 1 + k_p, the pole radius of the model's
loop, and how many cycles of extra delay it tolerates.

    python experiments/outer_integral_margins.py [--sets experiment simulation long-arm]
"""

from __future__ import annotations

import argparse

from control_core import load_controller
from control_core.outer_integral import (delay_margin, gain_limit, integral_gain,
                                         spectral_radius)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["experiment", "simulation"])
    parser.add_argument("--rates", type=float, nargs="+", default=[30.0, 60.0, 120.0, 250.0])
    args = parser.parse_args()
    print("| set | rate (Hz) | k_i (1/s) | k_i dt | limit 1 + k_p | gain margin | pole radius "
          "| delay margin (cycles, ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.sets:
        params = load_controller(name)
        ki, kp, gamma = integral_gain(params), params.outer_kp, float(min(params.gamma))
        for rate in args.rates:
            dt = 1.0 / rate
            cycles = delay_margin(kp, ki, gamma, dt, most=2000)
            print(f"| {name} | {rate:g} | {ki:.3g} | {ki * dt:.4f} | {1 + kp:.2f} | "
                  f"{gain_limit(kp, dt) / ki:.1f} | {spectral_radius(kp, ki, gamma, dt):.4f} | "
                  f"{cycles} ({cycles * dt * 1e3:.0f} ms) |")


if __name__ == "__main__":
    main()
