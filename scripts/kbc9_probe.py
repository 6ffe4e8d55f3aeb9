"""The 9-DOF stack's SMC settings on one automated run (design-notes §16): sections a / c / e, Table 3's
pooled RMSE, the command step and clamped share, d2's end-stop margin and the supervisor's events.

    python scripts/kbc9_probe.py shipped,relay,K20 [--seed 6] [--out runs/kbc9-probe]

Each name is a set of overrides on configs/controller-kbc9.toml (SETS below); K1 = the s1 boundary
layers' loop rate (1/s), m = [ninedof] pass2_margin_m, i = [ninedof] min_iterations."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rt_controller.config import load_controller_config
from rt_controller.models import create_model
from runner.lockstep import RunSpec, run_lockstep

TABLE8 = {"phi_alpha": [10.0] * 4 + [1.0] + [0.0] * 4, "phi_beta": [1.0e4] * 5 + [0.0] * 4}


def layers(model, cfg: dict, k1: float, k2: float = 50.0) -> dict:
    """Φα_i = K1 M_ii / kα_i (M at the start), Φβ_i = K2 / kβ_i (§15)."""
    m = np.diag(model.M_a(model.initial_q(), np.zeros(model.n_dof))[0])
    ka, kb = cfg["smc"]["k_alpha"], cfg["smc"]["k_beta"]
    return {
        "phi_alpha": [float(k1 * m[i] / a) if a > 0 else 0.0 for i, a in enumerate(ka)],
        "phi_beta": [float(k2 / b) if b > 0 else 0.0 for b in kb],
    }


def sets(model, cfg: dict) -> dict[str, dict]:
    def nd(margin: float, steps: int) -> dict:
        return {"pass2_margin_m": margin, "min_iterations": steps}

    k20 = layers(model, cfg, 20.0)
    return {
        "shipped": {},
        "relay": {"smc": TABLE8, "ninedof": nd(0.08, 0)},
        "relay-m15": {"smc": TABLE8, "ninedof": nd(0.15, 0)},
        "relay-i1": {"smc": TABLE8, "ninedof": nd(0.08, 1)},
        "K10": {"ninedof": nd(0.08, 0)},
        "K20": {"smc": k20, "ninedof": nd(0.08, 0)},
        "K10-m15": {"ninedof": nd(0.15, 0)},
        "K20-m15": {"smc": k20, "ninedof": nd(0.15, 0)},
        "K20-m15-i1": {"smc": k20},
        "K10-m12-i1": {"ninedof": nd(0.12, 1)},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", help="comma-separated names of SETS")
    ap.add_argument("--seed", type=int, default=6, help="the ship motion's seed (the tables' first)")
    ap.add_argument("--out", type=Path, default=Path("runs/kbc9-probe"))
    a = ap.parse_args()
    cfg = load_controller_config(model="kbc9")
    model = create_model("kbc9", dynamics="compiled")
    known = sets(model, cfg)
    for name in a.names.split(","):
        d = a.out / f"{name}-seed{a.seed}"
        t0 = time.perf_counter()
        spec = RunSpec(
            "kbc9-automated",
            engine="mujoco",
            model="kbc9",
            controller_overrides=known[name],
            scenario_overrides={"plant": {"ship_seed": a.seed}},
            out=d,
        )
        run_lockstep(spec, model=model)
        s = json.loads((d / "summary.json").read_text())
        t2 = s["frame_sections"]["table2"]
        events = [(e["t"], e["to"], e["reason"]) for e in s.get("supervisor", {}).get("events", [])]
        margin = s["envelope"]["end_stop_margin_m"]["d2"]
        print(
            f"{name}: a/c/e {t2['a']:.3f}/{t2['c']:.3f}/{t2['e']:.3f} pooled {t2['active_pooled_m']:.3f} "
            f"step {max(s['command_step_rms']):.3f} clamped {s['clamped_commands'] / s['ticks']:.1%} "
            f"d2 margin {margin:.3f} supervisor {events} wall {time.perf_counter() - t0:.0f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
