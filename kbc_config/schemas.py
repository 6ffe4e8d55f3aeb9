"""Schemas of the files both sides read (keys and types only; each side interprets the numbers).

A file read by one side only keeps its schema with that side: ``configs/controller.toml``
with the controller, ``configs/plant.toml`` with the plant server, an engine's file
(``configs/engines/pybullet.toml``) with that backend, ``configs/ship/*.toml`` with the
plant's ship motion.
"""

from __future__ import annotations

from typing import Any

from .kinds import Optional

KBC7_GEOMETRY = (
    "l0 l1 l2 l4 lb1_x lb1_z lb4_x lb4_y lc1_x lc1_y lc3_x lc3_y lb2 lc2 lcog0_x lcog0_y lcog1_x "
    "lcog1_y lcog2_x lcog2_y lcog3_x lcog3_y lcog_b1 lcog_b2 lcog_c1 lcog_c2 lw_x lw_y ls0_x ls0_y "
    "ls1_x ls1_y r_w r_0 r_1 r_2"
).split()
"""Table 7 geometry names (7-DOF paper, ../shared/seeds/000_b9ee4bbc174662ee.txt), m."""

KBC7_BODIES = ("base", "boom", "jib", "ext", "winch", "s0", "s1", "s2", "b1", "b2", "c1", "c2")
"""Rigid bodies with mass and inertia (the payload is a point mass; the slew motor is J_a)."""

CRANE_KBC7: dict[str, Any] = {
    "meta": {"name": "str", "source": "str"},
    "geometry": {k: "float" for k in KBC7_GEOMETRY},
    "inertia": {f"m_{b}": "float" for b in KBC7_BODIES}
    | {f"I_{b}": ("vec", 3) for b in KBC7_BODIES}
    | {"m_payload": "float", "J_a": "float", "N": "float"},
    "actuators": {"b": ("vec", 5), "deadzone": ("vec", 5), "saturation": ("vec", 5)},
    "strokes": {k: "range" for k in ("d1", "d2", "d3", "l8")},
    "initial": {k: "float" for k in ("theta0", "d1", "d2", "d3", "l8", "theta6", "theta7")},
    "environment": {"g": "float"},
}
"""configs/crane/kbc7.toml: Table 7 and sections 4.3, 4.5 of the 7-DOF paper."""

CRANE_KBC9: dict[str, Any] = {
    **CRANE_KBC7,
    "geometry": CRANE_KBC7["geometry"] | {"l11": "float"},
    "inertia": CRANE_KBC7["inertia"] | {"m_hook": "float"},
    "initial": CRANE_KBC7["initial"] | {"theta9": "float", "theta10": "float"},
}
"""configs/crane/kbc9.toml: the 9-DOF paper's crane (its Table 5 is missing: the 7-DOF paper's Table 7),
plus the hook (a point mass, ours) and the hook-to-payload link l11 (ours, from the stated start)."""

CRANES: dict[str, dict[str, Any]] = {"kbc7": CRANE_KBC7, "kbc9": CRANE_KBC9}
"""The crane file schema of each protocol model (configs/crane/MODEL.toml)."""

WIND: dict[str, Any] = {
    "enabled": "bool",
    "seed": "int",
    "form": ("enum", ("MIL-F-8785C", "MIL-HDBK-1797")),
    "airspeed_mps": "float",
    "altitude_m": "float",
    "heading_deg": "float",
    "rms_world_mps": ("vec", 3),
    "step_s": "float",
    "disc_radius_m": "float",
    "air_density_kg_m3": "float",
}
"""A scenario's optional [plant.wind] table: Dryden turbulence on the payload (plant_server/wind.py)."""

SCENARIO: dict[str, Any] = {
    "meta": {"name": "str", "description": "str", "duration_s": "float"},
    "plant": {
        "ship": "str",
        "ship_seed": "int",
        "mass_scale": "float",
        "time_constant_scale": "float",
        # ours: scale of the actuators' saturation (ACCEPT's limits follow): the 9-DOF paper's kinematic actuators
        "saturation_scale": Optional("float", 1.0),
        "pulse_force_deck": ("vec", 3),
        "pulse_start_s": "float",
        "pulse_duration_s": "float",
        # optional (9-DOF paper 4.2, 4.3): absent in the kbc7 scenarios, which stay valid
        "payload_mass_kg": Optional("float", None),  # None: the crane file's m_payload
        "lock_hook": Optional("bool", False),  # kbc9: the hook's universal joint locked (single pendulum)
        "wind": Optional(WIND, None),  # None: no wind
    },
    "controller": {
        "rmse_window_s": "range",
        "trajectory_scale": "float",
        # optional: the modifier mode of this scenario (a --modifier option overrides it); None: the config's
        "modifier": Optional(("enum", ("off", "static", "selftune")), None),
        # optional: the stack of this scenario ("7dof", "9dof": rt_controller/stacks.py); None: the config's
        "stack": Optional(("enum", ("7dof", "9dof")), None),
        # optional: the payload mass (kg) the controller's model holds (a load cell, the lift plan); None: the crane's
        "payload_mass_kg": Optional("float", None),
    },
}
"""configs/scenarios/*.toml: [plant] is read by the plant only, [controller] by the controller only."""
