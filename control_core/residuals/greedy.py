"""Several effects at once: a greedy search with a joint refit, stopping on the held-out
criterion.

The single-effect attribution (:func:`.attribution.attribute`) names the best effect. With it in
the model, the search asks the catalogue again: every other effect is fitted on top of the
model so far, scored on held-out blocks against the model so far (in each block the model so far
is the one fitted without that block, so no block judges a fit it took part in), and the best
one that qualifies by the same criteria (significant at alpha over the candidates asked,
>= ``min_score`` held-out cut of its channel's MSE, larger than its smallest size, not pinned)
and passes the pay-off rule against the model so far is added. Then all the parameters found are
refitted jointly (each in turn with the others held, one round: the first fit absorbed part of
the second effect). The search stops when no candidate qualifies, or a qualifying one makes
another channel significantly worse or is not what its name says (:mod:`.definitions`), or after
``max_effects``. What the final model leaves is :mod:`.remainder`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from control_core.robot import Robot

from .attribution import (PAYOFF_CHANNELS, Attribution, Candidate, RunData, _blocks,
                          _catalogue, _fit, _squared, channel_residual, diebold_mariano,
                          effect_candidate, force_skill, made_worse, paired, pinned_at_bound,
                          reported, variants, worsened)
from .definitions import check_definition
from .model_residuals import DEFAULT_WINDOW_S, window_persistence

Array = np.ndarray
FREE_SKILL = 0.25  # as attribution.made_worse: the windowed free run judges only with skill


@dataclass
class Step:
    """One effect of the search: its fit and what it gained on held-out data."""

    effect: str
    channel: str
    parameters: dict[str, float]
    score: float  # held-out cut of its channel's MSE against the model before this step
    p_value: float
    candidate: Candidate = field(repr=False)
    x: float | Array = field(repr=False)  # the fitted variable, all data (joint refit)
    fold_x: list[float] = field(default_factory=list, repr=False)  # per block, without it
    definition: object | None = None  # the check of what its name says (.definitions)


@dataclass
class Search:
    """The effects in the order found, the model with all of them, and the held-out models."""

    steps: list[Step]
    robots: list[Robot]  # per run: the declared model plus every effect (all data)
    blocks: list[list[Array]]  # per block, per run: the held-out rows
    fold_robots: list[list[Robot]]  # per block, per run: the model fitted without the block
    stopped: str  # why the search stopped
    # the best further candidate, not added because its fit is not what its name says
    undefined: object | None = None

    @property
    def effects(self) -> tuple[str, ...]:
        return tuple(s.effect for s in self.steps)

    def held_out(self, runs: Sequence[RunData],
                 residual: Callable[[Robot, RunData], Array]) -> list[Array]:
        """``residual(robot, run)`` of every run, each row from the model fitted without it."""
        out = [np.full((run.t.size, 2), np.nan) for run in runs]
        for masks, robots in zip(self.blocks, self.fold_robots):
            for i, (run, mask, robot) in enumerate(zip(runs, masks, robots)):
                if mask.any():
                    out[i][mask] = residual(robot, run)[mask]
        return out


def _on(runs: Sequence[RunData], robots: Sequence[Robot]) -> list[RunData]:
    """The runs with another model, sharing their memo (it depends on the data, not the model:
    its keys hold every model property its entries depend on)."""
    out = []
    for run, robot in zip(runs, robots):
        moved = replace(run, robot=robot)
        object.__setattr__(moved, "memo", run.memo)
        out.append(moved)
    return out


def _variants(effect: str, period: float) -> list[Candidate]:
    """A catalogue entry and its variants (the other pair of a play, the delay below a period,
    friction's mu and sigma)."""
    out = [effect_candidate(effect)] + variants(effect, 1, period)
    if paired(effect):
        out.append(effect_candidate(effect, 2))
    return out


def _with_all(base: Robot, steps: Sequence[tuple[Candidate, float]]) -> Robot:
    for candidate, x in steps:
        base = candidate.build(base, x)
    return base


def _loss(residuals: Sequence[Array], masks: Sequence[Array]) -> Array:
    return np.concatenate([_squared(r)[m] for r, m in zip(residuals, masks)])


def _score(candidate: Candidate, runs: Sequence[RunData], blocks: list[list[Array]],
           fold_robots: list[list[Robot]], window_s: float) -> tuple[float, float, list[float]]:
    """Held-out cut of the channel's MSE of ``candidate`` on top of the per-block models, its
    Diebold-Mariano p-value and the per-block fits."""
    before, after, fold_x = [], [], []
    for masks, robots in zip(blocks, fold_robots):
        base = _on(runs, robots)
        x = _fit(candidate, base, [~m for m in masks], window_s)
        fold_x.append(x)
        before.append(_loss([channel_residual(r.robot, r, candidate.channel, window_s)
                             for r in base], masks))
        after.append(_loss([channel_residual(candidate.build(r.robot, x), r, candidate.channel,
                                             window_s) for r in base], masks))
    before, after = np.concatenate(before), np.concatenate(after)
    valid = np.isfinite(before) & np.isfinite(after)
    if not valid.any() or before[valid].mean() <= 0.0:
        return 0.0, 1.0, fold_x
    _, p_value = diebold_mariano(before[valid], after[valid])
    return float(1.0 - after[valid].mean() / before[valid].mean()), p_value, fold_x


def _worse(channel: str, runs: Sequence[RunData], blocks: list[list[Array]],
           before_robots: list[list[Robot]], after_robots: list[list[Robot]], alpha: float,
           window_s: float, has_command: bool) -> list[dict]:
    """The pay-off rule of :func:`.attribution.made_worse` against the model so far."""
    channels = [c for c in PAYOFF_CHANNELS if c != channel and (c != "actuation" or has_command)]
    threshold = alpha / max(len(channels), 1)
    out = []
    for other in channels:
        before = np.concatenate([_loss([channel_residual(r, run, other, window_s)
                                        for r, run in zip(robots, runs)], masks)
                                 for masks, robots in zip(blocks, before_robots)])
        if other == "free":
            still = np.concatenate([_loss([window_persistence(run.t, run.tip) for run in runs],
                                          masks) for masks in blocks])
            both = np.isfinite(before) & np.isfinite(still)
            if not both.any() or before[both].mean() >= FREE_SKILL * still[both].mean():
                continue
        if other == "force":  # nor do the blocks where the force channel has none
            judged = np.concatenate([np.concatenate([
                skill[m] for skill, m in zip(force_skill(robots, runs, [masks], window_s),
                                             masks)])
                for masks, robots in zip(blocks, before_robots)])
            before = np.where(judged, before, np.nan)
        after = np.concatenate([_loss([channel_residual(r, run, other, window_s)
                                       for r, run in zip(robots, runs)], masks)
                                for masks, robots in zip(blocks, after_robots)])
        worse = worsened(other, before, after, threshold)
        if worse is not None:
            out.append(worse)
    return out


def _refit(steps: list[Step], runs: Sequence[RunData], blocks: list[list[Array]],
           window_s: float) -> None:
    """One round of the joint refit: each effect's parameter refitted, all data and per block,
    with the others at their current fits."""
    for k, step in enumerate(steps):
        others = [(s.candidate, s.x) for j, s in enumerate(steps) if j != k]
        base = _on(runs, [_with_all(r.robot, others) for r in runs])
        step.x = _fit(step.candidate, base, [np.ones(r.t.size, bool) for r in runs], window_s)
        for f, masks in enumerate(blocks):
            others_f = [(s.candidate, s.fold_x[f]) for j, s in enumerate(steps) if j != k]
            base_f = _on(runs, [_with_all(r.robot, others_f) for r in runs])
            step.fold_x[f] = _fit(step.candidate, base_f, [~m for m in masks], window_s)


def _has_command(runs: Sequence[RunData]) -> bool:
    return all(np.isfinite(r.command).all(axis=1).mean() > 0.9 for r in runs)


def _first_step(chosen) -> Step:
    """The single-effect answer ``chosen`` (a ``CandidateResult``) as the search's first step."""
    return Step(effect=chosen.effect, channel=chosen.channel, parameters=chosen.parameters,
                score=chosen.score, p_value=chosen.p_value, candidate=chosen.candidate,
                x=chosen.x, fold_x=[x for _, x in chosen.fold_fits],
                definition=chosen.definition)


def _starting_point(runs: Sequence[RunData], first: Attribution, alpha: float,
                    window_s: float):
    """The single-effect answer the search starts from (a ``CandidateResult``; None: none):
    ``first.chosen``, or, where the best failed the pay-off rule, the best qualifying
    candidate that passes it."""
    chosen = first.chosen
    if chosen is None and first.rejected is not None and not first.ambiguous:
        # the best failed the pay-off rule: with two effects, correcting one can make the
        # channel the other dominates worse; start from the best that passes it instead
        for other in sorted((c for c in first.candidates if c.qualifies
                             and c.effect != first.rejected.effect),
                            key=lambda c: -c.score):
            if not made_worse(other, runs, alpha, window_s, _has_command(runs)):
                return other
    return chosen


def _best_further(asked: list[str], runs: Sequence[RunData], blocks: list[list[Array]],
                  fold_robots: list, period: float, has_command: bool, window_s: float):
    """The variant of the ``asked`` effects with the best held-out score on top of the steps
    taken (``fold_robots``): (candidate, score, p value, its fits per fold), or None."""
    best = None
    for effect in asked:
        for candidate in _variants(effect, period):
            if candidate.channel == "actuation" and not has_command:
                continue
            score, p_value, fold_x = _score(candidate, runs, blocks, fold_robots, window_s)
            if best is None or score > best[1]:
                best = (candidate, score, p_value, fold_x)
    return best


def greedy_search(runs: Sequence[RunData], first: Attribution, *, alpha: float = 0.05,
                  min_score: float = 0.3, folds: int = 5, window_s: float = DEFAULT_WINDOW_S,
                  max_effects: int = 3,
                  progress: Callable[[str], None] | None = None) -> Search | None:
    """The search of the module docstring from the single-effect answer ``first`` (None when it
    named no effect); ``progress`` as :func:`.attribution.attribute`'s, told each step."""
    chosen = _starting_point(runs, first, alpha, window_s)
    if chosen is None:
        return None
    period = float(np.median(np.diff(runs[0].t)))
    blocks = _blocks(runs, folds)
    start, x_all = chosen.candidate, chosen.x
    if chosen.definition is None:  # (the fallback above: not checked yet)
        chosen.definition = check_definition(start, runs, x_all, blocks, alpha=alpha,
                                             window_s=window_s)
        if chosen.definition is not None and not chosen.definition.holds:
            return None
    steps = [_first_step(chosen)]
    undefined = None
    has_command = _has_command(runs)
    stopped = f"after {max_effects} effects"
    while len(steps) < max_effects:
        fold_robots = [[_with_all(r.robot, [(s.candidate, s.fold_x[f]) for s in steps])
                        for r in runs] for f in range(len(blocks))]
        asked = [e for e in dict.fromkeys(c.effect for c in _catalogue(1))
                 if e not in {s.effect for s in steps}
                 and all(effect_candidate(e).applies(r.robot) for r in runs)]
        if progress is not None:
            progress(f"search step {len(steps) + 1}: {len(asked)} candidates on top of "
                     f"{' + '.join(s.effect for s in steps)}")
        best = _best_further(asked, runs, blocks, fold_robots, period, has_command, window_s)
        if best is None:
            stopped = "no candidate left"
            break
        candidate, score, p_value, fold_x = best
        current = [_with_all(r.robot, [(s.candidate, s.x) for s in steps]) for r in runs]
        x = _fit(candidate, _on(runs, current), [np.ones(r.t.size, bool) for r in runs],
                 window_s)
        pinned = pinned_at_bound(candidate, x)
        qualifies = (p_value < alpha / len(asked) and score >= min_score and not pinned
                     and candidate.size(x) >= candidate.min_size)
        if not qualifies:
            stopped = (f"the best further candidate, {candidate.effect}, does not qualify "
                       f"(held-out cut {score:.0%}, p = {p_value:.2g})")
            break
        definition = check_definition(candidate, _on(runs, current), x, blocks, alpha=alpha,
                                      window_s=window_s)
        if definition is not None and not definition.holds:
            undefined = definition
            stopped = (f"the best further candidate, {candidate.effect}, is not what its name "
                       f"says: {definition.says}")
            break
        after = [[candidate.build(r, fx) for r in robots]
                 for robots, fx in zip(fold_robots, fold_x)]
        worse = _worse(candidate.channel, runs, blocks, fold_robots, after, alpha, window_s,
                       has_command)
        if worse:
            stopped = (f"the best further candidate, {candidate.effect}, makes "
                       f"{', '.join(w['channel'] for w in worse)} significantly worse")
            break
        steps.append(Step(effect=candidate.effect, channel=candidate.channel, parameters={},
                          score=score, p_value=p_value, candidate=candidate, x=x,
                          fold_x=list(fold_x), definition=definition))
        _refit(steps, runs, blocks, window_s)
    for step in steps:
        step.parameters = reported(step.candidate, step.x, runs[0].robot)[0]
    fold_robots = [[_with_all(r.robot, [(s.candidate, s.fold_x[f]) for s in steps])
                    for r in runs] for f in range(len(blocks))]
    return Search(steps=steps, robots=[_with_all(r.robot, [(s.candidate, s.x) for s in steps])
                                       for r in runs],
                  blocks=blocks, fold_robots=fold_robots, stopped=stopped, undefined=undefined)

