"""The 7-DOF stack on the kbc9 model: every plumb angle is a sway target (θ6, θ7 of a plumb rope and
θ9 = θ10 = 0), 9-row [smc] gains (configs/controller-kbc9.toml, chosen for --model kbc9), the desired
payload below the hook by l11, and a clear error for gains of the wrong size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kbc_config import ConfigError
from rt_controller.config import controller_config_path, load_controller_config
from rt_controller.models import create_model
from rt_controller.stack import AntiSwayStack, Measurement
from rt_controller.trajectory_modifier import TrajectoryModifier

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def model():
    return create_model("kbc9", dynamics="compiled")


def test_the_kbc9_controller_file_is_chosen_and_checked():
    assert controller_config_path("kbc9").name == "controller-kbc9.toml"
    assert controller_config_path("kbc7").name == "controller.toml"
    cfg = load_controller_config(model="kbc9")
    assert all(len(v) == 9 for v in cfg["smc"].values() if isinstance(v, list))
    assert cfg["smc"]["k_alpha"][5:] == [0.0] * 4  # the pendulum rows are unactuated
    with pytest.raises(ConfigError, match=r"\[smc\]: 7 rows of gains, the kbc9 model has 9 joints"):
        load_controller_config("controller.toml", model="kbc9")
    with pytest.raises(ConfigError, match="same number of rows"):
        load_controller_config(overrides={"smc": {"lambda": [1.0] * 9}})


def test_the_kbc9_controller_file_is_controller_toml_but_for_the_gains():
    """controller-kbc9.toml is a copy of controller.toml with 9-row [smc] gains and the 9-DOF paper's
    stack's [ninedof] table: every other table (loop, modifier, supervisor, stack, ...) must follow
    controller.toml's, or kbc9 runs drift from kbc7's."""
    kbc9, kbc7 = load_controller_config(model="kbc9"), load_controller_config(model="kbc7")
    assert set(kbc9) == set(kbc7) and kbc9["ninedof"] is not None and kbc7["ninedof"] is None
    for table in sorted(k for k in kbc7 if k not in ("smc", "ninedof") and not k.startswith("_")):  # _path: the file
        assert kbc9[table] == kbc7[table], table
    # the gains of the actuated rows are Table 8's, but for kβ: 4x (ours; smc.py, design-notes §14); the
    # boundary layers sized as kbc7's (loop rates 10 /s and 50 /s, design-notes §15-§16) on kbc9's M and kβ
    same = lambda cfg: {k: v[:5] for k, v in cfg["smc"].items() if k in ("lambda", "k_alpha")}
    assert same(kbc9) == same(kbc7)
    assert kbc9["smc"]["k_beta"][:5] == [4.0 * v for v in kbc7["smc"]["k_beta"][:5]]
    assert kbc9["smc"]["phi_beta"][:5] == pytest.approx([50.0 / k for k in kbc9["smc"]["k_beta"][:5]])
    model = create_model("kbc9")
    M = np.diag(model.M_a(model.initial_q(), np.zeros(model.n_dof))[0])
    k_alpha = kbc9["smc"]["k_alpha"][:5]
    assert kbc9["smc"]["phi_alpha"][:5] == pytest.approx([10.0 * M[i] / k_alpha[i] for i in range(5)], rel=0.03)


def test_the_modifier_emits_every_plumb_angle():
    cfg = load_controller_config()["modifier"]
    xd = np.array([1.0, 2.0, 3.0, 4.0])
    plumb = (1.5, 0.02, 0.0, 0.0)
    for mode in ("static", "selftune"):
        out = TrajectoryModifier.from_config(cfg, mode).modify(xd, 0.01, -0.02, plumb)
        assert out.shape == (8,) and tuple(out[4:]) == plumb
    rest = (math.pi / 2, 0.0, 0.0, 0.0)
    off = TrajectoryModifier.from_config(cfg, "off").modify(xd, 0.01, -0.02, plumb, sway_rest=rest)
    assert tuple(off) == (1.0, 2.0, 3.0, 4.0, *rest)
    # kbc7's call (two plumb angles, default rest) is unchanged
    assert TrajectoryModifier.from_config(cfg, "off").modify(xd, 0.0, 0.0).tolist() == [1, 2, 3, 4, math.pi / 2, 0]


@pytest.mark.parametrize("modifier", ["off", "selftune"])
def test_the_stack_steps_the_kbc9_crane(model, modifier):
    cfg = load_controller_config(model="kbc9")
    stack = AntiSwayStack(model, cfg, modifier, scale=0.0)
    q = model.initial_q()
    m = Measurement(0.0, q, np.zeros(9), model.holding_efforts(q), 0.0, 0.0, 0.0, 0.0)  # level deck
    out = stack.step(m, 0.01)
    assert out.efforts.shape == (5,) and np.all(np.isfinite(out.efforts))
    assert out.q_d.shape == (9,)
    want = model.sway_rest  # level deck: the plumb rope is the deck vertical too
    assert stack.ref is not None and np.allclose(stack.ref.x[5:9], want, atol=1e-9)
    assert np.allclose(model.plumb_sway(q[model.arm]), want, atol=1e-9)
    # the desired payload hangs l8 + l11 below the desired tip
    assert out.payload_desired[2] == pytest.approx(out.x_d[2] - out.x_d[3] - model.p.l11, abs=1e-12)
    assert out.payload_desired[2] == pytest.approx(model.payload(q)[2], abs=1e-9)


def test_the_smcs_correction_is_bounded_by_k_beta(model):
    """Eq. (90) as printed (rt_controller/smc.py): with the crane at rest on its holding efforts and
    the jib 0.2 m short of its setpoint, s1 is far outside its boundary layer, u1 = kα, u̇1 = 0, and
    the jib's command departs from the holding effort by kβ exactly, not by kα: kβ, not kα, is the
    largest steady correction the SMC makes. The slew and the other strokes are not asked to move."""
    from rt_controller.smc import SlidingModeController, SmcGains

    cfg = load_controller_config(model="kbc9")
    g = SmcGains.from_config(cfg["smc"], model)
    smc = SlidingModeController(model, g)
    q = model.initial_q()
    hold = model.holding_efforts(q)
    qd = q.copy()
    qd[2] += 0.2
    z = np.zeros(model.n_dof)
    out = smc.step(q, z, hold, (qd, z, z, z), 0.0, 0.0, 0.0, 0.0)
    assert out.s1[2] == pytest.approx(-g.lam[2] * 0.2)
    assert out.efforts[2] - hold[2] == pytest.approx(g.k_beta[2], rel=1e-6)
    assert g.k_alpha[2] > 2 * g.k_beta[2]  # the bound is kβ's, whatever kα
    others = [0, 1, 3, 4]
    assert out.efforts[others] == pytest.approx(hold[others], rel=1e-3, abs=50.0)
