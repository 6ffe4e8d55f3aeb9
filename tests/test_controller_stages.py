"""Anti-sway stack stages (issue 5): desired trajectory (97)-(99), modifier (63)-(78), optimizer (79)-(86)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt_controller.config import ConfigError, load_controller_config
from rt_controller.optimizer import TrajectoryOptimizer
from rt_controller.trajectory import DesiredTrajectory
from rt_controller.trajectory_modifier import TrajectoryModifier

pytestmark = pytest.mark.unit

CFG = load_controller_config()


@pytest.mark.parametrize(
    "t,expect",
    [
        (0.0, [0, 0, 0, 0]),
        (5.0, [0.5, 0.5, 1.0, 0.0]),
        (10.0, [1.0, 1.0, 2.0, 0.0]),
        (12.0, [1.0, 1.2, 2.4, 0.0]),
        (15.0, [1.0, 1.5, 2.4, 0.0]),
        (27.5, [1.0, 1.5, 2.4, 0.75]),
        (40.0, [1.0, 1.5, 2.4, 1.5]),
    ],
)
def test_desired_trajectory_hand_checked(t, expect):
    pos, _ = DesiredTrajectory.from_config(CFG["trajectory"]).at(t)
    assert pos == pytest.approx(expect, abs=1e-12)


def test_desired_trajectory_rates_and_scale():
    tr = DesiredTrajectory.from_config(CFG["trajectory"])
    _, rate = tr.at(11.0)
    assert rate == pytest.approx([0.0, 0.1, 0.2, 0.0])
    _, rate = tr.at(25.0)
    assert rate == pytest.approx([0.0, 0.0, 0.0, 0.1])
    half = DesiredTrajectory.from_config({**CFG["trajectory"], "scale": 0.5})
    assert half.at(40.0)[0] == pytest.approx([0.5, 0.75, 1.2, 0.75])
    assert not DesiredTrajectory.from_config({**CFG["trajectory"], "scale": 0.0}).at(40.0)[0].any()


def test_modifier_off_static_and_the_papers_compensation():
    xd = np.array([5.5, 0.2, 1.1, 4.0])
    off = TrajectoryModifier.from_config(CFG["modifier"], "off")
    assert off.modify(xd, 0.02, 0.03) == pytest.approx([5.5, 0.2, 1.1, 4.0, math.pi / 2, 0.0])
    st = TrajectoryModifier.from_config(CFG["modifier"], "static")
    out = st.modify(xd, 0.02, 0.03)  # eqs. (63)-(66) with ξ = 0
    assert out[:4] == pytest.approx(
        [5.5 + 4 * math.tan(0.02), 0.2 + 4 * math.tan(0.03), 1.1, 4.0 / (math.cos(0.02) * math.cos(0.03))]
    )
    st.update(0.01, 0.02, 0.03, np.array([0.1, 0.1, 0.1, 0.1]))
    assert not st.xi.any()  # static never tunes


def test_selftune_steps_follow_eqs_75_to_78():
    # the gating, checked with App. E's literal bounds on ξx ([0.5, 1.5]); the default
    # configuration reads them as bounds on 1 + ξ (test below)
    m = TrajectoryModifier.from_config(
        dict(CFG["modifier"], xi_x_bounds=[0.5, 1.5], xi_y_bounds=[0.5, 1.5], xy_law="sign"), "selftune"
    )
    dt = 0.01
    # ξx = 0 < ξx,min: an error on the same side as tan Θr may not decrease it ...
    m.update(dt, 0.02, 0.0, np.array([0.05, 0.0, 0.0, 0.0]))
    assert m.xi[0] == 0.0
    # ... and opposite signs increase it by ρx dt = 1e-4 (App. E's per-step value at 100 Hz)
    m.update(dt, 0.02, 0.0, np.array([-0.05, 0.0, 0.0, 0.0]))
    assert m.xi[0] == pytest.approx(1e-4)
    m.xi[0] = 1.0
    m.update(dt, 0.02, 0.0, np.array([0.05, 0.0, 0.0, 0.0]))
    assert m.xi[0] == pytest.approx(1.0 - 1e-4)
    m.xi[0] = 1.5
    m.update(dt, 0.02, 0.0, np.array([-0.05, 0.0, 0.0, 0.0]))
    assert m.xi[0] == 1.5  # at ξx,max: no further increase
    # ξz, ξl: proportional to the error, ρ dt = 1e-2 per m at 100 Hz
    m.update(dt, 0.0, 0.0, np.array([0.0, 0.0, 0.02, -0.01]))
    assert m.xi[2] == pytest.approx(2e-4) and m.xi[3] == pytest.approx(-1e-4)


def test_default_bounds_let_xi_move_both_ways_from_zero():
    """Reading of App. E (configs/controller.toml): ξx, ξy ∈ [−0.5, 0.5], ξ(0) = 0 inside."""
    m = TrajectoryModifier.from_config(dict(CFG["modifier"], xy_law="sign"), "selftune")
    assert tuple(CFG["modifier"]["xi_x_bounds"]) == tuple(CFG["modifier"]["xi_y_bounds"]) == (-0.5, 0.5)
    m.update(0.01, 0.02, -0.02, np.array([0.05, 0.05, 0.0, 0.0]))  # x: same sign, y: opposite
    assert m.xi[0] == pytest.approx(-1e-4) and m.xi[1] == pytest.approx(1e-4)


def test_gradient_xy_law_descends_e_squared_within_the_bounds():
    """xy_law = "gradient" (default): ξx += −γ e_x tan Θr dt, ξy alike; same direction as the
    sign law, size proportional to e·tilt, clipped to the bounds; ξz, ξl as eqs. (77)-(78)."""
    assert CFG["modifier"]["xy_law"] == "gradient"
    m = TrajectoryModifier.from_config(CFG["modifier"], "selftune")
    g, dt = CFG["modifier"]["gain_xy_per_m_s"], 0.01
    m.update(dt, 0.02, -0.02, np.array([0.05, 0.05, 0.0, 0.0]))
    assert m.xi[0] == pytest.approx(-g * dt * 0.05 * math.tan(0.02))
    assert m.xi[1] == pytest.approx(+g * dt * 0.05 * math.tan(0.02))
    m.update(dt, 0.02, 0.0, np.array([0.0, 0.05, 0.0, 0.0]))  # no tilt or no error: no step
    assert m.xi[1] == pytest.approx(+g * dt * 0.05 * math.tan(0.02))
    # a large error steps as e_max does ([modifier] gradient_error_limit_m): a swing the tilt did
    # not cause (scenario 2's pulse, 1.4 m) must not drive ξ to its bounds in seconds
    emax = CFG["modifier"]["gradient_error_limit_m"]
    assert 0 < emax < 1.4
    x0 = m.xi[0]
    m.update(dt, 0.02, 0.0, np.array([1.4, 0.0, 0.0, 0.0]))
    assert m.xi[0] - x0 == pytest.approx(-g * dt * emax * math.tan(0.02))
    m.update(dt, 0.02, 0.0, np.array([-1.4, 0.0, 0.0, 0.0]))
    assert m.xi[0] == pytest.approx(x0)
    for _ in range(10_000):  # a persistent error: ξx stops at its bound
        m.update(dt, 0.1, 0.0, np.array([0.5, 0.0, 0.0, 0.0]))
    assert m.xi[0] == CFG["modifier"]["xi_x_bounds"][0]
    # e_x = l tan Θr Δξ for a quasi-static payload: the law drives ξ to the gain that cancels it
    m.xi[:] = 0.0
    l, xi_true = 5.0, -0.08
    for k in range(20_000):
        th = 0.05 * math.sin(0.6 * k * dt)
        m.update(dt, th, 0.0, np.array([l * math.tan(th) * (m.xi[0] - xi_true), 0.0, 0.0, 0.0]))
    assert m.xi[0] == pytest.approx(xi_true, abs=2e-3)


def test_apparent_up_reduces_to_gravity_and_tilts_with_acceleration():
    """kinematics.apparent_up: with no acceleration the two forms of 'up' (eq. (42) and the
    rotated world vertical) agree; a surge acceleration tilts it by atan(a/g)."""
    from rt_controller.models.kbc7 import kinematics as kin

    rng = np.random.default_rng(3)
    for _ in range(50):
        r, p, y = rng.uniform(-0.1, 0.1, 3)
        assert kin.apparent_up(r, p, y, (0.0, 0.0, 0.0), 9.81) == pytest.approx(
            np.asarray(kin.gravity_up(r, p)).ravel(), abs=1e-14
        )
    for _ in range(200):  # its written-out product against the rotation it transposes (deck_frame.world_rotation)
        r, p, y = rng.uniform(-0.5, 0.5, 3)
        acc = rng.uniform(-3, 3, 3)
        f = kin.world_rotation(r, p, y).T @ (np.array([0.0, 0.0, 9.81]) + acc)
        assert kin.apparent_up(r, p, y, tuple(acc), 9.81) == pytest.approx(f / np.linalg.norm(f), abs=1e-14)
    up = kin.apparent_up(0.0, 0.0, 0.0, (0.0, -0.3, 0.0), 9.81)  # world y = −surge: surge +0.3 m/s²
    assert up[1] / up[2] == pytest.approx(-0.3 / 9.81) and np.linalg.norm(up) == pytest.approx(1.0)
    # the modifier with up = gravity_up is eqs. (71)-(74) up to tan Φp (1/cos Θr − 1)
    m = TrajectoryModifier.from_config(CFG["modifier"], "static")
    xd = np.array([5.5, 0.2, 1.1, 4.0])
    a, b = m.modify(xd, 0.02, 0.03), m.modify(xd, 0.02, 0.03, up=np.asarray(kin.gravity_up(0.02, 0.03)).ravel())
    assert b[:4] == pytest.approx(a[:4], abs=4 * math.tan(0.03) * (1 / math.cos(0.02) - 1) + 1e-12)


def _pendulum_with_damper(c: float, tau: float, seconds: float = 20.0, l: float = 4.0, dt: float = 0.01):
    """Linear pendulum δ̈ = −(g/l) δ − ẍ_p whose pivot follows the damper offset exactly."""
    from rt_controller.trajectory_modifier import SwayDamper

    d = SwayDamper(c, tau, 10.0)
    w2 = 9.81 / l
    delta, ddelta, xp_prev, vp_prev = 0.1, 0.0, 0.0, 0.0
    peak = []
    for k in range(int(seconds / dt)):
        xp = d.step(dt, (delta, 0.0))[0]
        vp = (xp - xp_prev) / dt
        ap = (vp - vp_prev) / dt
        xp_prev, vp_prev = xp, vp
        ddelta += (-w2 * delta - ap) * dt
        delta += ddelta * dt
        peak.append(abs(delta))
    return np.array(peak)


def test_sway_damper_damps_the_pendulum_and_is_off_at_zero_gain():
    free = _pendulum_with_damper(0.0, 1.0)
    damped = _pendulum_with_damper(1.5, 1.0)
    assert free[-300:].max() > 0.09  # undamped (semi-implicit Euler keeps the amplitude)
    assert damped[-300:].max() < 0.1 * 0.1  # > 90% of the swing gone within 20 s
    from rt_controller.trajectory_modifier import SwayDamper

    d = SwayDamper(2.0, 1.5, 0.25)
    for _ in range(4000):
        o = d.step(0.01, (0.05, -1.0))
    assert o[0] == pytest.approx(2.0 * 1.5 * 0.05, rel=1e-6) and o[1] == -0.25  # steady c·τ·δ, clipped


def test_bad_controller_config_is_named(tmp_path):
    from kbc_config import resolve

    src = resolve("controller.toml").read_text()
    f = tmp_path / "c.toml"
    f.write_text(src.replace('mode = "selftune"', 'mode = "magic"'))
    with pytest.raises(
        ConfigError, match=r"c.toml: \[modifier\] mode: expected one of 'off', 'static', 'selftune', got 'magic'"
    ):
        load_controller_config(f)
    f.write_text(src.replace("i_max = 5", "i_max = 5.5"))
    with pytest.raises(ConfigError, match=r"\[optimizer\] i_max: expected an integer"):
        load_controller_config(f)
    f.write_text(src.replace("command_copies = 1 ", "command_copies = 9 "))
    with pytest.raises(ConfigError, match=r"c.toml: \[loop\] command_copies: expected 1..4 .*, got 9"):
        load_controller_config(f)


@pytest.fixture(scope="module")
def opt(crane_model):
    return TrajectoryOptimizer(crane_model, CFG["optimizer"], crane_model.p.strokes)


def test_optimizer_keeps_setpoints_when_the_tip_is_on_target(crane_model, opt):
    """On target the setpoints stay: after the one step [optimizer] min_iterations asks for (a step
    of ~0), or, with App. E's stop before the first step (min_iterations = 0), exactly."""
    q = crane_model.initial_q()
    res = opt.solve(q[:4], crane_model.tip(q), 4.0, 0.0, 0.0, 0.01)
    assert CFG["optimizer"]["min_iterations"] == 1 and res.iterations == 1
    assert np.allclose(res.x, q[:4], rtol=0, atol=1e-12) and res.error_m < 1e-9
    assert res.theta_w == pytest.approx(q[4], abs=1e-12)  # l8 = 4 m: the initial winch angle
    stop = TrajectoryOptimizer(crane_model, {**CFG["optimizer"], "min_iterations": 0}, crane_model.p.strokes)
    res = stop.solve(q[:4], crane_model.tip(q), 4.0, 0.0, 0.0, 0.01)
    assert res.iterations == 0 and np.array_equal(res.x, q[:4]) and res.error_m < 1e-9


def test_a_creeping_target_moves_the_setpoints_every_step_not_in_stairs(crane_model, opt):
    """A target creeping by less than the tolerance per step (design-notes §15): with one step at
    least the setpoints follow it every step; with the stop before the first step they stand still
    and then jump (the staircase the SMC turned into commands at the actuators' limits)."""
    q = crane_model.initial_q()
    tip0 = crane_model.tip(q)
    stop = TrajectoryOptimizer(crane_model, {**CFG["optimizer"], "min_iterations": 0}, crane_model.p.strokes)
    moves = {}
    for name, o in (("one step", opt), ("stop first", stop)):
        x, d = q[:4].copy(), []
        for k in range(1, 201):  # 0.03 m/s along y: 0.3 mm per 10 ms step, below the 1 mm tolerance
            res = o.solve(x, tip0 + np.array([0.0, 3e-4 * k, 0.0]), 4.0, 0.0, 0.0, 0.01)
            d.append(float(np.max(np.abs(res.x - x))))
            x = res.x
        moves[name] = np.array(d[20:])
    assert np.all(moves["one step"] > 0.0)
    assert np.mean(moves["stop first"] == 0.0) > 0.5, moves["stop first"]  # most steps stand still ...
    assert moves["stop first"].max() > 2 * moves["one step"].max()  # ... and the others jump


def test_optimizer_reaches_a_target_within_the_rate_limits(crane_model, opt):
    q = crane_model.initial_q()
    x = q[:4].copy()
    target = crane_model.tip(q) + np.array([0.05, 0.03, 0.04])
    dt = 0.01
    for k in range(200):
        res = opt.solve(x, target, 4.0, 0.0, 0.0, dt)
        assert np.all(np.abs(res.x - x) <= 5 * 0.1 * dt + 1e-12)  # i_max · δ_max per step (eq. (86))
        x = res.x
        if res.error_m < 1e-3:
            break
    assert res.error_m < 1e-3 and k < 100, (k, res.error_m)
    q2 = q.copy()
    q2[:4] = x
    assert crane_model.tip(q2) == pytest.approx(target, abs=1e-3)


def test_optimizer_tracks_the_nominal_trajectory_at_100_hz(crane_model, opt):
    """The tip follows x_d (eqs. (97)-(98)) to within 1 mm plus the rate limit's lag."""
    tr = DesiredTrajectory.from_config(CFG["trajectory"])
    q = crane_model.initial_q()
    x = q[:4].copy()
    tip0 = crane_model.tip(q)
    worst = 0.0
    for k in range(1, 2001):
        pos, _ = tr.at(k * 0.01)
        res = opt.solve(x, tip0 + pos[:3], 4.0 + pos[3], 0.0, 0.0, 0.01)
        x = res.x
        if k > 1500:  # after the moves (t > 15 s)
            worst = max(worst, res.error_m)
    assert worst < 1e-3, worst


def test_phase_offset_widens_to_the_arrival_spread_and_no_further():
    from rt_controller.phase_lock import PhaseOffset

    p = 10_000_000
    rng = np.random.default_rng(1)
    clock = 123_456_789_000  # another host's clock: a constant offset drops out
    tight = PhaseOffset(p, 0.2, 0.6, 800_000, adaptive=True)
    wide = PhaseOffset(p, 0.2, 0.6, 800_000, adaptive=True)
    fixed = PhaseOffset(p, 0.2, 0.6, 800_000, adaptive=False)
    late = PhaseOffset(p, 0.2, 0.6, 800_000, adaptive=True)
    for k in range(1024):
        t = k * 0.01
        tight.observe(clock + k * p + int(rng.normal(0, 50_000)), t)  # loopback: 50 µs spread
        jit = int(rng.uniform(0, 3_000_000))  # 0-3 ms of network jitter
        wide.observe(clock + k * p + jit, t)
        fixed.observe(clock + k * p + jit, t)
        late.observe(clock + k * p + (7_000_000 if k % 10 == 0 else 0), t)  # one state in ten 7 ms late
    assert tight.offset_ns == 2_000_000  # the minimum (phase_offset_frac)
    assert 2_200_000 <= wide.offset_ns <= 2_450_000  # p99 - p50 of U(0, 3 ms) = 1.47 ms, + 0.8 ms margin
    assert fixed.offset_ns == 2_000_000
    assert late.offset_ns == 6_000_000  # capped at phase_offset_max_frac


def test_arrival_anchor_is_the_stream_phase_not_one_late_read():
    """The first deadline's anchor: states read late (the loop busy) or sent off-phase (the STATE
    answering START repeats the previous t_sim) do not move it; a state read at once does."""
    from rt_controller.phase_lock import arrival_anchor_ns

    p, clock = 10_000_000, 987_654_321_000
    t = [0.13, 0.13, 0.14, 0.15, 0.16]  # the second answers START, 4 ms after the first
    recv = [
        clock + 13 * p,
        clock + 13 * p + 4_000_000,
        clock + 14 * p + 7_000_000,
        clock + 15 * p + 2_000_000,
        clock + 16 * p + 5_000_000,
    ]
    samples = list(zip(recv, t))
    assert arrival_anchor_ns(samples) == clock + 16 * p  # the newest state's on-time arrival
    assert arrival_anchor_ns(samples[2:]) == clock + 16 * p + 2_000_000  # only late reads: the least late
    assert arrival_anchor_ns(samples[:1]) == clock + 13 * p
    with pytest.raises(ValueError):
        arrival_anchor_ns([])


def test_anti_windup_holds_xi_while_clipped_or_saturated():
    """Ours (docs/design-notes.md §7): ξx, ξy do not adapt while the stack clips the modification
    (hold_xy), ξz, ξl do not integrate while an actuator saturates (hold_zl); the others do."""
    e, dt = np.array([0.05, 0.05, 0.02, -0.01]), 0.01
    for hold_xy, hold_zl in ((True, False), (False, True), (True, True)):
        m = TrajectoryModifier.from_config(CFG["modifier"], "selftune")
        m.update(dt, 0.02, -0.02, e, hold_xy=hold_xy, hold_zl=hold_zl)
        assert (m.xi[:2] == 0.0).all() == hold_xy and (m.xi[2:] == 0.0).all() == hold_zl, m.xi
