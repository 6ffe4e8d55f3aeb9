"""The 9-DOF paper's stack, stage by stage (issue 18; 001_5b125b843d9ad4a2.txt): the operator's rate
(eqs. (33)-(35)), the trajectory integrator (eq. (55)), the tip mapping (eqs. (1)-(5)), the Jib and
Extension functions (eqs. (6)-(10)), the deck-frame (eqs. (11)-(17)) and world-frame (eqs.
(18)-(29)) terms and the smooth switch between the frames (eqs. (30)-(32))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_controller.deck_frame_compensation import DeckFrameCompensation, DeckFrameConfig
from rt_controller.frame_switch import Frame, FrameSwitch, FrameSwitchConfig
from rt_controller.jib_extension_optimizer import Function, JibExtensionConfig, JibExtensionOptimizer
from rt_controller.models import create_model
from rt_controller.operator_rate import AutomatedRate, RateLimiter, RateLimits, RecordedRate
from rt_controller.tip_mapping import TipMapping, TipMappingConfig
from rt_controller.trajectory_integrator import TrajectoryIntegrator
from rt_controller.world_frame import world_frame_terms, world_frame_terms_closed

pytestmark = pytest.mark.unit

DT = 0.01


@pytest.fixture(scope="module")
def kbc9():
    return create_model("kbc9", None, dynamics="compiled")


# ------------------------------------------------------------------ operator rate
def test_the_automated_run_nets_the_papers_displacement():
    """Eqs. (33)-(35) integrated over the 130 s run: net (0, −2, −1) m (section 4.1)."""
    src, integ = AutomatedRate(), TrajectoryIntegrator()
    for k in range(1, 13001):
        x = integ.step(src.rate(k * DT), DT, 0.0)
    assert np.allclose(x, [0.0, -2.0, -1.0], atol=2e-3)
    assert np.allclose(src.rate(50.0), [0.0, 0.0, -0.2]) and np.allclose(src.rate(80.0), [0.0, -0.1, 0.0])


def test_recorded_rates_are_held_and_bad_files_named(tmp_path):
    good = tmp_path / "session.csv"
    good.write_text("t,xdot,ydot,zdot\n0,0.1,0,0\n1.5,0,-0.2,0.05\n3,0,0,0\n")
    r = RecordedRate(good)
    assert np.allclose(r.rate(0.7), [0.1, 0, 0]) and np.allclose(r.rate(2.0), [0, -0.2, 0.05])
    assert np.allclose(r.rate(-1.0), 0) and np.allclose(r.rate(10.0), 0)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,xdot,ydot,zdot\n0,0.1,0,0\n1,x,0,0\n")
    with pytest.raises(ValueError, match=r"bad\.csv, line 3"):
        RecordedRate(bad)
    (tmp_path / "hdr.csv").write_text("time,x\n0,1\n")
    with pytest.raises(ValueError, match="header"):
        RecordedRate(tmp_path / "hdr.csv")


def test_the_limiter_clips_ramps_and_applies_the_dead_man_rule():
    lim = RateLimiter(RateLimits(max_rate=(0.3, 0.3, 0.3), max_accel=(1.0, 1.0, 1.0), deadman_s=0.2))
    r = [lim.step((1.0, -1.0, 0.1), DT) for _ in range(50)]
    assert np.allclose(r[0], [0.01, -0.01, 0.01])  # the acceleration limit, 1 m/s² x 10 ms
    assert np.allclose(r[-1], [0.3, -0.3, 0.1])  # the rate limit
    out = [lim.step((1.0, -1.0, 0.1), DT, age_s=0.3) for _ in range(40)]  # input stale: dead man
    assert lim.deadman and np.allclose(out[-1], 0.0)
    assert np.max(np.abs(np.diff(np.array([r[-1], *out]), axis=0))) <= 0.01 + 1e-12  # no jump to zero
    assert np.allclose(lim.step((np.nan, 0, 0), DT), 0.0, atol=0.011)


# ------------------------------------------------------------------ trajectory integrator
def test_the_integrator_is_a_trapezoid_on_the_rate():
    integ = TrajectoryIntegrator()
    x1 = integ.step((0.1, 0.0, -0.2), DT, 0.0)
    assert np.allclose(x1, [0.0005, 0.0, -0.001])  # (0 + 0.1)/2 x 10 ms
    for _ in range(99):
        x = integ.step((0.1, 0.0, -0.2), DT, 0.0)
    assert np.allclose(x, [0.1 - 0.0005, 0.0, -0.2 + 0.001])


def test_the_integrator_holds_back_while_the_first_pass_errs():
    """Eq. (55), our reading: while ‖x_e‖ ≥ ε1 the base is the last point accepted, so a push out of
    range holds one increment beyond it; a reversed rate moves the trajectory again at once."""
    integ = TrajectoryIntegrator()
    for _ in range(10):
        integ.step((0.1, 0, 0), DT, 0.0)
    anchor = integ.x.copy()
    held = [integ.step((0.1, 0, 0), DT, 0.2)[0] for _ in range(30)]
    assert integ.held and max(held) - anchor[0] <= 0.001 + 1e-12 and np.ptp(held[1:]) < 1e-12
    back = [integ.step((-0.1, 0, 0), DT, 0.05)[0] for _ in range(5)]
    assert back[-1] < anchor[0] and np.all(np.diff(back) < 0)


# ------------------------------------------------------------------ tip mapping
def _mapping():
    return TipMapping(TipMappingConfig(), d1_centre=1.0, d1_stroke=2.0)


def test_the_split_always_moves_the_payload_by_the_operators_step():
    rng = np.random.default_rng(3)
    tm = _mapping()
    l8, d1 = 1.5, 1.25
    for _ in range(2000):
        zd, override = rng.uniform(-0.3, 0.3), rng.choice([0.0, rng.uniform(-0.1, 0.1)])
        d1 = float(np.clip(d1 + rng.normal(0, 0.02), 0.0, 2.0))
        s = tm.step(zd, DT, d1, l8, override)
        assert s.dz_tip - s.dl8 == pytest.approx(zd * DT, abs=1e-12)
        l8 += s.dl8
        assert l8 >= tm.l8_stop - 1e-12


def test_the_ratio_is_nominal_grows_near_the_end_stop_and_falls_near_the_sheave():
    tm = _mapping()
    assert tm.ratio(1.25, 3.0) == pytest.approx(2.0)  # first call: no history
    assert tm.ratio(1.2, 3.0) == pytest.approx(2.0)  # boom towards the centre: z_R,1 = 0
    zr = [tm.ratio(d1, 3.0) for d1 in np.linspace(1.3, 1.999, 40)]  # towards the d1 = 2 m stop
    assert np.all(np.diff(zr) > 0) and zr[-1] > 20 and zr[-1] <= 2.0 + 50.0
    tm2 = _mapping()
    zs = [tm2.ratio(1.0, l8) for l8 in np.linspace(2.5, 0.9, 60)]  # hauling in towards l8,min = 1 m
    assert zs[0] == pytest.approx(2.0) and zs[-1] == pytest.approx(2.0 / 50.0)
    assert np.all(np.diff(zs) <= 1e-12)
    assert tm2.ratio(1.0, 0.95) == pytest.approx(2.0)  # paying out below l8,min: no reduction


def test_the_papers_fig5_case_lower_then_raise():
    """Fig. 5's test: lower for 10 s, then raise for 20 s from d1 = 1.25 m, l8 = 1.5 m, z_R,n = 2:
    z_R stays 2 while lowering, then grows with the boom moving out and falls as the hook nears
    the sheave. The boom follows the tip (d1 ∝ tip height here, 1 m of d1 per 2 m of tip)."""
    tm = _mapping()
    d1, l8, zr = 1.25, 1.5, []
    for k in range(3000):
        zd = -0.1 if k < 1000 else 0.1
        s = tm.step(zd, DT, d1, l8)
        d1, l8 = d1 + 0.5 * s.dz_tip, l8 + s.dl8
        zr.append(s.z_r)
    assert np.allclose(zr[1:1000], 2.0)
    assert max(zr[1000:]) > 2.0 and zr[-1] < 2.0 and l8 < 1.5


# ------------------------------------------------------------------ Jib and Extension
def _random_reachable(rng, kbc9):
    return np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.4, 1.6), rng.uniform(0.4, 1.6), rng.uniform(0.1, 1.2)])


@pytest.mark.parametrize("function", [Function.JIB, Function.EXTENSION])
def test_each_function_converges_to_the_exact_inverse(kbc9, function):
    """Tips of random configurations: from a start 1-3 cm (and mrad) away, the Newton steps of eq. (6)
    or (7) find the configuration again (the held coordinate fixed), well inside ε3 in 5 steps."""
    opt = JibExtensionOptimizer(kbc9, JibExtensionConfig())
    rng = np.random.default_rng(7)
    cols = [0, 1, 2] if function is Function.JIB else [0, 1, 3]
    for _ in range(20):
        q = _random_reachable(rng, kbc9)
        target = kbc9.tip_jacobian(q)[0]
        x = q.copy()
        x[cols] += rng.uniform(-0.03, 0.03, 3)
        for _ in range(5):
            x = opt.newton_step(x, target, function, 0.0, 0.0)
        assert np.allclose(x, q, atol=1e-9)
        assert np.linalg.norm(kbc9.tip_jacobian(x)[0] - target) < 1e-9


def test_the_step_is_minus_the_inverse_gradient(kbc9):
    """Erratum of eqs. (6)-(7): "+[∇]⁻¹ f" moves away from the target; − moves onto it."""
    opt = JibExtensionOptimizer(kbc9, JibExtensionConfig())
    q = np.array([0.1, 1.25, 0.5, 0.0])
    target = kbc9.tip_jacobian(q)[0] + np.array([0.02, -0.01, 0.03])
    tip, J, _ = kbc9.tip_jacobian(q)
    f = tip - target
    plus = q.copy()
    plus[:3] += np.linalg.solve(J[:, :3], f)
    minus = opt.newton_step(q, target, Function.JIB, 0.0, 0.0)
    err = lambda x: np.linalg.norm(kbc9.tip_jacobian(x)[0] - target)
    assert err(minus) < 0.01 * np.linalg.norm(f) and np.linalg.norm(f) < err(plus)  # 3.7 cm -> 0.24 mm


def test_the_jib_gives_way_to_the_extension_at_its_stroke_and_results_are_saturated(kbc9):
    opt = JibExtensionOptimizer(kbc9, JibExtensionConfig())
    lo, hi = np.array([-np.pi, 0.0, 0.0, 0.0]), np.array([np.pi, 2.0, 1.0, 1.5])
    start = np.array([0.0, 1.25, 0.95, 0.0])
    reach = np.array([0.0, 1.25, 1.0, 0.6])  # beyond what d2 <= 1 m alone can reach
    target = kbc9.tip_jacobian(reach)[0]
    res = opt.solve(start, target, lo, hi)
    assert res.function is Function.EXTENSION and res.x[3] > 0.3
    assert np.all(res.x >= lo) and np.all(res.x <= hi)
    assert res.error_m == pytest.approx(np.linalg.norm(kbc9.tip_jacobian(res.x)[0] - target), abs=1e-12)
    near = opt.solve(np.array([0.0, 1.25, 0.5, 0.0]), kbc9.tip_jacobian(np.array([0.02, 1.26, 0.52, 0.0]))[0], lo, hi)
    assert near.function is Function.JIB and near.error_m < 1e-3 and near.iterations <= 5
    far = opt.solve(start, target + np.array([30.0, 0, 0]), lo, hi)  # unreachable: saturated, error reported
    assert np.all(far.x >= lo) and np.all(far.x <= hi) and far.error_m > 1.0 and far.iterations == 5


# ------------------------------------------------------------------ world frame
def test_world_frame_transforms_and_closed_forms_agree():
    rng = np.random.default_rng(11)
    for _ in range(200):
        imu_pos, rpy = rng.normal(0, 2, 3), rng.normal(0, 0.1, 3)
        base, tip = rng.normal(0, 3, 3), rng.normal(0, 1, 3) + [5, 0, 3]
        closed = world_frame_terms_closed(imu_pos, rpy, base, tip)
        assert np.allclose(world_frame_terms(imu_pos, rpy, base, tip), closed)


def test_world_frame_on_a_level_ship_at_rest():
    base, heave = np.array([-1.2, 3.4, 0.8]), 0.7
    for tip in ([6.2, 0.0, 4.9], [3.0, -2.0, 1.0]):
        wf = world_frame_terms((0.0, 0.0, heave), (0.0, 0.0, 0.0), base, tip)
        assert np.allclose(wf, [base[0], base[1], heave + base[2]])
    # heave alone moves z_WF one for one, surge and sway move x_WF, y_WF (sway: x to port; surge: −y)
    wf = world_frame_terms((0.5, 0.3, 0.0), (0.0, 0.0, 0.0), base, [6.2, 0.0, 4.9])
    assert np.allclose(wf, [base[0] + 0.3, base[1] - 0.5, base[2]])


# ------------------------------------------------------------------ switching
def test_world_frame_ramps_in_and_out_over_five_seconds_with_the_lock_captured():
    fs = FrameSwitch(FrameSwitchConfig(automatic=False))
    wf = np.array([1.0, 2.0, 3.0])
    assert np.allclose(fs.step(DT, wf, 0.0), 0.0) and fs.strength == 0.0
    fs.request(Frame.WORLD)
    s = []
    for k in range(700):
        moving = wf + 0.1 * math.sin(0.3 * k * DT) * np.ones(3)
        off = fs.step(DT, moving, 0.0)
        s.append(fs.strength)
        if k == 0:
            assert fs.lock is not None and np.allclose(off, 0.0) and np.allclose(fs.lock, wf)  # no jump
    s = np.array(s)
    assert np.all(np.diff(s) >= 0) and s[498] < 1.0 and s[499] == pytest.approx(1.0) and s[-1] == 1.0
    fs.request(Frame.DECK)
    down = [fs.step(DT, wf, 0.0) for _ in range(250)]
    assert fs.strength == pytest.approx(0.5)
    fs.request(Frame.WORLD)  # back while ramping down: the lock is kept, the ramp resumes (bumpless)
    again = fs.step(DT, wf, 0.0)
    assert np.linalg.norm(again - down[-1]) < 1e-3 and fs.strength == pytest.approx(0.502)


def test_the_automatic_switch_follows_the_payloads_depth_and_a_manual_switch_holds():
    fs = FrameSwitch(FrameSwitchConfig(z_thresh=-1.0))
    wf = np.zeros(3)
    fs.step(DT, wf, 1.159)
    assert fs.frame is Frame.DECK
    fs.step(DT, wf, -1.01)
    assert fs.frame is Frame.WORLD
    fs.request(Frame.DECK)  # the operator's button
    for _ in range(100):
        fs.step(DT, wf, -1.5)
    assert fs.frame is Frame.DECK  # held: no crossing since
    fs.step(DT, wf, -0.5)
    fs.step(DT, wf, -1.2)
    assert fs.frame is Frame.WORLD


# ------------------------------------------------------------------ deck frame
def test_deck_frame_terms_and_their_adaption():
    dfc = DeckFrameCompensation(DeckFrameConfig())
    t = dfc.step(DT, 0.0, 0.0, 3.77, (0.0, 0.0))
    assert t.x_df == 0.0 and t.y_df == 0.0 and t.cable_factor == 1.0
    roll, pitch = 0.05, -0.03
    t = dfc.step(DT, roll, pitch, 3.77, (0.0, 0.0), tune=False)
    assert t.x_df == pytest.approx(3.77 * math.tan(roll)) and t.y_df == pytest.approx(3.77 * math.tan(pitch))
    assert t.cable_factor == pytest.approx(1 / (math.cos(roll) * math.cos(pitch)))
    for _ in range(100):  # payload too far +x with the tip moved +x: ξx falls (eq. (13))
        dfc.step(DT, roll, pitch, 3.77, (0.02, 0.0))
    assert dfc.xi[0] == pytest.approx(-0.01) and dfc.xi[1] == pytest.approx(0.0)
    assert dfc.upsilon[0] < 0  # and the offset pulls the tip back


def test_the_offsets_remove_a_steady_push():
    """A steady push (wind) moves the payload 5 cm off in x and y; Υ (eqs. (15)-(16), x_e = desired −
    actual) brings it back: the error decays instead of growing."""
    dfc = DeckFrameCompensation(DeckFrameConfig(rho_per_s=0.0))
    push, err = np.array([0.05, -0.05]), []
    for _ in range(6000):
        e = push + dfc.upsilon  # the tip offset moves the payload with it
        dfc.step(DT, 0.0, 0.0, 3.77, e)
        err.append(np.linalg.norm(e))
    assert err[-1] < 0.01 * err[0]
