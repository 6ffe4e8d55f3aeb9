# pyright: reportAttributeAccessIssue=false
"""MJCF of the 7-DOF (or 9-DOF) crane on a six-joint ship chain, built from configs/crane/*.toml.

The bodies and joints are plant_server/structure.py's, the same list the pybullet backend
writes as URDF: a MuJoCo body per link (a link's frame is its joint's frame: body ``pos`` and
``quat`` from the joint origin, the joint at the body origin), explicit ``inertial`` elements
(the compiler never infers inertia from the visual geoms), fixed joints as welded child
bodies. What URDF cannot say and the pybullet twin builds at run time is MJCF here:

- cylinder loops: ``equality/connect`` between a site at the rod end and a site at the pin
  on the boom (jib); two of its three rows carry load, the out-of-plane one is redundant;
- sheaves geared to the winch: ``equality/joint`` φ_i = (r_w / r_i) θw (eq. (12)), a rigid
  gear instead of pybullet's 50 Hz torsional belt;
- ship chain: ``equality/joint`` with only ``joint1`` (the joint held at ``polycoef[0]``): the
  twin writes the target into ``eq_data`` every step, with a feed-forward that makes the soft
  constraint track a moving target exactly (twin.py);
- fall-angle lever: ``equality/tendon`` on the fixed tendon θ5 + θ1 + θ2 − g0 θ0, held at
  π/2 + θ5b(roll, pitch) − g0 θ0* (eqs. (43)-(49), θ5b linearised in θ0 about θ0* every
  10 ms, g0 = ∂θ5b/∂θ0), its target written like the ship's;
- brakes: one inactive ``equality/joint`` per actuated joint, activated with its position;
- hoist rope: a fixed tendon s = l8 − r_w θw + F_θ2 θ2 + F_d3 d3 + r2 θ5 (the linearised
  rope routing of App. C / eq. (8), coefficients rewritten by the twin at [rope]
  relinearise_hz) with stiffness k and a dead band below its rest length: slack-capable;
- actuators: ``motor`` on θ0 (gear −N, eq. (55)), d1, d2, d3, θw, ctrl = applied effort;
- end stops: joint ranges on d1, d2, d3 and l8 (stroke ± [physics] stop_margin_m), limit rows;
- the weight of the (massless in the paper) lever and universal-joint links: ``gravcomp``.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

from ..structure import Joint, Link

ACTUATED = ("theta0", "d1", "d2", "d3", "theta_w")
SHIP_JOINTS = ("ship_x", "ship_y", "ship_z", "ship_yaw", "ship_pitch", "ship_roll")
SHEAVES = (("spin_s0", "r_0"), ("spin_s1", "r_1"), ("spin_s2", "r_2"))
WEIGHTLESS = ("lever", "uj1", "uj2")


def rpy_quat(rpy) -> tuple[float, float, float, float]:
    """URDF fixed-axis roll, pitch, yaw (R = Rz(y) Ry(p) Rx(r)) as a MuJoCo quaternion (w, x, y, z)."""
    r, p, y = (0.5 * float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _v(x) -> str:
    return " ".join(repr(float(a)) for a in x)


def _sol(ref, imp) -> str:
    return f'solref="{_v(ref)}" solimp="{_v(imp)}"'


def to_mjcf(
    links: list[Link],
    joints: list[Joint],
    geo: dict,
    n_slew: float,
    cfg: dict,
    rope: dict,
    stops: dict[str, tuple[float, float]],
    gravity: float,
    name: str = "kbc7",
    gui: bool = False,
) -> str:
    """The model (module docstring). ``cfg``: configs/engines/mujoco.toml's tables; ``rope``: its
    fixed tendon's stiffness, damping, coefficients and rest length (updated by the twin); ``gui``:
    add a force-free spatial tendon from the fall point to the payload, only to draw the rope."""
    ph, con = cfg["physics"], cfg["constraints"]
    link = {L.name: L for L in links}
    children: dict[str, list[Joint]] = {}
    for J in joints:
        children.setdefault(J.parent, []).append(J)
    out = [
        f"<mujoco model={quoteattr(name)}>",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{1.0 / ph["rate_hz"]!r}" gravity="0 0 {-gravity!r}" integrator="{ph["integrator"]}"'
        f' solver="{ph["solver"]}" iterations="{ph["iterations"]}" tolerance="{ph["tolerance"]!r}"'
        f' cone="pyramidal" jacobian="dense">',
        '    <flag contact="disable" frictionloss="disable" island="disable"/>',
        "  </option>",
        '  <size memory="2M"/>',
        "  <default>",
        '    <geom contype="0" conaffinity="0" group="1" rgba="0.85 0.55 0.1 1"/>',
        '    <joint damping="0" armature="0" frictionloss="0"/>',
        "  </default>",
        '  <visual><global offwidth="1280" offheight="720"/><map znear="0.01"/></visual>',
        "  <worldbody>",
        '    <light pos="10 -10 20" dir="-0.4 0.4 -1" directional="true"/>',
        '    <geom name="sea" type="plane" pos="0 0 -12" size="60 60 0.1" rgba="0.15 0.3 0.45 1"/>',
    ]
    geoms = _visuals(geo)
    sites = {
        "boom_rod": [("rod_b_end", (0.0, 0.0, 0.0))],
        "jib_rod": [("rod_c_end", (0.0, 0.0, 0.0))],
        "boom": [("pin_b", (geo["lb4_x"], geo["lb4_y"], 0.0))],
        "jib": [("pin_c", (geo["lc3_x"], geo["lc3_y"], 0.0))],
        "payload": [("payload", (0.0, 0.0, 0.0))],
        "uj2": [("fall", (0.0, 0.0, 0.0))],
    }

    def emit(parent: str, depth: int) -> None:
        for J in children.get(parent, []):
            L = link[J.child]
            ind = "  " * depth
            grav = ' gravcomp="1"' if L.name in WEIGHTLESS else ""
            out.append(f'{ind}<body name={quoteattr(L.name)} pos="{_v(J.xyz)}" quat="{_v(rpy_quat(J.rpy))}"{grav}>')
            if J.kind != "fixed":
                kind = "hinge" if J.kind == "revolute" else "slide"
                lim = ""
                if J.name in stops:
                    lo, hi = stops[J.name]
                    lim = (
                        f' range="{lo!r} {hi!r}" limited="true" solreflimit="{_v(con["limit_solref"])}"'
                        f' solimplimit="{_v(con["limit_solimp"])}"'
                    )
                out.append(f'{ind}  <joint name={quoteattr(J.name)} type="{kind}" axis="{_v(J.axis)}"{lim}/>')
            out.append(
                f'{ind}  <inertial pos="{_v(L.com)}" quat="{_v(rpy_quat(L.com_rpy))}" mass="{L.mass!r}"'
                f' diaginertia="{_v(L.inertia)}"/>'
            )
            for g in geoms.get(L.name, []):
                out.append(f"{ind}  {g}")
            for sname, pos in sites.get(L.name, []):
                out.append(f'{ind}  <site name="{sname}" pos="{_v(pos)}" size="0.05"/>')
            emit(L.name, depth + 1)
            out.append(f"{ind}</body>")

    emit("sea", 2)
    out.append("  </worldbody>")
    out.append("  <equality>")
    loop = _sol(con["loop_solref"], con["loop_solimp"])
    out.append(f'    <connect name="loop_boom" site1="rod_b_end" site2="pin_b" {loop}/>')
    out.append(f'    <connect name="loop_jib" site1="rod_c_end" site2="pin_c" {loop}/>')
    gear = _sol(con["gear_solref"], con["gear_solimp"])
    for j, r in SHEAVES:
        n = geo["r_w"] / geo[r]
        out.append(
            f'    <joint name="gear_{j[5:]}" joint1="{j}" joint2="theta_w" polycoef="0 {_v([n])} 0 0 0" {gear}/>'
        )
    drive = _sol(con["drive_solref"], con["drive_solimp"])
    for j in SHIP_JOINTS:
        out.append(f'    <joint name="drive_{j}" joint1="{j}" polycoef="0 0 0 0 0" {drive}/>')
    out.append(f'    <tendon name="drive_lever" tendon1="lever" polycoef="0 0 0 0 0" {drive}/>')
    brake = _sol(con["brake_solref"], con["brake_solimp"])
    for j in ACTUATED:
        out.append(f'    <joint name="brake_{j}" joint1="{j}" polycoef="0 0 0 0 0" active="false" {brake}/>')
    out.append("  </equality>")
    out.append("  <tendon>")
    out.append(
        f'    <fixed name="rope" stiffness="{_v([rope["k"]])}" damping="{_v([rope["c"]])}"'
        f' springlength="{_v([-1e6, rope["rest"]])}">'
    )
    for j, coef in rope["coef"].items():
        out.append(f'      <joint joint="{j}" coef="{_v([coef])}"/>')
    out.append("    </fixed>")
    out.append('    <fixed name="lever">')  # θ5 + θ1 + θ2 − g0 θ0 (g0 = ∂θ5b/∂θ0, set by the twin)
    for j, coef in (("theta5", 1.0), ("theta1", 1.0), ("theta2", 1.0), ("theta0", 0.0)):
        out.append(f'      <joint joint="{j}" coef="{coef!r}"/>')
    out.append("    </fixed>")
    if gui:
        out.append(
            '    <spatial name="rope_view" width="0.03" rgba="0.1 0.1 0.1 1">'
            '<site site="fall"/><site site="payload"/></spatial>'
        )
    out.append("  </tendon>")
    out.append("  <actuator>")
    for j in ACTUATED:
        gear_ = -n_slew if j == "theta0" else 1.0
        out.append(f'    <motor name="act_{j}" joint="{j}" gear="{gear_!r}"/>')
    out.append("  </actuator>")
    out.append("</mujoco>\n")
    return "\n".join(out)


def _visuals(g: dict) -> dict[str, list[str]]:
    """Geoms for the viewer only (no contacts, no mass): links as capsules, sheaves and winch as discs."""

    def cap(a, b, r, rgba=None):
        c = f' rgba="{rgba}"' if rgba else ""
        return f'<geom type="capsule" fromto="{_v(a)} {_v(b)}" size="{r!r}"{c}/>'

    def disc(r, rgba="0.3 0.3 0.3 1"):
        return f'<geom type="cylinder" size="{r!r} 0.08" rgba="{rgba}"/>'

    return {
        "deck": ['<geom type="box" size="3 8 0.2" pos="0 0 -0.2" rgba="0.5 0.5 0.5 1"/>'],
        "base": [cap((0, 0, 0), (0, 0, g["l0"]), 0.35)],
        "boom": [cap((0, 0, 0), (g["l1"], 0, 0), 0.25)],
        "jib": [cap((0, 0, 0), (g["l2"], 0, 0), 0.2)],
        "ext": [cap((-2 * g["lcog3_x"], 0, 0), (0, 0, 0), 0.15), cap((0, 0, 0), (0, -g["l4"], 0), 0.08)],
        "boom_barrel": [cap((0, 0, 0), (g["lb2"], 0, 0), 0.15, "0.2 0.2 0.7 1")],
        "boom_rod": [cap((-2 * g["lcog_b2"], 0, 0), (0, 0, 0), 0.08, "0.8 0.8 0.8 1")],
        "jib_barrel": [cap((0, 0, 0), (g["lc2"], 0, 0), 0.12, "0.2 0.2 0.7 1")],
        "jib_rod": [cap((-2 * g["lcog_c2"], 0, 0), (0, 0, 0), 0.06, "0.8 0.8 0.8 1")],
        "winch": [disc(g["r_w"])],
        "s0": [disc(g["r_0"])],
        "s1": [disc(g["r_1"])],
        "s2": [disc(g["r_2"])],
        "payload": ['<geom type="sphere" size="0.4" rgba="0.8 0.1 0.1 1"/>'],
        "hook": ['<geom type="sphere" size="0.15" rgba="0.9 0.8 0.1 1"/>'],
    }
