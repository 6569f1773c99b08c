"""How the Appendix B comparison depends on the friction level the paper does not give.

Runs the `appendix-b` experiment (simulation robot, ideal plant, SMC vs AFSMC on both paths,
two cycles) with the capstan coefficient mu of the plant set to each value and prints the mean
RMSE on two trajectories of both controllers and their ratio (the paper: 0.305 / 1.288 = 0.24).

    python experiments/friction_sensitivity.py [--mu 0.02 0.05 0.1 0.2]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from app.studies.experiments import appendix_b, execute


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mu", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2])
    args = parser.parse_args()
    print(f"{'mu':>5} {'SMC circle':>11} {'SMC comp.':>10} {'AFSMC circle':>13} "
          f"{'AFSMC comp.':>12} {'mean SMC':>9} {'mean AFSMC':>11} {'ratio':>6}")
    for mu in args.mu:
        rmse = {(spec.trajectory, spec.controller): execute(replace(spec, mu=mu)).metrics["rmse_mm"]
                for spec in appendix_b()}
        smc = np.mean([rmse["circle", "SMC"], rmse["compound", "SMC"]])
        afsmc = np.mean([rmse["circle", "AFSMC"], rmse["compound", "AFSMC"]])
        print(f"{mu:>5g} {rmse['circle', 'SMC']:>11.3f} {rmse['compound', 'SMC']:>10.3f} "
              f"{rmse['circle', 'AFSMC']:>13.3f} {rmse['compound', 'AFSMC']:>12.3f} "
              f"{smc:>9.3f} {afsmc:>11.3f} {afsmc / smc:>6.2f}")


if __name__ == "__main__":
    main()
