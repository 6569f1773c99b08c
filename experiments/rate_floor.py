"""How low the paper's sliding-mode structure can go at each control rate with ORACLE friction.

Appendix B setting (``appendix-b``: robot ``simulation``, controller file ``simulation``, plant
``ideal``, paths ``circle`` and ``compound``, two cycles of 20 s, seed 0). Our AFSMC errs 0.774 mm
at 60 Hz against the paper's 0.305 mm. This asks whether *any* friction estimator could close the
gap at 60 Hz, or whether the sampling rate sets the floor: the friction term of Eq. (11)/(21),

    F_d = M ddq_r + C dq_r + N + f_comp - switching - K s,

is fed the plant's TRUE Dahl friction instead of Fuzzy_f's estimate, with the file's gamma, K, W
and outer loop (Eq. 10) unchanged; M, C, N are exact (the plant is the controller's model). Rows:

  (a) oracle        f_comp = the plant's friction state at the sample instant (``Simulator.truth``
                    when the cycle's frame is taken), held over the cycle; no switching term.
  (b) oracle+W      as (a), plus the file's W sgn(s) (Eq. 11 with f_comp added).
  (e) oracle+Fz_s   as (a), plus the file's Fuzzy_s W_hat (Eq. 19/20, same seed): AFSMC with
                    Fuzzy_f replaced by the oracle.
  (d) lookahead...  f_comp = the MEAN friction the plant will apply over the coming cycle under
                    the command it produces (non-causal: a copy of the plant state is integrated
                    over the cycle with the repo's own kernel, fixed point over the command, 3
                    passes), with no switching / W sgn(s) / Fuzzy_s. The held value that cancels
                    the friction's cycle average exactly: what a perfect estimator whose output
                    is held over the cycle (zero-order hold) could at best supply. At 1 kHz the
                    plant integrates one 1 ms step per cycle, so (d) is (a) exactly.
  (c) SMC, AFSMC    the files' controllers, as ``experiments/fuzzy_s_design.py`` runs them.
  (f) no friction   reference: the plant with its friction switched off, the file's SMC with
                    W = 0 / with W / SMC+Fuzzy_s (friction that does not exist needs no estimate).

Every number is the RMSE of the simulator's true tip against the desired tip over the whole run
(lead-in included), in mm, as in docs/reproduction.md. The oracle rows run the step-by-step loop
(``run_closed_loop(..., compiled=False)``; the compiled loop refuses a custom controller).

    python experiments/rate_floor.py [--rates 60 120 1000] [--no-lookahead]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from app.loop.allocators import antagonistic
from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.controllers import ControlOutput, Observation, SlidingModeController
from control_core.gains import ControllerParams
from control_core.reference import JointReference
from control_core.metrics import rmse
from drivers.simulator import Simulator, load_plant
from drivers.simulator.kernels import integrate_cycle

ROBOT, PLANT, PATHS = "simulation", "ideal", ("circle", "compound")
PAPER_AFSMC_MM = 0.305


class OracleFrictionSMC(SlidingModeController):
    """``sliding_mode_law`` without Fuzzy_f, plus the plant's true friction as f_comp.

    ``switching``: "W" is Eq. (11) with the file's W sgn(s); "none" runs the same law with W = 0,
    so F_d = M ddq_r + C dq_r + N + f_comp - K s; "fuzzy" is the SMC+Fuzzy_s law (Eq. 21's W_hat,
    adapted by Eq. 19), i.e. AFSMC with the oracle in place of Fuzzy_f.

    ``lookahead=False``: f_comp = ``simulator.truth.friction`` at the call, i.e. the Dahl state
    at the instant of this cycle's frame (run_closed_loop calls the controller before stepping
    the driver), held by the plant's zero-order hold for the whole cycle.
    ``lookahead=True``: f_comp = the mean, over the integration steps of the coming cycle, of the
    friction the plant holds in each step (``physics.integrate`` subtracts the friction at a
    step's start), found by integrating a copy of the plant state under the tensions Eq. (12)
    makes of F_d; F_d depends on f_comp through f_c = T_pull (1 - exp(-mu theta)), so the
    command and the mean are iterated ``passes`` times from the sample-instant value.
    """

    def __init__(self, robot, params: ControllerParams, simulator: Simulator, *,
                 switching: str, lookahead: bool = False, passes: int = 3) -> None:
        if switching not in ("none", "W", "fuzzy"):
            raise ValueError(f"switching must be none, W or fuzzy, got {switching!r}")
        if switching == "none":
            params = replace(params, W=np.zeros(2))
        super().__init__(robot, params, friction=False, switching=switching == "fuzzy",
                         name=f"oracle+{switching}{' lookahead' if lookahead else ''}")
        spec = simulator.spec
        if simulator.terms.tension_delay > 0.0 or spec.load.mass > 0.0:
            raise ValueError("the look-ahead assumes no actuation delay and no load")
        self.simulator, self.lookahead, self.passes = simulator, lookahead, passes
        self.allocator = antagonistic(robot)  # the allocation run_closed_loop uses by default
        n = simulator.substeps
        self._table, self._q_trace, self._tip_trace = (np.empty((n, 4)), np.empty((n, 2)),
                                                       np.empty((n, 2)))
        self.fixed_point_residual = 0.0  # largest change of f_comp in the last pass (N)

    def _cycle_mean(self, command: np.ndarray) -> np.ndarray:
        sim = self.simulator
        state = sim.state.copy()
        self._table[:] = command
        total = np.zeros(2)
        for j in range(sim.substeps):
            total += state[4:6]  # the friction held during step j
            if integrate_cycle(state, self._table, j, j + 1, False, sim.physics,
                               self._q_trace, self._tip_trace) >= 0:
                break  # diverging copy: keep the mean so far; the real plant will raise
        return total / sim.substeps

    def control_law(self, observation: Observation, ref: JointReference,
                    dt: float) -> ControlOutput:
        out = super().control_law(observation, ref, dt)
        f_comp = self.simulator.truth.friction  # the sample instant
        if self.lookahead:
            for k in range(self.passes):
                new = self._cycle_mean(self.allocator(out.force + f_comp))
                if k == self.passes - 1:  # how far the last pass still moved the mean
                    self.fixed_point_residual = max(self.fixed_point_residual,
                                                    float(np.abs(new - f_comp).max()))
                f_comp = new
        return replace(out, force=out.force + f_comp, f_hat=f_comp)


# row label -> (friction compensation, switching term)
ROWS = {
    "(a) oracle": ("sample", "none"),
    "(b) oracle+W": ("sample", "W"),
    "(e) oracle+Fz_s": ("sample", "fuzzy"),
    "(d) lookahead": ("lookahead", "none"),
    "(d) lookahead+W": ("lookahead", "W"),
    "(d) lookahead+Fz_s": ("lookahead", "fuzzy"),
    "(c) SMC": ("file", "SMC"),
    "(c) AFSMC": ("file", "AFSMC"),
    "(f) no fric, W=0": ("frictionless", "none"),
    "(f) no fric, SMC": ("frictionless", "SMC"),
    "(f) no fric, Fz_s": ("frictionless", "SMC+Fuzzy_s"),
}


def run(row: str, rate: float, path: str) -> tuple[float, float | None]:
    """RMSE (mm) of one run of a row of ``ROWS`` at ``rate`` on ``path``, and for a look-ahead
    row the largest change of f_comp in the last fixed-point pass (N)."""
    source, switching = ROWS[row]
    robot, plant, base = load_robot(ROBOT), load_plant(PLANT), load_controller(ROBOT)
    params = replace(base, rate=rate)
    if source == "frictionless":
        plant = replace(plant, friction=replace(plant.friction, enabled=False))
    driver = Simulator(robot, plant, rate=rate)
    trajectory = load_trajectory(path, robot, period=20.0, cycles=2)
    if source in ("file", "frictionless"):
        kind = "SMC" if switching == "none" else switching
        if switching == "none":
            params = replace(params, W=np.zeros(2))
        controller, compiled = make_controller(kind, robot, params), None
    else:
        controller = OracleFrictionSMC(robot, params, driver, switching=switching,
                                       lookahead=source == "lookahead")
        compiled = False  # the compiled loop refuses a subclass
    log = run_closed_loop(robot, controller, trajectory, driver, seed=0, compiled=compiled)
    residual = controller.fixed_point_residual if source == "lookahead" else None
    return rmse(log.true_tip, log.tip_desired) * 1e3, residual


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[60.0, 120.0, 1000.0])
    parser.add_argument("--no-lookahead", action="store_true", help="skip the (d) rows")
    args = parser.parse_args()
    rows = [row for row in ROWS if not (args.no_lookahead and row.startswith("(d)"))]
    print(__doc__.split("\n\n")[0])
    print("simulation robot, ideal plant, circle and compound x2 (20 s), seed 0; true-tip RMSE "
          f"over the whole run in mm (paper's AFSMC: {PAPER_AFSMC_MM} mm mean). Rows:")
    print("  (a) true friction at the sample instant, held, no switching; (b) (a) + W sgn(s), "
          "W = 0.5 N;")
    print("  (e) (a) + Fuzzy_s W_hat (= AFSMC with Fuzzy_f -> oracle); (d) non-causal "
          "cycle-mean true friction, with no switching / W / Fuzzy_s;")
    print("  (c) the files' SMC and AFSMC; (f) plant without friction: W = 0 / SMC / "
          "SMC+Fuzzy_s")
    print("rerun: python experiments/rate_floor.py [--rates 60 120 1000] [--no-lookahead]"
          "  (docstring: details)")
    print()
    print(f"{'rate':>6}  {'row':<19} {'circle':>7} {'compound':>8} {'mean':>7}  <=0.305")
    started, residual = time.perf_counter(), 0.0
    for rate in args.rates:
        one_step = Simulator(load_robot(ROBOT), load_plant(PLANT), rate=rate).substeps == 1
        done: dict[str, list[float]] = {}
        for row in rows:
            source, switching = ROWS[row]
            note = ""
            if source == "lookahead" and one_step:
                # one plant step per cycle: the cycle mean is the sample-instant value, (d) = (a)
                errors = done[next(r for r, v in ROWS.items() if v == ("sample", switching))]
                note = "  (= sample instant: one plant step per cycle)"
            else:
                runs = [run(row, rate, path) for path in PATHS]
                errors = [error for error, _ in runs]
                residual = max([residual] + [r for _, r in runs if r is not None])
            done[row] = errors
            mean = float(np.mean(errors))
            print(f"{rate:>6g}  {row:<19} {errors[0]:7.3f} {errors[1]:8.3f} {mean:7.3f}  "
                  f"{'yes' if mean <= PAPER_AFSMC_MM else 'no':>6}{note}", flush=True)
        print()
    if not args.no_lookahead:
        print(f"look-ahead fixed point: largest change of f_comp in the last pass {residual:.2e} N")
    # why row (a) errs without a switching term: N(q) holds the backbone's elastic force
    # E I theta^2 / (2 L) with theta = |q| / R, a spring k = E I / (L R^2) in tendon space; held
    # over a cycle, it lags q by dt / 2 on average, a drag of k dt / 2 against K
    robot, params = load_robot(ROBOT), load_controller(ROBOT)
    stiffness = robot.E * robot.I / (robot.L * robot.R ** 2)
    drags = ", ".join(f"{stiffness / (2 * rate):.1f} at {rate:g} Hz" for rate in args.rates)
    print(f"backbone stiffness in tendon space E I / (L R^2) = {stiffness:.0f} N/m; held over a "
          f"cycle, a drag k dt / 2 of {drags} N s/m (K = {params.K[0]:g} N s/m)")
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
