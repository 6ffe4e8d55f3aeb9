"""The 9-DOF paper's stack chained (rt_controller/ninedof_stack.py, issue 18; 001_5b125b843d9ad4a2.txt):
its config section and registry entry, and the chain on a kinematic crane (each step's measured q is
the last step's setpoints, the paper's section 4 "kinematic control"): the payload follows the
integrated operator rate, and world frame holds the payload still in the world on a heaving ship
while deck frame carries it with the deck."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kbc_config import ConfigError
from rt_controller.config import load_controller_config, with_stack
from rt_controller.frame_switch import Frame
from rt_controller.models import create_model
from rt_controller.ninedof_stack import NineDofStack, limit_world_part
from rt_controller.stack import AntiSwayStack, Measurement
from rt_controller.stacks import STACKS, create_stack

pytestmark = pytest.mark.unit

DT = 0.01


@pytest.fixture(scope="module")
def kbc9():
    return create_model("kbc9", None, dynamics="compiled")


@pytest.fixture(scope="module")
def cfg9():
    return with_stack(load_controller_config(None, model="kbc9"), "9dof")


def _kinematic_run(model, cfg, seconds, heave=lambda t: 0.0, mode="off", frame=None, automatic=True, rate=None):
    """Step the stack with q = the last setpoints (q_d of the reference filter's output), sway joints
    hanging plumb; yields (t, stack output, payload in the world's z, the stack)."""
    n = dict(cfg["ninedof"], automatic_switch=automatic, world_terms="paper")
    stack = NineDofStack(model, {**cfg, "ninedof": n}, mode)
    if rate is not None:
        stack.source = type("Const", (), {"rate": staticmethod(rate)})()
    q = model.initial_q()
    out = []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        m = Measurement(
            t, q, np.zeros(model.n_dof), model.holding_efforts(q), 0.0, 0.0, 0.0, 0.0, imu_pos=(0.0, 0.0, heave(t))
        )
        if frame is not None and k == 1:
            stack.switch.request(frame)
        o = stack.step(m, DT)
        q = np.array(o.q_d, dtype=float)
        q[model.sway] = model.plumb_sway(q[model.arm])
        payload = model.feedback(q)[1]
        out.append((t, o, payload[2] + heave(t), payload))
    return out, stack


def test_the_registry_and_the_config_section(kbc9, cfg9, tmp_path):
    """[stack] kind picks the class; "9dof" without a [ninedof] table, or with a bad value, names the
    file, the section and the key."""
    assert STACKS == {"7dof": AntiSwayStack, "9dof": NineDofStack}
    base = load_controller_config(None, model="kbc9")
    assert isinstance(create_stack(kbc9, base), AntiSwayStack)
    assert isinstance(create_stack(kbc9, cfg9), NineDofStack) and create_stack(kbc9, cfg9).mode == "selftune"
    text = base["_path"] and open(base["_path"]).read()
    cut = text[: text.index("[ninedof]")]
    bad = tmp_path / "no-ninedof.toml"
    bad.write_text(cut)
    with pytest.raises(ConfigError, match=r"no-ninedof\.toml.*ninedof.*missing section"):
        with_stack(load_controller_config(bad, model="kbc9"), "9dof")
    eps = tmp_path / "eps.toml"
    eps.write_text(text.replace("epsilon_3 = 0.001 ", "epsilon_3 = 0.5   "))
    with pytest.raises(ConfigError, match=r"eps\.toml.*ninedof.*epsilon_3.*< epsilon_2"):
        with_stack(load_controller_config(eps, model="kbc9"), "9dof")
    steps = tmp_path / "steps.toml"
    steps.write_text(text.replace("min_iterations = 1 ", "min_iterations = 6 "))
    with pytest.raises(ConfigError, match=r"steps\.toml.*ninedof.*min_iterations.*<= n_i"):
        with_stack(load_controller_config(steps, model="kbc9"), "9dof")


def test_the_payload_follows_the_integrated_rate_on_a_kinematic_crane(kbc9, cfg9):
    """The automated rates (33)-(35) for 30 s, no compensation, level deck: the payload (hanging plumb
    below the setpoints' tip) stays within ε2 of x_i,payload + x_d once the reference filter has
    caught up (the Jib function keeps an error up to ε2 = 0.1 m at its stroke limit before the
    Extension takes over, section 3.1.2: 7.5 cm at 17.1 s with pass 2's 0.15 m margin, 1.2 cm with
    0.08 m), and the tip mapping gives the cable its share of the vertical motion."""
    out, stack = _kinematic_run(kbc9, cfg9, 30.0)
    errs = [np.linalg.norm(p - o.payload_desired) for t, o, _, p in out if t > 1.0]
    assert max(errs) < cfg9["ninedof"]["epsilon_2"], max(errs)
    rise = out[-1][1].payload_desired - out[0][1].payload_desired
    assert np.allclose(rise, [2.0, 2.0, 1.0], atol=0.01)  # (33)-(35) from 5 to 25 s
    l8 = [o.l8 for _, o, _, _ in out]
    assert l8[-1] < l8[0] - 0.2  # hauled in: the cable took part of the 1 m rise
    assert stack.integrator.held is False


def test_pass_one_holds_the_trajectory_at_the_range(kbc9, cfg9):
    """A steady outward push beyond the crane's reach: pass 1's error reaches ε1 and the integrator
    holds x_d (eq. (55)) instead of letting it run away; pass 2 stays within the strokes."""
    out, stack = _kinematic_run(kbc9, cfg9, 40.0, rate=lambda t: np.array([0.5, 0.0, 0.0]))
    xs = [o.payload_desired[0] for _, o, _, _ in out]
    assert xs[-1] - xs[0] < 0.5 * 40.0 * 0.5  # far less than the 20 m asked for
    assert abs(xs[-1] - xs[-500]) < 0.05  # held for the last 5 s
    lo, hi = stack.lo2, stack.hi2
    assert np.all(stack.x2 >= lo - 1e-12) and np.all(stack.x2 <= hi + 1e-12)


def test_world_frame_holds_the_payload_still_on_a_heaving_ship(kbc9, cfg9):
    """Pure heave of 0.3 m at 0.1 Hz, no operator rate: in world frame (requested, 5 s ramp) the
    payload's world height varies far less than the heave; in deck frame it heaves with the ship."""
    heave = lambda t: 0.3 * math.sin(2 * math.pi * 0.1 * t)
    still = lambda t: np.zeros(3)
    world, st = _kinematic_run(kbc9, cfg9, 30.0, heave, mode="static", frame=Frame.WORLD, automatic=False, rate=still)
    deck, _ = _kinematic_run(kbc9, cfg9, 30.0, heave, mode="static", frame=None, automatic=False, rate=still)
    span = lambda rows: np.ptp([zw for t, _, zw, _ in rows if t > 10.0])
    assert st.switch.strength == 1.0 and world[-1][1].world_strength == 1.0
    assert span(deck) > 0.5  # 2 x 0.3 m
    assert span(world) < 0.1 * span(deck), (span(world), span(deck))


def test_frame_sections_cut_the_run_as_table_2_does():
    """rt_controller/frame_sections.py on a synthetic deck -> world -> deck run on a heaving ship
    (0.5 m, 0.1 Hz): in deck frame the payload rides the deck (deck error 0, world error the heave's
    RMS on z), in world frame it stays still (world error 0, deck error the heave's); transitions
    excluded; the paper's lettering and improvements (Table 2)."""
    from rt_controller.frame_sections import FrameSections

    sec = FrameSections(winch_radius=0.5, t_from=1.0)
    desired = np.array([6.0, 0.0, 1.0])
    for k in range(9000):
        t = k * DT
        s_wf = 0.0 if t < 30 else min(1.0, (t - 30) / 5) if t < 60 else max(0.0, 1 - (t - 60) / 5)
        h = 0.5 * math.sin(2 * math.pi * 0.1 * t)
        payload = desired - np.array([0.0, 0.0, s_wf * h])
        world = payload + np.array([0.0, 0.0, h])  # a level ship heaving: world = deck + heave
        sec.add(t, s_wf, payload, desired, world, [0.1, 0.2, 0.0, 0.0, 0.4, 0, 0, 0, 0])
    s = sec.summary()
    phases = [x["phase"] for x in s["sections"]]
    assert phases == ["deck", "transition", "world", "transition", "deck"]
    assert s["sections"][0]["t_s"][0] == 1.0  # from the window's start
    rms = 0.5 / math.sqrt(2) / 3  # z's RMS averaged over x, y, z
    t2 = s["table2"]
    assert t2["a"] < 1e-9 and t2["c"] < 1e-9 and t2["e"] < 1e-9
    assert abs(t2["b"] - rms) < 0.01 and abs(t2["d"] - rms) < 0.01 and abs(t2["f"] - rms) < 0.01
    assert t2["deck_improvement_pct"] > 99.9 and t2["world_improvement_pct"] > 99.9
    assert abs(t2["speed_deck_m_s"] - (0.2 + 0.5 * 0.4) / 4) < 1e-9  # |d1'|, |d2'|, |d3'|, r_w |theta_w'|
    # Table 3's aggregate over a, c (deck error) and e (world error): all zero here
    assert t2["active_pooled_m"] < 1e-9 and t2["active_mean_m"] < 1e-9
    lt = s["lettered"]  # summary.json's "sections"
    assert [lt[k]["frame"] for k in "abcdef"] == ["deck"] * 3 + ["world"] * 3
    assert [lt[k]["active"] for k in "abcdef"] == ["deck", "world", "deck"] * 2
    assert (
        lt["b"]["average_m"] == t2["b"] and lt["e"]["rmse_m"][2] < 1e-9 and abs(lt["d"]["rmse_m"][2] - 3 * rms) < 0.03
    )
    assert lt["a"]["improvement_pct"] > 99.9 and lt["e"]["improvement_pct"] > 99.9 and "improvement_pct" not in lt["b"]
    assert lt["a"]["t_s"] == s["sections"][0]["t_s"]


def test_table3_pools_the_active_sections_by_their_length():
    """active_pooled_m weighs a section by its ticks (the plain mean of a, c, e does not): deck
    error 0.1 m on x for 20 s (a) and 0 for 10 s (c), world error 0 in e (10 s)."""
    from rt_controller.frame_sections import FrameSections

    sec = FrameSections()
    d = np.zeros(3)
    qd = np.zeros(9)
    for k in range(4000):
        t = k * DT
        s_wf = 0.0 if t < 20 else 1.0 if t < 30 else 0.0
        err = np.array([0.1 * (-1) ** k, 0.0, 0.0]) if t < 20 else np.zeros(3)
        sec.add(t, s_wf, d + err, d, d, qd)
    t2 = sec.summary()["table2"]
    assert abs(t2["active_pooled_m"] - 0.1 * math.sqrt(0.5) / 3) < 1e-3, t2
    assert abs(t2["active_mean_m"] - 0.1 / 3 / 3) < 1e-3, t2


def test_the_supervisor_ramps_out_a_compensation_the_crane_cannot_follow(kbc9, cfg9):
    """World frame on a ship heaving 6 m (beyond what the crane can follow; 4 m is within reach with
    pass 2's 0.15 m margin): an alarm (the holding effort's saturation at the edge of the reach, or
    pass 2's error) steps the supervisor down and its authority scales the compensation out (an
    Event per transition), as it does for the 7-DOF stack."""
    heave = lambda t: 6.0 * math.sin(2 * math.pi * 0.1 * t)
    out, st = _kinematic_run(
        kbc9, cfg9, 40.0, heave, mode="selftune", frame=Frame.WORLD, automatic=False, rate=lambda t: np.zeros(3)
    )
    assert st.events and st.events[0].level_to > st.events[0].level_from, st.events
    assert min(o.authority for _, o, _, _ in out[-500:]) < 0.5
    comp = [float(np.linalg.norm(o.x_dm[:3] - o.x_d[:3])) for _, o, _, _ in out]
    assert max(comp[-300:]) < 0.5 * max(comp), (max(comp[-300:]), max(comp))  # applied, not only reported


def _six_dof_span(model, cfg, motion, world: bool, form: str) -> np.ndarray:
    """Kinematic crane (as _kinematic_run), ship pose ``motion(t)`` = (surge, sway, heave, roll,
    pitch, yaw), no operator rate: the payload's world-position span (x, y, z) after 15 s of 40 s."""
    from rt_controller.world_frame import imu_to_deck

    n = dict(cfg["ninedof"], automatic_switch=False, world_terms=form)
    stack = NineDofStack(model, {**cfg, "ninedof": n}, "static")
    stack.source = type("Still", (), {"rate": staticmethod(lambda t: np.zeros(3))})()
    q = model.initial_q()
    seen = []
    for k in range(4000):
        t = k * DT
        surge, sway, heave, roll, pitch, yaw = motion(t)
        m = Measurement(
            t,
            q,
            np.zeros(model.n_dof),
            model.holding_efforts(q, roll, pitch),
            roll,
            pitch,
            0.0,
            0.0,
            yaw=yaw,
            imu_pos=(surge, sway, heave),
        )
        if world and k == 1:
            stack.switch.request(Frame.WORLD)
        q = np.array(stack.step(m, DT).q_d, dtype=float)
        q[model.sway] = model.plumb_sway(q[model.arm], roll, pitch)
        p = model.feedback(q, roll, pitch)[1]
        if t > 15.0:
            seen.append((imu_to_deck(surge, sway, heave, roll, pitch, yaw, (0.0, 0.0, 0.0)) @ np.r_[p, 1.0])[:3])
    return np.ptp(np.array(seen), axis=0)


@pytest.mark.parametrize("component", range(6), ids=["surge", "sway", "heave", "roll", "pitch", "yaw"])
def test_the_exact_world_hold_keeps_the_payload_still_in_every_ship_motion(kbc9, cfg9, component):
    """Each of the ship's six motions alone (0.3 m or 3 degrees at 0.1 Hz): world frame with our exact
    hold (world_terms = "exact") keeps the payload's world position within 10 % of its span in deck
    frame (at least 3 cm) on every axis the motion moves. The paper's terms (18)-(29) carry the
    translations only: with roll, pitch and yaw the payload keeps moving (the reading's difference,
    reported side by side in crane-tables' Table 2)."""
    amp = (0.3, 0.3, 0.3, math.radians(3), math.radians(3), math.radians(3))[component]
    motion = lambda t: tuple(amp * math.sin(2 * math.pi * 0.1 * t) if i == component else 0.0 for i in range(6))
    deck = _six_dof_span(kbc9, cfg9, motion, False, "exact")
    exact = _six_dof_span(kbc9, cfg9, motion, True, "exact")
    paper = _six_dof_span(kbc9, cfg9, motion, True, "paper")
    moved = deck > 0.05
    assert moved.any(), deck
    assert np.all(exact[moved] < np.maximum(0.1 * deck[moved], 0.03)), (deck, exact)
    if component >= 3:  # the rotations' lever arm: the paper's form leaves it
        assert np.any(paper[moved] > 0.5 * deck[moved]), (deck, paper)
    else:
        assert np.all(paper[moved] < np.maximum(0.1 * deck[moved], 0.03)), (deck, paper)


def test_the_winch_is_never_asked_for_a_rope_shorter_than_its_stroke(kbc9, cfg9):
    """Ours: l8,dm within the crane file's l8 stroke less pass 2's margin. Hauling in for 40 s at
    0.5 m/s, the tip mapping's floor (l8,min / 2, tip_mapping.py) would ask for 0.5 m; the plant's
    rope stops at 0.99 m (the hook two-blocks at the fall point)."""
    lo = kbc9.strokes["l8"][0] + cfg9["ninedof"]["pass2_margin_m"]
    out, _ = _kinematic_run(kbc9, cfg9, 40.0, rate=lambda t: np.array([0.0, 0.0, 0.5]))
    asked = [float(o.x_dm[3]) for _, o, _, _ in out]
    planned = [float(o.x_d[3]) for _, o, _, _ in out]
    assert min(planned) < lo  # the case arises
    assert min(asked) == pytest.approx(lo, abs=1e-12) and all(a >= lo - 1e-12 for a in asked)


def test_the_sway_damper_moves_the_tip_towards_the_swinging_payload(kbc9, cfg9):
    """Ours, [ninedof] damping_per_s (trajectory_modifier.SwayDamper, the 7-DOF stack's): with the
    rope swung out, the compensated tip target moves towards the payload (ȯ = c δ − o/τ), scaled by
    the supervisor's authority; 0 (shipped) and "off" leave it alone. Level deck, no rate: ξ's terms
    are 0, so the damper is all the compensation."""
    q = kbc9.initial_q()
    i7 = kbc9.dof_names.index("theta7")
    q[i7] += 0.1
    tip, payload, l8 = kbc9.feedback(q)
    delta = (np.asarray(payload) - np.asarray(tip))[:2]
    m = Measurement(0.0, q, np.zeros(kbc9.n_dof), kbc9.holding_efforts(q), 0.0, 0.0, 0.0, 0.0)

    def offsets(damping, mode):
        n = dict(cfg9["ninedof"], damping_per_s=damping, damping_leak_s=10.0)
        st = NineDofStack(kbc9, {**cfg9, "ninedof": n}, mode)
        st.source = type("Zero", (), {"rate": staticmethod(lambda t: np.zeros(3))})()
        res = []
        for k in range(400):
            o = st.step(dataclasses.replace(m, t=k * DT), DT)
            res.append(np.asarray(o.x_dm[:2]) - np.asarray(o.x_d[:2]))
        return np.array(res)

    d = offsets(0.2, "static")
    assert np.linalg.norm(d[-1]) > 0.02 and float(np.dot(d[-1], delta)) > 0.0, (d[-1], delta)
    assert np.linalg.norm(d[-1]) > np.linalg.norm(d[100])  # it integrates the held swing
    assert np.allclose(offsets(0.0, "static"), 0.0, atol=1e-9)
    assert np.allclose(offsets(0.2, "off"), 0.0, atol=1e-12)


def test_pass_two_setpoints_move_no_faster_than_their_rate_limit(kbc9, cfg9):
    """Ours, [ninedof] pass2_max_rate: world frame on a ship heaving 1 m at 0.2 Hz asks the strokes
    for more than 0.1 m/s; with the limit pass 2's setpoints move at most rate x dt per step; 0
    (shipped) leaves them free; a negative rate is refused."""
    heave = lambda t: 1.0 * math.sin(2 * math.pi * 0.2 * t)
    limit = np.array([0.02, 0.05, 0.05, 0.05])

    def x2_rates(rate):
        n = dict(cfg9["ninedof"], pass2_max_rate=list(rate), automatic_switch=False, world_terms="paper")
        st = NineDofStack(kbc9, {**cfg9, "ninedof": n}, "static")
        st.source = type("Still", (), {"rate": staticmethod(lambda t: np.zeros(3))})()
        q = kbc9.initial_q()
        xs = []
        for k in range(1200):
            t = k * DT
            m = Measurement(
                t, q, np.zeros(kbc9.n_dof), kbc9.holding_efforts(q), 0.0, 0.0, 0.0, 0.0, imu_pos=(0.0, 0.0, heave(t))
            )
            if k == 1:
                st.switch.request(Frame.WORLD)
            o = st.step(m, DT)
            xs.append(st.x2.copy())
            q = np.array(o.q_d, dtype=float)
            q[kbc9.sway] = kbc9.plumb_sway(q[kbc9.arm])
        return np.abs(np.diff(np.array(xs), axis=0)) / DT

    free, lim = x2_rates([0.0] * 4), x2_rates(limit)
    assert free[:, 1:].max() > 2 * limit[1], free.max(axis=0)  # the case arises
    assert np.all(lim <= limit + 1e-9), lim.max(axis=0)
    with pytest.raises(ValueError, match="pass2_max_rate"):
        NineDofStack(kbc9, {**cfg9, "ninedof": dict(cfg9["ninedof"], pass2_max_rate=[0.1, -0.1, 0.1, 0.1])}, "static")


def test_the_world_part_is_bounded_by_world_limit(kbc9, cfg9):
    """Ours, [ninedof] world_limit_m: the horizontal vector scaled back to the limit (its direction
    kept), the vertical clipped; below the limit untouched. On a ship heaving 1 m the tip target's
    vertical world offset then stays within 0.3 m of the unlimited one's start."""
    w = limit_world_part(np.array([3.0, 4.0, -2.0]), 1.0)
    assert np.allclose(w, [0.6, 0.8, -1.0])
    assert np.allclose(limit_world_part(np.array([0.1, -0.2, 0.3]), 1.0), [0.1, -0.2, 0.3])
    heave = lambda t: 1.0 * math.sin(2 * math.pi * 0.1 * t)
    still = lambda t: np.zeros(3)

    def tip_z(limit):
        cfg = {**cfg9, "ninedof": dict(cfg9["ninedof"], world_limit_m=limit)}
        out, _ = _kinematic_run(kbc9, cfg, 20.0, heave, mode="static", frame=Frame.WORLD, automatic=False, rate=still)
        return np.array([float(o.x_dm[2]) - float(o.x_d[2]) for _, o, _, _ in out])

    free, lim = tip_z(0.0), tip_z(0.3)
    assert np.ptp(free) > 1.5  # the world part follows the 1 m heave
    assert np.abs(lim).max() <= 0.3 + 1e-9 and np.ptp(lim) > 0.5
    with pytest.raises(ValueError, match="world_limit_m"):
        NineDofStack(kbc9, {**cfg9, "ninedof": dict(cfg9["ninedof"], world_limit_m=-1.0)}, "static")
