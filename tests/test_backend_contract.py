"""One contract suite over every registered plant backend (plant_server/backend.py).

What the plant server and the in-process runner rely on: reset to the crane file's initial
condition, time in whole physics steps, determinism, brakes that hold and release
bumplessly, the actuator model of section 4.3, the scenario's ship motion, disturbance and
scaling, and the protocol model's names and limits. A new engine passes this suite first. Every
test runs for every model the engine builds (kbc7, kbc9: the double pendulum).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import protocol as proto
from kbc_config import CRANES, load, resolve
from plant_server.backend import PayloadPulse, Perturbation, PlantSetup, create_backend, engines
from plant_server.ship_motion import load_ship_motion

pytestmark = pytest.mark.contract

CRANE = {m: load(resolve(f"crane/{m}.toml"), CRANES[m]) for m in CRANES}


def _hanging(model: str) -> float:
    """The weight the rope carries (N): payload, and hook for kbc9."""
    ine, g = CRANE[model]["inertia"], CRANE[model]["environment"]["g"]
    return (ine["m_payload"] + ine.get("m_hook", 0.0)) * g


@pytest.fixture(params=engines())
def engine(request):
    return request.param


@pytest.fixture(params=sorted(CRANES))
def model(request):
    return request.param


def _make(engine, model="kbc7", **setup):
    return create_backend(engine, model, PlantSetup(**setup))


def test_names_limits_and_initial_condition(engine, model):
    b = _make(engine, model)
    try:
        assert b.engine == engine and b.model == model and model in b.models
        assert b.dof_names == proto.MODELS[model].dof_names and b.actuator_names == proto.ACTUATORS
        lo, hi = b.effort_limits()
        assert np.allclose(hi, CRANE[model]["actuators"]["saturation"]) and np.allclose(lo, -hi)
        b.reset()
        st = b.state()
        init = CRANE[model]["initial"]
        assert st.t == 0.0 and np.allclose(b.initial_q(), st.q, atol=1e-9)
        assert st.q.shape == st.qd.shape == (len(b.dof_names),)
        set_ = [i for i, n in enumerate(b.dof_names) if n != "theta_w"]
        assert np.allclose(st.q[set_], [init[b.dof_names[i]] for i in set_], atol=1e-9)
        # the cable carries the payload (and hook): l8 is the file's plus the rope's static stretch (< 2 cm)
        assert init["l8"] <= st.l8 <= init["l8"] + 0.02, st.l8
        assert abs(st.rope_tension - _hanging(model)) < 1.0
        assert np.all(np.abs(st.qd) < 1e-9) and not st.hold and not st.disturbance
        assert st.payload_deck.shape == (3,) and st.ship_pos.shape == (6,)
    finally:
        b.close()


def test_time_is_whole_steps_and_runs_are_deterministic(engine, model):
    """Two twins on the same commands are bit-identical, also when one of them is ``prepare``d (twice,
    as a server may) before each period's command: preparing moves work, never changes a result."""
    ship = load_ship_motion("sea_state_6")
    a, b = _make(engine, model, ship=ship), _make(engine, model, ship=ship)
    try:
        for x in (a, b):
            x.reset()
            x.brake()
        u = a.brake_efforts()
        for x in (a, b):
            x.release()
        for k in range(300):
            uk = u * (1.0 + 0.05 * math.sin(0.1 * k))
            if k % 10 == 0:  # a period boundary: the server prepares between its STATE and the command
                b.prepare()
                b.prepare()
            for x in (a, b):
                x.command(uk)
                x.step()
        sa, sb = a.state(), b.state()
        assert sa.t == pytest.approx(300 * a.dt, abs=1e-12)
        assert (
            np.array_equal(sa.q, sb.q) and np.array_equal(sa.qd, sb.qd) and np.array_equal(sa.f_applied, sb.f_applied)
        )
        a.advance(0.01)
        assert a.state().t == pytest.approx(sa.t + 0.01, abs=1e-12)
        # the ship's motion is the setup's, sampled at the plant's time
        s = ship.sample(sb.t)
        assert np.allclose(sb.ship_pos, s.pos) and np.allclose(sb.ship_acc, s.acc)
    finally:
        a.close()
        b.close()


def test_brakes_hold_and_release_bumplessly(engine, model):
    b = _make(engine, model)
    try:
        b.reset()
        b.brake()
        assert b.braked
        q0 = b.state().q
        b.advance(1.0)
        st = b.state()
        assert st.hold and np.all(st.f_applied == 0.0)
        assert np.max(np.abs(st.q[:5] - q0[:5])) < 1e-3, st.q - q0  # braked joints stay put
        carried = b.brake_efforts()
        b.release()
        assert not b.braked
        b.command(carried)
        b.step()
        f = b.state().f_applied
        # the actuators apply what the brakes carried (within the lag's one-step change and the deadzone)
        assert np.allclose(f, carried, rtol=0.02, atol=150.0), (f, carried)
        b.advance(0.1)  # no jolt: open loop the crane drifts slowly (it is unstable), it does not jump
        assert np.max(np.abs(b.state().q[1:4] - q0[1:4])) < 2e-3, b.state().q - q0
    finally:
        b.close()


def test_actuators_lag_deadzone_and_saturation(engine, model):
    b = _make(engine, model)
    try:
        b.reset()
        sat = np.asarray(CRANE[model]["actuators"]["saturation"])
        bb = np.asarray(CRANE[model]["actuators"]["b"])
        u = np.array([2000.0, 5e5, -1e5, 5e3, 1e4])
        b.command(u)
        n = 50
        for _ in range(n):
            b.step()
        lag = u * (1 - np.exp(-bb * n * b.dt))
        expect = np.sign(lag) * np.maximum(np.abs(lag) - np.asarray(CRANE[model]["actuators"]["deadzone"]), 0.0)
        assert np.allclose(b.state().f_applied, expect, rtol=1e-6), (b.state().f_applied, expect)
        b.command(10 * sat)
        b.advance(2.0)
        st = b.state()
        assert np.allclose(np.abs(st.f_applied), sat) and st.saturated
    finally:
        b.close()


def test_pulse_and_scaling(engine, model):
    pulse = PayloadPulse((5000.0, 0.0, 0.0), 0.2, 0.3)
    heavy = _make(engine, model, perturbation=Perturbation(mass_scale=1.2), pulse=pulse)
    try:
        heavy.reset()
        heavy.brake()
        assert abs(heavy.state().rope_tension - 1.2 * _hanging(model)) < 2
        flags = []
        for _ in range(600):
            heavy.step()
            flags.append(heavy.state().disturbance)
        on = np.nonzero(flags)[0]
        assert on.size and abs(on[0] * heavy.dt - 0.2) < 2 * heavy.dt and abs(on.size * heavy.dt - 0.3) < 2 * heavy.dt
        assert heavy.state().payload_deck[0] - heavy.initial_q()[0] != 0.0
    finally:
        heavy.close()


def test_payload_mass_and_a_locked_hook(engine):
    """The scenario's payload mass (9-DOF paper 4.2: the light 450 kg payload) and, for kbc9, the hook's
    universal joint locked (Table 4's single pendulum): θ9, θ10 read 0 and stay there."""
    light = _make(engine, "kbc9", payload_mass_kg=450.0)
    locked = _make(engine, "kbc9", lock_hook=True)
    try:
        light.reset()
        g = CRANE["kbc9"]["environment"]["g"]
        assert abs(light.state().rope_tension - (450.0 + CRANE["kbc9"]["inertia"]["m_hook"]) * g) < 1.0
        q = locked.initial_q()
        q[5] += 0.05
        locked.reset(q)
        locked.brake()
        locked.advance(1.0)
        st = locked.state()
        assert st.q[7] == st.q[8] == 0.0 and st.qd[7] == st.qd[8] == 0.0 and abs(st.q[5] - q[5]) > 1e-3
    finally:
        light.close()
        locked.close()
    with pytest.raises(ValueError, match="no hook"):
        _make(engine, "kbc7", lock_hook=True)


def test_the_hook_two_blocks_at_the_ropes_shortest(engine, model):
    """Hauling in at the winch's full torque stops the rope at its shortest (the crane file's l8
    stroke less the stop margin: the hook block at the fall point), and the state stays finite. Until
    2026-12-22 the MuJoCo twin had no l8 stop: the kbc9 rope ran to -136 m in 3 s here, and a
    world-frame run whose winch hauled in went non-finite when l8 passed 0."""
    b = _make(engine, model)
    try:
        b.reset()
        b.brake()
        u = b.brake_efforts()  # the arm's holding efforts: it drifts only slowly in the second
        b.release()
        u[4] = b.effort_limits()[0][4]  # the winch hauling in at its saturation
        b.command(u)
        lo = CRANE[model]["strokes"]["l8"][0]
        shortest = math.inf
        for _ in range(round(1.5 / b.dt)):
            b.step()
            st = b.state()
            assert np.all(np.isfinite(st.q)) and math.isfinite(st.l8), st
            shortest = min(shortest, float(st.l8))
        # it got there, and not through: the reported l8 (winch side, with the rope's stretch) dips below
        # the stop's margin (0.01 m) at the impact, by up to 6 cm (pybullet, tension ~7 MN)
        assert lo - 0.1 <= shortest <= lo + 0.02, (shortest, lo)
    finally:
        b.close()


def test_payload_world_is_the_ship_pose_of_eq_18_applied_to_payload_deck(engine, model):
    """The STATE's two payload positions agree through the 9-DOF paper's eq. (18) (the controller's
    rt_controller/world_frame.imu_to_deck, the transform of its world-frame compensation): world =
    ^IMU T_D · deck, on sea state 6 with the crane 30 m aft, 1.5 m to port and 6 m up of the IMU
    (the 7-DOF scenarios mount it at the IMU), over 3 s of ship motion with the payload swinging."""
    from rt_controller.world_frame import imu_to_deck

    mount = {"x_B": 1.5, "y_B": 30.0, "z_B": 6.0}
    ship = load_ship_motion("sea_state_6", seed=6, overrides={"mounting": mount})
    b = _make(engine, model, ship=ship)
    try:
        b.reset()
        b.brake()
        worst = 0.0
        for k in range(300):
            b.step()
            if k % 30 == 29:
                s = b.state()
                T = imu_to_deck(*s.ship_pos[:3], *s.ship_pos[3:], (mount["x_B"], mount["y_B"], mount["z_B"]))
                world = T[:3, :3] @ s.payload_deck + T[:3, 3]
                worst = max(worst, float(np.linalg.norm(world - s.payload_world)))
        moved = float(np.linalg.norm(s.payload_world - s.payload_deck))
        assert moved > 1.0 and worst < 1e-6, (worst, moved)
    finally:
        b.close()
