"""The seas family (configs/seas/family.toml), crane-seas, and the anti-sway stack's promise on it
(issue 13; docs/design-notes.md §7): the family covers what the issue asks, its errors name file
and key, the quick subset keeps the promise, and the supervisor catches a forced divergence."""

from __future__ import annotations

import csv
import multiprocessing
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from campaigns.seas import load_family
from kbc_config import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.unit
def test_the_family_covers_the_issue():
    fam = load_family(None)
    assert len(fam.seas) >= 24 and len({s.id for s in fam.seas}) == len(fam.seas)
    assert {s.sea_state for s in fam.seas} == {3, 4, 5, 6, 7}
    assert len({s.spectrum for s in fam.seas}) >= 2
    assert min(s.heading_deg for s in fam.seas) == 0.0 and max(s.heading_deg for s in fam.seas) == 180.0
    assert len({s.speed_kn for s in fam.seas}) >= 2
    assert any(any(v != 0.0 for v in s.mounting_m) for s in fam.seas)  # off the motion reference point
    assert len(fam.seeds) >= 3 and set(fam.trajectories) >= {"s1-nominal", "s2-disturbance"}
    assert {"default", "paper", "wave1"} <= set(fam.variants)
    quick = [s for s in fam.seas if s.id in fam.quick["seas"]]
    assert len(quick) == len(fam.quick["seas"]) >= 3
    # crane-seas --rate: every run's controller at that rate; the scaled_layers variant sets the SMC's option
    from campaigns.seas import items

    its = items(fam, quick=True, variant="scaled_layers", rate_hz=1000.0)
    assert {i.spec["rate_hz"] for i in its} == {1000.0}
    assert {i.spec["controller_overrides"]["smc"]["layer_period_s"] for i in its} == {0.01}
    with pytest.raises(ValueError, match="--rate"):
        items(fam, quick=True, rate_hz=0.0)


@pytest.mark.unit
def test_family_errors_name_file_and_key(tmp_path):
    good = (ROOT / "configs" / "seas" / "family.toml").read_text()
    bad = tmp_path / "f.toml"
    for old, new, words in (
        ('spectrum = "jonswap"', 'spectrum = "jonswapp"', ("spectrum", "jonswap")),
        ("seeds = [1, 2, 3]", 'seeds = "1"', ("seeds",)),
        (
            "[variants.unsupervised]",
            "[variants.unsupervised]\nmodifier = {plumb = 3}",
            ("variants.unsupervised", "plumb"),
        ),
    ):
        assert old in good, old
        bad.write_text(good.replace(old, new, 1))
        with pytest.raises(ConfigError) as e:
            load_family(bad)
        msg = str(e.value)
        assert str(bad) in msg and all(w in msg for w in words), msg


@pytest.mark.process
@pytest.mark.slow
def test_quick_family_keeps_the_promise(tmp_path):
    """crane-seas --quick (3 seas, seed 1, s1 for 60 s, off/static/self-tuning, the shipped
    configs): report, results, per-sea table and plot are written and the promise holds on every
    cell (x/y RMSE no worse than off, no end stop, no saturation over 1 s)."""
    out = tmp_path / "quick"
    r = subprocess.run(
        [sys.executable, "-m", "campaigns.seas", "--quick", "--out", str(out), "--quiet", "--workers", "2"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("report.md", "results.csv", "seas.csv", "seas.png", "ledger.json"):
        assert (out / name).stat().st_size > 0, name
    cells = list(csv.DictReader(open(out / "seas.csv")))
    assert len(cells) == 2 * 3, cells  # static and self-tuning on 3 seas
    broken = [c for c in cells if c["promise_holds"] != "True"]
    assert not broken, broken
    assert all(float(c["reduction"]) > 0.0 for c in cells), cells
    report = (out / "report.md").read_text()
    assert "promise holds on 3 of 3" in report, report


def _run(args) -> dict:
    from campaigns.seas import items
    from runner import RunSpec, run_lockstep

    variant, modifier, sea, duration = args
    fam = load_family(None)
    (it,) = [
        i
        for i in items(fam, variant=variant, seas=[sea], seeds=[1], trajectories=["s1-nominal"], duration_s=duration)
        if i.labels["modifier"] == modifier
    ]
    r = run_lockstep(RunSpec(**it.spec))
    return {
        "error": r.error,
        "xy": (r.rmse_m["x"] + r.rmse_m["y"]) / 2,
        "end_stop": r.details["envelope"]["end_stop_reached"],
        "sat": r.details["envelope"]["saturated_max_s"],
        "events": r.details["supervisor"]["events"],
    }


@pytest.mark.process
@pytest.mark.slow
def test_supervisor_catches_a_forced_divergence():
    """Beam seas in sea state 7 at 10 kn, static modifier. Without the modification clip and the
    supervisor (variant wave1: what wave 1 shipped) the crane runs into its end stops and sways
    worse than with no modifier (measured 2026-12-22: x/y RMSE 3.12 m against 0.43 m off). The
    supervisor alone (variant unclipped) fires, logged, and goes to OFF, but does not undo the
    damage: at its limits the crane cannot return to the unmodified path in time (with the SMC's
    boundary layers of design-notes §15: the jib's end-stop alarm at 47 s, then the swing fault, a
    STOP, at 48 s; with Table 8's: the saturation alarm, 1.39 m). The shipped configuration (clip 0.3
    m and supervisor) keeps the promise (0.28 m, no end stop, no saturation). docs/design-notes.md §7."""
    sea = "ss7-bretschneider-90-10kn-cog"
    jobs = [("wave1", "off", sea, None), ("wave1", "static", sea, None), ("unclipped", "static", sea, None)]
    jobs.append(("default", "static", sea, None))
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        off, wild, supervised, shipped = pool.map(_run, jobs)
    print(f"off {off}\nwave1 {wild}\nunclipped {supervised}\nshipped {shipped}")
    assert off["error"] is None and shipped["error"] is None, (off, shipped)
    assert wild["end_stop"] and wild["xy"] > 1.5 * off["xy"] and not wild["events"], (off, wild)
    assert supervised["events"] and supervised["events"][0]["to"] == "off", supervised  # static: no frozen level
    assert supervised["events"][0]["reason"] in ("saturation", "end stop (d2)"), supervised
    # not undone: a swing fault ends the run (a STOP), or it sways worse than off
    assert supervised["error"] is not None or supervised["xy"] > off["xy"], (off, supervised)
    assert not shipped["end_stop"] and shipped["xy"] <= off["xy"] and shipped["sat"] <= 1.0, (off, shipped)


@pytest.mark.unit
def test_the_kbc9_family_runs_the_nine_dof_stack_told_each_mounting():
    """configs/seas/family-kbc9.toml (issue 18 item 9): the same 30 seas under kbc9-automated, the
    kbc9 model, the Table 3 measure (active_rmse: the sections in the right mode) as the promise's
    metric, and each sea's mounting given to the controller's world-frame terms; the 7-DOF family
    keeps its model, metric and overrides."""
    from campaigns.seas import items

    nine, seven = load_family("seas/family-kbc9.toml"), load_family(None)
    assert [s.id for s in nine.seas] == [s.id for s in seven.seas]
    assert (nine.model, nine.metric, nine.trajectories) == ("kbc9", "active_rmse", ["kbc9-automated"])
    its = items(nine, quick=True)
    assert {i.spec["model"] for i in its} == {"kbc9"}
    for i in its:
        m = i.spec["ship_overrides"]["mounting"]
        assert i.spec["controller_overrides"]["ninedof"]["base_offset_m"] == [m["x_B"], m["y_B"], m["z_B"]]
    assert any(i.spec["controller_overrides"]["ninedof"]["base_offset_m"] != [0.0, 0.0, 0.0] for i in its)
    paper = items(nine, quick=True, variant="paper")[0].spec["controller_overrides"]["ninedof"]
    assert paper["adapt_frames"] == "all" and "base_offset_m" in paper
    assert nine.variants["paper"] == {"ninedof": {"adapt_frames": "all", "damping_per_s": 0.0}}  # items() copies
    # the family's stop-28 variant is the tables' (Table 8's kβ, read from configs/controller.toml)
    from campaigns.ninedof_tables import VARIANTS

    assert nine.variants["table8"] == VARIANTS["ours-table8"]
    s7 = items(seven, quick=True)
    assert {i.spec["model"] for i in s7} == {"kbc7"} and seven.metric == "rmse_xy"
    assert all("ninedof" not in i.spec["controller_overrides"] for i in s7)


@pytest.mark.unit
def test_the_promise_and_the_cells_beyond_the_crane(tmp_path):
    """campaigns.seas.summarise on synthetic results: the promise per cell (reduction >= 0, no end
    stop, no long saturation, no failed seed, off's included), and the report's second count, the
    cells where the crane with compensation off stays in its envelope (no end stop, no fault)."""
    from campaigns.engine import METRICS
    from campaigns.seas import summarise, write_report

    fam = load_family("seas/family-kbc9.toml")

    def row(sea, mod, seed, rmse, stop=False, error=None):
        m = {k: None for k in METRICS}
        m.update(active_rmse=rmse, end_stop_reached=stop, saturated_max_s=0.0, sup_transitions=0, error=error)
        return {"labels": {"sea": sea, "trajectory": "kbc9-automated", "modifier": mod, "seed": seed}, "metrics": m}

    rows = []
    for seed in (1, 2):
        rows += [row("calm", "off", seed, 0.10), row("calm", "selftune", seed, 0.05)]
        rows += [row("worse", "off", seed, 0.10), row("worse", "selftune", seed, 0.12)]
        rows += [row("stop", "off", seed, 0.10), row("stop", "selftune", seed, 0.05, stop=seed == 2)]
        fault = "a pendulum angle 0.81 rad from hanging" if seed == 1 else None
        rows += [row("beyond", "off", seed, None, error=fault)]
        rows += [row("beyond", "selftune", seed, 0.2)]
    cells = {r["sea"]: r for r in summarise(rows, fam)}
    assert cells["calm"]["promise_holds"] and cells["calm"]["reduction"] == pytest.approx(0.5)
    assert not cells["worse"]["promise_holds"] and not cells["stop"]["promise_holds"]
    assert not cells["beyond"]["promise_holds"] and cells["beyond"]["off_failed_seeds"] == [1]
    write_report(tmp_path, list(cells.values()), fam, "default", False, {})
    text = (tmp_path / "report.md").read_text()
    assert "promise holds on 1 of 4 sea-trajectory cells (1 of the 3 where off reaches no end stop" in text
    assert "(off: fault)" in text
