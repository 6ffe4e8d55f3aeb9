"""The SMC's law (eqs. (90)-(96), rt_controller/smc.py) in its two forms: numpy (the reference,
and the path without a C compiler) and generated C. They must agree on random states, inside and
outside both boundary layers, for the 7-DOF crane's size and the 9-DOF crane's; and the controller
must produce the same efforts either way."""

from __future__ import annotations

import numpy as np
import pytest

from rt_controller.config import controller_config_path, load_controller_config
from rt_controller.models.compiled import load_functions, source_hash
from rt_controller.smc import SlidingModeController, SmcGains, law, law_function

pytestmark = pytest.mark.unit

CFG = load_controller_config()


def _random_case(rng, n: int):
    A = rng.standard_normal((n, n))
    M = A @ A.T + n * np.eye(n)
    mat, vec_ = rng.standard_normal, rng.standard_normal
    terms = (M, vec_(n) * 1e3, mat((n, n)), vec_(n), mat((n, n)))
    vec = [rng.standard_normal(n) * s for s in (1.0, 0.1, 0.1, 1e3)]  # q̈, q, q̇, F_a
    ref = [rng.standard_normal(n) * s for s in (0.1, 0.1, 0.5, 1.0)]
    gains = (
        rng.uniform(0.5, 5, n),
        rng.uniform(1e3, 1e5, n),
        10 ** rng.uniform(-4, 4, n),  # Φα from a wide layer to a relay: both branches of sat and u̇1
        rng.uniform(1e3, 1e5, n),
        10 ** rng.uniform(-6, 4, n),
        rng.uniform(5, 20, n),
    )
    actuated = np.ones(n)
    actuated[n - 2 :] = 0.0
    return terms, vec, ref, gains, actuated


@pytest.mark.parametrize("n", [7, 9])
def test_compiled_and_numpy_law_agree(n):
    fns, so = load_functions({"law": law_function(n)}, f"smc_law{n}", source_hash([n], ["rt_controller/smc.py"]), True)
    if so is None:
        pytest.skip("no C compiler: the compiled form does not exist here")
    f = fns["law"]
    rng = np.random.default_rng(n)
    inside = 0
    for _ in range(300):
        terms, (qdd, q, qd, F_a), ref, gains, actuated = _random_case(rng, n)
        f.preset(13, np.column_stack(gains))
        f.preset(14, actuated)
        got = [x.ravel() for x in f(*terms, qdd, q, qd, F_a, *ref)]
        want = law(terms, qdd, q, qd, F_a, ref, gains, actuated)
        for g, w in zip(got, want):
            assert np.allclose(g, w, rtol=1e-12, atol=1e-9 * max(1.0, np.max(np.abs(w)))), g - w
        assert np.all(got[0][n - 2 :] == 0.0)  # the pendulum rows are not actuated
        inside += int(np.sum(np.abs(gains[2] * got[1]) < 1.0))
    assert 0 < inside < 300 * n  # both sides of s1's boundary layer were exercised


def test_the_controller_commands_the_same_efforts_compiled_or_not(crane_model):
    g = SmcGains.from_config(CFG["smc"], crane_model)
    c, p = SlidingModeController(crane_model, g), SlidingModeController(crane_model, g, compiled=False)
    if not c.compiled:
        pytest.skip("no C compiler: the compiled form does not exist here")
    assert not p.compiled
    rng = np.random.default_rng(3)
    q0 = crane_model.initial_q()
    for _ in range(50):
        q = q0 + 0.02 * rng.standard_normal(q0.size)
        qd = 0.05 * rng.standard_normal(q0.size)
        f = crane_model.holding_efforts(q) * rng.uniform(0.9, 1.1)
        ref = (q + 0.01 * rng.standard_normal(q.size), 0.5 * qd, 0.1 * qd, 0.01 * qd)
        rp = rng.uniform(-0.05, 0.05, 4)
        a, b = c.step(q, qd, f, ref, *rp), p.step(q, qd, f, ref, *rp)
        assert np.allclose(a.efforts, b.efforts, rtol=1e-10, atol=1e-6), a.efforts - b.efforts
        assert np.allclose(a.s2, b.s2, rtol=1e-10, atol=1e-12)


def test_the_boundary_layers_scale_with_the_loop_period(crane_model, tmp_path):
    """[smc] layer_period_s: Φα, Φβ are for that period and scale by it / T (the layers' loop rates a
    fixed share of the loop's); 0 keeps them; the compiled law takes the new layers (preset) as the
    numpy one does; a negative period is a config error naming the key."""
    assert CFG["smc"]["layer_period_s"] == 0.0  # shipped: fixed layers
    g = SmcGains.from_config({**CFG["smc"], "layer_period_s": 0.01}, crane_model)
    assert g.layer_period_s == 0.01
    k = g.at_period(0.001)
    assert np.allclose(k.phi_alpha, 10 * g.phi_alpha) and np.allclose(k.phi_beta, 10 * g.phi_beta)
    assert np.array_equal(k.k_alpha, g.k_alpha) and np.array_equal(k.lam, g.lam) and k.layer_period_s == 0.0
    assert g.at_period(0.01).phi_beta.tolist() == g.phi_beta.tolist()
    fixed = SmcGains.from_config({**CFG["smc"], "layer_period_s": 0.0}, crane_model)
    assert fixed.at_period(0.001) is fixed
    c, p = SlidingModeController(crane_model, g), SlidingModeController(crane_model, g, compiled=False)
    rng = np.random.default_rng(5)
    q0 = crane_model.initial_q()
    q, qd = q0 + 0.02 * rng.standard_normal(q0.size), 0.05 * rng.standard_normal(q0.size)
    f = crane_model.holding_efforts(q)
    ref = (q + 0.001 * rng.standard_normal(q.size), 0.5 * qd, 0.1 * qd, 0.01 * qd)
    out = {}
    for T in (0.01, 0.001):
        for s in (c, p):
            s.set_period(T)
        out[T] = [s.step(q, qd, f, ref, 0.0, 0.0, 0.0, 0.0).efforts for s in (c, p)]
        assert np.allclose(*out[T], rtol=1e-10, atol=1e-6)
    assert not np.allclose(out[0.01][0], out[0.001][0])  # the layers changed the command
    bad = tmp_path / "bad.toml"
    text = controller_config_path().read_text()
    bad.write_text(text.replace("layer_period_s = 0.0 ", "layer_period_s = -0.01 "))
    with pytest.raises(Exception, match="layer_period_s"):
        load_controller_config(bad)
