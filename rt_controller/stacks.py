"""The anti-sway stacks behind one interface, by name ([stack] kind in configs/controller*.toml):

- "7dof": the 7-DOF paper's stack (rt_controller/stack.py, AntiSwayStack);
- "9dof": the 9-DOF paper's stack with the operator's rate input (rt_controller/ninedof_stack.py).

A stack is built from (model, config, modifier mode, trajectory scale) and steps with
``step(measurement, dt, delay_periods, period_s) -> StackOutput``; ``started``, ``resuming``,
``events``, ``mode`` and ``ref`` are what the controller and the loop read. Not real-time safe to
build (compiled code is loaded).
"""

from __future__ import annotations

from typing import Protocol

from .config import stack_kind
from .models.base import CraneModel
from .ninedof_stack import NineDofStack
from .stack import AntiSwayStack, Measurement, StackOutput


class Stack(Protocol):
    started: bool
    resuming: bool
    events: list

    @property
    def mode(self) -> str: ...

    def operator_input(self, rate, age_s: float, enable: bool, press: int, frame: int, tip_override: float) -> None: ...

    def operator_state(self) -> tuple[int, bool]: ...

    def set_saturation(self, sat) -> None: ...

    def step(self, m: Measurement, dt: float, delay_periods: int = 0, period_s: float | None = None) -> StackOutput: ...


STACKS: dict[str, type] = {"7dof": AntiSwayStack, "9dof": NineDofStack}


def create_stack(model: CraneModel, cfg: dict, modifier: str | None = None, scale: float | None = None) -> Stack:
    """The stack the config names, for ``model``."""
    return STACKS[stack_kind(cfg)](model, cfg, modifier, scale)
