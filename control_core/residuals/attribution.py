"""Attribution: which effect the declared model lacks, fitted as a physical term, chosen on
held-out data with a test that respects autocorrelated residuals.

Each candidate of the catalogue is a one-parameter change of the declared model with physical
bounds, acting on the residual channel where it shows (``kinematic``: measured tip minus the tip
of the encoders; ``force``: measured generalized force minus what the model needs;
``actuation``: measured generalized force minus the commanded one, held, as it should act at that
time; it needs the ``u`` columns):

=====================  ==================================  ===========  ==========================
id                     parameter (SI, name in results)     channel      bounds
=====================  ==================================  ===========  ==========================
``actuation_delay``    ``delay_s``                         actuation    0 .. 0.1 s
``tendon_compliance``  ``stiffness_N_per_m`` (k; fit 1/k)  kinematic    k >= 1000 N/m
``backlash``           ``play_m``, ``pair``                kinematic    0 .. 2 mm, pair 1 or 2
``tip_payload``        ``mass_kg``                         force        0 .. 0.3 kg
``backbone_damping``   ``damping_N_s_per_m``               force        0 .. 50 N s/m
``tracker_latency``    ``latency_s``                       kinematic    0 .. 0.1 s
``encoder_play``       ``play_m``, ``pair``                kinematic    0 .. 2 mm, pair 1 or 2
``stiffness_error``    ``EI_scale`` (true E I / declared)  force        0.5 .. 2
``friction_error``     ``mu_scale`` or ``sigma_scale``     force        mu 0 .. 5, sigma 0.1 .. 10
=====================  ==================================  ===========  ==========================

``friction_error`` scales the *declared* Dahl/capstan friction (only when one is declared): its
capstan mu (the friction level) or its sigma (the presliding stiffness, fitted as log10 of the
scale); the better of the two is kept. When two qualifying candidates of one channel are not
told apart on the held-out data (:func:`_rival`), neither is named: ``unexplained``.

Held-out evaluation: the run is cut into ``folds`` contiguous blocks (whole runs when there are
several); each block's residual comes from the parameter fitted on the others. The score is the
held-out reduction of the channel's mean squared residual, ``1 - MSE_after / MSE_before``. Its
significance is a one-sided Diebold-Mariano test of the per-sample loss differential
``|e_before|^2 - |e_after|^2`` with a Newey-West (HAC) variance, so autocorrelated residuals do
not inflate it, Bonferroni-corrected over the catalogue. An effect is chosen when it is
significant, cuts the held-out MSE by at least ``min_score`` (30 %), its fit is not pinned at a
bound of the physical range, and its parameter is beyond the effect's smallest physical size
(``MIN_SIZE``: below it an effect is not worth a model term, and
small systematic residuals of any real model, e.g. a load cell's clipped noise near zero tension,
can be fitted by some candidate); when none is, the answer is ``none`` unless a generic linear
model of the state (offsets, q, dq, sgn(dq), sgn(dq)|Q|) predicts a channel's residual on the
held-out blocks by the same criteria (significant, >= ``min_score``), or a significant candidate
is pinned at a bound of its range: then ``unexplained``, a structured residual the catalogue does
not fit. A qualifying candidate is chosen only if its fit is what its name says
(:mod:`.definitions`: an offset the same in every part of the path, a delay and a payload the same
over the run, a friction with the declared law's shape); one that is not no longer qualifies,
and the answer is then ``unexplained`` unless another qualifies. An effect so chosen is
still not named unless its correction pays off (the pay-off rule, :func:`made_worse`): no
other channel, nor the free run over 0.5 s windows restarted from
the measured state, significantly worse on held-out data; otherwise ``unexplained``, with what
got worse in ``Attribution.worse``.

The force channel is scored on the rows whose differentiator window is centred (not the first
and last three at 60 Hz, whose one-sided ddq weights have 4.5-32 times the noise gain).

The actuation delay: the actuation channel's staircase gives the step, the delays over which
the samples show the same commands (exact edges, to 1e-12 s); within it the force channel
places the switches continuously (:func:`_refine_delay`). A delay of a whole number of periods
is the step's first delay, where the switches fall on the samples and the measured tensions
already carry the delay: it is kept unless a phase past it is significantly better, and its
interval is the likelihood-ratio one of the force channel (:func:`_delay_interval`), which a
jackknife of fold fits at the edge cannot give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from scipy import optimize, stats

from control_core.robot import Robot

from .model_residuals import (DEFAULT_WINDOW_S, SWITCH_TIE_S, force_residual,
                              kinematic_residual, window_persistence, windowed_free_run)

Array = np.ndarray


@dataclass(frozen=True)
class RunData:
    """What the attribution needs of a recorded run (a ``RecordedRun`` has all of it)."""

    t: Array
    q: Array
    tensions: Array
    tip: Array
    command: Array  # (n, 4), NaN where unknown
    robot: Robot
    dq: Array | None = None  # (n, 2) logged velocities: the declared friction's path in a row
    # declared tip loads switched during the run (an operator's, recorded in the sidecar):
    # (from t, kg hung at the tip) in time order, each until the next; () for none
    loads: tuple[tuple[float, float], ...] = ()
    # what the force residual of this run keeps between model changes (``force_residual``'s
    # ``memo``); not an input: ``replace`` starts a new one
    memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)


# the smallest parameter worth a model term, per effect (in the fitted variable x)
MIN_SIZE = {"actuation_delay": 2e-3, "tendon_compliance": 1.0 / 2e5, "backlash": 2e-5,
            "tip_payload": 2e-3, "backbone_damping": 0.5, "tracker_latency": 2e-3,
            "stiffness_error": 0.02, "friction_error": 0.1,  # 10 % of mu, 26 % of sigma
            "encoder_play": 2e-5,
            # a tip offset below an optical tracker's own stated accuracy (NDI Polaris:
            # 0.25 mm RMS) is the tracker's calibration as much as the arm's shape
            "tip_offset": 0.25e-3}


@dataclass(frozen=True)
class Candidate:
    effect: str
    parameter: str
    channel: str  # "kinematic" or "force"
    bounds: tuple[float, float]  # of the fitted variable x
    build: Callable[[Robot, float], Robot]  # the declared model with the effect at x
    to_si: Callable[[float], float] = lambda x: x  # x -> the reported parameter
    size: Callable[[float], float] = lambda x: x  # x -> its distance from "no effect"
    pin_low: bool = False  # the lower bound is unphysical too (a scale far below 1)
    pin_high: bool = True  # the upper bound is a physical limit (not a variant's range)
    # a vector x: the names of its components (reported each, bounds apply to each)
    components: tuple[str, ...] = ()
    # the least-squares x in closed form, (runs, masks) -> x, where the channel is linear in x
    solve: Callable[[Sequence["RunData"], Sequence[Array]], Array] | None = None


def _scaled_friction(robot: Robot, **scales: float) -> Robot:
    """The declared Dahl/capstan friction with ``mu`` and / or ``sigma`` scaled."""
    f = robot.friction
    return robot.replace(friction=replace(f, **{k: getattr(f, k) * v for k, v in scales.items()}))


def _with_effects(robot: Robot, **values: float) -> Robot:
    return robot.replace(effects=replace(robot.effects, **values))


def _catalogue(pair: int = 1) -> list[Candidate]:
    return [
        Candidate("actuation_delay", "delay_s", "actuation", (0.0, 0.1),
                  lambda r, x: _with_effects(r, actuation_delay=x)),
        Candidate("tendon_compliance", "stiffness_N_per_m", "kinematic", (0.0, 1e-3),
                  lambda r, x: _with_effects(r, tendon_compliance=1.0 / x if x > 0 else 0.0),
                  to_si=lambda x: 1.0 / x if x > 0 else math.inf),
        Candidate("backlash", "play_m", "kinematic", (0.0, 2e-3),
                  lambda r, x: _with_effects(r, backlash=x, backlash_pair=pair)),
        Candidate("tip_payload", "mass_kg", "force", (0.0, 0.3),
                  lambda r, x: _with_effects(r, tip_payload=r.effects.tip_payload + x)),
        Candidate("backbone_damping", "damping_N_s_per_m", "force", (0.0, 50.0),
                  lambda r, x: _with_effects(r, backbone_damping=r.effects.backbone_damping + x)),
        Candidate("tracker_latency", "latency_s", "kinematic", (0.0, 0.1),
                  lambda r, x: _with_effects(r, tracker_latency=x)),
        Candidate("encoder_play", "play_m", "kinematic", (0.0, 2e-3),
                  lambda r, x: _with_effects(r, encoder_play=x, encoder_play_pair=pair)),
        Candidate("stiffness_error", "EI_scale", "force", (0.5, 2.0),
                  lambda r, x: r.replace(E=r.E * x), size=lambda x: abs(x - 1.0), pin_low=True),
        tip_offset(),
    ] + friction_candidates()


def tip_offset() -> Candidate:
    """``tip_offset``: the tracked tip sits a constant vector d (base frame) from the model's
    tip at the same encoders. Physically a shape the constant-curvature arc cannot take (a
    backbone that sags most near its base under gravity and the end effector's weight), or a
    tracker registration that is off by d: encoders and tracker give the same data for both,
    so the name is the measurement's, not a cause's. The kinematic residual is e(d) = e(0) - d
    exactly (every predicted tip moves by d), so its least-squares d is the mean of e(0),
    clipped to the bounds (+-20 mm a component: beyond, the tracker is not registered to the
    base at all), where it is pinned."""
    def build(r: Robot, x: Array) -> Robot:
        e = r.effects
        return _with_effects(r, tip_offset_x=e.tip_offset_x + float(x[0]),
                             tip_offset_y=e.tip_offset_y + float(x[1]))

    def solve(runs: Sequence[RunData], masks: Sequence[Array]) -> Array:
        total, count = np.zeros(2), 0
        for run, mask in zip(runs, masks):
            e = channel_residual(run.robot, run, "kinematic")[mask]
            e = e[np.isfinite(e).all(axis=1)]
            total, count = total + e.sum(axis=0), count + len(e)
        return np.clip(total / max(count, 1), *OFFSET_BOUNDS)

    return Candidate("tip_offset", "offset_m", "kinematic", OFFSET_BOUNDS, build,
                     size=lambda x: float(np.hypot(x[0], x[1])), pin_low=True,
                     components=("offset_x_m", "offset_y_m"), solve=solve)


OFFSET_BOUNDS = (-0.02, 0.02)  # m, each component of the tip offset


def reported(candidate: Candidate, x: Array | float, robot: Robot,
             low: Array | float | None = None,
             high: Array | float | None = None) -> tuple[dict[str, float], dict]:
    """The parameters of ``candidate`` at ``x`` in SI, by name (a vector's by component; a
    play's pair as ``pair``, the one ``build`` gives on ``robot``), and their intervals where
    ``low`` / ``high`` (of x) are given."""
    names = candidate.components or (candidate.parameter,)
    values = np.atleast_1d(np.asarray(x, dtype=float))
    parameters = {name: candidate.to_si(float(v)) for name, v in zip(names, values)}
    pair = f"{candidate.effect}_pair"
    if hasattr(robot.effects, pair):  # (backlash, encoder_play)
        parameters["pair"] = float(getattr(candidate.build(robot, x).effects, pair))
    if low is None:
        return parameters, {}
    lows, highs = np.atleast_1d(low), np.atleast_1d(high)
    interval = {name: tuple(sorted((candidate.to_si(float(a)), candidate.to_si(float(b)))))
                for name, a, b in zip(names, lows, highs)}
    return parameters, interval


def pinned_at_bound(candidate: Candidate, x: Array | float) -> bool:
    """A fit pinned at a physical bound is the catalogue forced onto a residual it does not
    fit (any component, for a vector)."""
    lo_x, hi_x = candidate.bounds
    margin = 1e-3 * (hi_x - lo_x)
    values = np.atleast_1d(np.asarray(x, dtype=float))
    return bool((candidate.pin_high and np.any(values >= hi_x - margin))
                or (candidate.pin_low and np.any(values <= lo_x + margin)))


def sub_period_delay(period: float) -> Candidate:
    """The actuation delay below one log period, fitted on the force channel: the actuation
    channel cannot see it (the tension measured at t_k is the last command either way), the
    measured motion can (it answers to the switching instants t_j + delay, which the force
    residual's kernel places continuously). Above a period the force channel sees only the
    delay modulo the period; the actuation channel's step gives the whole periods."""
    return Candidate("actuation_delay", "delay_s", "force", (0.0, period),
                     lambda r, x: _with_effects(r, actuation_delay=x), pin_high=False)


def friction_candidates() -> list[Candidate]:
    """``friction_error``: the declared Dahl/capstan friction with its capstan mu scaled (the
    friction level, f_c = T_pull (1 - exp(-mu theta))), or its sigma (the presliding stiffness,
    fitted as log10 of the scale). mu scale 0 (no friction) is physical; 5 is the bound."""
    return [
        Candidate("friction_error", "mu_scale", "force", (0.0, 5.0),
                  lambda r, x: _scaled_friction(r, mu=x), size=lambda x: abs(x - 1.0)),
        Candidate("friction_error", "sigma_scale", "force", (-1.0, 1.0),
                  lambda r, x: _scaled_friction(r, sigma=10.0 ** x), to_si=lambda x: 10.0 ** x,
                  size=abs, pin_low=True),
    ]


EFFECT_IDS = tuple(dict.fromkeys(c.effect for c in _catalogue()))


def channel_residual(robot: Robot, run: RunData, channel: str,
                     window_s: float = DEFAULT_WINDOW_S) -> Array:
    """The (n, 2) residual of ``channel``, NaN where it is undefined (no tracker sample, no
    command). A run's declared load switches (``run.loads``) enter the dynamics' channels."""
    if run.loads and channel in ("force", "free"):
        return _with_loads(robot, run, channel, window_s)
    return _residual_of(robot, run, channel, window_s)


def _with_loads(robot: Robot, run: RunData, channel: str, window_s: float) -> Array:
    """The residual with each declared load acting from its switch to the next (a tip mass on
    top of the model's payload), row by row; NaN where a row's differentiator window (force)
    or free-run window (free) straddles a switch, which neither model holds."""
    from .model_residuals import FREE_WINDOW_S

    out = np.full((run.t.size, 2), np.nan)
    starts = [t for t, _ in run.loads]
    for k, (start, mass) in enumerate(run.loads):
        end = starts[k + 1] if k + 1 < len(starts) else math.inf
        rows = (run.t >= start) & (run.t < end)
        if not rows.any():
            continue
        loaded = _with_effects(robot, tip_payload=robot.effects.tip_payload + mass)
        out[rows] = _residual_of(loaded, run, channel, window_s)[rows]
    period = float(np.median(np.diff(run.t)))
    for start in starts[1:]:
        if channel == "force":
            straddles = np.abs(run.t - start) <= 0.5 * window_s + period
        else:
            straddles = (run.t >= start - period) & (run.t < start + FREE_WINDOW_S)
        out[straddles] = np.nan
    return out


def _residual_of(robot: Robot, run: RunData, channel: str, window_s: float) -> Array:
    if channel == "kinematic":
        return kinematic_residual(robot, run.q, run.tip, tensions=run.tensions, t=run.t)
    if channel == "actuation":
        return actuation_residual(run.t, run.tensions, run.command, robot.effects.actuation_delay)
    if channel == "free":  # the tip of free runs restarted from the measured state (0.5 s)
        return windowed_free_run(robot, run.t, run.q, run.tensions, run.tip, dq=run.dq)
    force = force_residual(robot, run.t, run.q, run.tensions, window_s=window_s, dq=run.dq,
                           memo=run.memo)
    # scored on the rows with a centred differentiator window: at the run's ends the one-sided
    # ddq weights have up to 32 times a centred row's noise gain, and a few such rows (a
    # tension swing misplaced by an unmodelled delay at the end of a run) can carry most of a
    # loss differential and of its variance, which a test of its mean then cannot see past
    residual = force.residual.copy()
    residual[~force.centred] = np.nan
    return residual


def actuation_residual(t: Array, tensions: Array, command: Array, delay: float) -> Array:
    """Measured generalized force at t_k minus the commanded one acting then: the command is held
    from its row's time (CONVENTIONS.md), reaches the tendon ``delay`` later, and the tension
    measured at t_k is the one acting just before t_k."""
    measured = tensions[:, 2:] - tensions[:, :2]
    commanded = command[:, 2:] - command[:, :2]
    # the last command that reached the tendon before t_k; one reaching it at t_k itself (within
    # SWITCH_TIE_S, as :func:`.model_residuals.switch_times` places it) is not yet seen
    acting = np.searchsorted(t, t - delay - (SWITCH_TIE_S if delay > 0.0 else 0.0),
                             side="left") - 1
    residual = np.full_like(measured, np.nan)
    ok = acting >= 0
    residual[ok] = measured[ok] - commanded[acting[ok]]
    return residual


def _squared(residual: Array) -> Array:
    return np.sum(residual ** 2, axis=1)  # NaN rows stay NaN


def diebold_mariano(loss_before: Array, loss_after: Array) -> tuple[float, float]:
    """One-sided DM test of E[loss_before - loss_after] > 0 with a Newey-West variance
    (Bartlett kernel, lag floor(4 (n/100)^(2/9))). Returns (statistic, p-value)."""
    d = loss_before - loss_after
    d = d[np.isfinite(d)]
    n = d.size
    if n < 10:
        return 0.0, 1.0
    centred = d - d.mean()
    lags = int(math.floor(4.0 * (n / 100.0) ** (2.0 / 9.0)))
    variance = float(centred @ centred) / n
    for lag in range(1, lags + 1):
        weight = 1.0 - lag / (lags + 1.0)
        variance += 2.0 * weight * float(centred[lag:] @ centred[:-lag]) / n
    if not variance > 0.0:
        return (math.inf, 0.0) if d.mean() > 0 else (0.0, 1.0)
    statistic = d.mean() / math.sqrt(variance / n)
    return float(statistic), float(stats.norm.sf(statistic))


def _blocks(runs: Sequence[RunData], folds: int) -> list[list[Array]]:
    """Per fold, per run, the boolean mask of the held-out rows (whole runs if several)."""
    if len(runs) > 1:
        return [[np.full(r.t.size, i == j) for j, r in enumerate(runs)] for i in range(len(runs))]
    n = runs[0].t.size
    edges = np.linspace(0, n, folds + 1).astype(int)
    return [[(np.arange(n) >= edges[i]) & (np.arange(n) < edges[i + 1])] for i in range(folds)]


@dataclass
class CandidateResult:
    effect: str
    channel: str
    parameters: dict[str, float]
    interval: dict[str, tuple[float, float]]
    score: float  # held-out 1 - MSE_after / MSE_before in the channel
    p_value: float
    dm_statistic: float
    large_enough: bool = True  # beyond MIN_SIZE
    pinned: bool = False  # the fit sits at a bound of the physical range
    significant: bool = False  # p < alpha / (catalogue size)
    qualifies: bool = False  # significant, large enough, not pinned, score >= min_score
    held_out_after: list[Array] = field(default_factory=list, repr=False)
    robot: Robot | None = field(default=None, repr=False)  # declared model + the effect (all data)
    # per fold: the held-out masks (one per run) and the parameter fitted without them
    fold_fits: list[tuple[list[Array], float]] = field(default_factory=list, repr=False)
    build: Callable[[Robot, float], Robot] | None = field(default=None, repr=False)
    candidate: Candidate | None = field(default=None, repr=False)  # what was fitted
    x: float | Array = math.nan  # its fitted variable, all data (a vector: components)
    # the check of what its name says (.definitions), where it qualified and was checked
    definition: object | None = None

    def held_out(self, runs: Sequence["RunData"],
                 residual: Callable[[Robot, "RunData"], Array]) -> list[Array]:
        """``residual(robot, run)`` of every run, each row from the model fitted without it."""
        out = [np.full((run.t.size, 2), np.nan) for run in runs]
        for masks, x in self.fold_fits:
            for i, (run, mask) in enumerate(zip(runs, masks)):
                if mask.any():
                    out[i][mask] = residual(self.build(run.robot, x), run)[mask]
        return out


def _channel_loss(build: Callable[[Robot, float], Robot], channel: str,
                  runs: Sequence[RunData], masks: Sequence[Array],
                  window_s: float) -> Callable[[float], float]:
    """x -> ``channel``'s MSE over the masked rows with the effect ``build`` makes at x."""
    def loss(x: float) -> float:
        total, count = 0.0, 0
        for run, mask in zip(runs, masks):
            squared = _squared(channel_residual(build(run.robot, x), run, channel,
                                                window_s))[mask]
            squared = squared[np.isfinite(squared)]
            total, count = total + float(squared.sum()), count + squared.size
        return total / max(count, 1)
    return loss


def _delay_step(loss: Callable[[float], float], lo: float, hi: float
                ) -> tuple[float, float, bool]:
    """The actuation channel's loss is a staircase in the delay (steps where a sample starts to
    show the next older command, at whole cycles of the log): its lowest step, (first delay,
    last delay, whether it beats no delay), gives the delay at the log's resolution ..."""
    grid = np.linspace(lo, hi, 201)
    values = np.array([loss(x) for x in grid])
    best = np.flatnonzero(values <= values.min() * (1 + 1e-9) + 1e-300)
    run_start = best[0]
    run_end = run_start
    while run_end + 1 < grid.size and run_end + 1 in best:
        run_end += 1
    if values[run_start] >= values[0] * (1.0 - 1e-9):
        return float(grid[run_start]), float(grid[run_end]), False
    first, last = _step_edges(loss, grid, run_start, run_end, values[run_start])
    return first, last, True


def _fit(candidate: Candidate, runs: Sequence[RunData], masks: Sequence[Array],
         window_s: float) -> float:
    """The x minimising the channel's MSE over the masked rows: a coarse grid, then Brent
    (or the candidate's closed form)."""
    if candidate.solve is not None:  # within the bounds, as a grid fit is
        return np.clip(candidate.solve(runs, masks), *candidate.bounds)
    loss = _channel_loss(candidate.build, candidate.channel, runs, masks, window_s)
    lo, hi = candidate.bounds
    if candidate.channel == "actuation":
        first, last, beats_none = _delay_step(loss, lo, hi)
        if not beats_none:
            return 0.5 * (first + last)
        return _refine_delay(runs, masks, window_s, first, last, candidate.build)
    grid = np.linspace(lo, hi, 13)
    values = [loss(x) for x in grid]
    best = int(np.argmin(values))
    left, right = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    if right > left:
        result = optimize.minimize_scalar(loss, bounds=(left, right), method="bounded",
                                          options={"xatol": (hi - lo) * 1e-4})
        if result.fun <= values[best]:
            return float(result.x)
    return float(grid[best])


def _step_edges(loss: Callable[[float], float], grid: Array, run_start: int, run_end: int,
                level: float) -> tuple[float, float]:
    """The first and last delay of the staircase's lowest step (grid[run_start .. run_end]),
    to 1e-12 s by bisection between the grid points around it: the delays over which the
    commands the samples show are those of the step."""
    def on_step(x: float) -> bool:
        return loss(x) <= level * (1 + 1e-9) + 1e-300

    def bisect(inside: float, outside: float) -> float:
        while abs(outside - inside) > 1e-12:
            middle = 0.5 * (inside + outside)
            if on_step(middle):
                inside = middle
            else:
                outside = middle
        return inside

    first = grid[run_start] if run_start == 0 else bisect(grid[run_start], grid[run_start - 1])
    last = grid[run_end] if run_end + 1 == grid.size else bisect(grid[run_end],
                                                                 grid[run_end + 1])
    return float(first), float(last)


def _refine_delay(runs: Sequence[RunData], masks: Sequence[Array], window_s: float,
                  first: float, last: float, build: Callable[[Robot, float], Robot]) -> float:
    """... and the force residual resolves it within the step: the measured motion answers to
    the tension timeline's switching instants t_j + delay, which the kernel integral of
    :func:`force_residual` places continuously (a fractional-delay fit). The minimum of the
    force channel's MSE over the step [first, last], on which that timeline is continuous (at
    its ends the samples start to show another command, and it jumps by a cycle). A delay of a
    whole number of periods is the step's first delay itself (switches at the samples: the
    tensions measured already carry the delay, and no other channel changes): that end is
    evaluated as it is, not approached by the minimiser from inside."""
    force_loss = _channel_loss(build, "force", runs, masks, window_s)
    grid = np.linspace(first, last, 9)
    values = [force_loss(x) for x in grid]
    k = int(np.argmin(values))
    left, right = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    result = optimize.minimize_scalar(force_loss, bounds=(left, right), method="bounded",
                                      options={"xatol": 1e-5})
    x, at_x = (float(result.x), float(result.fun)) if result.fun < values[k] else (
        float(grid[k]), float(values[k]))
    if x == first or not at_x > 0.0:
        return x
    # the step's first delay is the nested model without a phase (the switches at the samples):
    # kept unless the phase fitted is significantly better on the rows fitted (one-sided
    # Diebold-Mariano at EDGE_LEVEL, the test of the whole module). A phase within the noise
    # of it would leave every other channel a little worse than the tensions as measured do.
    def rows(d: float) -> Array:
        return np.concatenate([_squared(channel_residual(build(run.robot, d), run, "force",
                                                         window_s))[mask]
                               for run, mask in zip(runs, masks)])

    at_edge, at_phase = rows(first), rows(x)
    valid = np.isfinite(at_edge) & np.isfinite(at_phase)
    return x if diebold_mariano(at_edge[valid], at_phase[valid])[1] < EDGE_LEVEL else first


EDGE_LEVEL = 0.05  # a fitted phase replaces a whole number of periods when this significant


def _effective_rows(residual: Array) -> float:
    """The rows of an (n, 2) residual (NaN rows left out) divided by its integrated
    autocorrelation time (Bartlett weights, the lags of :func:`diebold_mariano`), the mean of
    its two columns': the number of independent rows it is worth."""
    rows = residual[np.all(np.isfinite(residual), axis=1)]
    n = rows.shape[0]
    lags = int(math.floor(4.0 * (n / 100.0) ** (2.0 / 9.0)))
    times = []
    for column in rows.T:
        centred = column - column.mean()
        variance = float(centred @ centred)
        if not variance > 0.0:
            continue
        tau = 1.0 + 2.0 * sum((1.0 - lag / (lags + 1.0)) * float(centred[lag:] @ centred[:-lag])
                              / variance for lag in range(1, lags + 1))
        times.append(max(tau, 1.0))
    return n / float(np.mean(times)) if times else float(n)


def _delay_interval(runs: Sequence[RunData], window_s: float, build: Callable[[Robot, float],
                    Robot], x: float, first: float, last: float,
                    chi2: float = 3.841) -> tuple[float, float]:
    """The delays of the step [first, last] around the fit ``x`` within the 95 % likelihood
    ratio bound of the force channel (Gaussian residuals of unknown variance, ``n_eff`` rows:
    ``n_eff log(MSE(d) / MSE(x)) <= 3.84``, n_eff from :func:`_effective_rows`). Where the fit is
    an end of the step (a whole number of periods, where the loss jumps) the folds' fits do
    not spread, and a jackknife would give a zero width: this gives what the data allows on
    the step's side of it."""
    def mse(d: float) -> float:
        loss = np.concatenate([_squared(channel_residual(build(r.robot, d), r, "force",
                                                         window_s)) for r in runs])
        return float(np.mean(loss[np.isfinite(loss)]))

    at_fit = mse(x)
    n_eff = sum(_effective_rows(channel_residual(build(r.robot, x), r, "force", window_s))
                for r in runs)

    def allowed(d: float) -> bool:
        return n_eff * math.log(mse(d) / at_fit) <= chi2

    def reach(end: float) -> float:
        inside, step = x, 1e-6 * math.copysign(1.0, end - x)
        while True:  # widen by doubling, then bisect the first refusal
            trial = x + step
            if (trial - end) * math.copysign(1.0, end - x) >= 0.0:
                if allowed(end):
                    return end
                outside = end
                break
            if not allowed(trial):
                outside = trial
                break
            inside, step = trial, 2.0 * step
        for _ in range(6):
            middle = 0.5 * (inside + outside)
            inside, outside = (middle, outside) if allowed(middle) else (inside, middle)
        return inside

    low = x if x <= first else reach(first)
    high = x if x >= last else reach(last)
    return low, high


def evaluate_candidate(candidate: Candidate, runs: Sequence[RunData], *, folds: int = 5,
                       window_s: float = DEFAULT_WINDOW_S) -> CandidateResult:
    """Fit on all-but-one block, score on the held-out block, for every block."""
    blocks = _blocks(runs, folds)
    before = [channel_residual(r.robot, r, candidate.channel, window_s) for r in runs]
    after = [np.full_like(b, np.nan) for b in before]
    fold_estimates, fold_fits = [], []
    for held_out in blocks:
        training = [~mask for mask in held_out]
        x = _fit(candidate, runs, training, window_s)
        fold_estimates.append(x)
        fold_fits.append((held_out, x))
        for i, (run, mask) in enumerate(zip(runs, held_out)):
            if mask.any():
                residual = channel_residual(candidate.build(run.robot, x), run, candidate.channel,
                                            window_s)
                after[i][mask] = residual[mask]
    loss_before = np.concatenate([_squared(b) for b in before])
    loss_after = np.concatenate([_squared(a) for a in after])
    valid = np.isfinite(loss_before) & np.isfinite(loss_after)
    mse_before, mse_after = loss_before[valid].mean(), loss_after[valid].mean()
    statistic, p_value = diebold_mariano(loss_before[valid], loss_after[valid])
    x_all = _fit(candidate, runs, [np.ones(r.t.size, bool) for r in runs], window_s)
    k = len(fold_estimates)
    estimates = np.array(fold_estimates, dtype=float)  # (k,), or (k, components)
    spread = np.sqrt((k - 1) / k * ((estimates - estimates.mean(axis=0)) ** 2).sum(axis=0))
    # (delete-a-block jackknife)
    lo = np.maximum(x_all - 1.96 * spread, candidate.bounds[0])
    hi = x_all + 1.96 * spread
    if candidate.channel == "actuation":  # a delay of a cycle or more: within its step
        everything = [np.ones(r.t.size, bool) for r in runs]
        first, last, beats_none = _delay_step(
            _channel_loss(candidate.build, candidate.channel, runs, everything, window_s),
            *candidate.bounds)
        if beats_none:
            lo, hi = _delay_interval(runs, window_s, candidate.build, x_all, first, last)
    parameters, interval = reported(candidate, x_all, runs[0].robot, lo, hi)
    size = candidate.size(x_all)
    pinned = pinned_at_bound(candidate, x_all)
    return CandidateResult(effect=candidate.effect, channel=candidate.channel,
                           large_enough=size >= MIN_SIZE[candidate.effect], pinned=pinned,
                           parameters=parameters, interval=interval,
                           score=float(1.0 - mse_after / mse_before) if mse_before > 0 else 0.0,
                           p_value=p_value, dm_statistic=statistic, held_out_after=after,
                           robot=candidate.build(runs[0].robot, x_all), fold_fits=fold_fits,
                           build=candidate.build, candidate=candidate, x=x_all)


@dataclass
class Attribution:
    effect: str  # an id of the catalogue, "none" or "unexplained"
    significant: bool
    chosen: CandidateResult | None
    candidates: list[CandidateResult]
    dependence: dict[str, bool]  # channel -> its declared residual depends on an input
    alpha: float
    min_score: float
    # two qualifying candidates of one channel the held-out data does not tell apart
    ambiguous: tuple[str, ...] = ()
    # the pay-off rule: the best candidate, not named because its correction made these
    # channels significantly worse (channel, held-out MSE before and after, p)
    rejected: CandidateResult | None = None
    worse: list[dict] = field(default_factory=list)
    # qualifying candidates not named because their fit is not what the name says
    undefined: list[CandidateResult] = field(default_factory=list)


def _state_features(run: RunData, channel: str) -> Array:
    """A generic, non-catalogue regressor set for a structured residual: offsets, q, dq, the
    velocity signs and friction-like sgn(dq_i) |Q_i| terms (and Q for the kinematic channel)."""
    q = run.q
    dq = np.gradient(q, run.t, axis=0)
    force = run.tensions[:, 2:] - run.tensions[:, :2]
    sign = np.sign(dq)
    columns = [np.ones(q.shape[0]), *q.T, *dq.T, *sign.T, *(sign * np.abs(force)).T]
    if channel == "kinematic":
        columns += [*force.T]
    return np.column_stack(columns)


def structured_residual(runs: Sequence[RunData], channel: str, blocks: list[list[Array]],
                        alpha: float, min_score: float,
                        window_s: float = DEFAULT_WINDOW_S) -> tuple[float, float]:
    """Can a generic linear model of the state predict the declared residual on held-out
    blocks? Returns (score, p) with the same score and Diebold-Mariano test as the candidates."""
    residuals = [channel_residual(r.robot, r, channel, window_s) for r in runs]
    return held_out_prediction(residuals, [_state_features(r, channel) for r in runs], blocks)


def held_out_prediction(residuals: Sequence[Array], features: Sequence[Array],
                        blocks: list[list[Array]]) -> tuple[float, float]:
    """Per run an (n, 2) residual and (n, k) regressors: the least-squares prediction of each
    held-out block from the other blocks' rows, its cut of the residual's mean square
    (``1 - MSE_after / MSE_before``) and the one-sided Diebold-Mariano p of that cut."""
    predicted = [np.full_like(res, np.nan) for res in residuals]
    for held_out in blocks:
        rows_x = np.vstack([f[~m] for f, m in zip(features, held_out)])
        rows_y = np.vstack([res[~m] for res, m in zip(residuals, held_out)])
        ok = np.all(np.isfinite(rows_y), axis=1)
        if np.count_nonzero(ok) <= rows_x.shape[1]:
            return 0.0, 1.0
        coef, *_ = np.linalg.lstsq(rows_x[ok], rows_y[ok], rcond=None)
        for i, (f, m) in enumerate(zip(features, held_out)):
            predicted[i][m] = f[m] @ coef
    before = np.concatenate([_squared(res) for res in residuals])
    after = np.concatenate([_squared(res - p) for res, p in zip(residuals, predicted)])
    valid = np.isfinite(before) & np.isfinite(after)
    if not valid.any() or before[valid].mean() == 0.0:
        return 0.0, 1.0
    _, p_value = diebold_mariano(before[valid], after[valid])
    return float(1.0 - after[valid].mean() / before[valid].mean()), p_value


def attribute(runs: Sequence[RunData], *, alpha: float = 0.05, min_score: float = 0.3,
              folds: int = 5, window_s: float = DEFAULT_WINDOW_S,
              effects: Sequence[str] | None = None,
              progress: Callable[[str], None] | None = None) -> Attribution:
    """Evaluate every candidate and choose (see the module docstring); ``progress`` (a
    caller's report of the stages, e.g. a line on stderr) is told each candidate as it
    starts."""
    if not runs:
        raise ValueError("attribution needs at least one run")
    wanted = set(EFFECT_IDS if effects is None else effects)
    unknown = wanted - set(EFFECT_IDS)
    if unknown:
        raise ValueError(f"unknown effects {sorted(unknown)} (catalogue: {', '.join(EFFECT_IDS)})")
    catalogue = [c for c in _catalogue(1) if c.effect in wanted]
    results: list[CandidateResult] = []
    has_command = all(np.isfinite(r.command).all(axis=1).mean() > 0.9 for r in runs)
    has_friction = all(r.robot.friction is not None for r in runs)
    for k, candidate in enumerate(catalogue, start=1):
        if progress is not None:
            progress(f"fitting candidate {k}/{len(catalogue)}: {candidate.effect}"
                     + (f" ({candidate.parameter})" if candidate.effect == "friction_error"
                        else ""))
        if candidate.channel == "actuation" and not has_command:
            continue  # no commanded tensions recorded: the delay cannot be seen
        if candidate.effect == "friction_error" and not has_friction:
            continue  # nothing declared to scale
        result = evaluate_candidate(candidate, runs, folds=folds, window_s=window_s)
        if candidate.effect == "actuation_delay":  # below a period: on the force channel
            period = float(np.median(np.diff(runs[0].t)))
            below = evaluate_candidate(sub_period_delay(period), runs, folds=folds,
                                       window_s=window_s)
            result = max(result, below, key=lambda r: r.score)
        if candidate.effect in ("backlash", "encoder_play"):  # either pair: keep the better
            other = next(c for c in _catalogue(2) if c.effect == candidate.effect)
            other_result = evaluate_candidate(other, runs, folds=folds, window_s=window_s)
            result = max(result, other_result, key=lambda r: r.score)
        if results and results[-1].effect == result.effect:  # a variant (friction's mu, sigma)
            results[-1] = max(results[-1], result, key=lambda r: r.score)
            continue
        results.append(result)
    threshold = alpha / max(len(results), 1)  # Bonferroni over the catalogue
    for result in results:
        result.significant = result.p_value < threshold
        result.qualifies = (result.significant and result.score >= min_score
                            and result.large_enough and not result.pinned)
    blocks = _blocks(runs, folds)
    chosen, undefined = _defined_best(runs, results, blocks, alpha, window_s)
    ambiguous = _rival(chosen, results, alpha)
    if ambiguous:
        chosen = None
    rejected, worse = None, []
    if chosen is not None:
        worse = made_worse(chosen, runs, alpha, window_s, has_command)
        if worse:
            rejected, chosen = chosen, None
    dependence = {}
    for channel in ("kinematic", "force"):
        score, p_value = structured_residual(runs, channel, blocks, alpha, min_score, window_s)
        dependence[channel] = p_value < alpha / 2 and score >= min_score
    # a significant candidate pinned at its physical bound: a real residual the catalogue's term
    # would need an unphysical size to fit
    dependence["pinned_candidate"] = any(r.significant and r.pinned and r.score > 0.0
                                         for r in results)
    if chosen is not None:
        effect = chosen.effect
    else:
        effect = ("unexplained" if any(dependence.values()) or ambiguous or worse
                  or undefined else "none")
    return Attribution(effect=effect, significant=chosen is not None, chosen=chosen,
                       candidates=results, dependence=dependence, alpha=alpha,
                       min_score=min_score, ambiguous=ambiguous, rejected=rejected,
                       worse=worse, undefined=undefined)


def _defined_best(runs: Sequence[RunData], results: Sequence[CandidateResult],
                  blocks: list[list[Array]], alpha: float, window_s: float
                  ) -> tuple[CandidateResult | None, list[CandidateResult]]:
    """The best qualifying candidate whose fit is what its name says
    (:func:`.definitions.check_definition`), and those that qualified but are not (they no
    longer qualify)."""
    from .definitions import check_definition

    undefined = []
    for result in sorted((r for r in results if r.qualifies), key=lambda r: -r.score):
        result.definition = check_definition(result.candidate, runs, result.x, blocks,
                                             alpha=alpha, window_s=window_s)
        if result.definition is None or result.definition.holds:
            return result, undefined
        result.qualifies = False
        undefined.append(result)
    return None, undefined


PAYOFF_CHANNELS = ("kinematic", "force", "actuation", "free")
FREE_SKILL = 0.25  # the windowed free run counts if its MSE is below 1/4 of the tip's motion's


def made_worse(chosen: CandidateResult, runs: Sequence[RunData], alpha: float,
               window_s: float = DEFAULT_WINDOW_S, has_command: bool = True) -> list[dict]:
    """The pay-off rule: the channels other than the candidate's own that its correction makes
    significantly worse on held-out data (each row from the fit without its block). Channels:
    kinematic, force, actuation (with commands) and ``free``, the tip of free runs restarted
    from the measured state every 0.5 s (:func:`windowed_free_run`), used only where the
    declared model's free run has skill: its RMS error below half the tip's own motion within
    the windows (:func:`window_persistence`; measured: 3 % on clean runs, 70 % on a run whose
    loop oscillates under a 40 ms delay, which neither model predicts and which then says
    nothing about the correction). Worse: the one-sided
    Diebold-Mariano test of E[loss_after - loss_before] > 0 below alpha / (channels checked),
    or a free-run window that runs away under the correction but not under the declared model.
    The force channel judges the held-out blocks in which the declared model predicts the force
    better than zero does (:func:`force_skill`).
    Returns one dict per worse channel (``channel``, ``mse_before``, ``mse_after``, ``p_value``,
    ``ran_away``)."""
    channels = [c for c in PAYOFF_CHANNELS
                if c != chosen.channel and (c != "actuation" or has_command)]
    threshold = alpha / max(len(channels), 1)
    out = []
    for channel in channels:
        def residual(robot: Robot, run: RunData, channel: str = channel) -> Array:
            return channel_residual(robot, run, channel, window_s)

        before = np.concatenate([_squared(residual(r.robot, r)) for r in runs])
        if channel == "free":  # a free run without skill judges nothing
            still = np.concatenate([_squared(window_persistence(r.t, r.tip)) for r in runs])
            both = np.isfinite(before) & np.isfinite(still)
            if not both.any() or before[both].mean() >= FREE_SKILL * still[both].mean():
                continue
        if channel == "force":  # nor do the blocks where the force channel has none
            before = np.where(np.concatenate(force_skill(
                [r.robot for r in runs], runs, [m for m, _ in chosen.fold_fits], window_s)),
                before, np.nan)
        after = np.concatenate([_squared(a) for a in chosen.held_out(runs, residual)])
        worse = worsened(channel, before, after, threshold)
        if worse is not None:
            out.append(worse)
    return out


def force_skill(robots: Sequence[Robot], runs: Sequence[RunData], blocks: list[list[Array]],
                window_s: float = DEFAULT_WINDOW_S) -> list[Array]:
    """Per run, the rows of the held-out blocks in which the force channel of ``robots`` (one
    per run) has skill: its residual's mean square below the mean square of the measured
    generalized force it is to explain, i.e. the model predicts the force better than zero
    does. Where it does not (a loop oscillating under a long delay, tensions alternating
    between 0 and their limit every cycle: a motion far beyond the ddq differentiator's 6 Hz,
    which the 60 Hz encoders alias; measured: residual 16 N RMS against 13 N measured in the
    last block of a 20 ms run; 0.41 N over the first four, 0.06 N with the delay), the
    channel says nothing about a correction, as a free run without skill does not."""
    out = []
    for i, (robot, run) in enumerate(zip(robots, runs)):
        force = force_residual(robot, run.t, run.q, run.tensions, window_s=window_s,
                               dq=run.dq, memo=run.memo)
        residual = channel_residual(robot, run, "force", window_s)
        judged = np.zeros(run.t.size, bool)
        for masks in blocks:
            rows = masks[i] & np.all(np.isfinite(residual), axis=1)
            if rows.any() and (np.mean(_squared(residual[rows]))
                               < np.mean(_squared(force.measured[rows]))):
                judged |= masks[i]
        out.append(judged)
    return out


def worsened(channel: str, before: Array, after: Array, threshold: float) -> dict | None:
    """What the pay-off rule reports of ``channel`` when its held-out squared residual
    ``after`` a correction is significantly worse than ``before`` (a one-sided Diebold-Mariano
    p below ``threshold``) or runs away (not finite) on more than 5 % of the samples; else
    None."""
    valid = np.isfinite(before) & np.isfinite(after)
    ran_away = int(np.count_nonzero(np.isfinite(before) & ~np.isfinite(after)))
    if not valid.any():
        return None
    _, p_value = diebold_mariano(after[valid], before[valid])
    if p_value < threshold or ran_away > 0.05 * np.count_nonzero(np.isfinite(before)):
        return {"channel": channel, "mse_before": float(before[valid].mean()),
                "mse_after": float(after[valid].mean()), "p_value": p_value,
                "ran_away": ran_away}
    return None


def _rival(chosen: CandidateResult | None, results: Sequence[CandidateResult],
           alpha: float) -> tuple[str, ...]:
    """The best candidate and a qualifying rival of the same channel whose held-out loss it
    does not beat significantly (one-sided Diebold-Mariano at ``alpha``): then the data does not
    separate the two effects (e.g. a friction level and a stiffness on a path that never
    reverses), and neither is named. () when the best stands alone."""
    if chosen is None:
        return ()
    best = np.concatenate([_squared(a) for a in chosen.held_out_after])
    for other in results:
        if other is chosen or not other.qualifies or other.channel != chosen.channel:
            continue
        loss = np.concatenate([_squared(a) for a in other.held_out_after])
        valid = np.isfinite(best) & np.isfinite(loss)
        if diebold_mariano(loss[valid], best[valid])[1] >= alpha:
            return (chosen.effect, other.effect)
    return ()
