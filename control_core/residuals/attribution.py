"""Attribution: which effect the declared model lacks, fitted as a physical term, chosen on
held-out data with a test that respects autocorrelated residuals.

Each candidate of the catalogue is a one-parameter change of the declared model with physical
bounds, acting on the residual channel where it shows (``kinematic``: measured tip minus the tip
of the encoders; ``force``: measured generalized force minus what the model needs;
``actuation``: measured generalized force minus the commanded one, held, as it should act at that
time; it needs the ``u`` columns). The catalogue is the registered effects' fits
(``control_core.effects``, ``Effect.fit`` and its ``variants``, in the registry's order; their
ids, parameters, channels and bounds are tabled in docs/residual-analysis.md, section 3).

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
(``Fit.min_size``: below it an effect is not worth a model term, and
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

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from control_core.robot import Robot

from .candidates import (EFFECT_IDS, Candidate, CandidateResult, RunData, _blocks,
                         _catalogue, _channel_loss, _delay_interval, _delay_step, _fit,
                         _squared, channel_residual, diebold_mariano, pinned_at_bound, reported,
                         variants)
from .candidates import effect_candidate  # noqa: F401 (callers take it here)
from .candidates import paired
from .model_residuals import DEFAULT_WINDOW_S, force_residual, window_persistence

Array = np.ndarray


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
                           large_enough=size >= candidate.min_size, pinned=pinned,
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


def _best_variant(candidate: Candidate, runs: Sequence[RunData], period: float, folds: int,
                  window_s: float) -> CandidateResult:
    """The best held-out result of an effect's fit, its variants (``Effect.variants``: the
    friction's sigma beside its mu, a delay below a period on the force channel) and, for a
    play of one pair, the other pair's; a tie goes to the earlier."""
    others = variants(candidate.effect, 1, period)
    if paired(candidate.effect):
        others += [c for c in _catalogue(2) if c.effect == candidate.effect]
    result = evaluate_candidate(candidate, runs, folds=folds, window_s=window_s)
    for other in others:
        result = max(result, evaluate_candidate(other, runs, folds=folds, window_s=window_s),
                     key=lambda r: r.score)
    return result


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
    period = float(np.median(np.diff(runs[0].t)))
    for k, candidate in enumerate(catalogue, start=1):
        if progress is not None:
            progress(f"fitting candidate {k}/{len(catalogue)}: {candidate.effect}")
        if candidate.channel == "actuation" and not has_command:
            continue  # no commanded tensions recorded: the delay cannot be seen
        if not all(candidate.applies(r.robot) for r in runs):
            continue  # nothing declared for it to change (a friction to scale)
        results.append(_best_variant(candidate, runs, period, folds, window_s))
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
