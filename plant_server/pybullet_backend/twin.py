"""The pybullet backend: the 7-DOF (kbc7) or 9-DOF (kbc9) crane + ship twin, one step at a time
(no sockets, no clocks).

A PlantBackend (plant_server/backend.py); settings in configs/engines/pybullet.toml. kbc9 adds the
hook below the rope, its universal joint θ9, θ10 and the sling l11 to the payload
(structure.hook_structure; locked: a single pendulum); the rope then carries hook and payload.
The scenario's wind (plant_server/wind.py) acts on the payload as a world-frame force, every step.

Per physics step (default 1 kHz):
  1. the ship chain's six motors follow the ship motion (position and velocity targets:
     inertial loads reach the crane through the joints; nothing is teleported);
  2. the fall-angle lever follows θ5 = π/2 − θ1 − θ2 + θ5b (7-DOF paper eqs. (43)-(49)),
     computed from the plant's own joint angles and the deck attitude;
  3. the actuator model (lag, deadzone, saturation, section 4.3) turns the held command
     into applied efforts: −N·τa on the slew joint (eq. (55)), F_b, F_c on the cylinder
     rods, F_d on the extension, τw on the winch;
  4. the hoist rope is an elastic, slack-capable element between winch and payload:
     stretch s = l8 − (r_w θw − l_c), tension T = max(0, k s + c ṡ) acts as −T on the rope
     joint, +T r_w on the winch and −T ∂l_c/∂(θ2, d3, θ5) on the crane joints, which
     routes the rope's load through the sheaves as eq. (8) and App. C imply;
  5. pybullet integrates; the cylinder loops are point-to-point constraints and the
     sheaves are geared to the winch (θ̇_si = θ̇w r_w/r_i, eq. (12)).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pybullet as pb

from kbc_config import load, resolve

from ..actuators import Actuators
from ..backend import PlantBackend, PlantSetup, PlantState
from ..ship_motion import BlockSampler, ShipSample
from ..structure import (
    TwinInputs,
    dependent_joints,
    fall_angle_and_rate,
    hanging_mass,
    ship_joint_targets,
)
from .urdf import TINY_MASS, crane_structure, to_urdf

ENGINE_SCHEMA = {
    "physics": {
        "rate_hz": "float",
        "solver_iterations": "int",
        "erp": "float",
        "constraint_max_force": "float",
        "stop_margin_m": "float",
        "stop_force_n": "float",
    },
    "rope": {"stiffness_n_per_m": "float", "damping_ratio": "float", "relinearise_hz": "float", "belt_hz": "float"},
    "servo": {"position_gain": "float", "velocity_gain": "float", "max_force": "float"},
    "brake": {"hold_gain": "float", "hold_max_force": "float"},
}
"""configs/engines/pybullet.toml."""
FORCE_JOINTS = ("theta0", "d1", "d2", "d3", "theta_w")
TwinState = PlantState


def load_engine_file(path: str | Path | None = None) -> dict:
    return load(resolve(path or "engines/pybullet.toml"), ENGINE_SCHEMA)


class PybulletTwin(TwinInputs, PlantBackend):
    """The 7-DOF or 9-DOF crane on a six-joint ship chain in pybullet (module docstring)."""

    engine = "pybullet"
    models = ("kbc7", "kbc9")

    def __init__(
        self,
        model: str = "kbc7",
        setup: PlantSetup | None = None,
        crane_file: str | Path | None = None,
        engine_file: str | Path | None = None,
        gui: bool = False,
        ideal_actuators: bool = False,
    ) -> None:
        """``ideal_actuators``: apply commanded efforts unchanged (no lag, deadzone, saturation),
        for cross-checking the multibody physics against the controller's model. Not real-time safe."""
        if model not in self.models:
            raise ValueError(f"the pybullet backend builds {', '.join(self.models)}, not {model!r}")
        geo, ine = self._take_inputs(model, setup, crane_file, load_engine_file(engine_file), ideal_actuators)
        self.dt = 1.0 / self.cfg["physics"]["rate_hz"]
        act = self.crane["actuators"]
        self.act = self.actuators = Actuators(
            act["b"],
            act["deadzone"],
            np.asarray(act["saturation"], dtype=float) * self.pert.saturation_scale,
            self.pert.time_constant_scale,
        )
        self.m_payload = ine["m_payload"] * self.pert.mass_scale
        self.m_hanging = hanging_mass(ine, model, self.pert.mass_scale)  # what the rope carries
        rope = self.cfg["rope"]
        self.k_rope = rope["stiffness_n_per_m"]
        self.c_rope = 2 * rope["damping_ratio"] * math.sqrt(self.k_rope * self.m_hanging)
        self._relin_every = max(1, round(self.cfg["physics"]["rate_hz"] / rope["relinearise_hz"]))

        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        mgn = self.cfg["physics"]["stop_margin_m"]
        stops = {k: (lo - mgn, hi + mgn) for k, (lo, hi) in self.crane["strokes"].items()}
        links, joints = crane_structure(
            geo, ine, self.ship.mounting, self.pert.mass_scale, stops, model, self.lock_hook
        )
        fd, urdf = tempfile.mkstemp(suffix=".urdf", prefix=f"{model}_")
        with os.fdopen(fd, "w") as f:
            f.write(to_urdf(links, joints, model))
        try:
            self.body = pb.loadURDF(
                urdf, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self.client
            )
        finally:
            os.unlink(urdf)
        c = self.client
        self.j = {
            pb.getJointInfo(self.body, i, physicsClientId=c)[1].decode(): i
            for i in range(pb.getNumJoints(self.body, physicsClientId=c))
        }
        self.link = {
            pb.getJointInfo(self.body, i, physicsClientId=c)[12].decode(): i
            for i in range(pb.getNumJoints(self.body, physicsClientId=c))
        }
        ph = self.cfg["physics"]
        pb.setGravity(0, 0, -self.g, physicsClientId=c)
        pb.setTimeStep(self.dt, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=ph["solver_iterations"], erp=ph["erp"], physicsClientId=c)
        for i in range(-1, pb.getNumJoints(self.body, physicsClientId=c)):
            pb.changeDynamics(self.body, i, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=c)
        # pybullet reads the URDF's joint limits but not their force (bullet3#2944): without
        # jointLimitForce a sustained saturated push ran d2 to -3.9 m. Hard stops, stroke +- margin.
        for name, (lo, hi) in stops.items():
            pb.changeDynamics(self.body, self.j[name], jointLowerLimit=lo, jointUpperLimit=hi, physicsClientId=c)
            pb.changeDynamics(self.body, self.j[name], jointLimitForce=ph["stop_force_n"], physicsClientId=c)
        every = list(self.j.values())
        # pybullet enables velocity motors on every joint by default: switch them off
        pb.setJointMotorControlArray(
            self.body, every, pb.VELOCITY_CONTROL, forces=[0.0] * len(every), physicsClientId=c
        )
        g_ = geo
        mf = ph["constraint_max_force"]
        boom_com = np.array([g_["l1"] - g_["lcog1_x"], -g_["lcog1_y"], 0.0])
        jib_com = np.array([g_["l2"] - g_["lcog2_x"], -g_["lcog2_y"], 0.0])
        # point-to-point pivots are relative to each link's centre of mass (bullet3#3205)
        self.loops = []
        for rod, rod_cog, link, pin, com in (
            ("boom_rod", g_["lcog_b2"], "boom", (g_["lb4_x"], g_["lb4_y"], 0.0), boom_com),
            ("jib_rod", g_["lcog_c2"], "jib", (g_["lc3_x"], g_["lc3_y"], 0.0), jib_com),
        ):
            cid = pb.createConstraint(
                self.body,
                self.link[rod],
                self.body,
                self.link[link],
                pb.JOINT_POINT2POINT,
                [0, 0, 0],
                [rod_cog, 0.0, 0.0],
                list(np.array(pin) - com),
                physicsClientId=c,
            )
            pb.changeConstraint(cid, maxForce=mf, physicsClientId=c)
            self.loops.append((rod, rod_cog, link, np.array(pin)))
        # sheaves turn with the rope: φ_i = (r_w / r_i) θw (eq. (12)). pybullet's JOINT_GEAR did not
        # hold that ratio inside this multibody (measured: 0.45 instead of 2), so each sheave is tied to
        # the winch by a stiff torsional "belt" (spring-damper on φ_i − n_i θw, reaction n_i on the
        # winch), equivalent to the rigid gear below its frequency (cfg [rope] belt_hz).
        self.spin = []
        for name, r in (("spin_s0", g_["r_0"]), ("spin_s1", g_["r_1"]), ("spin_s2", g_["r_2"])):
            Izz = ine[f"I_{name[5:]}"][2] * self.pert.mass_scale
            wn = 2 * math.pi * self.cfg["rope"]["belt_hz"]
            self.spin.append((self.j[name], g_["r_w"] / r, Izz * wn**2, 2 * 0.7 * Izz * wn))
        # the five actuated joints, then the rope's own generalized forces on l8 and θ2. The rope's
        # term on θ5 (−T r2) is not applied: the lever is servo-held, so whatever acts on it
        # reaches the extension as the servo's reaction, which is the same +r2 T on θ1, θ2.
        self._force_idx = [self.j[n] for n in FORCE_JOINTS] + [self.j["l8"], self.j["theta2"]]
        self._ship_idx = [self.j[n] for n in ("ship_x", "ship_y", "ship_z", "ship_yaw", "ship_pitch", "ship_roll")]
        self._read_idx = [
            self.j[n]
            for n in (
                "theta0",
                "d1",
                "d2",
                "d3",
                "theta_w",
                "theta6",
                "theta7",
                "theta1",
                "theta2",
                "theta5",
                "l8",
                "spin_s0",
                "spin_s1",
                "spin_s2",
            )
        ]
        self._force_idx += [j for j, *_ in self.spin]
        self._ship_blocks = BlockSampler(self.ship, self.dt)
        self._t = 0.0
        self.steps = 0
        self.u_cmd = np.zeros(5)
        self.hold = False
        self._rope_lin: tuple[float, float, float, float, float] | None = None
        self.rope_tension = 0.0
        self.f_applied = np.zeros(5)
        self._rope_terms = np.zeros(5)  # rope and belt loads on the actuated joints, last step
        self.wind_force = np.zeros(3)
        self._state_idx = [self.j[n] for n in self.dof_names] + [self.j["l8"]]

    # ------------------------------------------------------------ geometry helpers
    fall_angle_and_rate = staticmethod(fall_angle_and_rate)  # plant_server/structure.py

    def fall_angle(self, th0: float, th1: float, th2: float, roll: float, pitch: float) -> float:
        return self.fall_angle_and_rate(th0, th1, th2, roll, pitch)[0]

    def rope_F(self, th2: float, d3: float) -> float:
        """Smooth part of the rope length: l_c = F(θ2, d3) + r2·θ5 (θ1 cancels in the routing)."""
        return self.geo.rope_length(0.0, th2, d3, 0.0)

    def _relinearise(self, th2: float, d3: float) -> None:
        h = 1e-6
        F0 = self.rope_F(th2, d3)
        Ft = (self.rope_F(th2 + h, d3) - self.rope_F(th2 - h, d3)) / (2 * h)
        Fd = (self.rope_F(th2, d3 + h) - self.rope_F(th2, d3 - h)) / (2 * h)
        self._rope_lin = (th2, d3, F0, Ft, Fd)

    def rope_lc(self, th2: float, d3: float, th5: float) -> tuple[float, float, float]:
        """(l_c, ∂l_c/∂θ2, ∂l_c/∂d3) from the current linearisation."""
        assert self._rope_lin is not None
        th2_0, d3_0, F0, Ft, Fd = self._rope_lin
        return F0 + Ft * (th2 - th2_0) + Fd * (d3 - d3_0) + self.geo.r_2 * th5, Ft, Fd

    # ------------------------------------------------------------ set-up
    def dependent(self, q: np.ndarray, roll: float = 0.0, pitch: float = 0.0) -> dict:
        """Joint values the plant needs besides the model coordinates, from its own geometry."""
        return dependent_joints(self.geo, q, roll, pitch)

    @property
    def t(self) -> float:
        return self._t

    def initial_q(self) -> np.ndarray:
        """Section 4.5's configuration; θw from l8 = r_w θw − l_c (eq. (8)) with the plant's own rope routing."""
        init = self.crane["initial"]
        q = np.array([init["theta0"], init["d1"], init["d2"], init["d3"], 0.0, init["theta6"], init["theta7"]])
        if self.model == "kbc9":  # locked: the joint is fixed at 0
            q = np.append(q, [0.0, 0.0] if self.lock_hook else [init["theta9"], init["theta10"]])
        dep = self.dependent(q)
        lc = self.geo.rope_length(dep["theta1"], dep["theta2"], q[3], dep["theta5"])
        q[4] = (init["l8"] + lc) / self.geo.r_w
        return q

    def reset(
        self, q=None, qd=None, efforts=None, rope_tension: float | None = None, rope_tension_rate: float = 0.0
    ) -> None:
        """Place the twin at model coordinates q (default: initial_q()) with rates qd, ship at t = 0.

        Dependent joints (θ1, θ2, cylinder barrels, lever) and their rates come from the
        plant's geometry; the rope is pre-stretched to carry ``rope_tension`` (default: the
        weight it carries: payload, and hook for kbc9), so a still crane starts in equilibrium.
        Brakes off; the wind back at t = 0. kbc9 with the hook locked: θ9, θ10 stay 0.
        """
        q = self.initial_q() if q is None else np.asarray(q, dtype=float)
        qd = np.zeros(len(self.dof_names)) if qd is None else np.asarray(qd, dtype=float)
        c = self.client
        self._t, self.steps = 0.0, 0
        ship = self.ship.sample(0.0)
        roll, pitch = ship.pos[3], ship.pos[4]
        dep = self.dependent(q, roll, pitch)
        h = 1e-6
        dq = self.dependent(q + h * qd, roll, pitch)
        dm = self.dependent(q - h * qd, roll, pitch)
        rate = {k: (dq[k] - dm[k]) / (2 * h) for k in dep}
        self._relinearise(dep["theta2"], q[3])
        lc, Ft, Fd = self.rope_lc(dep["theta2"], q[3], dep["theta5"])
        T = self.m_hanging * self.g if rope_tension is None else rope_tension
        sd0 = rope_tension_rate / self.k_rope  # the stretch rate that gives the tension its rate (T = k s + c ṡ)
        l8 = self.geo.r_w * q[4] - lc + (T - self.c_rope * sd0) / self.k_rope
        l8d = self.geo.r_w * qd[4] - (Ft * rate["theta2"] + Fd * qd[3] + self.geo.r_2 * rate["theta5"]) + sd0
        vals = {
            "theta0": (q[0], qd[0]),
            "d1": (q[1], qd[1]),
            "d2": (q[2], qd[2]),
            "d3": (q[3], qd[3]),
            "theta_w": (q[4], qd[4]),
            "theta6": (q[5], qd[5]),
            "theta7": (q[6], qd[6]),
            "l8": (l8, l8d),
        }
        if self.model == "kbc9" and not self.lock_hook:
            vals.update({"theta9": (q[7], qd[7]), "theta10": (q[8], qd[8])})
        vals.update({k: (dep[k], rate[k]) for k in dep})
        if self.wind is not None:
            self.wind.reset()
        self.wind_force = np.zeros(3)
        for j, n, _k, _c in self.spin:
            pb.resetJointState(self.body, j, n * q[4], n * qd[4], physicsClientId=c)
        for name, (pos, vel) in vals.items():
            pb.resetJointState(self.body, self.j[name], pos, vel, physicsClientId=c)
        sp = self._ship_targets(ship)
        for idx, (pos, vel) in zip(self._ship_idx, sp):
            pb.resetJointState(self.body, idx, pos, vel, physicsClientId=c)
        self.act.reset(efforts)
        self.u_cmd = np.zeros(5) if efforts is None else np.asarray(efforts, dtype=float).copy()
        self.rope_tension = T
        if self.hold:
            self.set_hold(False)
        self.hold = False

    _ship_targets = staticmethod(ship_joint_targets)  # plant_server/structure.py

    # ------------------------------------------------------------ stepping
    @property
    def braked(self) -> bool:
        return self.hold

    def brake(self) -> None:
        self.set_hold(True)

    def _release_brakes(self) -> None:
        self.set_hold(False)

    def set_hold(self, on: bool) -> None:
        """Safe hold: actuated joints braked at their current position, winch brake on, zero effort."""
        c = self.client
        idx = [self.j[n] for n in FORCE_JOINTS]
        if on and not self.hold:
            pos = [s[0] for s in pb.getJointStates(self.body, idx, physicsClientId=c)]
            sf = self.cfg["brake"]
            pb.setJointMotorControlArray(
                self.body,
                idx,
                pb.POSITION_CONTROL,
                targetPositions=pos,
                targetVelocities=[0.0] * 5,
                positionGains=[sf["hold_gain"]] * 5,
                velocityGains=[1.0] * 5,
                forces=[sf["hold_max_force"]] * 5,
                physicsClientId=c,
            )
            self.act.reset()
            self.u_cmd = np.zeros(5)
        elif not on and self.hold:
            pb.setJointMotorControlArray(self.body, idx, pb.VELOCITY_CONTROL, forces=[0.0] * 5, physicsClientId=c)
        self.hold = on

    def brake_efforts(self) -> np.ndarray:
        """Actuator efforts [τa, Fb, Fc, Fd, τw] (N, N m) equivalent to what the brakes carried in
        the last step (their motor forces less the rope's and belts' share): what the actuators
        must take over when the brakes release, i.e. the bumpless preset of the actuator lag."""
        idx = [self.j[n] for n in FORCE_JOINTS]
        m = np.array([s[3] for s in pb.getJointStates(self.body, idx, physicsClientId=self.client)])
        m[0] = -m[0] / self.N
        return m - self._rope_terms

    def step(self) -> None:
        c, body = self.client, self.body
        sv = self.cfg["servo"]
        ship = ShipSample(*self._ship_blocks.at_step(self.steps))
        sp = self._ship_targets(ship)
        pb.setJointMotorControlArray(
            body,
            self._ship_idx,
            pb.POSITION_CONTROL,
            targetPositions=[x[0] for x in sp],
            targetVelocities=[x[1] for x in sp],
            positionGains=[sv["position_gain"]] * 6,
            velocityGains=[sv["velocity_gain"]] * 6,
            forces=[sv["max_force"]] * 6,
            physicsClientId=c,
        )
        js = pb.getJointStates(body, self._read_idx, physicsClientId=c)
        (th0, th0d), _, _, (d3, d3d), (thw, thwd), _, _, (th1, th1d), (th2, th2d), (th5, th5d), (l8, l8d) = [
            (x[0], x[1]) for x in js[:11]
        ]
        belt = [k * (n * thw - x[0]) + cdamp * (n * thwd - x[1]) for (_, n, k, cdamp), x in zip(self.spin, js[11:])]
        roll, pitch = ship.pos[3], ship.pos[4]
        th5_t, th5_td = self.fall_angle_and_rate(th0, th1, th2, roll, pitch, th0d, th1d, th2d, ship.vel[3], ship.vel[4])
        pb.setJointMotorControl2(
            body,
            self.j["theta5"],
            pb.POSITION_CONTROL,
            targetPosition=th5_t,
            targetVelocity=th5_td,
            positionGain=sv["position_gain"],
            velocityGain=sv["velocity_gain"],
            force=sv["max_force"],
            physicsClientId=c,
        )
        if self.steps % self._relin_every == 0:
            self._relinearise(th2, d3)
        lc, Ft, Fd = self.rope_lc(th2, d3, th5)
        rw, r2 = self.geo.r_w, self.geo.r_2
        s = l8 - (rw * thw - lc)
        sd = l8d - rw * thwd + Ft * th2d + Fd * d3d + r2 * th5d
        T = max(0.0, self.k_rope * s + self.c_rope * sd)
        self.rope_tension = T
        if self.hold:
            f = np.zeros(5)
        elif self.ideal_actuators:
            f = self.u_cmd.copy()
        else:
            f = self.act.step(self.u_cmd, self.dt)
        self.f_applied = f
        winch_belt = -sum(n * b for (_, n, _k, _c), b in zip(self.spin, belt))
        self._rope_terms = np.array([0.0, 0.0, 0.0, -T * Fd, T * rw + winch_belt])
        forces = [-self.N * f[0], f[1], f[2], f[3] - T * Fd, f[4] + T * rw + winch_belt, -T, -T * Ft, *belt]
        if self.hold:
            # brakes (position motors set in set_hold) hold the five actuated joints
            pb.setJointMotorControlArray(
                body, self._force_idx[5:], pb.TORQUE_CONTROL, forces=forces[5:], physicsClientId=c
            )
        else:
            pb.setJointMotorControlArray(body, self._force_idx, pb.TORQUE_CONTROL, forces=forces, physicsClientId=c)
        # cancel the weight of the (in the paper massless) lever and universal-joint links
        fall = pb.getLinkState(body, self.link["uj1"], physicsClientId=c)[4]
        pb.applyExternalForce(
            body, self.link["lever"], [0.0, 0.0, 3 * TINY_MASS * self.g], list(fall), pb.WORLD_FRAME, physicsClientId=c
        )
        fw = None
        if self.pulse.active(self.t):
            fw = self.deck_rotation() @ np.asarray(self.pulse.force_deck)
        if self.wind is not None:
            self.wind_force = self.wind.force(self.t)  # world axes, held over the wind's own step
            fw = self.wind_force if fw is None else fw + self.wind_force
        if fw is not None:
            where = pb.getLinkState(body, self.link["payload"], physicsClientId=c)[0]
            pb.applyExternalForce(
                body, self.link["payload"], fw.tolist(), list(where), pb.WORLD_FRAME, physicsClientId=c
            )
        pb.stepSimulation(physicsClientId=c)
        self.steps += 1
        self._t = self.steps * self.dt

    # ------------------------------------------------------------ read-out
    def deck_pose(self) -> tuple[np.ndarray, np.ndarray]:
        ls = pb.getLinkState(self.body, self.link["deck"], computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(ls[4]), np.array(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)

    def deck_rotation(self) -> np.ndarray:
        return self.deck_pose()[1]

    def state(self) -> TwinState:
        c = self.client
        js = pb.getJointStates(self.body, self._state_idx, physicsClientId=c)
        n = len(self.dof_names)  # a locked hook joint is a fixed joint: it reads 0
        q = np.array([s[0] for s in js[:n]])
        qd = np.array([s[1] for s in js[:n]])
        ship = self.ship.sample(self.t)
        pw = np.array(
            pb.getLinkState(self.body, self.link["payload"], computeForwardKinematics=True, physicsClientId=c)[4]
        )
        o, R = self.deck_pose()
        return PlantState(
            self.t,
            q,
            qd,
            self.f_applied.copy(),
            ship.pos,
            ship.vel,
            ship.acc,
            R.T @ (pw - o),
            pw,
            self.rope_tension,
            js[n][0],
            self.act.saturated(),
            self.pulse.active(self.t),
            self.hold,
            self.wind_force.copy(),
        )

    def loop_errors(self) -> list[float]:
        """Distance (m) between each cylinder rod end and its pin."""
        c = self.client
        out = []
        for rod, _cog, link, pin in self.loops:
            rs = pb.getLinkState(self.body, self.link[rod], computeForwardKinematics=True, physicsClientId=c)
            ls = pb.getLinkState(self.body, self.link[link], computeForwardKinematics=True, physicsClientId=c)
            R = np.array(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            out.append(float(np.linalg.norm(np.array(rs[4]) - (np.array(ls[4]) + R @ pin))))
        return out

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.client)
        except pb.error:
            pass
