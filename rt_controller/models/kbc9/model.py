"""The controller's model of the 9-DOF crane (9-DOF paper, ../shared/seeds/001_5b125b843d9ad4a2.txt):
the 7-DOF model (models/kbc7/model.py) on the 9-DOF frames and equations of motion (kinematics.py,
dynamics.py here), behind the CraneModel contract.

q = [θ0, d1, d2, d3, θw, θ6, θ7, θ9, θ10]; efforts u = [τa, Fb, Fc, Fd, τw] (the 7-DOF eq. (61)).
The arm, App. B and the cable length are the 7-DOF crane's (inherited); what differs is below the tip.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..compiled import source_bytes
from ..kbc7 import kinematics as k7
from ..kbc7.model import Kbc7Model
from ..kbc7.params import CraneParams, with_payload_mass
from . import dynamics as dy
from . import kinematics as kin
from .params import load_crane9


class Kbc9Model(Kbc7Model):
    """Kinematics (numeric, DH form) and dynamics (compiled CasADi) of the 9-DOF crane."""

    name = "kbc9"
    dof_names = ("theta0", "d1", "d2", "d3", "theta_w", "theta6", "theta7", "theta9", "theta10")
    sway = slice(5, 9)
    sway_rest = (math.pi / 2, 0.0, 0.0, 0.0)
    chain = dy.KBC9

    def __init__(self, params: CraneParams, dynamics: str = "compiled", cache_dir: Path | None = None) -> None:
        super().__init__(params, dynamics, cache_dir)
        self.payload_below_hook = params.l11

    @classmethod
    def from_config(cls, path: str | Path | None = None, payload_mass_kg: float | None = None, **kw) -> Kbc9Model:
        """From a crane file (default: the packaged crane/kbc9.toml, or an override); ``payload_mass_kg``
        replaces the file's payload mass (None: the file's)."""
        return cls(with_payload_mass(load_crane9(path), payload_mass_kg), **kw)

    # ------------------------------------------------------------- kinematics
    def derived(self, q, roll=0.0, pitch=0.0) -> dict:
        _, d = kin.joint_parameters(self.p, np.asarray(q, dtype=float), roll, pitch, kin.NUM)
        return d

    def frames(self, q, roll=0.0, pitch=0.0) -> dict:
        T, _ = kin.frames_dh(self.p, np.asarray(q, dtype=float), roll, pitch)
        return T

    def payload(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Payload (frame 12) in the deck frame."""
        return self.frames(q, roll, pitch)["12"][:3, 3]

    def hook(self, q, roll=0.0, pitch=0.0) -> np.ndarray:
        """Hook (frame 9, the end of the hoist rope) in the deck frame."""
        return self.frames(q, roll, pitch)["9"][:3, 3]

    def initial_q(self) -> np.ndarray:
        """The crane file's start (9-DOF paper 3.1.1: θ0 = 0, d1 = 1.25, d2 = 0.5, d3 = 0, l8 = 1.5 m,
        hanging straight) with θw from l8 (7-DOF eq. (8), App. C)."""
        i = self.p.initial
        q = np.array([i["theta0"], i["d1"], i["d2"], i["d3"], 0.0, i["theta6"], i["theta7"], i["theta9"], i["theta10"]])
        q[4] = self.winch_angle(q, i["l8"])
        return q

    def plumb_sway(self, x, roll=0.0, pitch=0.0, up=None):
        """θ6, θ7 of a rope hanging plumb from the tip of x (kbc7's), and θ9 = θ10 = 0: the payload link
        then continues the plumb rope."""
        th = super().plumb_sway(x, roll, pitch, up)
        return np.array([th[0], th[1], 0.0, 0.0])

    def code_digest(self) -> list:
        return [
            *super().code_digest(),
            source_bytes(kin.__file__),
            source_bytes(dy.__file__),
            source_bytes(k7.__file__),
            source_bytes(__file__),
        ]

    # ------------------------------------------------------------- inspection
    def inspect(self, q, qd, roll=0.0, pitch=0.0) -> dict:
        """kbc7's inspection (tip, payload, θ1, θ2, θ5, l_c, l8, M, a, holding efforts) and the hook."""
        out = super().inspect(q, qd, roll, pitch)
        out["hook"] = self.hook(q, roll, pitch).tolist()
        out["l11"] = self.p.l11
        return out

    def initial_report(self) -> dict:
        q = self.initial_q()
        rep = super().initial_report()
        rep["hook"] = self.hook(q).tolist()
        return rep
