"""[loop] swing_fault_rad: a rope or sling angle measured that far from hanging is a fault (STOP, the
plant's safe hold), before the plant's state can go non-finite; and the runs that end so are
counted as failed, not as results."""

from __future__ import annotations

import math

import numpy as np
import pytest
from recorded_states import recorded_states

from rt_controller.config import load_controller_config, with_stack
from rt_controller.controller import AntiSwayController
from rt_controller.models import create_model
from runner.lockstep import RunSpec

pytestmark = pytest.mark.unit

PERIOD = 0.01


@pytest.fixture(scope="module")
def kbc7():
    return create_model("kbc7", None, dynamics="compiled")


def _states(model, scenario: str, engine: str = "mujoco", seconds: float = 0.5):
    return recorded_states(RunSpec(scenario, duration_s=seconds, engine=engine, model=model.name), model)


def _swung(st, idx: int, by: float):
    q = list(st.q)
    q[idx] += by
    return st._replace(q=tuple(q))


def _hanging(c, st):
    """The rope's (and sling's) angles hanging along the plumb line at the state's arm and deck tilt."""
    m = c.adapter.measurement(st)
    return c.model.plumb_sway(np.asarray(m.q)[c.model.arm], m.roll, m.pitch)


def test_a_swing_beyond_the_limit_is_a_fault_and_below_it_is_not(kbc7):
    states = _states(kbc7, "s1-nominal")
    cfg = load_controller_config(None, {}, model="kbc7")
    limit = cfg["loop"]["swing_fault_rad"]
    assert limit == 0.8
    idx = np.arange(kbc7.n_dof)[kbc7.sway]
    for j, i in enumerate(idx):
        c = AntiSwayController(kbc7, cfg, "selftune", None)
        c.set_limits(-kbc7.saturation, kbc7.saturation)
        c.begin(resuming=False)
        for st in states[:20]:
            assert c.update(st, PERIOD).fault is None
        st = states[20]
        hanging = _hanging(c, st)[j]
        assert abs(st.q[i] - hanging) < 0.1
        near = c.update(_swung(st, i, hanging + limit - 0.1 - st.q[i]), PERIOD)
        assert near.fault is None and near.out is not None
        st = states[21]
        far = c.update(_swung(st, i, _hanging(c, st)[j] - (limit + 0.05) - st.q[i]), PERIOD)
        assert far.fault is not None and far.fault.kind == "swing" and "from hanging" in far.fault.detail
        assert far.out is None and np.all(np.isfinite(far.efforts))
    off = AntiSwayController(kbc7, load_controller_config(None, {"loop": {"swing_fault_rad": 0.0}}, model="kbc7"))
    off.set_limits(-kbc7.saturation, kbc7.saturation)
    off.begin(resuming=False)
    for st in states[:20]:
        off.update(st, PERIOD)
    assert off.update(_swung(states[20], kbc7.dof_names.index("theta7"), 1.0), PERIOD).fault is None  # 0: off


def test_a_bad_limit_names_file_key_and_expectation():
    from kbc_config import ConfigError

    with pytest.raises(ConfigError, match=r"loop.*swing_fault_rad.*>= 0"):
        load_controller_config(None, {"loop": {"swing_fault_rad": -0.1}}, model="kbc7")


def test_the_kbc9_sling_is_watched_too():
    model = create_model("kbc9", None, dynamics="compiled")
    names = list(model.dof_names[model.sway])
    assert names == ["theta6", "theta7", "theta9", "theta10"], names  # the rope's and the sling's angles
    states = _states(model, "kbc9-automated", seconds=0.3)
    cfg = with_stack(load_controller_config(None, {}, model="kbc9"), "9dof")
    c = AntiSwayController(model, cfg, "selftune", None)
    c.set_limits(-model.saturation, model.saturation)
    c.begin(resuming=False)
    for st in states[:10]:
        assert c.update(st, PERIOD).fault is None
    i = model.dof_names.index("theta9")
    far = c.update(_swung(states[10], i, math.pi / 3), PERIOD)
    assert far.fault is not None and far.fault.kind == "swing"
