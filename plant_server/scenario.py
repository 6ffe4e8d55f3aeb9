"""A scenario's ``[plant]`` table (configs/scenarios/*.toml) resolved into a PlantSetup.

The file is checked against the shared schema (kbc_config.SCENARIO); the plant reads only
its own table and its ship file. Errors name the file, the key and what was expected. Not
real-time safe (file I/O; a calibrated sea's calibration runs here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from kbc_config import SCENARIO, ConfigError, fail, load, scenario_path

from .backend import PayloadPulse, Perturbation, PlantSetup
from .ship_motion import load_ship_motion
from .wind import WindField, WindSpec

DEFAULT_PLANT = {
    "ship": "level",
    "ship_seed": 0,
    "mass_scale": 1.0,
    "time_constant_scale": 1.0,
    "saturation_scale": 1.0,
    "pulse_force_deck": (0.0, 0.0, 0.0),
    "pulse_start_s": math.inf,
    "pulse_duration_s": 0.0,
    "payload_mass_kg": None,
    "lock_hook": False,
    "wind": None,
}
"""The plant before any CONFIGURE names a scenario: a level deck, nominal parameters, no disturbance."""


@dataclass(frozen=True)
class PlantScenario:
    name: str
    path: str
    description: str
    plant: dict  # the checked [plant] table


def load_plant_scenario(name: str, overrides: dict | None = None) -> PlantScenario:
    """configs/scenarios/NAME.toml (or a .toml path), with ``overrides`` (nested tables, e.g.
    ``{"plant": {"ship_seed": 3}}``): its [meta] and checked [plant] table."""
    path = scenario_path(name)
    tbl = load(path, SCENARIO, overrides)
    pl = tbl["plant"]
    for key in ("mass_scale", "time_constant_scale", "saturation_scale"):
        if not pl[key] > 0:
            raise fail(path, "plant", key, f"must be > 0, got {pl[key]}")
    if pl["pulse_duration_s"] < 0:
        raise fail(path, "plant", "pulse_duration_s", f"must be >= 0, got {pl['pulse_duration_s']}")
    if pl["payload_mass_kg"] is not None and not pl["payload_mass_kg"] > 0:
        raise fail(path, "plant", "payload_mass_kg", f"must be > 0, got {pl['payload_mass_kg']}")
    if pl["wind"] is not None and (why := WindSpec.from_table(pl["wind"]).problem()) is not None:
        raise fail(path, "plant.wind", why[0], why[1])
    return PlantScenario(tbl["meta"]["name"], str(path), tbl["meta"]["description"], pl)


def setup_from(plant: dict, ship_overrides: dict | None = None, where: str = "[plant] ship") -> PlantSetup:
    """The PlantSetup of a [plant] table: its ship motion built, with ``ship_overrides`` applied to
    the ship file's tables (a bad ship file names itself)."""
    try:
        ship = load_ship_motion(plant["ship"], seed=plant["ship_seed"], overrides=ship_overrides)
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where} = {plant['ship']!r}: {exc}") from None
    wind = plant.get("wind")
    return PlantSetup(
        ship,
        Perturbation(plant["mass_scale"], plant["time_constant_scale"], plant.get("saturation_scale", 1.0)),
        PayloadPulse(tuple(plant["pulse_force_deck"]), plant["pulse_start_s"], plant["pulse_duration_s"]),
        WindField(WindSpec.from_table(wind)) if wind is not None and wind["enabled"] else None,
        plant.get("payload_mass_kg"),
        bool(plant.get("lock_hook", False)),
    )
