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
from rt_controller.world_frame import imu_to_deck, world_frame_terms, world_frame_terms_closed, world_hold_offset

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


def test_one_step_at_least_follows_a_creeping_target_every_step(kbc9):
    """[ninedof] min_iterations (ours): a tip target creeping 0.3 mm per tick, below ε3 = 1 mm. The
    paper's check before the first step holds the setpoints and then moves them in one jump (a
    staircase the SMC feeds forward); with one step at least they move every tick, on target."""
    lo, hi = np.array([-np.pi, 0.0, 0.0, 0.0]), np.array([np.pi, 2.0, 2.0, 1.5])
    q = np.array([0.0, 1.25, 0.5, 0.0])
    tip0 = kbc9.tip_jacobian(q)[0]
    moves, errs = {}, {}
    for k_min in (0, 1):
        opt = JibExtensionOptimizer(kbc9, JibExtensionConfig(min_iterations=k_min))
        x, d, e = q.copy(), [], []
        for k in range(1, 101):
            res = opt.solve(x, tip0 + np.array([0.0, 3e-4 * k, 0.0]), lo, hi)
            d.append(float(np.max(np.abs(res.x - x))))
            e.append(res.error_m)
            x = res.x
        moves[k_min], errs[k_min] = np.array(d[10:]), np.array(e[10:])
    assert np.mean(moves[0] == 0.0) > 0.5 and moves[0].max() > 2 * moves[1].max(), moves[0]
    assert np.all(moves[1] > 0.0) and errs[1].max() < 1e-5 < errs[0].max()
    with pytest.raises(ValueError, match="min_iterations"):
        JibExtensionConfig(n_i=2, min_iterations=3)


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


def test_the_exact_hold_puts_the_point_back_where_the_lock_saw_it_in_the_world():
    """Ours (world_terms = "exact"): T(t) (p + offset) = T_lock p for any two six-DOF poses (eq. (18)'s
    ^IMU T_D), zero at the lock's own pose, and for a pure heave h it is −h on z."""
    rng = np.random.default_rng(4)
    base = (0.5, -2.0, 1.0)
    p = np.array([6.2, 0.3, 4.9])
    for _ in range(20):
        a = imu_to_deck(*rng.normal(0, 1, 3), *rng.normal(0, 0.08, 3), base)
        b = imu_to_deck(*rng.normal(0, 1, 3), *rng.normal(0, 0.08, 3), base)
        off = world_hold_offset(b, a, p)
        assert np.allclose((b @ np.r_[p + off, 1.0])[:3], (a @ np.r_[p, 1.0])[:3], atol=1e-12)
        assert np.allclose(world_hold_offset(a, a, p), 0.0, atol=1e-12)
    level = imu_to_deck(0, 0, 0, 0, 0, 0, base)
    heaved = imu_to_deck(0, 0, 0.7, 0, 0, 0, base)
    assert np.allclose(world_hold_offset(heaved, level, p), [0.0, 0.0, -0.7], atol=1e-12)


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


def test_the_error_low_pass_keeps_the_push_and_drops_the_swing():
    """Ours, [ninedof] upsilon_error_lowpass_s (default 0, the paper's raw error): through a 10 s
    low-pass Υ still removes a steady push (within 1 % in 120 s), and a swing of 0.2 m at the
    pendulum's 0.26 Hz makes it swing (peak to peak, after a minute) less than a tenth as much as the
    raw law does."""
    lp = DeckFrameCompensation(DeckFrameConfig(rho_per_s=0.0, error_lowpass_s=10.0))
    push, err = np.array([0.05, -0.05]), []
    for _ in range(12000):
        e = push + lp.upsilon
        lp.step(DT, 0.0, 0.0, 3.77, e)
        err.append(np.linalg.norm(e))
    assert err[-1] < 0.01 * err[0]
    raw = DeckFrameCompensation(DeckFrameConfig(rho_per_s=0.0))
    lp = DeckFrameCompensation(DeckFrameConfig(rho_per_s=0.0, error_lowpass_s=10.0))
    seen: dict[str, list[float]] = {"raw": [], "lp": []}
    for k in range(8000):  # 80 s of swing about the target
        e = 0.2 * math.sin(2 * math.pi * 0.26 * k * DT) * np.ones(2)
        raw.step(DT, 0.0, 0.0, 3.77, e)
        lp.step(DT, 0.0, 0.0, 3.77, e)
        if k >= 6000:
            seen["raw"].append(float(raw.upsilon[0]))
            seen["lp"].append(float(lp.upsilon[0]))
    ptp = {k: float(np.ptp(v)) for k, v in seen.items()}
    assert ptp["lp"] < 0.1 * ptp["raw"], ptp


def _app_d(model, q):
    """The 9-DOF paper's App. D inverse gradients, eqs. (56)-(65) (Jib) and (66)-(75) (Extension), as
    printed, at the arm setpoints q[:4] = [θ0, d1, d2, d3]; θ1(d1), θ2(d2), θ5 from App. B (the model's
    derived angles), ∂θ1/∂d1 and ∂θ2/∂d2 (which App. D uses but does not give) by central differences."""
    g = model.p.geometry
    l1, l2, l4, r2 = g["l1"], g["l2"], g["l4"], g["r_2"]
    full = model.initial_q()
    full[:4] = q[:4]
    d = model.derived(full)
    t0, d3 = float(q[0]), float(q[3])
    t1, t2, t5 = d["theta1"], d["theta2"], d["theta5"]
    h = 1e-6

    def dtheta(i, name):
        a, b = full.copy(), full.copy()
        a[i] += h
        b[i] -= h
        return (model.derived(a)[name] - model.derived(b)[name]) / (2 * h)

    dt1, dt2 = dtheta(1, "theta1"), dtheta(2, "theta2")
    s, c = math.sin, math.cos
    A = r2 * s(t5) + d3 + l2  # r2 s(θ5) + d3 + l2
    B = r2 * c(t5) + l4  # r2 c(θ5) + l4
    R = (A * c(t2) + B * s(t2) + l1) * c(t1) - (-B * c(t2) + A * s(t2)) * s(t1)  # (57)-(58)'s denominator
    den = (s(t2) * A - B * c(t2)) * l1  # (60)-(65)'s, without ∂θ/∂d
    n2 = (c(t1) * B - A * s(t1)) * s(t2) + (B * s(t1) + c(t1) * A) * c(t2)  # (60)-(62)'s bracket
    n23 = ((-A) * c(t1) - B * s(t1)) * s(t2) - ((-B) * c(t1) + s(t1) * A) * c(t2)  # (62)
    n3 = n2 + c(t1) * l1  # (63)-(64)
    n33 = (A * c(t1) + B * s(t1)) * s(t2) + ((-B) * c(t1) + s(t1) * A) * c(t2) + s(t1) * l1  # (65)
    GJ = np.array(
        [
            [-s(t0) / R, c(t0) / R, 0.0],  # (57)-(59)
            [c(t0) * n2 / (den * dt1), s(t0) * n2 / (den * dt1), n23 / (den * dt1)],  # (60)-(62)
            [-c(t0) * n3 / (den * dt2), -s(t0) * n3 / (den * dt2), n33 / (den * dt2)],  # (63)-(65)
        ]
    )
    E = A + l1 * c(t2)  # (70)-(75)'s denominator r2 s(θ5) + l1 c(θ2) + d3 + l2
    k = c(t2) * s(t1) + s(t2) * c(t1)
    num3 = (A * c(t2) + B * s(t2) + l1) * c(t1) - ((-B) * c(t2) + s(t2) * A) * s(t1)  # (73)-(74)
    n_e33 = ((-A) * s(t1) + c(t1) * B) * c(t2) + ((-B) * s(t2) - l1) * s(t1) - s(t2) * c(t1) * A  # (75)
    GE = np.array(
        [
            GJ[0],  # (67)-(69)
            [-k * c(t0) / (E * dt1), -k * s(t0) / (E * dt1), (-c(t2) * c(t1) + s(t2) * s(t1)) / (E * dt1)],  # (70)-(72)
            [c(t0) * num3 / E, s(t0) * num3 / E, n_e33 / E],  # (73)-(75)
        ]
    )
    return GJ, GE


def test_app_d_against_the_exact_inverse(kbc9):
    """App. D's printed inverse gradients (56)-(75) (transcribed in _app_d) against the exact
    inverse, over 100 random arm configurations within the strokes. The tip in App. D's terms,
    x = R c(θ0), y = R s(θ0), z = l0 − (u s(θ1) + v c(θ1)) with R = u c(θ1) − v s(θ1), u = A c(θ2) +
    B s(θ2) + l1, v = A s(θ2) − B c(θ2), A = r2 s(θ5) + d3 + l2, B = r2 c(θ5) + l4 (its (57)-(58)
    denominator is R), is our compiled tip to 1e-12. App. D is exactly (1e-6, central differences)
    the inverse of that tip's Jacobian with θ5 held constant; but θ5 moves with d1 and d2 (App. B:
    ∂θ5/∂d1 = −∂θ1/∂d1, ∂θ5/∂d2 = −∂θ2/∂d2), so App. D's d1 and d2 rows differ from the true
    inverse (of the Jacobian the optimizer uses), by more than 5 % of the largest entry in the
    worst configurations; the slew row (57)-(59) is exact."""
    g = kbc9.p.geometry
    l0, l1, l2, l4, r2 = g["l0"], g["l1"], g["l2"], g["l4"], g["r_2"]
    sin, cos = math.sin, math.cos

    def tip(t0, t1, t2, t5, d3):
        a, b = r2 * sin(t5) + d3 + l2, r2 * cos(t5) + l4
        u, v = a * cos(t2) + b * sin(t2) + l1, a * sin(t2) - b * cos(t2)
        r = u * cos(t1) - v * sin(t1)
        return np.array([r * cos(t0), r * sin(t0), l0 - (u * sin(t1) + v * cos(t1))])

    rng = np.random.default_rng(18)
    st = kbc9.strokes
    h = 1e-6
    frozen_err, exact_err, slew_err, tip_err = 0.0, 0.0, 0.0, 0.0
    for _ in range(100):
        q = np.array(
            [
                rng.uniform(-math.pi, math.pi),
                rng.uniform(st["d1"][0] + 0.05, st["d1"][1] - 0.05),
                rng.uniform(st["d2"][0] + 0.05, st["d2"][1] - 0.05),
                rng.uniform(st["d3"][0], st["d3"][1]),
            ]
        )
        full = kbc9.initial_q()
        full[:4] = q
        d = kbc9.derived(full)
        ang = (q[0], d["theta1"], d["theta2"], d["theta5"], q[3])
        x, J, _ = kbc9.tip_jacobian(q)
        tip_err = max(tip_err, float(np.abs(tip(*ang) - np.asarray(x)).max()))

        def rate(i, name):
            a, b = full.copy(), full.copy()
            a[i] += h
            b[i] -= h
            return (kbc9.derived(a)[name] - kbc9.derived(b)[name]) / (2 * h)

        # θ5 held: d1 moves θ1 only, d2 moves θ2 only
        steps = [(1, 0, 0, 0, 0), (0, rate(1, "theta1"), 0, 0, 0), (0, 0, rate(2, "theta2"), 0, 0), (0, 0, 0, 0, 1)]
        cols = [
            (tip(*(a + h * k for a, k in zip(ang, st_))) - tip(*(a - h * k for a, k in zip(ang, st_)))) / (2 * h)
            for st_ in steps
        ]
        Jf = np.array(cols).T
        J = np.asarray(J, dtype=float)
        GJ, GE = _app_d(kbc9, q)
        for G, cols_ in ((GJ, [0, 1, 2]), (GE, [0, 1, 3])):
            scale = np.abs(G).max()
            frozen_err = max(frozen_err, float(np.abs(G - np.linalg.inv(Jf[:, cols_])).max() / scale))
            true_inv = np.linalg.inv(J[:, cols_])
            exact_err = max(exact_err, float(np.abs(G - true_inv).max() / scale))
            slew_err = max(slew_err, float(np.abs(G[0] - true_inv[0]).max() / scale))
    assert tip_err < 1e-12, tip_err
    assert frozen_err < 1e-6, frozen_err  # the transcription, and what App. D computes
    assert slew_err < 1e-9, slew_err
    assert exact_err > 0.05, exact_err  # ∂θ5/∂d1, ∂θ5/∂d2 neglected (design-notes §14)
