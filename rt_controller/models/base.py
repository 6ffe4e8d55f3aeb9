"""The controller's crane-model contract: what generic code (loop, adapter, stack, logging) may ask.

One subclass per crane, registered in ``rt_controller.models.MODELS`` under the protocol's
model name (``kbc7``, ``kbc9``). Sizes and names come from here: no generic module
spells a joint count or index. Real-time safety: ``M_a``, ``full``, ``feedback``,
``tip_jacobian``, ``frame6_rotation``, ``plumb_sway`` and ``holding_efforts`` evaluate
compiled code with preallocated buffers (safe in the loop); construction compiles or
loads the compiled library (not real-time safe). SI units, deck frame.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..linalg import solve


class CraneModel(ABC):
    """Kinematics and equations of motion M(q) q̈ + a(q, q̇) = F of one crane (the controller's own)."""

    #: protocol model name (protocol.MODELS key)
    name: str
    #: joint coordinate names, STATE order (SPEC.md section 2)
    dof_names: tuple[str, ...]
    #: actuator effort names, COMMAND order (protocol.ACTUATORS)
    actuator_names: tuple[str, ...]
    #: indices in q of the optimizer's setpoint variables (slew, boom, jib, extension)
    arm: slice
    #: index in q of the winch angle
    winch: int
    #: indices in q of the unactuated pendulum coordinates, and their hanging-at-rest values on a level deck
    sway: slice
    sway_rest: tuple[float, ...]
    #: True if the equations of motion run as compiled C (False: CasADi's interpreter)
    compiled: bool
    #: rigid length from the end of the hoist rope (l8) to the payload (m): kbc7 0 (the payload on the
    #: rope), kbc9 l11 (hook, then the sling); a payload hanging still is l8 + this below the tip
    payload_below_hook: float = 0.0

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    @property
    def n_act(self) -> int:
        return len(self.actuator_names)

    # ----------------------------------------------------------- parameters the stack needs
    @property
    @abstractmethod
    def params(self) -> Any:
        """The crane's parameters (the model's own typed object)."""

    @property
    @abstractmethod
    def saturation(self) -> np.ndarray:
        """Actuator effort limits (n_act), symmetric, N or N m."""

    @property
    @abstractmethod
    def actuator_b(self) -> np.ndarray:
        """Actuator lag constants b_i (n_act), 1/s."""

    @property
    @abstractmethod
    def strokes(self) -> dict[str, tuple[float, float]]:
        """Usable strokes (min, max) by coordinate name (m)."""

    @property
    @abstractmethod
    def gravity(self) -> float:
        """g, m/s^2."""

    @property
    @abstractmethod
    def winch_radius(self) -> float:
        """Drum radius r_w (m): l8 changes by r_w per rad of winch angle."""

    # ----------------------------------------------------------- states
    @abstractmethod
    def initial_q(self) -> np.ndarray:
        """The crane file's initial configuration (n_dof), with the winch angle from its l8."""

    @abstractmethod
    def winch_angle(self, q, l8: float, roll: float = 0.0, pitch: float = 0.0) -> float:
        """The winch angle (rad) that gives cable length ``l8`` (m) at the other coordinates of q."""

    @abstractmethod
    def holding_efforts(self, q, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
        """Actuator efforts (n_act) that hold q still (a at q̇ = 0; pendulum rows ignored)."""

    @abstractmethod
    def generalized_forces(self, u) -> np.ndarray:
        """Generalized forces F (n_dof) of actuator efforts u (n_act)."""

    @abstractmethod
    def efforts_from_generalized(self, F) -> np.ndarray:
        """Actuator efforts (n_act) whose generalized forces are F's actuated rows."""

    # ----------------------------------------------------------- dynamics
    @abstractmethod
    def M_a(self, q, qd, roll: float = 0.0, pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Mass matrix M (n_dof × n_dof) and nonlinear vector a (n_dof)."""

    @abstractmethod
    def full(self, q, qd, qdd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        """(M, a, Ṁ, ȧ) at one state; q̈ enters ȧ only."""

    @abstractmethod
    def smc_terms(self, q, qd, roll=0.0, pitch=0.0, roll_rate=0.0, pitch_rate=0.0):
        """(M, a, Ṁ, ȧ0, ∂a/∂q̇) at one state, in one evaluation, before q̈ is known:
        ȧ = ȧ0 + (∂a/∂q̇) q̈ (the SMC's terms; real-time safe when compiled)."""

    def qdd(self, q, qd, u, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
        """Joint accelerations M⁻¹(F(u) − a) for actuator efforts u."""
        M, a = self.M_a(q, qd, roll, pitch)
        return solve(M, self.generalized_forces(u) - a)

    # ----------------------------------------------------------- kinematics the stack uses
    @abstractmethod
    def feedback(self, q, roll: float = 0.0, pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
        """(tip, payload) in the deck frame (m) and the cable length l8 (m) at configuration q."""

    @abstractmethod
    def tip_jacobian(self, x, roll: float = 0.0, pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
        """Tip (3) of the arm setpoints x = q[arm], its Jacobian (3 × len(x)) and the cable l_c (m)."""

    @abstractmethod
    def frame6_rotation(self, x, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
        """Rotation (3×3) of the tip frame at arm setpoints x, deck frame."""

    @abstractmethod
    def plumb_sway(self, x, roll: float = 0.0, pitch: float = 0.0, up=None):
        """Pendulum angles of a rope hanging from the tip of arm setpoints x along the world
        vertical (``up`` None) or along the unit vector ``up`` (deck frame)."""

    @abstractmethod
    def tip_function(self) -> Any:
        """CasADi Function (x, rp) -> (tip (3), ∂tip/∂x, l_c) of the arm setpoints x and rp = [roll, pitch],
        for code generation (the compiled Gauss-Newton step)."""

    @abstractmethod
    def code_digest(self) -> list:
        """Everything that determines this model's generated code (a cache key's parts)."""

    # ----------------------------------------------------------- inspection (crane-model)
    @abstractmethod
    def inspect(self, q, qd, roll: float = 0.0, pitch: float = 0.0) -> dict:
        """Everything ``crane-model --json`` prints at one state (JSON-serialisable, SI)."""

    @abstractmethod
    def initial_report(self) -> dict:
        """``crane-model --initial --json``: ``q`` and the tip and payload positions (deck frame, m)."""
