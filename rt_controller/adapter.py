"""STATE -> Measurement: what the stack is told about the plant, for one crane model.

The one place where wire fields (protocol/SPEC.md section 3.3) become the stack's inputs;
the two-process controller and the in-process runner both use it, so they feed the stack
the same numbers. Pure and real-time safe (numpy arrays from tuples, one model call while
braked).
"""

from __future__ import annotations

import numpy as np

import protocol as proto

from .models.base import CraneModel
from .stack import Measurement


class StateAdapter:
    """Maps a decoded ``protocol.State`` to a ``Measurement`` for ``model``."""

    def __init__(self, model: CraneModel) -> None:
        self.model = model

    def measurement(self, st: proto.State) -> Measurement:
        """IMU roll, pitch, yaw and their rates; the translational acceleration in world axes
        (x = sway, y = −surge, z = heave: SPEC.md section 2, 9-DOF eq. (19)). While the plant's
        brakes are on (SAFE_HOLD), the brakes and not the actuators carry the load, and the plant
        hands that load to its actuators on release: the SMC's actuator-state error (eq. (95)) is
        then taken against the model's holding efforts, so the first command is not a jolt."""
        q = np.array(st.q)
        f = np.array(st.f_applied)
        imu = st.imu
        if st.flags & proto.StateFlag.SAFE_HOLD:
            f = self.model.holding_efforts(q, imu.rpy[0], imu.rpy[1])
        return Measurement(
            st.t,
            q,
            np.array(st.qd),
            f,
            imu.rpy[0],
            imu.rpy[1],
            imu.rpy_rate[0],
            imu.rpy_rate[1],
            imu.rpy[2],
            (imu.acc[1], -imu.acc[0], imu.acc[2]),
            imu.pos,
        )

    def at_rest(self, t: float, q=None) -> Measurement:
        """A still crane at ``q`` (default: the initial configuration) on a level deck, holding."""
        q = self.model.initial_q() if q is None else np.asarray(q, dtype=float)
        return Measurement(t, q, np.zeros(self.model.n_dof), self.model.holding_efforts(q), 0.0, 0.0, 0.0, 0.0)
