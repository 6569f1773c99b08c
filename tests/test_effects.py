"""The effects' shared pieces (control_core/effects): the play operators, written once."""

from __future__ import annotations

import numpy as np

from control_core.effects.play import (PLAY_HYSTERESIS, MotionSide, motion_direction, play,
                                       pulled_side, pulled_sides)


def test_the_follower_of_a_play_lags_half_of_it_and_stands_still_after_a_reversal():
    b = 4e-4
    q = np.concatenate([np.linspace(0.0, 2e-3, 201), np.linspace(2e-3, 0.0, 201)[1:]])
    e, out = 0.0, []
    for value in q:
        e = play(e, value, b)
        out.append(e)
    out = np.array(out)
    forward, back = slice(50, 200), slice(260, 400)
    assert np.allclose(q[forward] - out[forward], b / 2)  # dragged behind the motion
    assert np.allclose(out[back] - q[back], b / 2)
    assert np.all(out[200:240] == out[200])  # a travel b (40 steps of 10 um) standing still
    assert out[241] < out[200]


def test_the_motion_side_follows_the_reading_with_its_hysteresis():
    rng = np.random.default_rng(5)
    # a reading that moves, reverses, dithers by a count at rest, and moves back
    e = np.concatenate([np.linspace(0, 1e-3, 50), np.full(30, 1e-3)
                        + 0.4e-6 * rng.integers(-1, 2, 30), np.linspace(1e-3, 0, 50)])
    tracker = MotionSide()
    sides = []
    for value in e:
        tracker.step(value)
        sides.append(tracker.side)
    sides = np.array(sides)
    assert np.all(sides[:80] == 1.0)  # a dither of one count (< PLAY_HYSTERESIS) flips nothing
    assert np.all(sides[83:] == -1.0)
    offline = motion_direction(e)
    # offline the crossing is a ramp from the extreme to the flip, elsewhere the same sides
    flip = int(np.flatnonzero(sides < 0)[0])
    assert np.array_equal(offline[flip:], sides[flip:]) and offline[0] == 1.0
    assert np.all(np.abs(offline) <= 1.0) and abs(e[flip] - e.max()) > PLAY_HYSTERESIS


def test_the_force_side_is_the_latest_pull_per_sample_and_over_a_series():
    rng = np.random.default_rng(2)
    force = rng.normal(size=200) * (rng.random(200) < 0.6)  # many exact zeros (slack)
    force[:5] = 0.0
    side, each = 1.0, []
    for value in force:
        side = pulled_side(side, float(value))
        each.append(side)
    assert np.array_equal(pulled_sides(force), np.array(each))
    assert np.all(np.array(each)[:5] == 1.0)


# -- the registry's contract, for every registered effect ---------------------------------------
# (an effect's own physics is tested in tests/test_effect_<name>.py; these check that the one
# module is wired into every place that iterates the registry)

import ast  # noqa: E402
import dataclasses  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from control_core import load_controller, load_robot, make_controller  # noqa: E402
from control_core.corrections import CorrectedController, needs_correction_layer  # noqa: E402
from control_core.effects import EFFECTS  # noqa: E402
from control_core.robot import MODEL_EFFECTS_SCHEMA, ModelEffects  # noqa: E402
from control_core.residuals.candidates import _catalogue, registered  # noqa: E402
from drivers.simulator import Simulator, load_plant  # noqa: E402
from drivers.simulator.config import EFFECT_SCHEMAS, EffectsSpec  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NAMES = sorted(EFFECTS)


def _value(parameter) -> float:
    """A value inside the parameter's bounds, not zero (a quarter of the way in from the top)."""
    lo = 0.0 if parameter.schema.lo is None else parameter.schema.lo
    hi = parameter.schema.hi
    if parameter.schema.kind == "int":
        return int(hi)
    value = hi - 0.25 * (hi - lo)
    return value if value != 0.0 else 0.5 * hi


def _on(name: str) -> dict[str, float]:
    return {p.name: _value(p) for p in EFFECTS[name].parameters}


@pytest.mark.parametrize("name", NAMES)
def test_an_effect_says_its_physics_in_a_paragraph_not_the_simulator_s(name):
    physics = EFFECTS[name].physics
    assert len(physics.split()) >= 30 and "simulator" not in physics.lower()


@pytest.mark.parametrize("name", NAMES)
def test_its_parameters_are_in_the_model_and_the_world_off_by_default(name):
    effect = EFFECTS[name]
    world = {f.name for f in dataclasses.fields(EffectsSpec)}
    model = {f.name for f in dataclasses.fields(ModelEffects)}
    for p in effect.parameters:
        assert p.name in world
        assert (p.name in model and p.name in MODEL_EFFECTS_SCHEMA) == effect.declared
    assert not effect.on(EffectsSpec()) and not effect.on(ModelEffects())
    if not effect.parameters:  # an error of the model's own constants (E I, its friction)
        assert effect.fit.build is not None and not effect.declared and not effect.plant_file
        return
    assert effect.on(EffectsSpec(**_on(name)))


@pytest.mark.parametrize("name", NAMES)
def test_a_plant_file_table_turns_it_on_and_only_when_enabled(name, tmp_path):
    effect = EFFECTS[name]
    if not effect.plant_file:  # a test world's, set in code
        assert name not in EFFECT_SCHEMAS
        return
    assert set(EFFECT_SCHEMAS[name]) == {p.key for p in effect.parameters}
    base = (ROOT / "assets" / "plants" / "ideal.toml").read_text()
    for enabled in (True, False):
        table = "\n".join(f"{p.key} = {_value(p)!r}" for p in effect.parameters)
        path = tmp_path / f"{enabled}.toml"
        path.write_text(f"{base}\n[effects.{name}]\nenabled = {str(enabled).lower()}\n{table}\n")
        spec = load_plant(path)
        assert effect.values(spec.effects) == (_on(name) if enabled else
                                               {p.name: p.default for p in effect.parameters})


@pytest.mark.parametrize("name", NAMES)
def test_a_world_with_it_and_a_model_declaring_it_combine(name):
    effect = EFFECTS[name]
    robot = load_robot("experiment")
    spec = load_plant("ideal").with_effects(**_on(name))
    assert effect.values(Simulator(robot, spec).effects) == pytest.approx(_on(name))
    refusal = Simulator(robot, spec).compiled_step_refusal()
    assert (refusal is None) if effect.compiled else refusal == effect.refusal
    if effect.declared:
        robot = robot.replace(effects=ModelEffects(**_on(name)))
        assert effect.values(Simulator(robot, load_plant("ideal")).effects) == \
            pytest.approx(_on(name))
        if effect.combine == "one":  # either's, never both
            with pytest.raises(ValueError, match=f"{name} is both declared"):
                Simulator(robot, spec)
            return
        sizes = {p.name for p in effect.parameters if p.size}
        both = 0.5 if effect.combine == "series" else 2.0  # two equal springs in series: k / 2
        expected = {k: both * v if k in sizes else v for k, v in _on(name).items()}
        assert effect.values(Simulator(robot, spec).effects) == pytest.approx(expected)


@pytest.mark.parametrize("name", [n for n in NAMES if EFFECTS[n].fit is not None])
def test_its_fit_is_a_candidate_of_the_catalogue_and_builds_the_model(name):
    effect = EFFECTS[name]
    assert name in {c.effect for c in _catalogue(1)}
    candidate = registered(effect)
    assert candidate.min_size == effect.fit.min_size
    for fit in effect.variants(1 / 60) if effect.variants else ():  # each its own size
        assert registered(effect, 1, fit).min_size == fit.min_size
    robot = load_robot("experiment")
    lo, hi = effect.fit.bounds
    x = np.full(max(len(effect.fit.components), 1), lo + 0.75 * (hi - lo))
    x = x if effect.fit.components else float(x[0])
    built = candidate.build(robot, x)
    if effect.fit.build is None:
        assert effect.on(built.effects) and not effect.on(robot.effects)
    else:  # an error of the model's own constants: they change, its effects do not
        assert built.effects == robot.effects
        assert (built.E, built.friction) != (robot.E, robot.friction)
    assert candidate.size(x) > 0.0


@pytest.mark.parametrize("name", [n for n in NAMES if EFFECTS[n].correction is not None])
def test_a_model_declaring_it_is_corrected(name):
    robot = load_robot("experiment")
    model = robot.replace(effects=ModelEffects(**_on(name)))
    assert needs_correction_layer(model.effects) and not needs_correction_layer(robot.effects)
    controller = make_controller("AFSMC", model, load_controller("experiment"))
    assert isinstance(controller, CorrectedController) and len(controller.correction_terms) == 1


def test_an_effect_module_imports_nothing_that_imports_the_registry():
    """The registry imports its modules when ``control_core.robot`` is imported (ModelEffects
    has their fields), so a module may use only what sits below the robot: numpy, scipy,
    ``control_core.config`` and its own package. (tests/test_layout.py cannot see the edge:
    the registry finds its modules at run time.)"""
    allowed = {"numpy", "scipy", "numba", "math", "typing", "dataclasses", "__future__",
               "control_core.config"}
    folder = ROOT / "control_core" / "effects"
    for path in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                continue  # its own package
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                top = name if name.startswith("control_core") else name.split(".")[0]
                assert top in allowed or name in ("importlib", "pkgutil"), (path.name, name)


def test_the_arm_terms_sum_masses_dampings_delays_and_put_stiffnesses_in_series():
    from control_core.effects import ArmTerms, arm_terms

    assert arm_terms(ModelEffects()) == ArmTerms()
    model = ModelEffects(tip_payload=0.02, backbone_damping=3.0, actuation_delay=0.01,
                         tendon_compliance=2e4, backlash=3e-4, backlash_pair=2)
    assert arm_terms(model) == ArmTerms(tip_mass=0.02, damping=3.0, tension_delay=0.01,
                                        stiffness=2e4, play=3e-4, play_pair=2)
    robot = load_robot("experiment").replace(effects=model)
    assert robot.terms == arm_terms(model)
    # a world with the same compliance again and more damping: in series, and summed
    world = load_plant("ideal").with_effects(tendon_compliance=2e4, backbone_damping=1.0)
    simulator = Simulator(robot, world)
    assert simulator.terms.stiffness == pytest.approx(1e4)
    assert simulator.terms.damping == pytest.approx(4.0)
    # what the compiled step's encoders are given: the stiffness, the play, its 0-based pair
    assert simulator.sensor_arguments()[:3] == (simulator.terms.stiffness, 3e-4, 1)


def test_two_effects_with_a_play_in_one_drive_are_refused(monkeypatch):
    import types

    from control_core import effects as registry
    from control_core.config import Field
    from control_core.effects import Effect, Parameter, arm_terms

    second = Effect(name="second_play", physics="", terms=lambda e: {"play": e.second_play},
                    parameters=(Parameter("second_play", "play", Field("length")),))
    monkeypatch.setitem(registry.EFFECTS, "second_play", second)
    world = types.SimpleNamespace(backlash=3e-4, backlash_pair=1, second_play=1e-4)
    with pytest.raises(ValueError, match="second_play and backlash both set the drive's play"):
        arm_terms(world)
    world.second_play = 0.0  # off: the backlash's alone
    assert arm_terms(world).play == 3e-4


def test_a_term_the_arm_does_not_take_is_refused_by_name(monkeypatch):
    import types

    from control_core import effects as registry
    from control_core.config import Field
    from control_core.effects import Effect, Parameter, arm_terms

    odd = Effect(name="odd", physics="", terms=lambda e: {"viscosity": e.odd},
                 parameters=(Parameter("odd", "value", Field("damping")),))
    monkeypatch.setitem(registry.EFFECTS, "odd", odd)
    with pytest.raises(ValueError, match="odd's terms give 'viscosity', which the arm"):
        arm_terms(types.SimpleNamespace(odd=1.0))


@pytest.mark.parametrize("name", [n for n in NAMES if EFFECTS[n].fit is not None])
def test_the_report_plots_it_against_a_regressor_of_the_run(name, tmp_path):
    """Every catalogue effect has a regressor, given the signals the report computes with the
    run's model (``Signals``): one value per row and pair, finite, and not all zero."""
    from app.studies.residual import regressor
    from control_core.residuals.candidates import RunData
    from residual_runs import recorded_run

    run = recorded_run(tmp_path, "clean", seed=3, period=2.0)
    data = RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip, command=run.command,
                   robot=run.robot, dq=run.dq)
    x, label = regressor(name, data)
    assert x.shape == (run.t.size, 2) and np.isfinite(x[1:]).all() and np.abs(x).max() > 0.0
    assert isinstance(label, str) and label
