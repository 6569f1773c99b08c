"""The effect registry: one module per effect (``control_core.effects.base.Effect``).

``EFFECTS`` maps each registered effect's name to its ``Effect``, by ``Effect.rank``, then the
name (the residual analysis's catalogue's order). The model's ``ModelEffects``
(``control_core.robot``), the simulator's ``EffectsSpec`` and plant-file tables
(``drivers.simulator.config``), the simulated world (``drivers.simulator.plant``), the residual
catalogue and definition checks (``control_core.residuals``), the correction layer
(``control_core.corrections``) and the residual report (``app.studies.residual``) iterate it.
Adding an effect is adding its module: every module here that defines ``EFFECT`` (an ``Effect``
named as the module) is registered (docs/effects.md). The compiled arm and drive (the simulator's kernels, the controllers' and the
analysis's model) take the effects' numbers through :func:`arm_terms`.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import field as _field, fields
from typing import Any

from .base import (ArmTerms, CorrectionTerm, Definition, Effect, Evidence, Fit, Parameter,
                   Shaft, Signals)

__all__ = ["EFFECTS", "ArmTerms", "CorrectionTerm", "Definition", "Effect", "Evidence", "Fit",
           "Parameter", "Shaft", "Signals", "arm_terms", "corrections", "dataclass_fields",
           "declared_parameters", "having", "schema", "series", "tracker_delay"]


def _registered() -> dict[str, Effect]:
    """Every module of this package that defines ``EFFECT``, by rank and name."""
    found = {}
    for info in pkgutil.iter_modules(__path__):
        effect = getattr(importlib.import_module(f"{__name__}.{info.name}"), "EFFECT", None)
        if effect is None:
            continue
        if not isinstance(effect, Effect) or effect.name != info.name:
            raise TypeError(f"control_core/effects/{info.name}.py: EFFECT must be an Effect "
                            f"named {info.name!r}, got {effect!r:.80}")
        found[effect.name] = effect
    return dict(sorted(found.items(), key=lambda item: (item[1].rank, item[0])))


EFFECTS: dict[str, Effect] = _registered()


def dataclass_fields(declared_only: bool) -> list[tuple[str, type, Any]]:
    """The registered effects' parameters as fields for ``dataclasses.make_dataclass`` (all
    off by default): a model's (``declared_only``) or a simulated world's."""
    return [(p.name, type(p.default), _field(default=p.default))
            for effect in EFFECTS.values() if effect.declared or not declared_only
            for p in effect.parameters]


def schema(declared_only: bool = True) -> dict:
    """The parameters' schema by attribute name (a robot file's ``[model_effects]`` keys)."""
    return {p.name: p.schema for effect in EFFECTS.values()
            if effect.declared or not declared_only for p in effect.parameters}


def declared_parameters(effects: Any) -> dict[str, float]:
    """The parameters of the registered effects that ``effects`` has on, by name: their
    non-zero sizes and their settings (a play's pair only with its play)."""
    return {p.name: getattr(effects, p.name) for effect in EFFECTS.values() if effect.on(effects)
            for p in effect.parameters if not p.size or getattr(effects, p.name)}


def series(a: float, b: float) -> float:
    """Two springs of stiffness a and b in series; 0 means rigid."""
    return a * b / (a + b) if a and b else (a or b)


_TERM_NAMES = tuple(f.name for f in fields(ArmTerms))
_SERIES = ("stiffness",)  # springs in series (0: rigid); the masses, dampings, delays add
_ONE = ("play", "play_pair")  # a drive has one play


def arm_terms(effects: Any) -> ArmTerms:
    """The registered effects' parts of the compiled arm and drive (``Effect.terms``) that
    ``effects`` has on, combined (``ArmTerms``); all zero without one."""
    total: dict[str, float] = {}
    owner: dict[str, str] = {}
    for effect in having("terms", effects):
        for name, value in effect.terms(effects).items():
            if name not in _TERM_NAMES:
                raise ValueError(f"{effect.name}'s terms give {name[:40]!r}, which the arm and "
                                 f"its drive do not take (ArmTerms: {', '.join(_TERM_NAMES)})")
            if name not in total:
                total[name], owner[name] = value, effect.name
            elif name in _ONE:
                raise ValueError(f"{effect.name} and {owner[name]} both set the drive's {name}")
            elif name in _SERIES:
                total[name] = series(total[name], value)
            else:
                total[name] += value
    return ArmTerms(**total)


def having(hook: str, effects: Any) -> list[Effect]:
    """The registered effects with the hook ``hook`` (an ``Effect`` field, e.g. ``"tip_shift"``)
    that ``effects`` has on, in the registry's order."""
    return [effect for effect in EFFECTS.values()
            if getattr(effect, hook) is not None and effect.on(effects)]


def tracker_delay(effects: Any) -> float:
    """How long before its sample's time the tracker saw the tip (s): the registered effects'
    delays that ``effects`` has on, summed (0 without one)."""
    return sum((effect.tracker_delay(effects) for effect in having("tracker_delay", effects)),
               0.0)


def corrections(effects: Any) -> list[CorrectionTerm]:
    """The correction-layer terms of the registered effects that ``effects`` declares."""
    return [effect.correction(effects) for effect in having("correction", effects)]
