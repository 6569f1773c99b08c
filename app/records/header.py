"""A run log's header: how the run was set up, typed (the sidecar of ``tdcr-run/1``).

Every writer of a run log (a live core's recorder, an experiment) writes one, and every reader
that reruns a run (the retrack) reads it; nothing is guessed. The sidecar keeps the declared
model in the keys ``CONVENTIONS.md`` names (``robot``, ``gravity``, ``friction``,
``model_effects``: ``Robot.sidecar``), and beside it:

* ``header``: this layout's version (:data:`HEADER_VERSION`); a log without it is of the
  layout before, read by :func:`legacy_header`;
* ``config`` (:class:`RunConfig`): the world and the controller: the robot and controller set,
  the rate, Fuzzy_s's leakage, AFSMC-RA's outer-loop integral, the driver, the simulated plant
  and the structural damping a live simulator added;
* ``request`` (:class:`RunRequest`): what was run in that world: controller, trajectory, period,
  cycles, seed, a load the world hung from the start, the allocation, a capstan mu set on the
  plant.

:func:`controller_params` and :func:`simulated_plant` build the controller set and the plant from
them; ``tdcr core`` (``build_core``), the experiments and the retrack all build through them.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal, Mapping

import msgspec

HEADER_VERSION = 2
Driver = Literal["simulator", "mujoco", "rig", "replay"]


class RunConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The world a run ran in and the controller set it ran with."""

    robot: str  # the robot set it was built from (a bundled name or a TOML path)
    controller_set: str
    rate_hz: float  # the control loop's
    leakage: float  # 1/s, Fuzzy_s's sigma-modification (0: Eq. 19 as printed)
    outer_integral: bool  # AFSMC-RA's outer-loop integral (False: Eq. 10 as printed)
    driver: Driver
    plant: str | None  # the simulated plant (None on a rig or a replay)
    # the structural damping ratio a live simulator added (None: the plant file's own only)
    damping_ratio: float | None


class RunRequest(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What was run in that world."""

    controller: str
    trajectory: str
    period_s: float
    cycles: int
    smooth: bool | None  # corners smoothed (None: as the trajectory file says)
    seed: int
    load_g: float  # hung at the tip by the world from the start (an experiment's)
    load_mode: Literal["constant", "pulley"]
    allocation: Literal["antagonistic", "single"]  # "single": no Eq. (12), tendon i alone
    mu: float | None  # the plant's capstan coefficient, where a run set it


class RunHeader(msgspec.Struct, frozen=True, kw_only=True):
    """The typed part of a sidecar (the declared model is ``RecordedRun.robot``)."""

    name: str  # the declared robot's
    model: str  # "declared", or the corrected model's name a live core ran with
    software: str
    config: RunConfig
    request: RunRequest
    header: int = HEADER_VERSION

    def sidecar(self, declared: Mapping[str, Any]) -> dict[str, Any]:
        """The sidecar's keys: ``declared`` (``Robot.sidecar()``), then this header's."""
        return {**declared, **msgspec.to_builtins(self)}


class HeaderError(ValueError):
    """A sidecar whose header is missing, of another version, or not what its keys say."""


def read_header(sidecar: Mapping[str, Any], source: object) -> RunHeader:
    """The header of a sidecar read from ``source`` (named in the error)."""
    if "header" not in sidecar:
        return legacy_header(sidecar, source)
    version = sidecar["header"]
    if version != HEADER_VERSION:
        raise HeaderError(f"{source}: header version {version!r}; this reads {HEADER_VERSION}")
    fields = {k: sidecar[k] for k in RunHeader.__struct_fields__ if k in sidecar}
    try:
        return msgspec.convert(fields, type=RunHeader)
    except msgspec.ValidationError as error:
        raise HeaderError(f"{source}: {error}") from None


# what the two writers before header 2 wrote, by the key that tells them apart ("driver": a
# live core's); a key a writer did not write is not made up here
_LEGACY_LIVE = {"controller_set", "fuzzy_s_leakage", "rate_hz", "seed", "controller",
                "trajectory", "period_s", "cycles", "smooth", "config"}
_LEGACY_EXPERIMENT = {"controller_set", "rate_hz", "seed", "controller", "trajectory",
                      "period_s", "cycles", "plant", "load_g", "load_mode", "allocation"}


def legacy_header(sidecar: Mapping[str, Any], source: object) -> RunHeader:
    """A sidecar written before ``header`` was (tdcr-run/1 as of late 2026), where it has
    every key its writer wrote; an error naming the missing ones otherwise. An experiment's of
    then never set Fuzzy_s's leakage nor turned the outer integral off (their controller
    set's own, which is what is read back)."""
    live = "driver" in sidecar
    missing = sorted((_LEGACY_LIVE if live else _LEGACY_EXPERIMENT) - set(sidecar))
    if missing:
        raise HeaderError(f"{source}: a sidecar without 'header' (written before it) that "
                          f"lacks {', '.join(missing)}: the run cannot be set up again")
    get = sidecar.__getitem__
    if live:
        core = get("config")
        simulated = core.get("replay") is None and core.get("rig") is None
        config = RunConfig(robot=core["robot"], controller_set=get("controller_set"),
                           rate_hz=float(get("rate_hz")), leakage=float(get("fuzzy_s_leakage")),
                           outer_integral=bool(core["outer_integral"]),
                           driver=_legacy_driver(core),
                           plant=sidecar.get("plant") if simulated else None,
                           damping_ratio=sidecar.get("plant_damping_ratio"))
    else:
        from control_core import load_controller

        params = load_controller(get("controller_set"))
        config = RunConfig(robot=sidecar.get("name", get("controller_set")),
                           controller_set=get("controller_set"), rate_hz=float(get("rate_hz")),
                           leakage=params.fuzzy_s.leakage,
                           outer_integral=params.outer_integral.enabled,
                           driver="mujoco" if get("plant") == "mujoco" else "simulator",
                           plant=get("plant"), damping_ratio=None)
    request = RunRequest(controller=get("controller"), trajectory=get("trajectory"),
                         period_s=float(get("period_s")), cycles=int(get("cycles")),
                         smooth=sidecar.get("smooth"), seed=int(get("seed")),
                         load_g=float(sidecar.get("load_g", 0.0)),
                         load_mode=sidecar.get("load_mode", "constant"),
                         allocation=sidecar.get("allocation", "antagonistic"),
                         mu=sidecar.get("mu"))
    return RunHeader(name=str(sidecar.get("name", "")), model=str(sidecar.get("model",
                     "declared")), software=str(sidecar.get("software", "")), config=config,
                     request=request, header=1)


def _legacy_driver(core: Mapping[str, Any]) -> str:
    if core.get("replay") is not None:
        return "replay"
    if core.get("rig") is not None:
        return "rig"
    return "mujoco" if core.get("plant") == "mujoco" else "simulator"


# -- building from a header --------------------------------------------------------------------

def controller_params(controller_set: str, *, rate: float | None = None, leakage: float = 0.0,
                      outer_integral: bool = True):
    """The controller set ``controller_set`` at ``rate`` (None: its file's), with Fuzzy_s's
    ``leakage`` and AFSMC-RA's outer-loop integral on or off."""
    from control_core import load_controller

    params = load_controller(controller_set)
    params = replace(params, fuzzy_s=replace(params.fuzzy_s, leakage=leakage))
    if not outer_integral:  # AFSMC-RA's Eq. (10) as printed (control_core/outer_integral)
        params = replace(params, outer_integral=replace(params.outer_integral, enabled=False))
    return params if rate is None else replace(params, rate=rate)


def config_params(config: RunConfig):
    """The controller set a run ran with."""
    return controller_params(config.controller_set, rate=config.rate_hz,
                             leakage=config.leakage, outer_integral=config.outer_integral)


def simulated_plant(config: RunConfig, request: RunRequest, robot):
    """The simulated plant of a run (``robot`` the declared one, which a live simulator's
    damping is scaled to): the plant file, a live core's structural damping, the capstan mu
    and the load the request set."""
    from drivers.mujoco import MujocoSpec
    from drivers.plants import live_plant, load_any_plant

    if config.plant is None:
        raise ValueError(f"a run on the {config.driver} has no simulated plant to set up")
    if config.damping_ratio is not None:
        plant, _ = live_plant(robot, config.plant, config.damping_ratio)
    else:
        plant = load_any_plant(config.plant)
    if request.mu is not None:
        if isinstance(plant, MujocoSpec):
            raise ValueError(f"the plant {plant.name} has no capstan coefficient to set (mu)")
        plant = replace(plant, friction=replace(plant.friction, mu=request.mu))
    if request.load_g:
        plant = plant.with_load(request.load_g * 1e-3, request.load_mode, start=0.0)
    return plant
