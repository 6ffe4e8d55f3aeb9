"""The conformance kit passes strict peers in every mode and fails faulty ones (loopback only).

Each fault of the toy peers (tests/reference_peers.py) breaks one rule of SPEC.md; its case
names the checks that must fail (MUST) or warn (SHOULD) and nothing else may, except where a
broken session ends early (``cascade``: the ids of the checks that then cannot pass either).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from reference_peers import ToyController, ToyPlant

from protocol.conformance import ControllerChecker, PlantChecker, Report

pytestmark = pytest.mark.process

KEY = b"conformance-key"
MODES = ("nrt", "srt", "hrt")
QUIET = 0.15
IDLE = 1.2  # the idle timeout of the toys and the kit (SPEC.md's 3 s, scaled down; the peers beat faster)


def run_plant(faults=(), key=None, modes=MODES, only=None, groups=None, **toy) -> Report:
    plant = ToyPlant(key, frozenset(faults), idle_timeout_s=IDLE, heartbeat_s=0.25, **toy)
    try:
        chk = PlantChecker(
            "127.0.0.1", plant.port, key, timeout=2.0, quiet=QUIET, modes=modes, only=only, groups=groups, idle_s=IDLE
        )
        return chk.run()
    finally:
        plant.close()


def run_controller(faults=(), key=None, mode="nrt", runs=2, steps=None, remember_fallback=True, **kit) -> Report:
    kit.setdefault("min_session_s", IDLE + 0.3)  # longer than the idle timeout: heartbeats and the idle rule observed
    chk = ControllerChecker("127.0.0.1", 0, key, timeout=3.0, quiet=QUIET, idle_timeout=IDLE, **kit)
    ctrl = ToyController(
        "127.0.0.1",
        chk.port,
        key,
        frozenset(faults),
        mode=mode,
        runs=runs,
        steps=steps,
        remember_fallback=remember_fallback,
    )
    try:
        return chk.run()
    finally:
        ctrl.close()


def assert_exactly(rep: Report, fail=(), warn=(), cascade=()) -> None:
    fail, warn = set(fail), set(warn)
    assert fail <= rep.failed, rep.table()
    assert warn <= rep.warned, rep.table()
    others = (rep.failed - fail) | (rep.warned - warn)
    assert not {i for i in others if not (cascade and i.startswith(tuple(cascade)))}, rep.table()


# ====================================================================== the kit against a plant
def test_kit_passes_the_strict_toy_plant_in_every_mode():
    rep = run_plant(session_lag_s=0.03)  # STATEs sent before the plant takes a STOP or RESET are not its answer
    assert rep.passed and not rep.warned, rep.table()
    ids = {c.id for c in rep.rows}
    for mode in MODES:
        assert {
            f"{mode}.ready_states_not_running",
            f"{mode}.running_state_after_start",
            f"{mode}.brakes_held_until_first_command",
            f"{mode}.rejects_non_finite",
            f"{mode}.rejects_echo_from_before_start",
            f"{mode}.stop_start_applies_again",
            f"{mode}.command_timeout_stops",
            f"{mode}.timeout_start_applies_again",
            f"{mode}.reset_restores_initial_condition",
            f"{mode}.bye_closes_session",
        } <= ids, mode
    assert {
        "hello.v2_rejected_naming_versions",
        "version.v1_1_hello_accepted_as_v1_1",
        "version.v1_0_hello_answered_as_v1_0",
        "configure.zero_rate_rejected",
        "configure.unknown_scenario_rejected",
        "configure.message_not_allowed_is_fatal",
        "lifecycle.second_session_runs",
        "heartbeat.session_kept_open_by_heartbeats",
        "auth.unexpected_tag_hello_refused",
        "nrt.nrt_resends_unanswered_state",
        "srt.stale_brake_released_by_command",
        "hrt.missed_period_stops_deadline_miss",
        "hrt.periods_before_first_command_not_faults",
    } <= ids


def test_kit_passes_the_strict_toy_plant_with_a_key():
    rep = run_plant(key=KEY, modes=("srt",), only={"hello", "auth"}, groups={"negatives"})
    assert rep.passed and not rep.warned, rep.table()
    assert {"auth.wrong_key_hello_refused", "auth.missing_tag_hello_refused", "srt.rejects_bad_tag"} <= {
        c.id for c in rep.rows
    }


def test_kit_checks_a_v1_0_plant_as_v1_0():
    rep = run_plant(modes=("nrt",), only={"version", "heartbeat"}, groups={"ready"}, minor=0)
    assert rep.passed, rep.table()
    assert rep.get("version.plant_speaks_v1_0") is not None
    assert rep.get("heartbeat.plant_sends_heartbeats").result == "skip"
    assert rep.get("nrt.error_operator_closes_session").result == "pass"


NONE: set[str] = set()
GROUPS = {  # the parts of the mode sections each fault concerns (the session, START and the first command always run)
    "skip_checks": {"negatives"},
    "running_in_ready": {"ready", "stop", "reset"},
    "no_ready_stream": {"ready"},
    "nrt_ready_t_advances": {"ready"},
    "no_reset": {"reset"},
    "applies_after_stop": {"stop", "reset"},
    "applies_pre_start_echo": {"negatives"},
    "no_command_timeout": {"timeout"},
    "no_deadline_miss": {"missed_period"},
    "hrt_faults_before_first_command": {"stop", "timeout"},
    "stale_brake_sticks": {"stale_brake"},
    "stale_brake_stops": {"stale_brake", "timeout"},
}
PLANT_CASES = [
    # fault(s), modes, common sections, key, must fail, must warn, cascade
    # independent faults share a run
    (
        ("accept_any_version", "configure_error", "ignores_bye"),
        (),
        {"hello", "version", "configure", "lifecycle"},
        None,
        {
            "hello.v2_rejected_naming_versions",
            "hello.bad_model_rejected",
            "hello.bad_dof_names_rejected",
            "hello.bad_role_rejected",
            "hello.bad_command_kind_rejected",
            "hello.bad_rate_rejected",
            "version.bye_closes_session",
            "lifecycle.plant_closes_after_end",
        }
        | {
            f"configure.{n}_rejected"
            for n in (
                "bad_mode",
                "zero_rate",
                "excess_rate",
                "zero_port",
                "port_over_65535",
                "zero_timeout",
                "negative_timeout",
                "unknown_scenario",
            )
        },
        NONE,
        (),
    ),
    (
        ("no_heartbeats", "nrt_ready_t_advances"),
        ("nrt",),
        {"heartbeat"},
        None,
        NONE,
        {"heartbeat.plant_sends_heartbeats", "nrt.ready_t_not_advancing"},
        (),
    ),
    (
        ("minor_in_v10_accept", "heartbeats_in_v10"),
        (),
        {"version"},
        None,
        {"version.v1_0_hello_answered_as_v1_0"},
        {"version.v1_0_no_plant_heartbeats"},
        (),
    ),
    (
        ("no_start_brake", "stale_brake_sticks"),
        ("srt",),
        set(),
        None,
        {"srt.brakes_held_until_first_command", "srt.stale_brake_released_by_command"},
        NONE,
        (),
    ),
    (
        ("skip_checks", "no_resend"),
        ("nrt",),
        set(),
        None,
        {
            "nrt.rejects_bad_length",
            "nrt.rejects_non_finite",
            "nrt.rejects_unexpected_tag",
            "nrt.rejects_other_session",
            "nrt.rejects_stale_seq",
            "nrt.rejects_oversized",
            "nrt.rejects_unknown_header_flags",
            "nrt.nrt_resends_unanswered_state",
        },
        NONE,
        (),
    ),
    # READY streaming
    (
        "running_in_ready",
        ("srt",),
        set(),
        None,
        {
            "srt.ready_states_not_running",
            "srt.reset_in_ready_stays_ready",
            "srt.stop_not_running",
            "srt.reset_in_running_to_ready",
        },
        NONE,
        (),
    ),
    ("no_ready_stream", ("nrt",), set(), None, NONE, {"nrt.ready_streams_every_0_1_s"}, ()),
    # CONFIGURE refusals
    # version negotiation
    # heartbeats
    (
        "idle_ignores_heartbeats",
        ("nrt",),
        {"heartbeat"},
        None,
        {"heartbeat.session_kept_open_by_heartbeats"},
        NONE,
        ("nrt.", "heartbeat.plant_sends_heartbeats"),
    ),
    # life cycle
    ("no_reset", ("srt",), set(), None, {"srt.reset_restores_initial_condition"}, NONE, ()),
    # a plant that applies COMMANDs outside RUNNING also applies those in flight when RESET comes
    # (UDP, sent just before the RESET on TCP) and so may have moved off the initial condition by
    # the kit's sample: reset_restores_initial_condition may fail with it (CI: 3e-1 after RESET);
    # and a COMMAND in flight at the STOP releases its brakes: stop_brakes_on may warn (a slow
    # hour, 2026-12-20: flags NONE after the STOP)
    (
        "applies_after_stop",
        ("srt",),
        set(),
        None,
        {"srt.stop_commands_ignored", "srt.reset_commands_ignored"},
        NONE,
        ("srt.reset_restores_initial_condition", "srt.stop_brakes_on"),
    ),
    (
        "applies_pre_start_echo",
        ("nrt", "srt"),
        set(),
        None,
        {"nrt.rejects_echo_from_before_start", "srt.rejects_echo_from_before_start"},
        NONE,
        (),
    ),
    (
        "busy_takes_over",
        ("nrt",),
        {"lifecycle"},
        None,
        {"lifecycle.first_session_still_served"},
        NONE,
        ("nrt.", "lifecycle.first_session_still_served"),
    ),
    # timeouts, HRT, the stale-command brake
    (
        "no_command_timeout",
        ("nrt", "srt"),
        set(),
        None,
        {"nrt.command_timeout_stops", "srt.command_timeout_stops"},
        NONE,
        (),
    ),
    ("no_deadline_miss", ("hrt",), set(), None, {"hrt.missed_period_stops_deadline_miss"}, NONE, ()),
    (
        "hrt_faults_before_first_command",
        ("hrt",),
        set(),
        None,
        {"hrt.periods_before_first_command_not_faults", "hrt.command_timeout_stops"},
        NONE,
        (),
    ),
    (
        "stale_brake_stops",
        ("srt",),
        set(),
        None,
        {"srt.no_stop_before_command_timeout", "srt.command_timeout_stops"},
        NONE,
        (),
    ),
    # authentication
    (
        "busy_ignores_tags",
        ("nrt",),
        {"auth"},
        KEY,
        {"auth.wrong_key_hello_refused", "auth.missing_tag_hello_refused"},
        {"auth.wrong_key_hello_refused_with_error", "auth.missing_tag_hello_refused_with_error"},
        (),
    ),
    (
        "busy_ignores_tags",
        ("nrt",),
        {"auth"},
        None,
        {"auth.unexpected_tag_hello_refused"},
        {"auth.unexpected_tag_hello_refused_with_error"},
        (),
    ),
]


@pytest.mark.parametrize(
    "fault,modes,only,key,fail,warn,cascade",
    PLANT_CASES,
    ids=[f"{c[0] if isinstance(c[0], str) else '+'.join(c[0])}{'-key' if c[3] else ''}" for c in PLANT_CASES],
)
def test_kit_fails_a_faulty_plant_exactly_where_it_should(fault, modes, only, key, fail, warn, cascade):
    faults = (fault,) if isinstance(fault, str) else fault
    groups = set().union(*(GROUPS.get(f, set()) for f in faults))
    rep = run_plant(faults, key, modes, only, groups)
    assert rep.passed is not bool(fail), rep.table()
    assert_exactly(rep, fail, warn, cascade)


# ====================================================================== the kit against a controller
@pytest.mark.parametrize(
    "mode,key,plant_minor",
    [("nrt", KEY, 1), ("srt", None, 0), ("hrt", None, 1)],  # v1.1 SRT, unkeyed NRT: the one-session-per-mode test
)
def test_kit_passes_the_strict_toy_controller(mode, key, plant_minor):
    # v1.0 plant: each run offers v1.1 again (a new process), refused each time
    rep = run_controller(key=key, mode=mode, plant_minor=plant_minor, runs=2, remember_fallback=plant_minor == 1)
    assert rep.passed and not rep.warned, rep.table()
    ids = {c.id for c in rep.rows if c.result == "pass"}
    assert {
        f"{mode}.command_answers_running_state",
        f"{mode}.answers_only_running_states",
        f"{mode}.ignores_non_finite",
        f"{mode}.sends_heartbeats",
        f"{mode}.session_not_idle",
        f"{mode}.obeys_plant_stop",
        f"{mode}.ends_with_bye" if plant_minor else f"{mode}.ends_with_error_operator",
        "reject.configure_reject_handled",
    } <= ids
    if plant_minor == 0:
        assert "version.controller_reconnects_without_minor" in ids
    if mode == "nrt":
        assert "nrt.nrt_resend_answered_unchanged" in ids


def test_kit_checks_one_controller_session_per_mode():
    rep = run_controller(mode="nrt,srt,hrt", runs=3, modes=MODES, reject_check=False, min_session_s=0.8)
    assert rep.passed, rep.table()
    assert {f"{m}.configure_mode_expected" for m in MODES} <= {c.id for c in rep.rows if c.result == "pass"}


def test_kit_checks_the_end_of_a_run_the_controller_ends_itself():
    rep = run_controller(mode="srt", runs=1, steps=40, reject_check=False)
    assert rep.passed and not rep.warned, rep.table()
    assert rep.get("srt.session_ended_during_checks") is not None
    for cid in ("srt.ends_with_bye", "srt.stop_before_bye", "srt.no_commands_after_stop"):
        assert rep.get(cid).result == "pass", rep.table()


CONTROLLER_CASES = [
    # faults (independent ones share a run), mode, plant minor, must fail, must warn
    (
        ("skip_checks", "restep_on_resend", "error_at_end", "start_after_reject"),
        "nrt",
        1,
        {
            "nrt.ignores_bad_length",
            "nrt.ignores_non_finite",
            "nrt.ignores_unexpected_tag",
            "nrt.ignores_other_session",
            "nrt.ignores_oversized",
            "nrt.ignores_unknown_header_flags",
            "nrt.nrt_resend_answered_unchanged",
            "reject.no_message_outside_the_state_machine",
        },
        {"nrt.ends_with_bye", "nrt.no_error_at_a_normal_end"},
    ),
    (
        ("unclamped", "answers_ready", "ignores_stop", "hangs_after_reject"),
        "srt",
        1,
        {"srt.command_within_limits"},
        {"srt.answers_only_running_states", "srt.obeys_plant_stop", "reject.configure_reject_handled"},
    ),
    (("no_heartbeat",), "hrt", 1, {"hrt.session_not_idle"}, {"hrt.sends_heartbeats"}),
    (
        ("bye_in_v10",),
        "nrt",
        0,
        {"nrt.no_message_outside_the_state_machine", "reject.no_message_outside_the_state_machine"},
        {"nrt.ends_with_error_operator"},
    ),
    (("no_fallback",), "nrt", 0, {"version.controller_reconnects_without_minor", "reject.hello_without_minor"}, NONE),
]


@pytest.mark.parametrize(
    "faults,mode,plant_minor,fail,warn", CONTROLLER_CASES, ids=["+".join(c[0]) for c in CONTROLLER_CASES]
)
def test_kit_fails_a_faulty_controller_exactly_where_it_should(faults, mode, plant_minor, fail, warn):
    short = {} if "no_heartbeat" in faults else {"min_session_s": 0.8}
    rep = run_controller(faults, mode=mode, plant_minor=plant_minor, runs=2, **short)
    assert rep.passed is not bool(fail), rep.table()
    assert_exactly(rep, fail, warn)


# ====================================================================== the command line
def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "protocol.conformance", *args], capture_output=True, text=True, timeout=timeout
    )


def _cli_runs(*argvs: list[str], timeout: float = 120) -> list[tuple[int, str]]:
    """Run several kit command lines at once; (exit status, stdout) of each."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "protocol.conformance", *a],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for a in argvs
    ]
    out = []
    try:
        for pr in procs:
            so, se = pr.communicate(timeout=timeout)
            out.append((pr.returncode, so + se))
    finally:
        for pr in procs:
            if pr.poll() is None:
                pr.kill()
                pr.wait(10)
    return out


def test_cli_help_per_subcommand():
    top = _cli("--help")
    assert top.returncode == 0 and "plant" in top.stdout and "controller" in top.stdout
    pl = _cli("plant", "--help")
    assert pl.returncode == 0 and "Check a plant" in pl.stdout and "--mode" in pl.stdout and "--only" in pl.stdout
    ct = _cli("controller", "--help")
    assert ct.returncode == 0 and "Check a controller" in ct.stdout and "--plant-minor" in ct.stdout
    assert pl.stdout != top.stdout != ct.stdout
    bad = _cli("plant", "127.0.0.1:1", "--mode", "xrt")
    assert bad.returncode == 2 and "xrt" in bad.stderr


def test_cli_json_report_and_exit_status():
    plants = ToyPlant(), ToyPlant()
    try:
        (rc, out), (rc_t, table), (rc_bad, bad) = _cli_runs(
            ["plant", f"127.0.0.1:{plants[0].port}", "--mode", "nrt", "--only", "configure", "--groups", "", "--json"],
            ["plant", f"127.0.0.1:{plants[1].port}", "--mode", "srt", "--only", "hello", "--groups", "ready"],
            ["plant", "127.0.0.1:1", "--timeout", "1", "--json"],
        )
    finally:
        for pl in plants:
            pl.close()
    assert rc == 0, out
    rep = json.loads(out[: out.rindex("}") + 1])
    assert rep["passed"] and rep["peer"] == "plant" and rep["modes"] == ["nrt"] and rep["counts"]["fail"] == 0
    ids = {c["id"] for c in rep["checks"]}
    assert "configure.zero_port_rejected" in ids and "nrt.command_applied_and_stepped" in ids
    assert all({"id", "section", "name", "level", "result", "detail"} <= set(c) for c in rep["checks"])
    assert rc_t == 0 and "0 failed" in table and "srt.streams_at_state_rate" in table, table
    assert rc_bad == 1 and json.loads(bad[: bad.rindex("}") + 1])["checks"][0]["id"] == "connect.tcp_connect"
