"""The held-out evaluation suite (issue 22): cases the design never saw, fixed before it is run.

Everything below was written and committed before the suite's first run; it is run once and
reported as it comes out (docs/held-out.md). Nothing in it may be changed to improve a figure;
a changed rule is evaluated again on seeds not used yet (the next block, 9011-9020).

* Paths (never used in the design, which saw the paper's circle and compound path only), all
  within 60 mm of the axis at about the paper's speed (20 mm/s, one pass, a 3 s lead-in):
  a figure-8 (two 28 mm lobes, crossing 10.5 mm above the axis), a two-centre spiral (five
  half-turns, 14 to 56 mm), and a seeded family of random smooth paths (eight tangent-
  continuous arcs of 14-35 mm radius and 40-160 deg, redrawn until inside 59.5 mm; the path
  of a run is drawn from its seed, so paired runs share it).
* Robots: the paper's two (Tables 1 and B.1) and a third, ``long-arm`` (assets/robots, its
  values' sources in the file), which no controller was designed on.
* Rates: 30, 120 and 250 Hz (the design used 60 Hz and the 1 kHz reference).
* Plants: the rig plant (every robot, path and rate) and MuJoCo (every robot on every path at
  120 Hz, and the experiment robot's figure-8 at 30 and 250 Hz: MuJoCo runs step by step and
  cost 20-50 times a rig-plant run).
* Long runs: 30 passes (about 10 min) of the figure-8 at 60 Hz on the rig plant, experiment
  and long-arm robots: does |W_hat| pass 5 W (a burst, app/studies/long_runs.py)?
* Seeds 9001-9010 (the design and its checks used 0-10); each seed sets the random rule
  centres, the sensor noise and the random path.
* Controllers: AFSMC-RA (the live default, with the outer-loop integral), AFSMC-RA with the
  integral off, the paper's AFSMC, SMC; paired by seed.

Errors are RMSE of the plant's true tip over the whole run, in mm. A controller that refuses a
case (AFSMC-RA's rate rule at a rate too low for the robot) or a run that fails is reported as
such, never dropped.

    python experiments/held_out_suite.py [--out out/held-out] [--jobs N] [--blocks rig mujoco long]

The changed gain rule on fresh seeds (block ``gain-rule``, written and committed before it ran;
docs/held-out.md). After the run above the outer-loop integral's gain rule was changed, from
k_i = (1 + k_p) gamma / 10 to k_i = (1 + k_p) min(gamma, (K + S) / m_max) / 10
(control_core/outer_integral.py), because of losses the run showed. It is evaluated again:

* Conditions: every condition of the suite above in which the new rule gives a different k_i
  from the old one (``changed_conditions``, asserted against the block's cases before any run):
  the rig plant at 30 Hz on the simulation and long-arm robots, on all three paths. In every
  other condition k_i is the same number to the last bit (tests/test_outer_integral.py), and
  nothing else changed, so those runs are the old runs; the experiment robot at 30 Hz is still
  refused.
* Seeds 9011-9020 (fresh: neither the design nor the suite's run used them), the random path
  drawn from each seed as above.
* Controllers, paired by seed: AFSMC-RA (the new rule), AFSMC-RA with the integral off, the
  paper's AFSMC, SMC, and AFSMC-RA with the old rule's k_i (``AFSMC-RA/gamma-rule``), so that
  the change itself is measured paired by seed.
* Reported as it comes out: mean and 95 % interval over the seeds, AFSMC-RA's paired
  differences to each, every loss and refusal.

    python experiments/held_out_suite.py --blocks gain-rule --out out/held-out-gain-rule
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

SEEDS = tuple(range(9001, 9011))
ROBOTS = ("experiment", "simulation", "long-arm")
PATHS = ("figure8", "spiral", "random")
RATES = (30.0, 120.0, 250.0)
CONTROLLERS = ("AFSMC-RA", "AFSMC-RA/no-integral", "AFSMC", "SMC")
FRESH_SEEDS = tuple(range(9011, 9021))  # the changed gain rule's re-evaluation
GAIN_RULE_CONTROLLERS = CONTROLLERS + ("AFSMC-RA/gamma-rule",)
SCALE = 0.070  # m: the paper's circle radius, the paths' size
SPEED = 0.020  # m/s along the path (the paper's 21-22 mm/s)
LEAD_IN = 3.0  # s
LONG_CYCLES = 30
LONG_RATE = 60.0
BURST_FACTOR = 5.0


@dataclass(frozen=True)
class Case:
    block: str  # "rig", "mujoco" or "long"
    robot: str
    plant: str
    path: str
    rate: float
    controller: str
    seed: int
    cycles: int = 1


def cases(blocks: tuple[str, ...]) -> list[Case]:
    """Every run of the suite, in a fixed order."""
    out: list[Case] = []
    if "rig" in blocks:
        out += [Case("rig", robot, "rig", path, rate, controller, seed)
                for robot in ROBOTS for path in PATHS for rate in RATES for seed in SEEDS
                for controller in CONTROLLERS]
    if "long" in blocks:
        out += [Case("long", robot, "rig", "figure8", LONG_RATE, controller, seed, LONG_CYCLES)
                for robot in ("experiment", "long-arm") for seed in SEEDS
                for controller in ("AFSMC-RA", "AFSMC-RA/no-integral", "AFSMC")]
    if "gain-rule" in blocks:
        out += [Case("gain-rule", robot, "rig", path, rate, controller, seed)
                for robot, rate in GAIN_RULE_CONDITIONS for path in PATHS
                for seed in FRESH_SEEDS for controller in GAIN_RULE_CONTROLLERS]
    if "mujoco" in blocks:  # last: the slowest (a cut run keeps the rest)
        conditions = [(robot, path, 120.0) for robot in ROBOTS for path in PATHS]
        conditions += [("experiment", "figure8", rate) for rate in (30.0, 250.0)]
        out += [Case("mujoco", robot, "mujoco", path, rate, controller, seed)
                for robot, path, rate in conditions for seed in SEEDS
                for controller in CONTROLLERS]
    return out


# the (robot, rate) pairs of the suite where the changed rule changes k_i (checked by
# ``changed_conditions`` before a run of the block)
GAIN_RULE_CONDITIONS = (("simulation", 30.0), ("long-arm", 30.0))


def gamma_rule_gain(params) -> float:
    """The outer-loop integral's gain as the rule before the change gave it: (1 + k_p) gamma /
    separation."""
    return (1.0 + params.outer_kp) * float(np.min(params.gamma)) / params.outer_integral.separation


def changed_conditions() -> set[tuple[str, float]]:
    """Every (robot, rate) of the suite's cases (rig, long and MuJoCo blocks) where AFSMC-RA's
    k_i under the current rule differs from ``gamma_rule_gain``; a refused pair is left out."""
    from control_core import load_controller, load_robot
    from control_core.outer_integral import integral_gain

    pairs = {(c.robot, c.rate) for c in cases(("rig", "long", "mujoco"))}
    changed = set()
    for robot_name, rate in sorted(pairs):
        robot = load_robot(robot_name)
        params = replace(load_controller(robot_name), rate=rate)
        try:
            ki = integral_gain(robot, params)
        except ValueError:  # AFSMC-RA refused at this rate
            continue
        if ki != gamma_rule_gain(params):
            changed.add((robot_name, rate))
    return changed


# -- the paths ---------------------------------------------------------------------------------

def figure8_path():
    from control_core.paths import Path as PathOf
    r, y0 = 0.4 * SCALE, 0.15 * SCALE
    return PathOf.chain((0.0, y0), [("arc", (r, y0), 2 * math.pi),
                                    ("arc", (-r, y0), -2 * math.pi)])


def spiral_path():
    from control_core.paths import Path as PathOf
    rho, delta = 0.2 * SCALE, 0.15 * SCALE
    centres = [(0.0, 0.0), (delta, 0.0)]
    return PathOf.chain((rho, 0.0), [("arc", centres[k % 2], math.pi) for k in range(5)])


def random_path(seed: int):
    """Eight tangent-continuous arcs from the seed's own stream, each redrawn until it stays
    within 0.85 SCALE of the axis; a walk that cannot go on (50 draws) starts again."""
    from control_core.paths import Path as PathOf
    rng = np.random.default_rng((seed, 22))
    for _walk in range(1000):
        specs = _random_arcs(rng)
        if specs is not None:
            return PathOf.chain(*specs)
    raise RuntimeError(f"no admissible random path for seed {seed}")


def _random_arcs(rng: np.random.Generator):
    angle = rng.uniform(0.0, 2 * math.pi)
    here = 0.5 * SCALE * np.array([math.cos(angle), math.sin(angle)])
    heading = rng.uniform(0.0, 2 * math.pi)
    start, specs = tuple(here), []
    for _ in range(8):
        for _attempt in range(50):
            radius = rng.uniform(0.2, 0.5) * SCALE
            sweep = math.radians(rng.uniform(40.0, 160.0)) * rng.choice([-1.0, 1.0])
            side = math.copysign(1.0, sweep)  # left of the heading for a CCW arc
            normal = np.array([-math.sin(heading), math.cos(heading)]) * side
            centre = here + radius * normal
            start_angle = math.atan2(*(here - centre)[::-1])
            angles = start_angle + np.linspace(0.0, sweep, 64)
            points = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
            if np.max(np.linalg.norm(points, axis=1)) <= 0.85 * SCALE:
                break
        else:
            return None
        specs.append(("arc", tuple(centre), sweep))
        here, heading = points[-1], heading + sweep
    return start, specs


def trajectory_of(case: Case, robot):
    from control_core.trajectories import PathTrajectory, check_workspace
    path = {"figure8": figure8_path, "spiral": spiral_path}.get(case.path)
    path = random_path(case.seed) if path is None else path()
    trajectory = PathTrajectory(path, period=path.length / SPEED, cycles=case.cycles,
                                lead_in=LEAD_IN, name=case.path)
    check_workspace(robot, trajectory)
    return trajectory


# -- one run -----------------------------------------------------------------------------------

def run_case(case: Case) -> dict:
    """One closed loop of ``case``, scored; a refusal or failure is a result too."""
    from app.loop.headless import run_closed_loop
    from control_core import load_controller, load_robot, make_controller
    from control_core.metrics import rmse
    from drivers.plants import load_any_plant, make_driver

    started = time.process_time()
    result = {**asdict(case), "status": "ok"}
    robot = load_robot(case.robot)
    params = replace(load_controller(case.robot), rate=case.rate)
    kind = case.controller
    if kind == "AFSMC-RA/no-integral":
        kind = "AFSMC-RA"
        params = replace(params, outer_integral=replace(params.outer_integral, enabled=False))
    trajectory = trajectory_of(case, robot)
    if kind == "AFSMC-RA/gamma-rule":
        kind = "AFSMC-RA"
    try:
        controller = make_controller(kind, robot, params)
    except ValueError as error:
        return {**result, "status": f"refused: {error}"}
    if case.controller == "AFSMC-RA/gamma-rule":  # the same controller, the old rule's k_i
        from control_core.reference import OuterLoop
        loop = controller.outer_loop
        controller.outer_loop = OuterLoop(robot, loop.kp, gamma_rule_gain(params), loop.bound)
    if hasattr(controller, "outer_loop"):
        result["ki"] = controller.outer_loop.ki
    driver = make_driver(robot, load_any_plant(case.plant), case.rate)
    try:
        log = run_closed_loop(robot, controller, trajectory, driver, seed=case.seed)
    except (ValueError, ArithmeticError, RuntimeError) as error:
        return {**result, "status": f"failed: {type(error).__name__}: {str(error)[:200]}"}
    finite = np.all(np.isfinite(log.true_tip), axis=1)
    result["rmse_mm"] = rmse(log.true_tip[finite], log.tip_desired[finite]) * 1e3
    switching = np.abs(log.switching).max(axis=1)
    result["max_switching_N"] = float(switching.max())
    if case.cycles > 1:
        on_path = log.t - trajectory.lead_in
        first = (on_path >= 0.0) & (on_path < trajectory.period)
        last = on_path >= (case.cycles - 1) * trajectory.period
        result["first_rmse_mm"] = rmse(log.true_tip[first], log.tip_desired[first]) * 1e3
        result["last_rmse_mm"] = rmse(log.true_tip[last], log.tip_desired[last]) * 1e3
        burst = np.nonzero(switching > BURST_FACTOR * float(np.max(params.W)))[0]
        result["burst_at_s"] = float(log.t[burst[0]]) if burst.size else None
    if hasattr(controller, "outer_loop"):
        result["integral_mm"] = [float(v) * 1e3 for v in controller.outer_loop.integral]
    result["cpu_s"] = time.process_time() - started
    return result


# -- the report --------------------------------------------------------------------------------

def _interval(values) -> str:
    from control_core.metrics import seed_interval
    values = [v for v in values if v is not None and math.isfinite(v)]
    if len(values) < 2:
        return "n/a" if not values else f"{values[0]:.3f} (n=1)"
    return str(seed_interval(values))


def report(results: list[dict], controllers: tuple[str, ...] = CONTROLLERS) -> str:
    """Markdown: per condition, each controller's RMSE (mean [95 %] over seeds) and AFSMC-RA's
    paired difference to each other controller (negative: AFSMC-RA better)."""
    lines = ["| block | robot | plant | path | Hz | " + " | ".join(controllers)
             + " | RA - " + " | RA - ".join(controllers[1:]) + " |",
             "|" + "---|" * (5 + 2 * len(controllers) - 1)]
    keyed: dict[tuple, dict[str, dict[int, dict]]] = {}
    for r in results:
        if r["block"] == "long":
            continue
        key = (r["block"], r["robot"], r["plant"], r["path"], r["rate"])
        keyed.setdefault(key, {}).setdefault(r["controller"], {})[r["seed"]] = r
    tally = {c: [0, 0, 0] for c in controllers[1:]}  # RA wins, ties, losses
    for key in sorted(keyed, key=lambda k: (k[0], ROBOTS.index(k[1]), PATHS.index(k[3]), k[4])):
        runs = keyed[key]
        cells = []
        for c in controllers:
            done = [r for r in runs.get(c, {}).values() if r["status"] == "ok"]
            bad = len(runs.get(c, {})) - len(done)
            cell = _interval([r["rmse_mm"] for r in done])
            cells.append(cell + (f" ({bad} not run: {_why(runs[c])})" if bad else ""))
        base = runs.get("AFSMC-RA", {})
        for c in controllers[1:]:
            other = runs.get(c, {})
            diffs = [base[s]["rmse_mm"] - other[s]["rmse_mm"] for s in sorted(base)
                     if s in other and base[s]["status"] == "ok" and other[s]["status"] == "ok"]
            cell = _interval(diffs)
            if len(diffs) >= 2:
                from control_core.metrics import seed_interval
                ci = seed_interval(diffs)
                verdict = 0 if ci.high < 0 else 2 if ci.low > 0 else 1
                tally[c][verdict] += 1
                cell += (" win", " tie", " **loss**")[verdict]
            cells.append(cell)
        lines.append("| " + " | ".join([key[0], key[1], key[2], key[3], f"{key[4]:g}"] + cells)
                     + " |")
    lines += ["", "AFSMC-RA against each (conditions: wins / ties / losses, paired 95 % "
                  "interval of the difference):"]
    lines += [f"- {c}: {w} / {t} / {l}" for c, (w, t, l) in tally.items()]
    if any(r["block"] == "long" for r in results):
        lines += ["", *long_report(results)]
    return "\n".join(lines)


def _why(runs: dict) -> str:
    reasons = {r["status"].split(":")[0] for r in runs.values() if r["status"] != "ok"}
    return ", ".join(sorted(reasons))


def long_report(results: list[dict]) -> list[str]:
    from control_core.metrics import proportion_interval
    lines = ["| long runs (figure-8, 30 passes, 60 Hz, rig) | controller | burst (Wilson 95 %) | "
             "last / first RMSE | max abs W_hat (N) |", "|---|---|---|---|---|"]
    keyed: dict[tuple, list[dict]] = {}
    for r in results:
        if r["block"] == "long" and r["status"] == "ok":
            keyed.setdefault((r["robot"], r["controller"]), []).append(r)
    for (robot, controller), runs in sorted(keyed.items()):
        bursts = sum(r["burst_at_s"] is not None for r in runs)
        low, high = proportion_interval(bursts, len(runs))
        ratio = _interval([r["last_rmse_mm"] / r["first_rmse_mm"] for r in runs])
        peak = max(r["max_switching_N"] for r in runs)
        lines.append(f"| {robot} | {controller} | {bursts}/{len(runs)} [{low:.2f}, {high:.2f}] "
                     f"| {ratio} | {peak:.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/held-out"))
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--blocks", nargs="+", default=["rig", "long", "mujoco"],
                        choices=["mujoco", "long", "rig", "gain-rule"],
                        help="gain-rule: the changed gain rule on fresh seeds, alone")
    args = parser.parse_args()
    if "gain-rule" in args.blocks:
        if args.blocks != ["gain-rule"]:
            parser.error("--blocks gain-rule runs alone (its seeds and controllers differ)")
        changed = changed_conditions()
        assert changed == set(GAIN_RULE_CONDITIONS), (
            f"the rule changes k_i in {sorted(changed)}, the block runs "
            f"{sorted(GAIN_RULE_CONDITIONS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    todo = cases(tuple(args.blocks))
    lines_path = args.out / "runs.jsonl"  # every result as it comes: a cut run keeps them
    print(f"{len(todo)} runs on {args.jobs} processes -> {args.out}", flush=True)
    results = []
    with open(lines_path, "w") as sink, ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_case, case) for case in todo]
        for index, future in enumerate(as_completed(futures), 1):
            result = future.result()
            results.append(result)
            sink.write(json.dumps(result) + "\n")
            sink.flush()
            if index % 50 == 0:
                print(f"{index}/{len(todo)} done", flush=True)
    (args.out / "report.json").write_text(json.dumps({"runs": results}, indent=1))
    text = report(results, GAIN_RULE_CONTROLLERS if "gain-rule" in args.blocks else CONTROLLERS)
    (args.out / "report.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
