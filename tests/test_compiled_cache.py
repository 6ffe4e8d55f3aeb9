"""The compiled-function cache (rt_controller/models/compiled.py): concurrent builders of one
library compile it once, and the library they all load is the same and evaluates correctly."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

BUILD = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import casadi as ca
    from rt_controller.models.compiled import load_functions
    x = ca.SX.sym("x", 2)
    f = ca.Function("cache_probe", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))])
    fns, so = load_functions({"cache_probe": f}, "cache_probe", "k1", True, cache_dir=Path(sys.argv[1]))
    (out,) = fns["cache_probe"]([2.0, 0.5])
    print(so, float(out[0, 0]), float(out[1, 0]))
    """
)


def test_concurrent_builders_compile_once(tmp_path):
    calls = tmp_path / "cc-calls"
    cc = tmp_path / "cc"
    # a compiler that records each call and takes its time, so the builders overlap
    cc.write_text(f'#!/bin/sh\necho "$@" >> {calls}\nsleep 1\nexec gcc "$@"\n')
    cc.chmod(0o755)
    cache = tmp_path / "cache"
    env = {**os.environ, "CC": str(cc)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BUILD, str(cache)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(3)
    ]
    try:
        outs = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    lines = {o.strip() for o, _ in outs}
    assert len(lines) == 1, lines  # one library, the same values
    so, prod, sine = lines.pop().split()
    assert float(prod) == pytest.approx(1.0) and float(sine) == pytest.approx(0.9092974268256817)
    assert len(calls.read_text().splitlines()) == 1, calls.read_text()
    assert sorted(p.name for p in cache.iterdir()) == ["cache_probe_k1.so", "cache_probe_k1.so.lock"]


def test_a_source_edited_after_import_keeps_the_key_of_the_code_imported(tmp_path):
    """compiled.source_bytes: a module's bytes are read once per process (pinned at the import of
    the modules that generate code), so a library's key names the code this process generates,
    not a later edit on disk (which made a running campaign compile old code under the new key)."""
    from rt_controller.models import compiled

    f = tmp_path / "gen.py"
    f.write_text("x = 1\n")
    compiled.pin_sources(f)
    before = compiled.source_hash(["p"], [f])
    f.write_text("x = 2\n")
    assert compiled.source_hash(["p"], [f]) == before
    g = tmp_path / "other.py"  # not pinned: read at its first use, then held
    g.write_text("y = 1\n")
    first = compiled.source_hash([], [g])
    g.write_text("y = 2\n")
    assert compiled.source_hash([], [g]) == first
    import rt_controller.smc as smc  # the generating modules pinned themselves at import

    assert os.path.realpath(smc.__file__) in compiled._SOURCES
