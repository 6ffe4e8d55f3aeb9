"""The conformance kit passes conforming peers and fails faulty ones (loopback only)."""
from __future__ import annotations

import subprocess
import sys
import threading

import pytest

from protocol.conformance import ControllerChecker, PlantChecker
from reference_peers import ToyController, ToyPlant

KEY = b"conformance-key"


@pytest.mark.parametrize("key", [None, KEY])
def test_kit_passes_conforming_plant(key):
    plant = ToyPlant(key)
    try:
        rep = PlantChecker("127.0.0.1", plant.port, key, timeout=2.0, quiet=0.15).run()
    finally:
        plant.close()
    assert rep.passed, rep.table()
    names = {n for n, _, _ in rep.rows}
    assert {"hello_bad_version_rejected", "rejects_bad_length", "rejects_non_finite", "rejects_stale_seq",
            "rejects_bad_tag", "rejects_other_session", "nrt_waits_for_command", "nrt_resends_unanswered_state"} <= names


@pytest.mark.parametrize("fault,failing", [
    ("accept_any_version", "hello_bad_version_rejected"),
    ("skip_checks", "rejects_"),  # an unvalidating plant breaks on the first bad command
    ("no_resend", "nrt_resends_unanswered_state"),
])
def test_kit_fails_faulty_plant(fault, failing):
    plant = ToyPlant(None, frozenset({fault}))
    try:
        rep = PlantChecker("127.0.0.1", plant.port, None, timeout=2.0, quiet=0.15).run()
    finally:
        plant.close()
    assert not rep.passed
    assert any(n.startswith(failing) and not ok for n, ok, _ in rep.rows), rep.table()


def _run_controller_check(key, faults=frozenset()):
    chk = ControllerChecker("127.0.0.1", 0, key, timeout=5.0, quiet=0.15)
    ctrl = ToyController("127.0.0.1", chk.port, key, faults)
    try:
        return chk.run()
    finally:
        ctrl.close()


@pytest.mark.parametrize("key", [None, KEY])
def test_kit_passes_conforming_controller(key):
    rep = _run_controller_check(key)
    assert rep.passed, rep.table()


@pytest.mark.parametrize("fault,failing", [("skip_checks", "ignores_non_finite"),
                                           ("unclamped", "command_within_limits"),
                                           ("restep_on_resend", "nrt_resend_answered_unchanged")])
def test_kit_fails_faulty_controller(fault, failing):
    rep = _run_controller_check(None, frozenset({fault}))
    assert (failing, False) in {(n, ok) for n, ok, _ in rep.rows}, rep.table()


def test_cli_exit_status_and_table():
    plant = ToyPlant()
    try:
        out = subprocess.run([sys.executable, "-m", "protocol.conformance", "plant", f"127.0.0.1:{plant.port}",
                              "--timeout", "2"], capture_output=True, text=True, timeout=120)
    finally:
        plant.close()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "passed, 0 failed" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "protocol.conformance", "plant", "127.0.0.1:1", "--timeout", "1"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "tcp_connect" in bad.stdout
