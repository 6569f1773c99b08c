"""``encoder_play`` (control_core/effects/encoder_play.py), piece by piece: the encoder shaft of a
simulated world, its inverse for a declared model, the correction term, the fit's values and the
regressor. (Its simulated world in a run: tests/test_model_residuals.py; its correction in
closed loop: tests/test_residual_corrections.py; its attribution: tests/test_residual.py.)"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_core.effects import EFFECTS
from control_core.effects import encoder_play
from control_core.robot import ModelEffects

B = 3e-4
EFFECTS_ON = ModelEffects(encoder_play=B, encoder_play_pair=2)


def _swing(n: int = 400) -> np.ndarray:
    """Pair 2 swings +-2 mm twice (pair 1 still): (n, 2)."""
    q = np.zeros((n, 2))
    q[:, 1] = 2e-3 * np.sin(np.linspace(0.0, 4 * np.pi, n))
    return q


def test_the_shaft_follows_the_pair_through_the_play_across_cycles():
    q = _swing()
    shaft = EFFECTS["encoder_play"].shaft(EFFECTS_ON)
    read = np.vstack([shaft.follow(q[k:k + 8]) for k in range(0, len(q), 8)])  # 8 steps a cycle
    assert np.array_equal(read[:, 0], q[:, 0])  # the other pair is not touched
    assert np.all(np.abs(read[:, 1] - q[:, 1]) <= B / 2 + 1e-15)
    moving = np.abs(np.gradient(q[:, 1])) > 1e-5
    rising = np.gradient(q[:, 1]) > 0
    lag = q[:, 1] - read[:, 1]
    settled = moving & (np.abs(lag) > 0.99 * B / 2)
    assert settled.sum() > 250  # mostly dragged b/2 behind the motion ...
    assert np.all(np.sign(lag[settled]) == np.where(rising[settled], 1.0, -1.0))  # ... behind


def test_a_declared_play_gives_back_the_tendon_behind_the_readings():
    q = _swing()
    shaft = encoder_play.Follower(EFFECTS_ON)
    read = shaft.follow(q)
    back = encoder_play.declared_q(EFFECTS_ON, read)
    moving = np.abs(read[:, 1] - np.roll(read[:, 1], 1)) > 0.0  # the reading moves
    moving[0] = False
    right = np.abs(back - q).max(axis=1) < 1e-12
    # right wherever the reading moves, but for a row or so at each of the 3 reversals (the
    # reading back within the hysteresis of its extreme); crossing the play: within its width
    assert right[moving].mean() > 0.97 and np.count_nonzero(moving & ~right) <= 3
    assert np.abs(back - q).max() <= B + 1e-12


def test_the_correction_term_is_the_causal_side_of_the_same_play():
    q = _swing()
    read = encoder_play.Follower(EFFECTS_ON).follow(q)
    term = EFFECTS["encoder_play"].correction(EFFECTS_ON)
    out = np.array([term.encoders(row.copy()) for row in read])
    moving = np.abs(read[:, 1] - np.roll(read[:, 1], 1)) > 0.0
    moving[0] = False
    right = np.abs(out - q).max(axis=1) < 1e-12
    assert right[moving].mean() > 0.97 and np.count_nonzero(moving & ~right) <= 3
    # causal: the side the offline inverse has, except across the crossings it ramps
    offline = encoder_play.declared_q(EFFECTS_ON, read)
    assert np.mean(np.abs(out - offline).max(axis=1) < 1e-12) > 0.7
    term.reset()  # a new run: the side starts at +1 again
    assert term.encoders(np.array([0.0, 0.0]))[1] == B / 2


def test_its_fit_sets_the_play_on_the_pair_asked_and_its_regressor_is_the_motion():
    effect = EFFECTS["encoder_play"]
    assert effect.fit.paired and effect.fit.values(ModelEffects(), 1e-4, 2) == {
        "encoder_play": 1e-4, "encoder_play_pair": 2}

    @dataclass
    class Run:
        t: np.ndarray
        q: np.ndarray

    t = np.linspace(0.0, 1.0, 400)
    x, label = effect.regressor(Run(t, _swing()), None)
    np.testing.assert_allclose(x, np.gradient(_swing(), t, axis=0))
    assert "direction of motion" in label
