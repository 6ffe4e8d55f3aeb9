"""The campaign engine: items (campaigns/spec.py) run on a local process pool or a Dask cluster,
each through the in-process lockstep runner; results cached by a hash of everything that
determines them, so a resumed campaign re-runs nothing it finished; a provenance ledger.

    results = execute(items, out_dir)                        # process pool, one run per core
    results = execute(items, out_dir, dask="local")          # a LocalCluster
    results = execute(items, out_dir, dask="tcp://host:8786")  # an existing cluster

Writes ``out_dir/cache/<digest>.json`` per run, ``results.csv`` (what the runs determine,
in item order: no wall times, so two backends give the same file) and ``ledger.json``
(git revision, code and config digests, package versions, seeds). A failed run is reported
and recorded, not fatal. Not real-time; each worker limits BLAS to one thread.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import multiprocessing
import os
import platform
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields
from importlib import metadata
from pathlib import Path
from typing import Any

from .spec import RunItem

PACKAGES = ("protocol", "plant_server", "rt_controller", "runner", "kbc_config", "campaigns")
VERSIONED = ("numpy", "scipy", "casadi", "pybullet", "mujoco", "wavespectra", "msgpack")

METRICS = (
    "rmse_x",
    "rmse_y",
    "rmse_z",
    "rmse_l",
    "rmse_xy",
    "active_rmse",
    "end_stop_reached",
    "end_stop_margin_m",
    "saturated_max_s",
    "clamped_frac",
    "command_step_max",
    "sup_transitions",
    "sup_below_full_s",
    "payload_error_max_m",
    "ticks",
    "sim_time_s",
    "nonfinite",
    "error",
)


def code_digest() -> tuple[str, dict[str, str]]:
    """A digest of every source file of the packages that run, every packaged config, and the
    versions of the libraries that compute; and the configs' own hashes (for the ledger)."""
    import kbc_config

    h = hashlib.sha256()
    for pkg in PACKAGES:
        mod = __import__(pkg)
        root = Path(mod.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    configs: dict[str, str] = {}
    for d in reversed(kbc_config.config_dirs()):  # packaged first, overrides win
        for f in sorted(Path(d).rglob("*.toml")):
            configs[str(f.relative_to(d))] = hashlib.sha256(f.read_bytes()).hexdigest()[:16]
    h.update(json.dumps(configs, sort_keys=True).encode())
    h.update(json.dumps(versions(), sort_keys=True).encode())
    return h.hexdigest()[:20], configs


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in VERSIONED:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "absent"
    return out


def git_revision() -> dict:
    try:
        here = Path(__file__).resolve().parent.parent
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if rev.returncode == 0:
            return {"rev": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"rev": None, "dirty": None}


# ------------------------------------------------------------------ the worker side
_MODELS: dict = {}


def run_item(item: dict) -> dict:
    """Run one item (a RunItem's JSON) in this process; never raises: failures are outcomes."""
    from rt_controller.config import load_scenario_control
    from rt_controller.models import create_model
    from runner import RunSpec, run_lockstep

    t0 = time.monotonic()
    try:
        names = {f.name for f in fields(RunSpec)}
        spec = RunSpec(**{k: v for k, v in item["spec"].items() if k in names})
        told = load_scenario_control(spec.scenario, spec.scenario_overrides).payload_mass_kg
        key = (spec.model, str(spec.crane_file), told)
        if key not in _MODELS:
            _MODELS[key] = create_model(spec.model, spec.crane_file, dynamics="compiled", payload_mass_kg=told)
        r = run_lockstep(spec, model=_MODELS[key])
        return {"ok": True, "summary": r.to_summary(), "wall_s": time.monotonic() - t0}
    except Exception as exc:  # a run that fails is reported, not fatal
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc()[-4000:],
            "wall_s": time.monotonic() - t0,
        }


def metrics(outcome: dict) -> dict[str, Any]:
    """The flat, determined quantities of one run's outcome (results.csv columns)."""
    if not outcome.get("ok"):
        return {k: (outcome.get("error") if k == "error" else None) for k in METRICS}
    s = outcome["summary"]
    r = s["rmse_m"]
    env = s.get("envelope", {})
    sup = s.get("supervisor", {})
    margins = [v for v in env.get("end_stop_margin_m", {}).values() if v is not None]
    xy = None if r["x"] is None or r["y"] is None else (r["x"] + r["y"]) / 2
    return {
        "rmse_x": r["x"],
        "rmse_y": r["y"],
        "rmse_z": r["z"],
        "rmse_l": r["l"],
        "rmse_xy": xy,
        # 9-DOF stack: the pooled RMSE of the sections in the right compensation mode (Table 3's)
        "active_rmse": s.get("frame_sections", {}).get("table2", {}).get("active_pooled_m"),
        "end_stop_reached": env.get("end_stop_reached"),
        "end_stop_margin_m": min(margins) if margins else None,
        "saturated_max_s": env.get("saturated_max_s"),
        # the share of ticks whose command was clamped to an actuator's limit (the SMC's relay term
        # at or above a saturation: design-notes §14); the plant's SATURATED flag reads the lagged force
        "clamped_frac": round(s.get("clamped_commands", 0) / s["ticks"], 4) if s["ticks"] else None,
        # the largest per-actuator RMS command change per tick, a fraction of the saturation (chattering)
        "command_step_max": max(s["command_step_rms"]) if s.get("command_step_rms") else None,
        "sup_transitions": sup.get("transitions"),
        "sup_below_full_s": sup.get("below_full_s"),
        "payload_error_max_m": env.get("payload_error_max_m"),
        "ticks": s["ticks"],
        "sim_time_s": s["sim_time_s"],
        "nonfinite": s.get("nonfinite_suppressed"),
        "error": s.get("error"),
    }


# ------------------------------------------------------------------ the driver side
def _progress_printer(total: int, quiet: bool) -> Callable[[int, RunItem, dict, bool], None]:
    t0 = time.monotonic()
    tty = sys.stderr.isatty()
    ran = [0]

    def show(done: int, item: RunItem, outcome: dict, cached: bool) -> None:
        if quiet:
            return
        if not cached:
            ran[0] += 1
        el = time.monotonic() - t0
        left = total - done
        eta = el / ran[0] * left if ran[0] else float("nan")
        m = metrics(outcome)
        what = " ".join(f"{k}={v}" for k, v in item.labels.items())
        res = f"xy {m['rmse_xy']:.4f}" if m["rmse_xy"] is not None else f"FAILED {str(m['error'])[:60]}"
        line = (
            f"[{done:4d}/{total}] {100 * done / total:5.1f}%  ETA {eta / 60:5.1f} min  {what}  {res}"
            f"{'  (cached)' if cached else ''}"
        )
        print(("\r" + line[:150].ljust(150)) if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    return show


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt in the main thread while the pool runs (so that a killed
    campaign ends its workers instead of orphaning them); elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    prev = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, prev)


def execute(
    items: list[RunItem],
    out: Path,
    workers: int | None = None,
    dask: str | None = None,
    quiet: bool = False,
    name: str = "campaign",
) -> list[dict]:
    """Run every item not already in ``out/cache``; returns, in item order, dicts with ``labels``,
    ``digest``, ``outcome`` and ``metrics``; writes results.csv and ledger.json."""
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "cache"
    cache.mkdir(exist_ok=True)
    code, configs = code_digest()
    digests = [it.digest(code) for it in items]
    outcomes: dict[int, dict] = {}
    cached_n = 0
    for i, d in enumerate(digests):
        f = cache / f"{d}.json"
        if f.exists():
            try:
                o = json.loads(f.read_text())["outcome"]
            except (json.JSONDecodeError, KeyError):
                f.unlink()  # a half-written entry: run it again
                continue
            if o.get("ok"):  # a failed run is run again on resume (its cause may be fixed)
                outcomes[i] = o
                cached_n += 1
    first: dict[str, int] = {}
    for i, d in enumerate(digests):
        first.setdefault(d, i)
    todo = [i for i in range(len(items)) if i not in outcomes and first[digests[i]] == i]  # equal runs run once
    show = _progress_printer(len(items), quiet)
    done = 0
    for i in sorted(outcomes):
        done += 1
        show(done, items[i], outcomes[i], True)

    def finish(i: int, outcome: dict) -> None:
        nonlocal done
        outcomes[i] = outcome
        tmp = cache / f".{digests[i]}.tmp"
        tmp.write_text(json.dumps({"item": items[i].to_json(), "outcome": outcome}, default=str))
        os.replace(tmp, cache / f"{digests[i]}.json")  # atomic: an interrupt leaves no half entry
        done += 1
        show(done, items[i], outcome, False)

    t0 = time.monotonic()
    if todo and dask:
        _run_dask(items, todo, dask, workers, finish)
    elif todo:
        n = workers or max(1, min(len(todo), os.cpu_count() or 1))
        ctx = multiprocessing.get_context("spawn")
        with _sigterm_as_interrupt(), ProcessPoolExecutor(n, mp_context=ctx) as pool:
            futs = {pool.submit(run_item, items[i].to_json()): i for i in todo}
            try:
                for fut in as_completed(futs):
                    finish(futs[fut], fut.result())
            except KeyboardInterrupt:  # Ctrl-C or SIGTERM: end the workers now, keep what is cached
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    proc.terminate()
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    wall = time.monotonic() - t0
    for i, d in enumerate(digests):
        if i not in outcomes:
            outcomes[i] = outcomes[first[d]]
    if not quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    rows = [
        {"labels": items[i].labels, "digest": digests[i], "outcome": outcomes[i], "metrics": metrics(outcomes[i])}
        for i in range(len(items))
    ]
    write_results(rows, out / "results.csv")
    ledger = {
        "campaign": name,
        "git": git_revision(),
        "code_digest": code,
        "configs": configs,
        "versions": versions(),
        "runs": len(items),
        "ran_now": len(todo),
        "from_cache": cached_n,
        "failed": sum(not r["outcome"].get("ok") for r in rows),
        "backend": dask or f"pool({workers or 'auto'})",
        "wall_s_this_invocation": round(wall, 1),
        "seeds": sorted({str(v) for it in items for k, v in it.labels.items() if "seed" in k}),
    }
    if todo:
        ran_sim = sum((outcomes[i].get("summary") or {}).get("sim_time_s", 0.0) or 0.0 for i in todo)
        ledger["throughput_sim_s_per_wall_s"] = round(ran_sim / wall, 2) if wall > 0 else None
    (out / "ledger.json").write_text(json.dumps(ledger, indent=2, default=str))
    return rows


def _run_dask(items: list[RunItem], todo: list[int], address: str, workers: int | None, finish) -> None:
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    cluster = None
    if address == "local":
        cluster = LocalCluster(
            n_workers=workers or (os.cpu_count() or 1), threads_per_worker=1, processes=True, dashboard_address=""
        )
        client = Client(cluster)
    else:
        client = Client(address)
    try:
        futs = {}
        for i in todo:
            futs[client.submit(run_item, items[i].to_json(), pure=False, key=f"run-{i}-{time.monotonic_ns()}")] = i
        for fut in dask_completed(list(futs)):
            finish(futs[fut], fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_results(rows: list[dict], path: Path) -> None:
    """results.csv: one row per run in item order; labels, then METRICS, then the run's digest."""
    label_keys: list[str] = []
    for r in rows:
        for k in r["labels"]:
            if k not in label_keys:
                label_keys.append(k)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*label_keys, *METRICS, "digest"])
        for r in rows:
            m = r["metrics"]
            w.writerow([*(r["labels"].get(k) for k in label_keys), *(_fmt(m[k]) for k in METRICS), r["digest"]])


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return "" if v is None else v
