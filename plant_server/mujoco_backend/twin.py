# pyright: reportAttributeAccessIssue=false
"""The MuJoCo backend: the 7-DOF (kbc7) or 9-DOF (kbc9) crane + ship twin, one step at a time (no
sockets, no clocks).

A PlantBackend (plant_server/backend.py); settings in configs/engines/mujoco.toml; the model
is mjcf.py's, built from the same crane file and the same body list (plant_server/structure.py)
as the pybullet twin, with the same coordinates and signs. kbc9: the hook, its universal joint θ9,
θ10 and the sling l11 to the payload (structure.hook_structure; locked: welded, a single pendulum).
The scenario's wind (plant_server/wind.py) and force pulse act on the payload through xfrc_applied.

Per physics step (default 1 kHz):
  1. the ship chain's six joints follow the ship motion through equality constraints whose
     target the twin writes every step (nothing is teleported, the crane feels the ship's
     accelerations through the joints). A soft MuJoCo constraint with d = d0 = dwidth obeys
     a + B v + K (q − c) = (1 − d) a_u with B = 2/timeconst, K = 1/(timeconst·dampratio)²
     (MuJoCo docs, Modeling > Solver parameters); the target c = ρ + (B ρ̇ + ρ̈)/K makes
     q = ρ(t) its solution, so the chain tracks the prescribed motion without the lag a plain
     position target would leave (2·timeconst); ρ̇ is taken half a step back (semi-implicit
     Euler's velocity is the half step's), which leaves ~1e-8 m of tracking error;
  2. the fall-angle lever follows θ5 = π/2 − θ1 − θ2 + θ5b (7-DOF paper eqs. (43)-(49)) the
     same way, as a tendon equality on L = θ5 + θ1 + θ2 − g0 θ0 (θ5b linearised in θ0 every
     block, g0 = ∂θ5b/∂θ0): MuJoCo closes the θ1, θ2 dependence itself, and the constraint's
     reaction reaches θ1, θ2 (and g0 of it θ0) as the lever torque does through ∂θ5/∂q in the
     controller's Lagrangian, and as pybullet's servo reaction on the extension does;
  The targets of 1. and 2. are computed once per 10-step block from exact samples at the
  block's ends and quintic Hermite in between (ship_motion.BlockSeries), the actuator lag of 3.
  per block in closed form: what is left per step is a few array writes and mj_step.
  3. the actuator model (plant_server/actuators.py: lag, deadzone, saturation) turns the held
     command into applied efforts, written to the five motors' ctrl (−N·τa on the slew joint,
     eq. (55), by the motor's gear);
  4. the hoist rope is the pybullet twin's elastic, slack-capable element, here a MuJoCo fixed
     tendon: its length s = l8 − r_w θw + F_θ2 θ2 + F_d3 d3 + r2 θ5 − s0 is the rope's stretch
     (l8 − (r_w θw − l_c), App. C routing linearised at [rope] relinearise_hz like pybullet's);
     a spring k with a dead band below zero stretch and damping c (switched off while slack)
     give T = k s + c ṡ; MuJoCo applies −T ∂s/∂q, i.e. −T on l8, +T r_w on the winch,
     −T ∂l_c/∂(θ2, d3) on the crane joints and −T r2 on the lever (which cancels the hanging
     payload's torque on it: what pybullet's servo carries and passes to the extension);
  5. mj_step integrates; the cylinder loops are connect constraints, the sheaves are geared to
     the winch by joint equalities (φ_i = (r_w/r_i) θw, eq. (12)), the end stops are joint
     limits (d1, d2, d3, and l8: the hook two-blocks at the rope's shortest, as pybullet's), the
     brakes are joint equalities switched on at the braked position.

Constraints are MuJoCo's soft ones (configs/engines/mujoco.toml: d = 0.9999, timeconst 2 ms):
steady residuals are nm; a row's impedance is relative to its own joint's inertia, so a load
applied suddenly through a loop (a brake on the rod of a 20 t boom) is carried ~98% in the
first step and fully after a few (tests/test_mujoco_twin.py, brakes and accelerations).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import mujoco
import numpy as np

from kbc_config import fail, load, resolve

from ..actuators import SATURATION_FRACTION, Actuators
from ..backend import PlantBackend, PlantSetup, PlantState
from ..ship_motion import BlockSeries, ShipSample
from ..structure import (
    SHIP_FROM_IMU,
    SHIP_SIGNS,
    TwinInputs,
    crane_structure,
    dependent_joints,
    fall_angle_and_rate,
    hanging_mass,
)
from .mjcf import ACTUATED, SHEAVES, SHIP_JOINTS, to_mjcf

_SOLREF, _SOLIMP = ("vec", 2), ("vec", 5)
ENGINE_SCHEMA = {
    "physics": {
        "rate_hz": "float",
        "integrator": ("enum", ("Euler", "implicitfast", "implicit", "RK4")),
        "solver": ("enum", ("Newton", "CG", "PGS")),
        "iterations": "int",
        "tolerance": "float",
        "stop_margin_m": "float",
    },
    "constraints": {
        f"{k}_{p}": kind
        for k in ("loop", "gear", "drive", "brake", "limit")
        for p, kind in (("solref", _SOLREF), ("solimp", _SOLIMP))
    },
    "rope": {"stiffness_n_per_m": "float", "damping_ratio": "float", "relinearise_hz": "float"},
    "viewer": {"sync_hz": "float"},
}
"""configs/engines/mujoco.toml."""
BLOCK = 10
"""Steps per block of precomputed ship targets and actuator outputs (one 100 Hz control period)."""


def load_engine_file(path: str | Path | None = None) -> dict:
    p = resolve(path or "engines/mujoco.toml")
    cfg = load(p, ENGINE_SCHEMA)
    dt = 1.0 / cfg["physics"]["rate_hz"]
    for key, (tc, zeta) in ((k, v) for k, v in cfg["constraints"].items() if k.endswith("solref")):
        if not (tc >= 2 * dt * (1 - 1e-9) and zeta > 0):
            raise fail(
                p,
                "constraints",
                key,
                f"expected [timeconst >= 2 steps ({2 * dt:g} s), dampratio > 0] "
                f"(MuJoCo's refsafe would silently raise a shorter timeconst), got {[tc, zeta]}",
            )
    for key, imp in ((k, v) for k, v in cfg["constraints"].items() if k.endswith("solimp")):
        if not (0 < imp[0] < 1 and 0 < imp[1] < 1 and imp[2] > 0 and 0 <= imp[3] <= 1 and imp[4] >= 1):
            raise fail(
                p,
                "constraints",
                key,
                f"expected [d0, dwidth in (0, 1), width > 0, midpoint in [0, 1], power >= 1], got {list(imp)}",
            )
    if cfg["physics"]["iterations"] < 1:
        raise fail(p, "physics", "iterations", f"expected at least 1, got {cfg['physics']['iterations']}")
    return cfg


class MujocoTwin(TwinInputs, PlantBackend):
    """The 7-DOF or 9-DOF crane on a six-joint ship chain in MuJoCo (module docstring)."""

    engine = "mujoco"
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
        """``ideal_actuators``: apply commanded efforts unchanged (no lag, deadzone, saturation), for
        cross-checking the multibody physics; ``gui``: MuJoCo's passive viewer (needs a display).
        Not real-time safe."""
        if model not in self.models:
            raise ValueError(f"the mujoco backend builds {', '.join(self.models)}, not {model!r}")
        geo, ine = self._take_inputs(model, setup, crane_file, load_engine_file(engine_file), ideal_actuators)
        ph = self.cfg["physics"]
        self.dt = 1.0 / ph["rate_hz"]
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
        self._relin_every = max(1, round(ph["rate_hz"] / rope["relinearise_hz"]))
        mgn = ph["stop_margin_m"]
        self.stops = {k: (lo - mgn, hi + mgn) for k, (lo, hi) in self.crane["strokes"].items()}
        links, joints = crane_structure(
            geo, ine, self.ship.mounting, self.pert.mass_scale, self.stops, model, self.lock_hook
        )
        q0 = self.initial_q()
        self._relinearise_at(self.geo.jib_angle(q0[2]), q0[3])
        coef = {"l8": 1.0, "theta_w": -geo["r_w"], "theta2": self._Ft, "d3": self._Fd, "theta5": geo["r_2"]}
        rope_el = {"k": self.k_rope, "c": self.c_rope, "rest": self._rest, "coef": coef}
        self.mjcf = to_mjcf(
            links,
            joints,
            geo,
            self.N,
            self.cfg,
            rope_el,
            {k: self.stops[k] for k in ("d1", "d2", "d3", "l8")},
            self.g,
            name=model,
            gui=gui,
        )
        self.m = mujoco.MjModel.from_xml_string(self.mjcf)
        self.d = mujoco.MjData(self.m)
        m = self.m
        eid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, n)
        bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        self.qadr = {m.joint(i).name: int(m.jnt_qposadr[i]) for i in range(m.njnt)}
        self.vadr = {m.joint(i).name: int(m.jnt_dofadr[i]) for i in range(m.njnt)}
        present = [n for n in self.dof_names if n in self.qadr]  # a locked hook has no θ9, θ10 joints
        self._q_idx = np.array([self.qadr[n] for n in present])
        self._v_idx = np.array([self.vadr[n] for n in present])
        self._locked_zeros = np.zeros(len(self.dof_names) - len(present))  # they read 0 (the last rows)
        self._act_q = np.array([self.qadr[n] for n in ACTUATED])
        self._act_v = np.array([self.vadr[n] for n in ACTUATED])
        self._gear = m.actuator_gear[:, 0].copy()
        a = self.qadr
        self._a_th0, self._a_th1, self._a_th2 = a["theta0"], a["theta1"], a["theta2"]
        self._a_d3, self._a_th5 = a["d3"], a["theta5"]
        self._v_th0, self._v_th1, self._v_th2 = self.vadr["theta0"], self.vadr["theta1"], self.vadr["theta2"]
        self._eq_ship = np.array([eid(f"drive_{j}") for j in SHIP_JOINTS])
        self._eq_lever = eid("drive_lever")
        self._eq_brake = np.array([eid(f"brake_{j}") for j in ACTUATED])
        self._eq_loops = [eid("loop_boom"), eid("loop_jib")]
        self._ship_from = np.array(SHIP_FROM_IMU)
        self._ship_sign = np.array(SHIP_SIGNS)
        self._ship_sign_col = self._ship_sign[:, None]
        tc, zeta = self.cfg["constraints"]["drive_solref"]
        self._B, self._K = 2.0 / tc, 1.0 / (tc * zeta) ** 2  # effective damping and stiffness (d0 = dwidth)
        self.rope_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, "rope")
        adr = m.tendon_adr[self.rope_id]
        self._wrap = {m.joint(int(m.wrap_objid[adr + i])).name: adr + i for i in range(m.tendon_num[self.rope_id])}
        self._body_payload, self._body_deck = bid("payload"), bid("deck")
        self._site = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("rod_b_end", "pin_b", "rod_c_end", "pin_c")
        }
        self._spin = [(self.qadr[j], self.vadr[j], geo["r_w"] / geo[r]) for j, r in SHEAVES]
        self._n_block = BLOCK
        self._ship_blocks = BlockSeries(self.ship, self.dt, BLOCK)
        first = int(self._eq_ship[0])
        assert np.array_equal([*self._eq_ship, self._eq_lever], np.arange(first, first + 7))
        self._eq_col = m.eq_data[first : first + 7, 0]  # a view: the ship's six drive targets and the lever's
        self._E = np.zeros((7, 6))  # block-end data (value, rate, acceleration) x 2
        Hp, Hv, Ha = self._ship_blocks.H
        # c = ρ + (B ρ̇(t − Δt/2) + ρ̈)/K at the block's steps: semi-implicit Euler's velocity is the
        # half step's (q_{k+1} = q_k + Δt v_{k+1}), so its target is ρ̇ half a step back; with ρ̇(t) the
        # chain lagged by ρ̈/(2K) (~2e-6 m at sea state 6)
        self._Hc = Hp + (self._B * (Hv - 0.5 * self.dt * Ha) + Ha) / self._K
        lever = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, "lever")
        la = m.tendon_adr[lever]
        self._wrap_lever_th0 = next(
            la + i for i in range(m.tendon_num[lever]) if m.joint(int(m.wrap_objid[la + i])).name == "theta0"
        )
        self._decay_pow = np.exp(-np.outer(np.arange(1, BLOCK + 1), self.act.b) * self.dt)  # (BLOCK, 5)
        self._eqd = m.eq_data  # views: written in place every step
        self._ctrl = self.d.ctrl
        self._qpos, self._qvel = self.d.qpos, self.d.qvel
        self._xfrc = self.d.xfrc_applied
        self._ten_length = self.d.ten_length
        self._steps_per_sync = max(1, round(ph["rate_hz"] / self.cfg["viewer"]["sync_hz"]))
        self._t = 0.0
        self.steps = 0
        self._relin_at = -1  # the step whose state the rope was last re-linearised at
        self.u_cmd = np.zeros(5)
        self.hold = False
        self._T = 0.0
        self._rest_used = self._rest
        self.f_applied = self._zeros = np.zeros(5)
        self._taut = True
        self._pulse_on = False
        self.wind_force = np.zeros(3)
        self.viewer = None
        if gui:
            self._open_viewer()
        self.reset()

    # ------------------------------------------------------------ geometry helpers (as the pybullet twin)
    fall_angle_and_rate = staticmethod(fall_angle_and_rate)

    def fall_angle(self, th0: float, th1: float, th2: float, roll: float, pitch: float) -> float:
        return fall_angle_and_rate(th0, th1, th2, roll, pitch)[0]

    def dependent(self, q: np.ndarray, roll: float = 0.0, pitch: float = 0.0) -> dict:
        return dependent_joints(self.geo, q, roll, pitch)

    def rope_F(self, th2: float, d3: float) -> float:
        """Smooth part of the rope length: l_c = F(θ2, d3) + r2·θ5 (θ1 cancels in the routing)."""
        return self.geo.rope_length(0.0, th2, d3, 0.0)

    def _relinearise_at(self, th2: float, d3: float) -> None:
        """Tangent of F at (θ2, d3): the tendon's coefficients on θ2, d3 and its rest length s0 such that
        tendon length − s0 = l8 − (r_w θw − l_c) with l_c = F0 + F_θ2 (θ2 − θ2₀) + F_d3 (d3 − d3₀) + r2 θ5."""
        h = 1e-6  # forward differences (3 routings, not pybullet's 5): |F''| h/2 < 1e-6 of F', ~0.01 N m of load
        F0 = self.rope_F(th2, d3)
        self._Ft = (self.rope_F(th2 + h, d3) - F0) / h
        self._Fd = (self.rope_F(th2, d3 + h) - F0) / h
        self._rest = -(F0 - self._Ft * th2 - self._Fd * d3)

    def _relinearise(self) -> None:
        self._relin_at = self.steps
        q = self._qpos
        self._relinearise_at(float(q[self._a_th2]), float(q[self._a_d3]))
        m = self.m
        m.wrap_prm[self._wrap["theta2"]] = self._Ft
        m.wrap_prm[self._wrap["d3"]] = self._Fd
        m.tendon_lengthspring[self.rope_id, 1] = self._rest

    def rope_lc(self) -> float:
        """l_c now, from the current linearisation (as the tendon sees it)."""
        q = self._qpos
        return -self._rest + self._Ft * q[self._a_th2] + self._Fd * q[self._a_d3] + self.geo.r_2 * q[self._a_th5]

    # ------------------------------------------------------------ set-up
    @property
    def t(self) -> float:
        return self._t

    def initial_q(self) -> np.ndarray:
        """Section 4.5's configuration; θw from l8 = r_w θw − l_c (eq. (8)) with the plant's own rope routing."""
        init = self.crane["initial"]
        q = np.array([init["theta0"], init["d1"], init["d2"], init["d3"], 0.0, init["theta6"], init["theta7"]])
        if self.model == "kbc9":  # locked: the joint is welded at 0
            q = np.append(q, [0.0, 0.0] if self.lock_hook else [init["theta9"], init["theta10"]])
        dep = self.dependent(q)
        lc = self.geo.rope_length(dep["theta1"], dep["theta2"], q[3], dep["theta5"])
        q[4] = (init["l8"] + lc) / self.geo.r_w
        return q

    def reset(
        self, q=None, qd=None, efforts=None, rope_tension: float | None = None, rope_tension_rate: float = 0.0
    ) -> None:
        """Place the twin at model coordinates q (default: initial_q()) with rates qd, ship at t = 0.

        Dependent joints (θ1, θ2, cylinder barrels, lever, sheaves) and their rates come from the
        plant's geometry; the rope is pre-stretched to carry ``rope_tension`` (default: the
        weight it carries: payload, and hook for kbc9), so a still crane starts in equilibrium.
        Brakes off; the wind back at t = 0. kbc9 with the hook locked: θ9, θ10 stay 0.
        """
        q = self.initial_q() if q is None else np.asarray(q, dtype=float)
        qd = np.zeros(len(self.dof_names)) if qd is None else np.asarray(qd, dtype=float)
        m, d = self.m, self.d
        mujoco.mj_resetData(m, d)
        self._t, self.steps = 0.0, 0
        self._relin_at = -1
        ship = self.ship.sample(0.0)
        roll, pitch = ship.pos[3], ship.pos[4]
        dep = self.dependent(q, roll, pitch)
        h = 1e-6
        dq = self.dependent(q + h * qd, roll, pitch)
        dm = self.dependent(q - h * qd, roll, pitch)
        rate = {k: (dq[k] - dm[k]) / (2 * h) for k in dep}
        self._relinearise_at(dep["theta2"], q[3])
        m.wrap_prm[self._wrap["theta2"]] = self._Ft
        m.wrap_prm[self._wrap["d3"]] = self._Fd
        m.tendon_lengthspring[self.rope_id, 1] = self._rest
        T = self.m_hanging * self.g if rope_tension is None else rope_tension
        lc = -self._rest + self._Ft * dep["theta2"] + self._Fd * q[3] + self.geo.r_2 * dep["theta5"]
        sd0 = rope_tension_rate / self.k_rope  # the stretch rate that gives the tension its rate (T = k s + c ṡ)
        l8 = self.geo.r_w * q[4] - lc + (T - self.c_rope * sd0) / self.k_rope
        lcd = self._Ft * rate["theta2"] + self._Fd * qd[3] + self.geo.r_2 * rate["theta5"]
        l8d = self.geo.r_w * qd[4] - lcd + sd0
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
        for qa, va, n in self._spin:
            d.qpos[qa], d.qvel[va] = n * q[4], n * qd[4]
        for name, (pos, vel) in vals.items():
            d.qpos[self.qadr[name]], d.qvel[self.vadr[name]] = pos, vel
        p = ship.pos[self._ship_from] * self._ship_sign
        v = ship.vel[self._ship_from] * self._ship_sign
        for name, pos, vel in zip(SHIP_JOINTS, p, v):
            d.qpos[self.qadr[name]], d.qvel[self.vadr[name]] = pos, vel
        d.eq_active[self._eq_brake] = 0
        m.tendon_damping[self.rope_id] = self.c_rope
        self._taut = True
        self._xfrc[:] = 0.0
        self._pulse_on = False
        self.act.reset(efforts)
        self.u_cmd = np.zeros(5) if efforts is None else np.asarray(efforts, dtype=float).copy()
        self.f_applied = np.zeros(5)
        self._act_j = BLOCK  # recomputed at the next step
        self._sat = None
        self._ship_block()  # constraint targets of step 0, already in place for mj_forward
        self._eq_col[:] = self._targets[0]
        self._ctrl[:] = 0.0
        self.rope_tension = T
        self.hold = False
        mujoco.mj_forward(m, d)

    def _open_viewer(self) -> None:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ValueError(
                "--gui: MuJoCo's viewer needs a display (DISPLAY or WAYLAND_DISPLAY is not set); "
                "run without --gui, or under X11/Wayland (e.g. xvfb-run)"
            )
        try:
            import mujoco.viewer

            self.viewer = mujoco.viewer.launch_passive(self.m, self.d, show_left_ui=False, show_right_ui=False)
        except Exception as exc:  # GLFW/OpenGL failures come in several types
            raise ValueError(f"--gui: MuJoCo's viewer could not open ({type(exc).__name__}: {exc})") from None

    # ------------------------------------------------------------ stepping
    @property
    def braked(self) -> bool:
        return self.hold

    def brake(self) -> None:
        self.set_hold(True)

    def _release_brakes(self) -> None:
        self.set_hold(False)

    def command(self, u) -> None:
        """Hold actuator command u (protocol actuator order, N or N m) until the next call."""
        self.u_cmd = np.asarray(u, dtype=float).copy()
        self._act_j = BLOCK

    def set_hold(self, on: bool) -> None:
        """Safe hold: actuated joints braked at their current position, winch brake on, zero effort."""
        self._act_j, self._sat = BLOCK, None
        if on and not self.hold:
            self._eqd[self._eq_brake, 0] = self._qpos[self._act_q]
            self.d.eq_active[self._eq_brake] = 1
            self.act.reset()
            self.u_cmd = np.zeros(5)
            self._ctrl[:] = 0.0
            mujoco.mj_forward(self.m, self.d)  # the brakes' forces now (brake_efforts before a step)
        elif not on and self.hold:
            self.d.eq_active[self._eq_brake] = 0
        self.hold = on

    def brake_efforts(self) -> np.ndarray:
        """Actuator efforts [τa, Fb, Fc, Fd, τw] (N, N m) equivalent to what the brakes carried in the
        last step: each brake row's generalized force over its motor's gear (the rope and the sheave
        gears act through their own elements with the brakes on as off). The bumpless preset."""
        d = self.d
        out = np.zeros(5)
        if not self.hold:
            return out
        n = d.nefc
        J = d.efc_J[: n * self.m.nv].reshape(n, self.m.nv)  # jacobian="dense" (mjcf.py)
        for r in np.nonzero(d.efc_type[:n] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)[0]:
            k = np.nonzero(self._eq_brake == d.efc_id[r])[0]
            if k.size:
                i = int(k[0])
                out[i] = d.efc_force[r] * J[r, self._act_v[i]]
        return out / self._gear

    @staticmethod
    def _lever_ref(r, p, rd, pd, rdd, pdd, s0, c0) -> tuple[float, float, float]:
        """θ5b = asin(x), x = sin r cos p cos θ0 + sin p sin θ0 (eq. (49) with eq. (42)), and its first
        and second time derivatives at fixed θ0 (θ0's share is in the lever tendon)."""
        sr, cr, sp, cp = math.sin(r), math.cos(r), math.sin(p), math.cos(p)
        x = sr * cp * c0 + sp * s0
        xr, xp = cr * cp * c0, -sr * sp * c0 + cp * s0
        xd = xr * rd + xp * pd
        xdd = xr * rdd + xp * pdd - sr * cp * c0 * rd * rd - 2 * cr * sp * c0 * rd * pd - x * pd * pd
        sq = math.sqrt(max(1e-12, 1.0 - x * x))
        return math.asin(max(-1.0, min(1.0, x))), xd / sq, xdd / sq + x * xd * xd / sq**3

    def _ship_block(self) -> None:
        """Constraint targets for the next BLOCK steps (module docstring, 1. and 2.).

        Ship chain joint i follows ρ_i(t) (the IMU motion, chain order and signs), target
        c = ρ + (B ρ̇ + ρ̈)/K. The lever tendon L = θ5 + θ1 + θ2 − g0 θ0 follows ρ = π/2 +
        θ5b(θ0*, roll, pitch) − g0 θ0*: θ5b linearised in θ0 about its value now (θ0*; g0 =
        ∂θ5b/∂θ0; θ0 moves ≲ 1 mrad in a block, the second-order error is below 1e-7 rad).
        Both are evaluated exactly at the block's ends and Hermite-interpolated in between
        (ship_motion.BlockSeries; c is linear in ρ, ρ̇, ρ̈, so one matrix gives c at every step)."""
        start, end = self._ship_blocks.ends(self.steps)
        th0 = self._qpos.item(self._a_th0)
        s0, c0 = math.sin(th0), math.cos(th0)
        E = self._E  # rows: IMU DOFs (surge .. yaw), then the lever
        for col, (pos, vel, acc) in ((0, start), (3, end)):
            E[:6, col], E[:6, col + 1], E[:6, col + 2] = pos, vel, acc
            E[6, col : col + 3] = self._lever_ref(
                pos.item(3), pos.item(4), vel.item(3), vel.item(4), acc.item(3), acc.item(4), s0, c0
            )
        r, p = start[0].item(3), start[0].item(4)
        x = math.sin(r) * math.cos(p) * c0 + math.sin(p) * s0
        g0 = (-math.sin(r) * math.cos(p) * s0 + math.sin(p) * c0) / math.sqrt(max(1e-12, 1.0 - x * x))
        E[6, 0] += math.pi / 2 - g0 * th0
        E[6, 3] += math.pi / 2 - g0 * th0
        c = (E * self._ship_blocks.scale) @ self._Hc  # (7, BLOCK)
        c[:6] = c[self._ship_from] * self._ship_sign_col  # IMU DOFs -> ship chain joints
        self._targets = c.T.copy()  # (BLOCK, 7)
        self.m.wrap_prm[self._wrap_lever_th0] = -g0
        self._ship_at = {self.steps: start, self.steps + BLOCK: end}  # exact samples, for state()
        self._ship_j = 0

    def _act_block(self) -> None:
        """Actuator lag states and outputs for the next BLOCK steps on the command held: the lag's
        exact zero-order-hold solution u + (x0 − u) e^{−b j Δt}, the deadzone and saturation by
        Actuators.output() itself (as Actuators.step would give them step by step)."""
        a, u = self.act, self.u_cmd
        x0 = a.lag_state
        self._act_x = u + (x0 - u) * self._decay_pow
        a.lag_state = self._act_x
        self._act_f = a.output()
        a.lag_state = x0
        # Actuators.saturated(), per step of the block
        self._act_sat: list[bool] = (np.abs(self._act_x) >= SATURATION_FRACTION * a.saturation).any(axis=1).tolist()
        self._act_j = 0

    def prepare(self) -> None:
        """The ship block's constraint targets and the rope's re-linearisation, when the next step
        needs them: both read only the state now (θ0, θ2, d3 and the ship's time), not the command."""
        if self._ship_j >= BLOCK:
            self._ship_block()
        k = self.steps
        if k % self._relin_every == 0 and self._relin_at != k:
            self._relinearise()

    def step(self) -> None:
        m, d = self.m, self.d
        k = self.steps
        self.prepare()  # done already if the server prepared this step: then a no-op
        self._eq_col[:] = self._targets[self._ship_j]
        self._ship_j += 1
        taut = self._ten_length.item(self.rope_id) > self._rest  # last step's length: damping only while taut
        if taut != self._taut:
            m.tendon_damping[self.rope_id] = self.c_rope if taut else 0.0
            self._taut = taut
        if self.hold:
            f, self._sat = self._zeros, None
        elif self.ideal_actuators:
            f, self._sat = self.u_cmd, None
        else:
            j = self._act_j
            if j >= BLOCK:
                self._act_block()
                j = 0
            f, self._sat = self._act_f[j], self._act_sat[j]
            self.act.lag_state = self._act_x[j]
            self._act_j = j + 1
        self.f_applied = f
        self._ctrl[:] = f
        on = self._t >= self.pulse.start_s and self.pulse.active(self._t)
        if self.wind is not None:
            self.wind_force = self.wind.force(self._t)  # world axes, held over the wind's own step
            f = self.wind_force
            if on:
                f = f + d.xmat[self._body_deck].reshape(3, 3) @ self.pulse.force_deck
            self._xfrc[self._body_payload, :3] = f
        elif on:
            self._xfrc[self._body_payload, :3] = d.xmat[self._body_deck].reshape(3, 3) @ self.pulse.force_deck
        elif self._pulse_on:
            self._xfrc[self._body_payload, :3] = 0.0
        self._pulse_on = on
        self._rest_used = self._rest
        mujoco.mj_step(m, d)
        self._T = None
        self.steps = k + 1
        self._t = self.steps * self.dt
        if self.viewer is not None and self.steps % self._steps_per_sync == 0 and self.viewer.is_running():
            self.viewer.sync()

    @property
    def rope_tension(self) -> float:
        """T = k s + c ṡ of the last step (zero while slack), s the tendon's stretch."""
        if self._T is None:
            d = self.d
            s = d.ten_length.item(self.rope_id) - self._rest_used
            self._T = max(0.0, self.k_rope * s + self.c_rope * d.ten_velocity.item(self.rope_id)) if s > 0 else 0.0
        return self._T

    @rope_tension.setter
    def rope_tension(self, value: float) -> None:
        self._T = value

    # ------------------------------------------------------------ read-out
    def _kinematics(self) -> None:
        """Body poses of the current qpos (after mj_step they are the step's start)."""
        mujoco.mj_kinematics(self.m, self.d)

    def deck_pose(self) -> tuple[np.ndarray, np.ndarray]:
        self._kinematics()
        return self.d.xpos[self._body_deck].copy(), self.d.xmat[self._body_deck].reshape(3, 3).copy()

    def deck_rotation(self) -> np.ndarray:
        return self.deck_pose()[1]

    def state(self) -> PlantState:
        d = self.d
        self._kinematics()
        q = d.qpos[self._q_idx]
        qd = d.qvel[self._v_idx]
        if self._locked_zeros.size:
            q, qd = np.concatenate([q, self._locked_zeros]), np.concatenate([qd, self._locked_zeros])
        at = self._ship_at.get(self.steps)  # the block ends' exact samples (BlockSampler, ~1e-12)
        ship = self.ship.sample(self.t) if at is None else ShipSample(*at)
        pw = d.xpos[self._body_payload].copy()
        o, R = d.xpos[self._body_deck], d.xmat[self._body_deck].reshape(3, 3)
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
            float(d.qpos[self.qadr["l8"]]),
            self.act.saturated() if self._sat is None else self._sat,
            self.pulse.active(self.t),
            self.hold,
            self.wind_force.copy(),
        )

    def loop_errors(self) -> list[float]:
        """Distance (m) between each cylinder rod end and its pin."""
        self._kinematics()
        x = self.d.site_xpos
        s = self._site
        return [
            float(np.linalg.norm(x[s["rod_b_end"]] - x[s["pin_b"]])),
            float(np.linalg.norm(x[s["rod_c_end"]] - x[s["pin_c"]])),
        ]

    def close(self) -> None:
        if self.viewer is not None:
            try:
                self.viewer.close()
            except Exception:
                pass
            self.viewer = None
