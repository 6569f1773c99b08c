"""The residual analysis's candidates and their fits: a run as the analysis sees it
(:class:`RunData`), the catalogue of effects (:class:`Candidate`: each a bounded physical term
on one channel; a registered effect's from its module, :func:`registered`), each channel's
residual under a model, and the fit of a candidate's parameter on chosen rows (:func:`_fit`,
with the actuation delay's step and its interval). Used by :mod:`.attribution` (the choice),
:mod:`.definitions` (what a name must mean) and :mod:`.greedy` (the search); the method is in
:mod:`.attribution`'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from scipy import optimize, stats

from control_core.effects import EFFECTS, Effect, Fit
from control_core.robot import Robot

from .model_residuals import (DEFAULT_WINDOW_S, SWITCH_TIE_S, force_residual,
                              kinematic_residual, windowed_free_run)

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


TIP_MASS = EFFECTS["tip_payload"].fit  # a declared load is a point mass at the tip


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
    applies: Callable[[Robot], bool] = lambda robot: True  # a model has what it changes
    min_size: float = 0.0  # the smallest size(x) worth a model term


def _with_effects(robot: Robot, **values: float) -> Robot:
    return robot.replace(effects=replace(robot.effects, **values))


def _catalogue(pair: int = 1) -> list[Candidate]:
    """Each registered effect's fit (``Effect.fit``) as a candidate, in the registry's order."""
    return [registered(effect, pair) for effect in EFFECTS.values() if effect.fit]


def variants(effect: str, pair: int, period: float) -> list[Candidate]:
    """The effect's further fits (``Effect.variants``) as candidates, given the log period."""
    registered_effect = EFFECTS[effect]
    if registered_effect.variants is None:
        return []
    return [registered(registered_effect, pair, fit)
            for fit in registered_effect.variants(period)]


def registered(effect: Effect, pair: int = 1, fit: Fit | None = None) -> Candidate:
    """A registered effect's fit (``Effect.fit``, or ``fit``, one of its variants) as a
    candidate (on tendon pair ``pair`` where it is ``paired``): its ``values`` set on the model
    (or its ``build`` applied), its closed-form ``solve`` fed the channel's residual rows under
    the model."""
    fit = effect.fit if fit is None else fit

    def build(r: Robot, x) -> Robot:
        if fit.build is not None:
            return fit.build(r, x)
        if fit.paired:
            return _with_effects(r, **fit.values(r.effects, x, pair))
        return _with_effects(r, **fit.values(r.effects, x))

    solve = None
    if fit.solve is not None:
        def solve(runs: Sequence[RunData], masks: Sequence[Array]) -> Array:
            return fit.solve([channel_residual(run.robot, run, fit.channel)[mask]
                              for run, mask in zip(runs, masks)])

    return Candidate(effect.name, fit.parameter, fit.channel, fit.bounds, build,
                     to_si=fit.to_si, size=fit.size, pin_low=fit.pin_low, pin_high=fit.pin_high,
                     components=fit.components, solve=solve, applies=fit.applies,
                     min_size=fit.min_size)


def effect_candidate(name: str, pair: int = 1) -> Candidate:
    """The candidate of the registered effect ``name`` (``control_core.effects``)."""
    return registered(EFFECTS[name], pair)


def paired(effect: str) -> bool:
    """Whether the catalogue fits ``effect`` on either tendon pair (a play of one pair)."""
    registered_fit = EFFECTS[effect].fit if effect in EFFECTS else None
    return bool(registered_fit and registered_fit.paired)


def reported(candidate: Candidate, x: Array | float, robot: Robot,
             low: Array | float | None = None,
             high: Array | float | None = None) -> tuple[dict[str, float], dict]:
    """The parameters of ``candidate`` at ``x`` in SI, by name (a vector's by component; a
    play's pair as ``pair``, the one ``build`` gives on ``robot``), and their intervals where
    ``low`` / ``high`` (of x) are given."""
    names = candidate.components or (candidate.parameter,)
    values = np.atleast_1d(np.asarray(x, dtype=float))
    parameters = {name: candidate.to_si(float(v)) for name, v in zip(names, values)}
    if paired(candidate.effect):  # a play of one pair: its setting (``Parameter.size`` False)
        setting = next(p.name for p in EFFECTS[candidate.effect].parameters if not p.size)
        parameters["pair"] = float(getattr(candidate.build(robot, x).effects, setting))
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
        loaded = _with_effects(robot, **TIP_MASS.values(robot.effects, mass))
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
        return actuation_residual(run.t, run.tensions, run.command, robot.terms.tension_delay)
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
    large_enough: bool = True  # beyond the candidate's min_size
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
