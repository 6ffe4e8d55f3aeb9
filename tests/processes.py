"""Start our processes for tests, on loopback, and always clean them up."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@contextmanager
def plant_process(*extra: str, key: str | None = None, timeout: float = 30.0):
    """Run ``python -m plant_server --port 0 --data-port 0``; yield (proc, ports, stderr path)."""
    args = [sys.executable, "-m", "plant_server", "--port", "0", "--data-port", "0", *extra]
    if key:
        args += ["--key", key]
    import tempfile
    err = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        end = time.monotonic() + timeout
        ports = None
        while time.monotonic() < end:
            line = proc.stdout.readline()
            if line.startswith("LISTENING "):
                ports = json.loads(line[len("LISTENING "):])
                break
            if not line and proc.poll() is not None:
                break
        if ports is None:
            raise RuntimeError(f"plant did not start: {Path(err.name).read_text()[-2000:]}")
        yield proc, ports, Path(err.name)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        err.close()
