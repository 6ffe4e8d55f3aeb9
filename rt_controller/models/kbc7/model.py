"""The controller's model of the 7-DOF crane (7-DOF paper, ../shared/seeds/000_b9ee4bbc174662ee.txt):
kinematics (kinematics.py, DH and dual quaternions) and equations of motion (dynamics.py,
compiled CasADi) behind the CraneModel contract (rt_controller/models/base.py).

q = [θ0, d1, d2, d3, θw, θ6, θ7] (eq. (62)); efforts u = [τa, Fb, Fc, Fd, τw] (eq. (61)).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..base import CraneModel
from ..compiled import source_bytes
from . import kinematics as kin
from .dynamics import KBC7, Chain, Dynamics, cached_library, generalized_forces
from .params import CraneParams, load_crane, with_payload_mass


class Kbc7Model(CraneModel):
    """Kinematics (numeric, DH form) and dynamics (compiled CasADi) of the 7-DOF crane."""

    name = "kbc7"
    dof_names = ("theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7")
    actuator_names = ("tau_a", "F_b", "F_c", "F_d", "tau_w")
    arm = slice(0, 4)
    winch = 4
    sway = slice(5, 7)
    sway_rest = (math.pi / 2, 0.0)
    chain: Chain = KBC7  # what the compiled equations of motion are built from (dynamics.py)

    def __init__(self, params: CraneParams, dynamics: str = "compiled", cache_dir: Path | None = None) -> None:
        """``dynamics``: "compiled" (build and cache C if needed), "interpreted", or "auto"
        (compiled if already cached, else interpreted: for one-off tools). Not real-time safe."""
        self.p = params
        if dynamics == "auto":
            dynamics = "compiled" if cached_library(params, cache_dir, self.chain).exists() else "interpreted"
        self.dyn = Dynamics.create(params, compiled=(dynamics == "compiled"), cache_dir=cache_dir, chain=self.chain)
        self.compiled = self.dyn.compiled

    @classmethod
    def from_config(cls, path: str | Path | None = None, payload_mass_kg: float | None = None, **kw) -> Kbc7Model:
        """From a crane file (default: the packaged crane/kbc7.toml, or an override); ``payload_mass_kg``
        replaces the file's payload mass (None: the file's)."""
        return cls(with_payload_mass(load_crane(path), payload_mass_kg), **kw)

    # ------------------------------------------------------------- parameters
    @property
    def params(self) -> CraneParams:
        return self.p

    @property
    def saturation(self) -> np.ndarray:
        return np.array(self.p.act_saturation)

    @property
    def actuator_b(self) -> np.ndarray:
        return np.array(self.p.act_b)

    @property
    def strokes(self) -> dict[str, tuple[float, float]]:
        return dict(self.p.strokes)

    @property
    def gravity(self) -> float:
        return self.p.g

    @property
    def winch_radius(self) -> float:
        return self.p.r_w

    # ------------------------------------------------------------- kinematics
    def derived(self, q, roll=0.0, pitch=0.0) -> dict:
        """θ1, θ2, θb*, θc*, θ5 (rad), l_c and its parts, l8 (m) at configuration q."""
        _, d = kin.joint_parameters(self.p, np.asarray(q, dtype=float), roll, pitch, kin.NUM)
        return d

    def frames(self, q, roll=0.0, pitch=0.0) -> dict:
        T, _ = kin.frames_dh(self.p, np.asarray(q, dtype=float), roll, pitch)
        return T

    def tip(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Crane tip (frame 6) in the deck frame, closed form eqs. (81)-(83)."""
        d = self.derived(q, roll, pitch)
        return kin.tip_closed_form(self.p, q[0], d["theta1"], d["theta2"], d["theta5"], q[3])

    def payload(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        return self.frames(q, roll, pitch)["9"][:3, 3]

    def initial_q(self) -> np.ndarray:
        """Section 4.5 initial configuration with θw from l8 (eq. (8), App. C)."""
        i = self.p.initial
        q = np.array([i["theta0"], i["d1"], i["d2"], i["d3"], 0.0, i["theta6"], i["theta7"]])
        q[4] = self.winch_angle(q, i["l8"])
        return q

    def winch_angle(self, q, l8, roll=0.0, pitch=0.0) -> float:
        d = self.derived(q, roll, pitch)
        return kin.winch_angle_for(self.p, l8, d["l_c"])

    def feedback(self, q, roll=0.0, pitch=0.0):
        return self.dyn.kin7(q, roll, pitch)

    def tip_jacobian(self, x, roll=0.0, pitch=0.0):
        return self.dyn.tip(x, roll, pitch)

    def frame6_rotation(self, x, roll=0.0, pitch=0.0) -> np.ndarray:
        return self.dyn.frame6_rotation(x, roll, pitch)

    def plumb_sway(self, x, roll=0.0, pitch=0.0, up=None):
        """θ6, θ7 of a rope from the tip of x along the world vertical (``up`` None: compiled, eqs.
        (67)-(70)) or along a given up direction (deck frame; kinematics.plumb_sway_angles)."""
        if up is None:
            return self.dyn.plumb_sway(x, roll, pitch)
        return kin.plumb_sway_angles(self.dyn.frame6_rotation(x, roll, pitch), roll, pitch, up=up)

    def tip_function(self):
        """CasADi function (x = [θ0, d1, d2, d3], rp = [roll, pitch]) -> (tip (3), ∂tip/∂x (3×4), l_c):
        eqs. (81)-(83), App. B and C, for code generation (the compiled Gauss-Newton step)."""
        import casadi as ca

        xs, rp = ca.SX.sym("x", 4), ca.SX.sym("rp", 2)
        p = self.p
        ang = kin.intermediate_angles(p, xs[1], xs[2], kin.SYM)
        th5 = kin.fall_angle(xs[0], ang["theta1"], ang["theta2"], rp[0], rp[1], kin.SYM)
        tip = kin.tip_closed_form(p, xs[0], ang["theta1"], ang["theta2"], th5, xs[3], kin.SYM)
        l_c = kin.cable_length(p, ang["theta2"], th5, xs[3], kin.SYM)["l_c"]
        return ca.Function("tipJ", [xs, rp], [tip, ca.jacobian(tip, xs), l_c])

    def code_digest(self) -> list:
        """What determines generated code of this model: parameters and the source files."""
        return [self.p.digest_items(), source_bytes(kin.__file__), source_bytes(__file__)]

    # ------------------------------------------------------------- dynamics
    def M_a(self, q, qd, roll=0.0, pitch=0.0):
        return self.dyn.M_a(q, qd, roll, pitch)

    def full(self, q, qd, qdd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        return self.dyn.full(q, qd, qdd, roll, pitch, roll_rate, pitch_rate)

    def smc_terms(self, q, qd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        return self.dyn.smc_terms(q, qd, roll, pitch, roll_rate, pitch_rate)

    def generalized_forces(self, u) -> np.ndarray:
        """F of eq. (55) from u = [τa, Fb, Fc, Fd, τw] (eq. (61)): the slew joint sees −N τa."""
        return generalized_forces(self.p, u, self.n_dof)

    def efforts_from_generalized(self, F) -> np.ndarray:
        return np.array([-F[0] / self.p.N, F[1], F[2], F[3], F[4]])

    def qdd(self, q, qd, u, roll=0.0, pitch=0.0) -> np.ndarray:
        """Joint accelerations for actuator efforts u = [τa, Fb, Fc, Fd, τw] (eqs. (55)-(56))."""
        return self.dyn.qdd(q, qd, self.generalized_forces(u), roll, pitch)

    def holding_efforts(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Actuator efforts [τa, Fb, Fc, Fd, τw] that hold q still (a at q̇ = 0); sway rows ignored."""
        _, a = self.M_a(q, np.zeros(self.n_dof), roll, pitch)
        return np.array([-a[0] / self.p.N, a[1], a[2], a[3], a[4]])

    # ------------------------------------------------------------- inspection
    def inspect(self, q, qd, roll=0.0, pitch=0.0) -> dict:
        """tip, payload (deck frame, m), θ1, θ2, θ5 (rad), l_c, l8 (m), M, a, holding efforts."""
        d = self.derived(q, roll, pitch)
        M, a = self.M_a(q, qd, roll, pitch)
        return {
            "q": np.asarray(q, float).tolist(),
            "qd": np.asarray(qd, float).tolist(),
            "roll": roll,
            "pitch": pitch,
            "tip": self.tip(q, roll, pitch).tolist(),
            "payload": self.payload(q, roll, pitch).tolist(),
            "theta1": d["theta1"],
            "theta2": d["theta2"],
            "theta5": d["theta5"],
            "l_c": d["l_c"],
            "l8": d["l8"],
            "M": M.tolist(),
            "a": a.tolist(),
            "holding_efforts": self.holding_efforts(q, roll, pitch).tolist(),
            "compiled": self.compiled,
        }

    def initial_report(self) -> dict:
        q = self.initial_q()
        return {
            "model": self.name,
            "dof_names": list(self.dof_names),
            "q": q.tolist(),
            "tip": self.tip(q).tolist(),
            "payload": self.payload(q).tolist(),
            "l8": self.derived(q)["l8"],
        }
