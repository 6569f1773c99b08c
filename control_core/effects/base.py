"""What one effect's module provides (:class:`Effect`), and the small types its pieces speak.

An effect is a physical behaviour of a real arm beyond the two-mass constant-curvature model
(CONVENTIONS.md, "Dynamics"). One module under ``control_core/effects/`` holds all of it: its
physics in a paragraph, its parameters (in a model's ``ModelEffects``, the simulator's
``EffectsSpec`` and the plant file's ``[effects.<name>]`` table), its term in the simulated
world, its residual candidate (fit, bounds and the property that defines it), its correction
layer term and what the residual report plots it against. Every place that used to name it
iterates the registry (``control_core.effects.EFFECTS``) instead; docs/effects.md walks through
adding one.

Pure and headless: the pieces are functions of arrays and of an ``effects`` object with the
parameters as attributes (a ``ModelEffects`` or an ``EffectsSpec``); they never see a driver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Sequence

import numpy as np

from control_core.config import Field

Array = np.ndarray


@dataclass(frozen=True)
class Parameter:
    """One number of an effect: ``name`` its attribute in ``ModelEffects`` and ``EffectsSpec``,
    ``key`` its key in the plant file's ``[effects.<effect>]`` table, ``schema`` its unit, bounds
    and default in a robot file's ``[model_effects]`` and, unless ``plant_schema`` says
    otherwise, in the plant file. ``size``: the effect is on while a size is non-zero; a
    parameter that is not one is a setting (the pair a play is in)."""

    name: str
    key: str
    schema: Field
    default: float = 0.0
    size: bool = True
    plant_schema: Field | None = None


@dataclass(frozen=True)
class Fit:
    """The effect as a candidate of the residual analysis (``residuals.candidates.Candidate``):
    a bounded term on one channel, fitted in the variable x.

    ``values(effects, x)``: the parameters the model has with the effect fitted at x on top of
    the model's ``effects`` (``values(effects, x, pair)`` where ``paired``: an effect of one
    tendon pair, fitted on either). ``min_size``: the smallest ``size(x)`` worth a model term.
    ``solve(residuals)``: the least-squares x in closed form where the channel is linear in x,
    from the channel's residual rows of each run under the model without it (None: a bounded
    1-D search). The rest as ``Candidate``'s fields of the same names."""

    parameter: str
    channel: Literal["kinematic", "force", "actuation"]
    bounds: tuple[float, float]
    values: Callable[[Any, Any], dict[str, float]] | None  # None where ``build`` is given
    min_size: float
    to_si: Callable[[float], float] = lambda x: x
    size: Callable[[Any], float] = lambda x: x
    pin_low: bool = False
    pin_high: bool = True
    components: tuple[str, ...] = ()
    solve: Callable[[Sequence[Array]], Array] | None = None
    paired: bool = False
    # the model with the effect at x where the effect is an error of the model's own constants
    # (its E I, its declared friction), not parameters of its own: (robot, x) -> robot, in
    # place of ``values``
    build: Callable[[Any, Any], Any] | None = None
    # whether a model has what the fit changes (a scale of the declared friction needs one)
    applies: Callable[[Any], bool] = lambda robot: True


@dataclass
class Definition:
    """Whether a fit is what its name says; ``says`` is the report's sentence."""

    effect: str
    holds: bool
    test: str  # what was checked
    says: str
    parts: dict[str, object] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"effect": self.effect, "holds": self.holds, "test": self.test,
                "says": self.says, "parts": self.parts}


@dataclass(frozen=True)
class Evidence:
    """What an effect's definition check may look at, built by ``residuals.definitions``:
    the runs (``RunData``: t, q, tensions, tip, ...), each run's residual of a channel under
    the model so far (``residual(channel)``, without the effect), the candidate's own fit on
    chosen rows (``fit(masks)``, a mask per run), the time blocks of the held-out folds and the
    test level ``alpha``."""

    runs: Sequence[Any]
    residual: Callable[[str], list[Array]]
    fit: Callable[[Sequence[Array]], Any]
    blocks: list[list[Array]]
    alpha: float
    parameter: str = ""  # the fitted variable's name (``Fit.parameter``) and its SI value
    to_si: Callable[[float], float] = lambda x: x


@dataclass(frozen=True)
class Signals:
    """What a regressor (``Effect.regressor``) may take beyond the run's own columns: signals of
    the run under its declared model, computed by the residual report (``app.studies.residual``)
    when asked. ``tip_gravity()``: -J_tip^T g (N/kg, (n, 2)) at the run's encoders;
    ``declared_friction()``: the declared friction along the run (N, (n, 2))."""

    tip_gravity: Callable[[], Array]
    declared_friction: Callable[[], Array]


class CorrectionTerm:
    """An effect's term in the correction layer (``control_core.corrections``), made from a
    model's effects when the model declares it. The layer calls, every cycle before the law:

    ``encoders(q)``: the tendon lengths behind the encoder reading ``q`` (2,) (the layer's own
    array, which the term may change in place), before the drive's compliance and backlash;
    ``to_model_frame(tip, p)`` (only where ``moves_frame``): the tracker sample (None without
    one) and the reference position moved into the frame the law's model works in.

    ``reset()`` starts a new run (the layer's ``reset``).
    """

    moves_frame = False

    def reset(self) -> None:
        pass

    def encoders(self, q: Array) -> Array:
        return q

    def to_model_frame(self, tip: Array | None, p: Array) -> tuple[Array | None, Array]:
        return tip, p


@dataclass(frozen=True)
class ArmTerms:
    """The numbers the arm and its drive take from the effects (``Effect.terms``), combined over
    the effects that are on (``control_core.effects.arm_terms``): the simulator's (its compiled
    integration and encoders, ``drivers.simulator.kernels``; its tension timing, in Python),
    the controllers' model (``control_core.dynamics``, ``controllers``), the residual
    analysis's declared model and the correction layer.

    ``tip_mass`` (kg): a point mass at the tip, with the end effector's in the gravity and
    inertia of Eq. (9); ``damping`` (N s/m): a viscous D dq in tendon space on the left of
    Eq. (9); ``tension_delay`` (s): a commanded tension acts that long after its command;
    ``stiffness`` (N/m, 0 rigid): each tendon's series stiffness between its motor and the arm,
    so the motor-side encoder reads Q_i / (2 k) more; ``play`` (m): a play in the drive of pair
    ``play_pair`` taken up on its pulling side, so the encoder reads (b / 2) sgn(Q) more. Two
    effects' masses, dampings and delays add, their stiffnesses act in series; only one may
    have a play."""

    tip_mass: float = 0.0
    damping: float = 0.0
    tension_delay: float = 0.0
    stiffness: float = 0.0
    play: float = 0.0
    play_pair: int = 1


@dataclass(frozen=True)
class Effect:
    """One effect (module docstring). ``declared``: a model may declare it (robot file
    ``[model_effects]``), not only a simulated world; ``plant_file``: a plant file's
    ``[effects.<name>]`` table sets it (else a test world's, set in code). ``combine``: how a
    plant file's values and a robot's declared ones make the simulated world's (``"add"``:
    they sum; ``"series"``: springs in series, 0 rigid; ``"one"``: either's, never both).
    ``rank``: where the registry lists it (ascending, then by name): the residual
    analysis's catalogue, where a tie between two candidates' scores goes to the earlier, and
    the order of the parameters in ``ModelEffects``, ``EffectsSpec`` and a run's sidecar.
    ``compiled``: the simulator's compiled step (``drivers.simulator.kernels.plant_cycle``)
    models it; if not, ``refusal`` is why the
    simulator steps in Python while it is on."""

    name: str
    physics: str  # one paragraph: what the arm does, not how our simulator does it
    parameters: tuple[Parameter, ...]
    declared: bool = True
    plant_file: bool = True
    combine: Literal["add", "series", "one"] = "add"
    rank: int = 100
    compiled: bool = True
    refusal: str = ""
    # its part of the compiled arm and drive (``ArmTerms``' fields), where it is one of theirs:
    # the simulated world's, and a declared model's in the controllers and the analysis
    terms: Callable[[Any], dict[str, float]] | None = None
    # the simulated world: the tip's displacement from the CC arc's end at tendon lengths q
    # of the arm ``robot`` ((2,), or (n, 2) for q (n, 2) where declared); also the declared
    # model's tip where a model declares it
    tip_shift: Callable[[Any, Array, Any], Array] | None = None
    # the simulated world: what the encoders follow, a new one per run (``Shaft``)
    shaft: Callable[[Any], "Shaft"] | None = None
    # a declared model: the tendon lengths (n, 2) behind a run's encoder readings q (n, 2),
    # before the drive's compliance and backlash
    declared_q: Callable[[Any, Array], Array] | None = None
    # how long before its sample's time the tracker saw the tip (s): the simulated world's
    # tracker, the declared model's tip and the correction layer's tracker shift apply it
    tracker_delay: Callable[[Any], float] | None = None
    # inside the arm: a generalized force (N, (2,)) the model lacks, on the left of
    # M ddq + C dq + N + f = Q, at the arm ``robot``'s tendon lengths q; the simulated world
    # drives it through the tendon on its side at each integration step's start (so the
    # tension sensors do not see it)
    arm_force: Callable[[Any, Array, Any], Array] | None = None
    fit: Fit | None = None
    # the same effect fitted otherwise, given the log's period (s): another variable (the
    # friction's sigma beside its mu) or another channel (a delay below one period); the
    # analysis keeps the best of ``fit`` and these (each with its own ``min_size``; whether
    # the effect applies at all is ``fit``'s ``applies``)
    variants: Callable[[float], tuple[Fit, ...]] | None = None
    check: Callable[[Evidence, Any], Definition] | None = None  # its defining property
    correction: Callable[[Any], CorrectionTerm] | None = None
    # the residual report: what to plot the declared model's residual against, (n, 2) + label,
    # from the run and what the report computes with its model (``Signals``)
    regressor: Callable[[Any, "Signals"], tuple[Array, str]] | None = None

    def on(self, effects: Any) -> bool:
        """Whether ``effects`` (a ModelEffects or EffectsSpec) has this effect."""
        return any(getattr(effects, p.name, 0.0) for p in self.parameters if p.size)

    def values(self, effects: Any) -> dict[str, float]:
        return {p.name: getattr(effects, p.name, p.default) for p in self.parameters}


class Shaft:
    """What an effect makes the encoders follow in a simulated world, made per run (the
    simulator's ``reset``): ``follow(trace)`` is the tendon lengths (k, 2) of a cycle's
    integration steps as the encoder shafts follow them (``trace`` itself, or a new array)."""

    def follow(self, trace: Array) -> Array:
        return trace
