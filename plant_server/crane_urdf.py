"""URDF of the 7-DOF crane on a six-joint ship chain, built from configs/crane/*.toml.

One multibody, fixed to the sea:  sea -> ship_x, ship_y, ship_z (prismatic: sway, −surge,
heave in world axes) -> ship_yaw (z), ship_pitch (x), ship_roll (y, angle −Θr) -> deck
(fixed, at the mounting offset x_B, y_B, z_B; 9-DOF paper eqs. (18)-(23)) -> slew ->
boom -> jib -> extension -> fall-angle lever -> universal joint (θ6, θ7) -> rope
(prismatic, l8) -> payload; the winch and sheaves 0, 1, 2 spin on revolute joints; the
boom and jib cylinders are a barrel (revolute at its pivot) and a rod (prismatic, d1 or
d2) whose end is pinned to the boom/jib by a point-to-point constraint (created by the
twin). Link frames follow the 7-DOF paper's frames (Tables 1-3): every crane link has
its x axis along the link and z along the slew-plane normal z1.

Masses and inertias are Table 7's (payload a point mass; the slew motor's J_a N² is
added to the base about the slew axis, eq. (53)); ``mass_scale`` multiplies every
crane body's mass and inertia (Table 5's ±20% study). The fall-angle lever and the
universal-joint links are massless in the paper; here they get TINY_MASS each, all
centred on the fall point, and the twin cancels their weight there (they keep their
small inertia so that the servo-held lever stays well conditioned).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

TINY_MASS = 1.0     # kg: lever and universal-joint links (massless in the paper): lighter makes the servo ill-conditioned;
TINY_INERTIA = 0.01  # kg m^2   their weight is cancelled by the twin (gravity compensation at the fall point)
SHIP_LINK_MASS = 1.0e6     # kg; the ship chain is motion-driven: heavy links keep the constraint
SHIP_LINK_INERTIA = 1.0e8  # kg m^2   solver well conditioned (the crane barely moves them; the motors do)


@dataclass
class Link:
    name: str
    mass: float = 0.0
    com: tuple = (0.0, 0.0, 0.0)
    com_rpy: tuple = (0.0, 0.0, 0.0)
    inertia: tuple = (0.0, 0.0, 0.0)


@dataclass
class Joint:
    name: str
    kind: str            # revolute | prismatic | fixed
    parent: str
    child: str
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (0.0, 0.0, 1.0)
    limits: tuple | None = None   # (lower, upper): a stroke end stop


HALF_PI = math.pi / 2


def crane_structure(geo: dict, inertia: dict, mounting: tuple[float, float, float],
                    mass_scale: float = 1.0, strokes: dict | None = None) -> tuple[list[Link], list[Joint]]:
    """Links and joints of ship + crane (see the module docstring)."""
    g, I = geo, inertia
    ms = mass_scale

    def body(name, key, com, com_rpy=(0.0, 0.0, 0.0), extra=(0.0, 0.0, 0.0)):
        Ii = tuple(ms * x + e for x, e in zip(I[f"I_{key}"], extra))
        return Link(name, ms * I[f"m_{key}"], com, com_rpy, Ii)

    tiny = lambda name: Link(name, TINY_MASS, inertia=(TINY_INERTIA,) * 3)
    ship = lambda name: Link(name, SHIP_LINK_MASS, inertia=(SHIP_LINK_INERTIA,) * 3)
    slew_motor = I["J_a"] * I["N"] ** 2
    links = [
        Link("sea", 1.0, inertia=(1.0, 1.0, 1.0)), ship("ship_x"), ship("ship_y"), ship("ship_z"), ship("ship_yaw"), ship("ship_pitch"),
        ship("imu"), ship("deck"),
        # base: Table 7 inertia is about frame-1 axes (x1 = x_B, y1 = −z_D, z1 = y_B); slew axis = y1
        body("base", "base", (g["lcog0_x"], 0.0, g["l0"] - g["lcog0_y"]), (-HALF_PI, 0.0, 0.0),
             extra=(0.0, slew_motor, 0.0)),
        body("boom", "boom", (g["l1"] - g["lcog1_x"], -g["lcog1_y"], 0.0)),
        body("jib", "jib", (g["l2"] - g["lcog2_x"], -g["lcog2_y"], 0.0)),
        body("ext", "ext", (-g["lcog3_x"], -g["lcog3_y"], 0.0)),
        body("winch", "winch", (0.0, 0.0, 0.0)),
        body("s0", "s0", (0.0, 0.0, 0.0)), body("s1", "s1", (0.0, 0.0, 0.0)), body("s2", "s2", (0.0, 0.0, 0.0)),
        Link("lever", TINY_MASS, com=(g["r_2"], 0.0, 0.0), inertia=(TINY_INERTIA,) * 3),  # CoM at the fall point
        tiny("uj1"), tiny("uj2"),
        Link("payload", ms * I["m_payload"], inertia=(TINY_INERTIA,) * 3),
        body("boom_barrel", "b1", (g["lb2"] - g["lcog_b1"], 0.0, 0.0)),
        body("boom_rod", "b2", (-g["lcog_b2"], 0.0, 0.0)),
        body("jib_barrel", "c1", (g["lc2"] - g["lcog_c1"], 0.0, 0.0)),
        body("jib_rod", "c2", (-g["lcog_c2"], 0.0, 0.0)),
    ]
    joints = [
        Joint("ship_x", "prismatic", "sea", "ship_x", axis=(1, 0, 0)),
        Joint("ship_y", "prismatic", "ship_x", "ship_y", axis=(0, 1, 0)),
        Joint("ship_z", "prismatic", "ship_y", "ship_z", axis=(0, 0, 1)),
        Joint("ship_yaw", "revolute", "ship_z", "ship_yaw", axis=(0, 0, 1)),
        Joint("ship_pitch", "revolute", "ship_yaw", "ship_pitch", axis=(1, 0, 0)),
        Joint("ship_roll", "revolute", "ship_pitch", "imu", axis=(0, 1, 0)),
        Joint("deck", "fixed", "imu", "deck", xyz=tuple(mounting)),
        Joint("theta0", "revolute", "deck", "base"),
        Joint("theta1", "revolute", "base", "boom", xyz=(0.0, 0.0, g["l0"]), rpy=(-HALF_PI, 0.0, 0.0)),
        Joint("theta2", "revolute", "boom", "jib", xyz=(g["l1"], 0.0, 0.0)),
        Joint("d3", "prismatic", "jib", "ext", xyz=(g["l2"], 0.0, 0.0), axis=(1, 0, 0),
              limits=strokes["d3"] if strokes else None),
        Joint("theta_w", "revolute", "boom", "winch", xyz=(g["l1"] - g["lw_x"], -g["lw_y"], 0.0)),
        Joint("spin_s0", "revolute", "boom", "s0", xyz=(g["l1"] - g["ls0_x"], -g["ls0_y"], 0.0)),
        Joint("spin_s1", "revolute", "jib", "s1", xyz=(g["l2"] - g["ls1_x"], -g["ls1_y"], 0.0)),
        Joint("spin_s2", "revolute", "ext", "s2", xyz=(0.0, -g["l4"], 0.0)),
        Joint("theta5", "revolute", "ext", "lever", xyz=(0.0, -g["l4"], 0.0), rpy=(0.0, 0.0, -HALF_PI)),
        Joint("theta6", "revolute", "lever", "uj1", xyz=(g["r_2"], 0.0, 0.0)),
        Joint("theta7", "revolute", "uj1", "uj2", rpy=(HALF_PI, 0.0, 0.0)),
        Joint("l8", "prismatic", "uj2", "payload", axis=(1, 0, 0)),
        Joint("psi_b", "revolute", "base", "boom_barrel", xyz=(g["lb1_x"], 0.0, g["lb1_z"]), rpy=(-HALF_PI, 0.0, 0.0)),
        Joint("d1", "prismatic", "boom_barrel", "boom_rod", xyz=(g["lb2"], 0.0, 0.0), axis=(1, 0, 0),
              limits=strokes["d1"] if strokes else None),
        Joint("psi_c", "revolute", "boom", "jib_barrel", xyz=(g["l1"] - g["lc1_x"], g["lc1_y"], 0.0)),
        Joint("d2", "prismatic", "jib_barrel", "jib_rod", xyz=(g["lc2"], 0.0, 0.0), axis=(1, 0, 0),
              limits=strokes["d2"] if strokes else None),
    ]
    return links, joints


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def to_urdf(links: list[Link], joints: list[Joint], name: str = "kbc7") -> str:
    out = [f'<?xml version="1.0"?>\n<robot name={quoteattr(name)}>']
    for L in links:
        out.append(f'  <link name={quoteattr(L.name)}>')
        if L.mass > 0:
            ixx, iyy, izz = L.inertia
            out.append(f'    <inertial><origin xyz="{_f(L.com)}" rpy="{_f(L.com_rpy)}"/><mass value="{L.mass!r}"/>'
                       f'<inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{iyy!r}" iyz="0" izz="{izz!r}"/></inertial>')
        out.append("  </link>")
    for J in joints:
        out.append(f'  <joint name={quoteattr(J.name)} type="{J.kind}"><parent link={quoteattr(J.parent)}/>'
                   f'<child link={quoteattr(J.child)}/><origin xyz="{_f(J.xyz)}" rpy="{_f(J.rpy)}"/>'
                   + (f'<axis xyz="{_f(J.axis)}"/><limit lower="{(J.limits or (-1e9, 1e9))[0]!r}" '
                      f'upper="{(J.limits or (-1e9, 1e9))[1]!r}" effort="1e12" velocity="1e6"/>'
                      f'<dynamics damping="0" friction="0"/>' if J.kind != "fixed" else "")
                   + "</joint>")
    out.append("</robot>\n")
    return "\n".join(out)
