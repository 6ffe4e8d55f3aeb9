"""Crane config loading: every bad file fails naming file, key and expectation (issue 3 item 1)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from kbc_config import ConfigError
from rt_controller.models.kbc7.params import default_config_path, load_crane

pytestmark = pytest.mark.unit

SRC = default_config_path().read_text()


def write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "crane.toml"
    f.write_text(text)
    return f


def sub(pattern: str, repl: str) -> str:
    out, n = re.subn(pattern, repl, SRC, count=1, flags=re.M)
    assert n == 1, pattern
    return out


def test_default_file_loads_with_table7_values():
    p = load_crane(default_config_path())
    assert (p.l0, p.l1, p.l2, p.lb1_x, p.r_w) == (4.0, 4.0, 3.0, 0.8, 0.5)
    assert p.masses["payload"] == 1770.0 and p.masses["boom"] == 3000.0
    assert p.inertias["ext"] == (90.31, 520.00, 570.31)
    assert p.act_saturation == (50e3, 600e3, 200e3, 100e3, 50e3) and p.act_b == (10.0,) * 5
    assert p.N == 4.0 and p.J_a == 3.125
    with pytest.raises(Exception):
        p.geometry["l0"] = 5.0  # immutable


@pytest.mark.parametrize(
    "pattern,repl,expect",
    [
        (r"^l0 = 4\.0.*$", "", r"\[geometry\] l0: missing"),
        (r"^l0 = 4\.0", "l0 = 4.0\nl99 = 1.0", r"\[geometry\] l99: unknown key"),
        (r"^l1 = 4\.0", 'l1 = "four"', r"\[geometry\] l1: expected a finite number"),
        (r"^m_boom = 3000\.0", "m_boom = -3000.0", r"\[inertia\] m_boom: must be > 0"),
        (r"^I_jib = .*$", "I_jib = [1.0, 1.0, 5.0]", r"\[inertia\] I_jib: principal inertia .* not positive definite"),
        (r"^I_jib = .*$", "I_jib = [1.0, 1.0]", r"\[inertia\] I_jib: expected an array of 3"),
        (r"^d1 = \[0\.0, 2\.0\]", "d1 = [0.0, 2.5]", r"\[strokes\] d1: stroke .* arccos"),
        (r"^d2 = \[0\.0, 2\.0\]", "d2 = [2.0, 0.0]", r"\[strokes\] d2: expected \[min, max\]"),
        (r"^d3 = 0\.0(\s+#.*)?$", "d3 = 5.0", r"\[initial\] d3: 5.0 is outside the stroke"),
        (r"^\[environment\]", "[bogus]\nx = 1\n[environment]", r"\[bogus\]: unknown section"),
        (r"^b = \[.*$", "b = [10.0, 10.0, 10.0, 10.0, true]", r"\[actuators\] b: expected an array of 5"),
    ],
)
def test_bad_files_name_file_key_and_expectation(tmp_path, pattern, repl, expect):
    f = write(tmp_path, sub(pattern, repl))
    with pytest.raises(ConfigError) as ei:
        load_crane(f)
    msg = str(ei.value)
    assert str(f) in msg
    assert re.search(expect, msg), msg


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_crane(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_crane(write(tmp_path, "[geometry\nl0 = 1"))


def test_the_controller_can_be_told_the_payload():
    """A scenario's [controller] payload_mass_kg builds the controller's model with that payload (a
    load cell's reading; the 9-DOF automated run diverged on a 450 kg payload against the model's
    1770 kg): the mass replaced, the winch's holding torque scaled with the hanging weight, a bad
    value named, and the lockstep runner refusing a model that holds another load."""
    import numpy as np

    from rt_controller.config import load_scenario_control
    from rt_controller.models import create_model
    from runner import RunSpec, run_lockstep

    heavy = create_model("kbc7", None, dynamics="interpreted")
    light = create_model("kbc7", None, dynamics="interpreted", payload_mass_kg=450.0)
    assert heavy.params.masses["payload"] == 1770.0 and light.params.masses["payload"] == 450.0
    q = heavy.initial_q()
    winch = heavy.n_act - 1
    tw_h, tw_l = heavy.holding_efforts(q)[winch], light.holding_efforts(q)[winch]
    r_w, g = heavy.winch_radius, heavy.gravity
    assert abs(abs(tw_h - tw_l) - (1770.0 - 450.0) * g * r_w) < 0.02 * abs(tw_h - tw_l), (tw_h, tw_l)
    assert not np.allclose(heavy.holding_efforts(q)[:winch], light.holding_efforts(q)[:winch])
    with pytest.raises(ValueError, match="payload mass: expected > 0"):
        create_model("kbc7", None, dynamics="interpreted", payload_mass_kg=0.0)
    assert load_scenario_control("kbc9-wind-light").payload_mass_kg == 450.0
    assert load_scenario_control("kbc9-automated").payload_mass_kg is None
    with pytest.raises(ConfigError, match=r"kbc9-automated\.toml.*controller.*payload_mass_kg.*> 0"):
        load_scenario_control("kbc9-automated", {"controller": {"payload_mass_kg": -3.0}})
    spec = RunSpec(
        scenario="level-hold", duration_s=0.05, scenario_overrides={"controller": {"payload_mass_kg": 450.0}}
    )
    with pytest.raises(ValueError, match="holds a 1770.0 kg payload"):
        run_lockstep(spec, model=heavy)
