"""The plant backend contract: one physics engine's twin of one crane on a moving ship.

The server (plant_server/server.py, via plant_server/core.py) talks to a backend only
through this interface: reset to the initial condition, hold an actuator command, step the
physics, read the state and the ship's IMU, brake and release (bumpless: the actuators take
over the load the brakes carried), and the scenario's disturbances and parameter scaling
(``PlantSetup``, fixed at construction). Backends are registered in ``BACKENDS`` by engine
name and say which protocol models they build; tests/test_backend_contract.py runs one
contract suite over every registered backend.

A backend is built from the same configs as the controller's model (configs/crane/*.toml)
but never imports rt_controller: it is an independent twin, and the two are cross-checked.
Pure and clock-free: time is the number of physics steps taken. Not thread-safe.
Real-time safety: ``command``, ``step``, ``state``, ``brake``, ``release`` are called in the
plant's loop (no allocation beyond small arrays); construction and ``reset`` are not.
"""

from __future__ import annotations

import importlib.util
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .actuators import Actuators
from .ship_motion import LevelDeck, ShipMotion
from .wind import WindField


@dataclass(frozen=True)
class Perturbation:
    """Plant-only parameter changes (7-DOF paper Table 5): scale of every body's mass and inertia,
    and of the actuator time constants; ours: of the actuators' saturation (ACCEPT's limits follow)."""

    mass_scale: float = 1.0
    time_constant_scale: float = 1.0
    saturation_scale: float = 1.0


@dataclass(frozen=True)
class PayloadPulse:
    """A force on the payload, deck-frame components (N), for start <= t < start + duration."""

    force_deck: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_s: float = math.inf
    duration_s: float = 0.0

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s


@dataclass
class PlantSetup:
    """What a scenario asks of the plant (its [plant] table, resolved): the ship's motion, the
    parameter scaling and the disturbances; the payload's mass (None: the crane file's; the 9-DOF
    paper's heavy 1770 kg and light 450 kg payloads), the wind on it (plant_server/wind.py; None: no
    wind) and, for kbc9, the hook's universal joint locked (Table 4's single pendulum)."""

    ship: ShipMotion = field(default_factory=LevelDeck)
    perturbation: Perturbation = field(default_factory=Perturbation)
    pulse: PayloadPulse = field(default_factory=PayloadPulse)
    wind: WindField | None = None
    payload_mass_kg: float | None = None
    lock_hook: bool = False


@dataclass
class PlantState:
    """One reading of the plant (SI, deck frame unless named otherwise)."""

    t: float  # simulation time, s
    q: np.ndarray  # joint coordinates, protocol model order (SPEC.md section 2)
    qd: np.ndarray
    f_applied: np.ndarray  # actuator efforts applied (after lag, deadzone, saturation), protocol order
    ship_pos: np.ndarray  # at the IMU: surge, sway, heave (m), roll, pitch, yaw (rad)
    ship_vel: np.ndarray
    ship_acc: np.ndarray
    payload_deck: np.ndarray
    payload_world: np.ndarray
    rope_tension: float
    l8: float  # cable below the final sheave (m)
    saturated: bool  # some actuator at its saturation
    disturbance: bool  # the scenario's force pulse acts now (the wind, always on if any, is not flagged)
    hold: bool  # brakes on
    wind_force: np.ndarray = field(default_factory=lambda: np.zeros(3))  # on the payload, world axes (N)


class PlantBackend(ABC):
    """One engine's twin of one crane (see the module docstring for the contract)."""

    engine: str = ""  # registry key
    models: tuple[str, ...] = ()  # protocol models this backend builds
    model: str  # the one it built
    dof_names: tuple[str, ...]
    actuator_names: tuple[str, ...]
    dt: float  # physics step, s
    actuators: Actuators  # lag, deadzone, saturation (section 4.3): engine-independent

    # ----------------------------------------------------------- set-up (not real-time)
    @abstractmethod
    def initial_q(self) -> np.ndarray:
        """The crane file's initial configuration in protocol order (the winch angle from its l8)."""

    @abstractmethod
    def reset(self, q=None, qd=None, efforts=None) -> None:
        """Place the crane at ``q`` (default: initial_q()) at rest, ship at t = 0, time 0; brakes
        off; the actuators preset to ``efforts`` (default zero). The rope carries the payload."""

    @abstractmethod
    def close(self) -> None:
        """Release the engine's resources; the backend is unusable afterwards."""

    # ----------------------------------------------------------- the loop
    @property
    @abstractmethod
    def t(self) -> float:
        """Simulation time (s): physics steps taken × dt."""

    def command(self, u) -> None:
        """Hold actuator command u (protocol actuator order, N or N m) until the next call."""
        self.u_cmd = np.asarray(u, dtype=float).copy()

    @abstractmethod
    def step(self) -> None:
        """One physics step of ``dt`` on the command held (zero effort while braked)."""

    def prepare(self) -> None:
        """Optional: the next step's work that does not depend on the command, done now (between
        sending a STATE and its command arriving, off the control loop's critical path). Same
        inputs, same results as leaving it to ``step``; the default does nothing. Real-time safe."""
        return None

    def advance(self, seconds: float) -> None:
        """Whole physics steps for ``seconds`` (at least one)."""
        for _ in range(max(1, round(seconds / self.dt))):
            self.step()

    @abstractmethod
    def state(self) -> PlantState:
        """The state now."""

    @property
    @abstractmethod
    def braked(self) -> bool:
        """Brakes on (the safe hold's, or the server's stale-command brake)."""

    @abstractmethod
    def brake(self) -> None:
        """Brakes on: actuated joints held where they are, winch brake on, zero actuator effort."""

    @abstractmethod
    def brake_efforts(self) -> np.ndarray:
        """Actuator efforts equivalent to what the brakes carried in the last step."""

    @abstractmethod
    def _release_brakes(self) -> None:
        """Brakes off (the engine's part of ``release``)."""

    def release(self) -> None:
        """Brakes off, bumpless: the actuators' lag state is preset so that they apply what the
        brakes carried (not a jump to the next command: a sliding mode controller's output
        chatters between its limits, and presetting to a saturated command dropped the boom)."""
        if self.braked:
            self.actuators.preset_output(self.brake_efforts())
            self._release_brakes()

    def effort_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_min, u_max) the plant accepts (its actuators' saturation), for ACCEPT."""
        sat = np.asarray(self.actuators.saturation, dtype=float)
        return -sat, sat.copy()


BackendFactory = Callable[..., PlantBackend]

BACKENDS: dict[str, BackendFactory] = {}
"""Registered engines: name -> factory(model, setup, crane_file=None, engine_file=None, **engine options)."""


def register(name: str, factory: BackendFactory) -> None:
    BACKENDS[name] = factory


def create_backend(
    engine: str = "pybullet",
    model: str = "kbc7",
    setup: PlantSetup | None = None,
    crane_file: str | Path | None = None,
    engine_file: str | Path | None = None,
    **options,
) -> PlantBackend:
    """Build the twin of ``model`` on ``engine`` (not real-time safe: loads and builds the model)."""
    _load_builtin()
    if engine not in BACKENDS:
        raise ValueError(f"engine {engine!r}: not available (known: {', '.join(sorted(BACKENDS))})")
    return BACKENDS[engine](model, setup or PlantSetup(), crane_file=crane_file, engine_file=engine_file, **options)


def engines() -> list[str]:
    """Names of the engines that can be built here."""
    _load_builtin()
    return sorted(BACKENDS)


def _load_builtin() -> None:
    """Import the built-in backends (each registers itself; an engine whose package is missing is skipped)."""
    if "pybullet" not in BACKENDS:
        from . import pybullet_backend  # noqa: F401
    if "mujoco" not in BACKENDS and importlib.util.find_spec("mujoco") is not None:
        from . import mujoco_backend  # noqa: F401
